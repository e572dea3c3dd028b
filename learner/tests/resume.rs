//! `--resume` continues exactly: training 3 updates, stopping and resuming to 6
//! gives bit for bit the parameters, normalizer and metrics of 6 updates
//! straight (same seed; single-process mode, one worker thread whose
//! environments continue from their snapshot).

use learner::checkpoint::Checkpoint;
use learner::train::{train, Launch, TrainOptions};
use rfsr_common::env::EnvConfig;
use std::path::Path;

fn small() -> EnvConfig {
    let mut c = EnvConfig::paper();
    c.task.max_steps = 100; // episodes end inside the rollouts
    c.ppo.n_steps = 64;
    c.ppo.envs_per_worker = 4;
    c.ppo.epochs = 2;
    c.ppo.checkpoint_every = 100; // only at the end of each session
    c.ppo.seed = 11;
    c.validate().unwrap();
    c
}

fn run(c: &EnvConfig, dir: &Path, steps: u64, resume: bool) -> learner::train::Outcome {
    train(
        c,
        &TrainOptions {
            total_steps: steps,
            run_dir: Some(dir.into()),
            progress: false,
            launch: Launch::Threads(1),
            resume,
        },
    )
    .unwrap()
}

#[test]
fn resumed_run_equals_the_straight_run() {
    let base = std::env::temp_dir().join(format!("rfsr-resume-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&base);
    let c = small();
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
        (&ta.rng, &ta.window, ta.episodes),
        (&tb.rng, &tb.window, tb.episodes)
    );
    let losses = |o: &learner::train::Outcome| {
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
    let _ = std::fs::remove_dir_all(&base);
}
