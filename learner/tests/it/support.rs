//! What the learner's integration tests share: a temporary folder that
//! removes itself, small, fast run configs, the `sim-worker` executable and
//! a run's fingerprint.

use learner::checkpoint::Checkpoint;
use learner::runner::Outcome;
use rfsr_common::config::RunConfig;
use std::path::PathBuf;

/// The paper's config cut down for tests: episodes of `max_steps` steps end
/// inside rollouts of `n_steps` steps of `envs` environments, 2 epochs.
pub fn small_config(max_steps: u32, n_steps: usize, envs: usize, seed: u64) -> RunConfig {
    let mut c = RunConfig::paper();
    c.task.max_steps = max_steps;
    c.ppo.n_steps = n_steps;
    c.ppo.envs = envs;
    c.ppo.epochs = 2;
    c.ppo.seed = seed;
    c.validate().unwrap();
    c
}

/// A config of configs/ cut down as [`small_config`], without the warm start
/// and the evaluations.
fn small_from_file(
    name: &str,
    max_steps: u32,
    n_steps: usize,
    envs: usize,
    seed: u64,
) -> RunConfig {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../configs")
        .join(name);
    let mut c = RunConfig::from_file(path).unwrap();
    c.task.max_steps = max_steps;
    c.ppo.n_steps = n_steps;
    c.ppo.envs = envs;
    c.ppo.epochs = 2;
    c.ppo.seed = seed;
    c.ppo.bc_episodes = 0;
    c.ppo.eval_every = 0;
    c.task.success_stages.clear();
    c.validate().unwrap();
    c
}

/// `configs/panda.toml` (four wheels, a 7-joint arm, the wide starts and the
/// safety layer) cut down as [`small_config`].
pub fn small_panda_config(max_steps: u32, n_steps: usize, envs: usize, seed: u64) -> RunConfig {
    small_from_file("panda.toml", max_steps, n_steps, envs, seed)
}

/// `configs/uncertain.toml` (the drifting, tumbling fixture held 0.5 s, the
/// robot drawn per episode, noisy sensing, delayed commands, the safety
/// layer) cut down as [`small_config`]: every draw of the environment's
/// stream on.
pub fn small_uncertain_config(max_steps: u32, n_steps: usize, envs: usize, seed: u64) -> RunConfig {
    small_from_file("uncertain.toml", max_steps, n_steps, envs, seed)
}

/// `configs/mission.toml` (the client body, contact, the safety layer, the
/// grasp) cut down as [`small_config`], with every draw of
/// `configs/uncertain.toml` on top (the robot drawn, noisy sensing, delayed
/// commands) and the capture envelope opened so wide that the gripper closes
/// at an episode's first step: the held client is in every snapshot.
pub fn small_mission_config(max_steps: u32, n_steps: usize, envs: usize, seed: u64) -> RunConfig {
    let mut c = small_from_file("mission.toml", max_steps, n_steps, envs, seed);
    let u = small_from_file("uncertain.toml", max_steps, n_steps, envs, seed);
    (c.robot, c.sensing) = (u.robot, u.sensing);
    let g = &mut c.grasp;
    (g.position, g.orientation, g.speed, g.spin) = (100.0, 100.0, 100.0, 100.0);
    c.validate().unwrap();
    c
}

/// The sim-worker next to the learner binary, built if this test run did not.
pub fn sim_worker() -> PathBuf {
    let bin = PathBuf::from(env!("CARGO_BIN_EXE_learner")).with_file_name("sim-worker");
    if !bin.is_file() {
        let status = std::process::Command::new(env!("CARGO"))
            .args(["build", "-p", "sim-worker"])
            .status()
            .expect("cargo runs");
        assert!(status.success(), "building sim-worker");
    }
    assert!(bin.is_file(), "no {}", bin.display());
    bin
}

/// Everything a run's result is made of, bit for bit: the networks, the
/// normalizer, the episode window, the sampling stream and per-update metrics.
pub fn fingerprint(out: &Outcome, c: &Checkpoint) -> String {
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    let t = c.train.as_ref().unwrap();
    let history: Vec<_> = out
        .history
        .iter()
        .map(|r| {
            (
                r.env_steps,
                r.episodes,
                r.losses.value_loss.to_bits(),
                r.losses.approx_kl.to_bits(),
                r.mean_return.to_bits(),
            )
        })
        .collect();
    format!(
        "{:?} {:?} {:?} {:?} {:?} {:?} {:?}",
        bits(&c.actor),
        bits(&c.critic),
        c.obs_mean,
        c.obs_var,
        t.window,
        t.rng,
        history
    )
}

pub use rfsr_tests::TempDir;

/// A fresh [`TempDir`] `rfsr-<name>-<pid>` holding `small.toml`: the
/// paper config with 4 envs x 64 steps an update (256 env steps), 2 epochs,
/// and the given evaluation and checkpoint periods [updates]. For tests that
/// run the `learner` binary.
pub fn small_config_file(
    name: &str,
    eval_every: usize,
    checkpoint_every: usize,
) -> (TempDir, PathBuf) {
    let dir = TempDir::new(name);
    let config = dir.join("small.toml");
    std::fs::write(
        &config,
        format!(
            "extends = \"{}/../configs/paper.toml\"\n[ppo]\nenvs = 4\nn_steps = 64\n\
             minibatch = 64\nepochs = 2\neval_every = {eval_every}\n\
             checkpoint_every = {checkpoint_every}\n",
            env!("CARGO_MANIFEST_DIR")
        ),
    )
    .unwrap();
    (dir, config)
}

/// How long a test's learner waits for its remote workers to join before
/// it gives up: a worker that fails to join fails the test instead of
/// leaving its learner waiting.
pub const REMOTE_JOIN_TIMEOUT_S: u64 = 120;

/// The tests that open zenoh sessions on loopback ports hold this while
/// they run: one at a time. Every zenoh session of a process shares zenoh's
/// runtime threads, and with all the remote tests at once the mutual-TLS
/// worker lost its learner just after joining in 4 of 13 runs (each side saw
/// the other's liveliness token vanish). One at a time it passed in the 6
/// runs made to check, though it has failed so twice at 4 test threads.
pub fn network() -> std::sync::MutexGuard<'static, ()> {
    static NETWORK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    NETWORK
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}
