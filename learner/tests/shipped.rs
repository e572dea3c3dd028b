//! The policies under assets/policies/ load with the configs they were trained on
//! and do what docs/RESULTS.md says: the paper policy reaches the goal from the
//! paper's start within the thresholds, the base never past 0.15 rad. A change to
//! the physics, the environment or the network code that breaks them fails here.

use learner::eval::{evaluate, Controller};
use rfsr_common::env::RunConfig;
use std::path::Path;

fn root() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
}

#[test]
fn paper_policy_reaches_the_goal_from_the_papers_start() {
    let cfg = RunConfig::from_file(root().join("configs/paper.toml")).unwrap();
    let policy = Controller::from_checkpoint(&root().join("assets/policies/paper.json")).unwrap();
    let s = evaluate(&cfg, &policy, 1, 0, None).unwrap();
    assert_eq!(s.success_rate, 1.0);
    assert!(
        s.mean_steps_to_goal < 1500.0,
        "{} steps",
        s.mean_steps_to_goal
    );
    assert!(s.max_base_angle < 0.15, "base {} rad", s.max_base_angle);
}

#[test]
fn precision_policy_reaches_1_cm_from_the_papers_start() {
    let cfg = RunConfig::from_file(root().join("configs/precision.toml")).unwrap();
    assert_eq!(
        (cfg.task.success_position, cfg.task.success_orientation),
        (0.01, 0.02)
    );
    let policy =
        Controller::from_checkpoint(&root().join("assets/policies/precision.json")).unwrap();
    let s = evaluate(&cfg, &policy, 1, 0, None).unwrap();
    assert_eq!(s.success_rate, 1.0);
    assert!(s.mean_final_position_error < 0.01);
}

#[test]
fn robust_policy_succeeds_from_most_randomized_starts() {
    let cfg = RunConfig::from_file(root().join("configs/robust.toml")).unwrap();
    assert!(cfg.randomized());
    let policy = Controller::from_checkpoint(&root().join("assets/policies/robust.json")).unwrap();
    // docs/RESULTS.md: 91 of the 100 starts with seeds 1000-1099; here the first 20.
    let s = evaluate(&cfg, &policy, 20, 1000, None).unwrap();
    assert!(s.success_rate >= 0.8, "success {}", s.success_rate);
    assert!(
        s.mean_steps_to_goal < 1500.0,
        "{} steps",
        s.mean_steps_to_goal
    );
}
