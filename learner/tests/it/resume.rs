//! `--resume` continues exactly: training 3 updates, stopping and resuming to 6
//! gives bit for bit the parameters, normalizer and metrics of 6 updates
//! straight (same seed; single-process mode, one worker thread whose
//! environments continue from their snapshot), under both learning-rate
//! schedules (the adaptive one's rate travels in the checkpoint), on the
//! Panda robot, with every draw on and with the client held.

use learner::checkpoint::Checkpoint;
use learner::runner::{train, TrainOptions};
use learner::supervisor::Launch;
use rfsr_common::config::LrSchedule;
use rfsr_common::config::RunConfig;
use std::path::Path;

use crate::support;

fn small() -> RunConfig {
    let mut c = support::small_config(100, 64, 4, 11);
    c.ppo.checkpoint_every = 100; // only at the end of each session
    c
}

fn run(c: &RunConfig, dir: &Path, steps: u64, resume: bool) -> learner::runner::Outcome {
    train(c, &options(dir, steps, resume, None)).unwrap()
}

fn options(dir: &Path, steps: u64, resume: bool, init: Option<&Path>) -> TrainOptions {
    TrainOptions {
        total_steps: steps,
        run_dir: Some(dir.into()),
        progress: false,
        launch: Launch::Threads(1),
        resume,
        init: init.map(Path::to_path_buf),
        remote: None,
    }
}

#[test]
fn init_starts_a_new_run_from_a_checkpoints_networks() {
    let base = support::TempDir::new("init");
    let c = small();
    let per_update = 64 * 4;
    run(&c, &base.join("a"), 2 * per_update, false);
    let from = base.join("a/checkpoint.json");
    let a = Checkpoint::load(&from).unwrap();
    let fine = train(
        &c,
        &options(&base.join("b"), per_update, false, Some(&from)),
    )
    .unwrap();
    run(&c, &base.join("c"), per_update, false);
    assert_eq!(
        (fine.updates, fine.env_steps),
        (1, per_update),
        "counters start fresh"
    );
    let b = Checkpoint::load(&base.join("b/checkpoint.json")).unwrap();
    let f = Checkpoint::load(&base.join("c/checkpoint.json")).unwrap();
    // The normalizer goes on from a's statistics: one more rollout of rows.
    assert_eq!(b.obs_count, a.obs_count + per_update as f64);
    assert_ne!(b.actor, f.actor, "not the fresh run's networks");
    assert_eq!(b.train.unwrap().window.len() as u64, fine.episodes.min(100));
    // A checkpoint of other networks is refused, naming the file.
    let mut wide = c.clone();
    wide.ppo.hidden = vec![16, 16];
    let err = train(
        &wide,
        &options(&base.join("d"), per_update, false, Some(&from)),
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("checkpoint.json"), "{err}");
}

/// Every learning-rate schedule; the adaptive one moves the rate, which the
/// checkpoint must carry, and the linear one follows the run's steps.
#[test]
fn resumed_run_equals_the_straight_run() {
    for schedule in [
        LrSchedule::Constant,
        LrSchedule::AdaptiveKl,
        LrSchedule::Linear,
        LrSchedule::LinearKl,
    ] {
        let mut c = small();
        c.ppo.lr_schedule = schedule;
        if schedule == LrSchedule::LinearKl {
            // A rate the updates' KL soon passes the stop with, so the
            // factor moves.
            c.ppo.learning_rate = 0.05;
            c.ppo.target_kl = 0.01;
        }
        resumed_equals_straight(&c, &format!("{schedule:?}"));
    }
}

/// The Panda robot (4 wheels, 7 joints, the safety layer on) resumes exactly too.
#[test]
fn resumed_panda_run_equals_the_straight_run() {
    resumed_equals_straight(&support::small_panda_config(100, 64, 4, 12), "panda");
}

/// With every draw of the environment's stream on (`configs/uncertain.toml`:
/// a moving target, a drawn robot, noise, delay) too.
#[test]
fn resumed_uncertain_run_equals_the_straight_run() {
    resumed_equals_straight(
        &support::small_uncertain_config(100, 64, 4, 13),
        "uncertain",
    );
}

/// With the client grasped mid-rollout (`configs/mission.toml`, the envelope
/// opened): the held client travels in the environments' snapshots.
#[test]
fn resumed_mission_run_equals_the_straight_run() {
    resumed_equals_straight(&support::small_mission_config(100, 64, 4, 14), "mission");
}

fn resumed_equals_straight(c: &RunConfig, name: &str) {
    let base = support::TempDir::new(&format!("resume-{name}"));
    let c = c.clone();
    let per_update = 64 * 4;
    let straight = run(&c, &base.join("straight"), 6 * per_update, false);
    let first = run(&c, &base.join("halves"), 3 * per_update, false);
    assert_eq!(first.updates, 3);
    let second = run(&c, &base.join("halves"), 6 * per_update, true);
    assert_eq!((straight.updates, second.updates), (6, 6));
    assert!(
        straight.episodes > 0,
        "episodes finish, so the window matters"
    );
    let a = Checkpoint::load(&base.join("straight/checkpoint.json")).unwrap();
    let b = Checkpoint::load(&base.join("halves/checkpoint.json")).unwrap();
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&a.actor), bits(&b.actor), "actor");
    assert_eq!(bits(&a.critic), bits(&b.critic), "critic");
    assert_eq!(
        (&a.obs_mean, &a.obs_var),
        (&b.obs_mean, &b.obs_var),
        "normalizer"
    );
    let ta = a.train.as_ref().unwrap();
    let tb = b.train.as_ref().unwrap();
    assert_eq!(
        (
            &ta.rng,
            &ta.window,
            ta.episodes,
            ta.learning_rate,
            ta.lr_factor
        ),
        (
            &tb.rng,
            &tb.window,
            tb.episodes,
            tb.learning_rate,
            tb.lr_factor
        )
    );
    if c.ppo.lr_schedule == LrSchedule::LinearKl {
        assert!(
            ta.lr_factor.is_some_and(|f| f < 1.0),
            "{name}: {:?}",
            ta.lr_factor
        );
    }
    let moved = ta.learning_rate != Some(c.ppo.learning_rate);
    assert_eq!(
        moved,
        c.ppo.lr_schedule != LrSchedule::Constant,
        "{name}: rate {:?}",
        ta.learning_rate
    );
    let losses = |o: &learner::runner::Outcome| {
        o.history
            .iter()
            .map(|r| {
                (
                    r.env_steps,
                    r.losses.value_loss.to_bits(),
                    r.losses.approx_kl.to_bits(),
                )
            })
            .collect::<Vec<_>>()
    };
    assert_eq!(losses(&straight), losses(&second), "metrics history");
    // The resumed run's TensorBoard file holds each update once, with the
    // straight run's values (wall times differ).
    let scalars = |dir: &str| {
        learner::tensorboard::read(&base.join(dir).join(learner::tensorboard::FILE_NAME))
            .unwrap()
            .into_iter()
            .map(|e| {
                let values = e.summary.map(|s| {
                    s.value
                        .into_iter()
                        .filter(|v| v.tag.starts_with("losses/"))
                        .map(|v| (v.tag, v.simple_value.map(f32::to_bits)))
                        .collect::<Vec<_>>()
                });
                (e.step, values)
            })
            .collect::<Vec<_>>()
    };
    let halves = scalars("halves");
    assert_eq!(halves.len(), 7, "the version event and 6 updates");
    assert_eq!(scalars("straight"), halves);
}
