//! PPO really learns (single-process mode): on a small task of our own
//! environment — target 8 cm from the tool's start, position objective only,
//! 64-step episodes — the success rate goes from below 10 % (the untrained
//! policy) to at least 80 % within a fixed step budget.

use rfsr_common::config::{RewardKind, RunConfig};
use rfsr_common::env::Env;

fn small_task() -> RunConfig {
    let mut c = RunConfig::paper();
    // The pose this task was sized at (the first default home pose).
    c.reset.home_joints = vec![0.0, -1.2, 2.0, -0.8, 0.0, 0.0];
    let start = Env::new(&c, 0, 0).unwrap().tool_pose().trans;
    c.task.target_position = [start.x + 0.05, start.y - 0.04, start.z + 0.05];
    c.task.success_position = 0.03;
    c.task.success_orientation = 3.2; // position objective only
    c.task.success_base = 3.2;
    c.task.max_steps = 64;
    c.reward.kind = RewardKind::Norm;
    c.reward.a = 10.0;
    c.reward.b = 1e-9;
    c.reward.c = 1e-9;
    c.reward.penalty_scale = 0.0;
    c.reward.success_bonus = 10.0;
    c.ppo.n_steps = 64;
    c.ppo.envs = 8;
    c.ppo.learning_rate = 1e-3;
    c.ppo.log_std_init = -0.5;
    c.ppo.seed = 3;
    c.validate().unwrap();
    c
}

#[test]
fn ppo_learns_a_small_reaching_task() {
    let c = small_task();
    let out =
        learner::runner::train(&c, &learner::runner::TrainOptions::single(160 * 512)).unwrap();
    let first = &out.history[0];
    let tail = &out.history[out.history.len() - 5..];
    let late: f64 = tail.iter().map(|r| r.success_rate).sum::<f64>() / tail.len() as f64;
    eprintln!(
        "success {:.2} -> {:.2} over {} updates, {} env steps, {:.1} s ({:.0} steps/s)",
        first.success_rate,
        late,
        out.updates,
        out.env_steps,
        out.wall_s,
        out.env_steps as f64 / out.wall_s
    );
    assert!(
        first.success_rate < 0.1,
        "untrained policy succeeds {:.2}",
        first.success_rate
    );
    assert!(late >= 0.8, "trained policy succeeds {late:.2}");
}
