//! Asynchronous mode (`ppo.max_policy_lag = 1`, two worker threads): workers
//! keep collecting while the learner trains (up to 2 rollouts per version each);
//! each update trains on every pending rollout, all within the allowed lag; the
//! lag is reported; accepted rollouts are trained except those still in flight
//! when the budget ends.

use learner::runner::{train, TrainOptions};
use learner::supervisor::Launch;
use rfsr_common::config::RunConfig;

#[test]
fn async_mode_trains_within_the_lag() {
    let mut c = RunConfig::paper();
    c.ppo.n_steps = 64;
    c.ppo.envs = 8;
    c.ppo.epochs = 4;
    c.ppo.max_policy_lag = 1;
    c.validate().unwrap();
    let budget = 24 * 64 * 4;
    let out = train(
        &c,
        &TrainOptions {
            total_steps: budget,
            run_dir: None,
            progress: false,
            launch: Launch::Threads(2),
            ..TrainOptions::single(budget)
        },
    )
    .unwrap();
    let n = &out.counters;
    // Each update trains every pending rollout: 2 to 4 of them.
    assert!(out.env_steps >= budget);
    assert_eq!(out.env_steps, n.trained * 64 * 4);
    assert!(n.trained >= 2 * out.updates as u64 && n.trained <= 4 * out.updates as u64);
    assert!(n.max_lag <= 1, "lag {}", n.max_lag);
    assert!(out.history.iter().all(|r| r.policy_lag <= 1));
    assert_eq!(n.invalid + n.duplicate, 0);
    // Accepted = trained + aged out while pending (stale) + still pending at the
    // end (at most 2 workers x 2).
    assert!(
        n.accepted >= n.trained && n.accepted <= n.trained + n.stale + 4,
        "{n:?}"
    );
    eprintln!("async: {n:?}");
}
