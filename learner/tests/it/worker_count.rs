//! The worker count is a resource, never a learning parameter: the same config
//! and seed train bit for bit the same networks, normalizer, episode window and
//! metrics with 1, 2 or 4 worker processes and in single-process mode (1 and 4
//! threads). Each environment's streams are keyed by its global index and the
//! learner assembles every batch in environment order, so only who steps an
//! environment changes. Processes run both worker binaries: the learner's own
//! worker mode and `sim-worker`.

use learner::checkpoint::Checkpoint;
use learner::runner::{train, Outcome, TrainOptions};
use learner::supervisor::Launch;
use rfsr_common::config::RunConfig;
use std::path::{Path, PathBuf};

use crate::support;
use crate::support::{fingerprint, sim_worker};

fn config() -> RunConfig {
    let mut c = support::small_config(40, 32, 4, 21);
    c.ppo.minibatch = 32;
    c
}

fn run(launch: Launch, dir: &Path) -> (Outcome, Checkpoint) {
    run_config(&config(), launch, dir)
}

fn run_config(c: &RunConfig, launch: Launch, dir: &Path) -> (Outcome, Checkpoint) {
    let steps = 3 * (c.ppo.n_steps * c.ppo.envs) as u64;
    let out = train(
        c,
        &TrainOptions {
            run_dir: Some(dir.to_path_buf()),
            launch,
            ..TrainOptions::single(steps)
        },
    )
    .unwrap();
    let ckpt = Checkpoint::load(&dir.join("checkpoint.json")).unwrap();
    (out, ckpt)
}

#[test]
fn one_two_four_workers_and_threads_train_the_same() {
    let base = support::TempDir::new("workers");
    let learner = PathBuf::from(env!("CARGO_BIN_EXE_learner"));
    let own = |workers| Launch::Processes {
        workers,
        bin: learner.clone(),
        prefix: vec!["worker".into()],
    };
    let (reference, ckpt) = run(Launch::Threads(1), &base.join("threads-1"));
    assert!(
        reference.episodes > 0,
        "episodes finish, so the window matters"
    );
    let expected = fingerprint(&reference, &ckpt);
    let launches = [
        ("threads-4", Launch::Threads(4)),
        ("processes-1", own(1)),
        (
            "processes-2",
            Launch::Processes {
                workers: 2,
                bin: sim_worker(),
                prefix: Vec::new(),
            },
        ),
        ("processes-4", own(4)),
    ];
    for (name, launch) in launches {
        let (out, ckpt) = run(launch, &base.join(name));
        assert_eq!(out.updates, reference.updates, "{name}");
        assert!(
            fingerprint(&out, &ckpt) == expected,
            "{name} trained differently"
        );
    }
    // A worker count that does not divide ppo.envs is refused, naming both.
    let err = train(
        &config(),
        &TrainOptions {
            launch: Launch::Threads(3),
            ..TrainOptions::single(128)
        },
    )
    .unwrap_err();
    let msg = format!("{err:#}");
    assert!(
        msg.contains("ppo.envs = 4") && msg.contains("3 workers"),
        "{msg}"
    );
}

/// `c` trained with one thread (the reference), four threads and two
/// `sim-worker` processes: the same bit for bit. Returns the reference's
/// checkpoint.
fn same_on_threads_and_processes(c: &RunConfig, name: &str) -> Checkpoint {
    let base = support::TempDir::new(&format!("workers-{name}"));
    let (reference, ckpt) = run_config(c, Launch::Threads(1), &base.join("threads-1"));
    assert!(reference.episodes > 0, "episodes finish");
    let expected = fingerprint(&reference, &ckpt);
    let launches = [
        ("threads-4", Launch::Threads(4)),
        (
            "processes-2",
            Launch::Processes {
                workers: 2,
                bin: sim_worker(),
                prefix: Vec::new(),
            },
        ),
    ];
    for (launch_name, launch) in launches {
        let (out, other) = run_config(c, launch, &base.join(launch_name));
        assert!(
            fingerprint(&out, &other) == expected,
            "{name}: {launch_name} trained differently"
        );
    }
    ckpt
}

/// The same on the Panda robot (4 wheels, 7 joints, 39-entry observation, the
/// safety layer on): one thread, four threads and two `sim-worker` processes.
#[test]
fn the_panda_robot_trains_the_same_with_any_worker_count() {
    let mut c = support::small_panda_config(40, 32, 4, 22);
    c.ppo.minibatch = 32;
    let ckpt = same_on_threads_and_processes(&c, "panda");
    assert_eq!(ckpt.obs_mean.len(), 39, "the Panda's extended observation");
}

/// The same with every draw of the environment's stream on
/// (`configs/uncertain.toml`: a moving target, a drawn robot, noise, delay).
#[test]
fn the_uncertain_tumbling_task_trains_the_same_with_any_worker_count() {
    let mut c = support::small_uncertain_config(40, 32, 4, 23);
    c.ppo.minibatch = 32;
    same_on_threads_and_processes(&c, "uncertain");
}

/// The same with the client grasped mid-rollout (`configs/mission.toml`,
/// the envelope opened) and every draw on.
#[test]
fn the_mission_trains_the_same_with_any_worker_count() {
    let mut c = support::small_mission_config(40, 32, 4, 24);
    c.ppo.minibatch = 32;
    same_on_threads_and_processes(&c, "mission");
}
