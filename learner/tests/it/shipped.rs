//! The policies under assets/policies/ load with the configs they were trained on
//! and do what docs/RESULTS.md says: the paper policy reaches the goal from the
//! paper's start within the thresholds, the base never past 0.15 rad; the robust
//! policy succeeds from wide randomized starts with the base held, the shielded
//! one without a single step past 0.15 rad, the wide precision one within 1 cm
//! in most of its starts. A change to
//! the physics, the environment or the network code that breaks them fails here.

use learner::eval::{evaluate, starts, Controller, Summary};
use rfsr_common::config::RunConfig;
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

/// docs/RESULTS.md: on the 1000 wide starts of seeds 5 000 000 + k the robust
/// policy succeeds in 98.2 %, the base held in 98.1 %; here the first 100,
/// as `learner eval --randomize` runs them (without the training's base limit).
#[test]
fn robust_policy_succeeds_from_wide_randomized_starts() {
    let cfg = RunConfig::from_file(root().join("configs/robust.toml")).unwrap();
    assert!(cfg.randomized() && cfg.reset.joint_noise == 0.5);
    let policy = Controller::from_checkpoint(&root().join("assets/policies/robust.json")).unwrap();
    let s = evaluate(&starts(cfg, true), &policy, 100, 5_000_000, None).unwrap();
    eprintln!("{s:?}");
    assert!(s.clean_success_rate >= 0.95, "{s:?}");
    assert!(s.mean_steps_to_goal < 500.0, "{s:?}");
}

/// Evaluates the shipped `policy` (a file in assets/policies/) with its
/// `config` on the first `episodes` of the report starts (wide, seeds
/// 5 000 000 + k) and checks that the base never passed 0.15 rad, nor 0.125.
fn held_on_wide_starts(config: &str, policy: &str, episodes: usize) -> Summary {
    let cfg = RunConfig::from_file(root().join("configs").join(config)).unwrap();
    assert!(cfg.randomized());
    let policy = Controller::from_checkpoint(&root().join("assets/policies").join(policy)).unwrap();
    let s = evaluate(&starts(cfg, true), &policy, episodes, 5_000_000, None).unwrap();
    eprintln!("{s:?}");
    assert_eq!(s.episodes_base_over_threshold, 0, "{s:?}");
    assert!(s.max_base_angle < 0.125, "{s:?}");
    s
}

/// docs/RESULTS.md: the shielded policy (`configs/shielded.toml`: the robust
/// starts with the base-attitude safety layer at 0.12 rad) on the 1000 wide
/// starts of seeds 5 000 000 + k: 99.8 % success, no episode with the base past
/// 0.15 rad (0.122 rad at most); here the first 100 (measured: 100 %, 253
/// steps, 0.1200 rad).
#[test]
fn shielded_policy_holds_the_base_from_wide_randomized_starts() {
    let s = held_on_wide_starts("shielded.toml", "shielded.json", 100);
    assert!(s.success_rate >= 0.95, "{s:?}");
    assert!(s.mean_steps_to_goal < 350.0, "{s:?}");
}

/// docs/RESULTS.md §4: the shielded policy with each command held for 4
/// physics steps and its teacher on one wrist branch
/// (`configs/shielded_hold.toml`, seed 24's `best.json`) on the 1000 wide
/// starts of seeds 5 000 000 + k: 99.7 % success in 241 steps, no episode
/// with the base past 0.15 rad (0.120 rad at most); here the first 100
/// (measured: 100 %, 235 steps, 0.1200 rad).
#[test]
fn shielded_hold_policy_reaches_wide_starts_in_under_300_steps() {
    let s = held_on_wide_starts("shielded_hold.toml", "shielded_hold.json", 100);
    assert!(s.success_rate >= 0.97, "{s:?}");
    assert!(s.mean_steps_to_goal < 300.0, "{s:?}");
}

/// The precision policy from the wide starts (`configs/precision_wide.toml`:
/// targets checked for the free-floating robot, each command held for 4
/// physics steps, the tool's errors squashed in the observation; seed 12's
/// `best.json` after 5 M commands with the tolerance curriculum): on the 1000
/// wide starts of seeds 5 000 000 + k at 1 cm / 0.02 rad / 0.02 rad, 100 %
/// success in 500 steps, no episode with the base past 0.15 rad (0.118 rad
/// at most); here the first 30 (measured: 100 %, 430 steps, 0.1161 rad).
#[test]
fn precision_wide_policy_reaches_a_centimetre_from_wide_starts() {
    let s = held_on_wide_starts("precision_wide.toml", "precision_wide.json", 30);
    assert!(s.success_rate >= 0.95, "{s:?}");
    assert!(s.mean_steps_to_goal < 550.0, "{s:?}");
}

/// docs/RESULTS.md §9: the second robot (four pyramid wheels, a 7-joint
/// Panda; `configs/panda.toml`, seed 32's `best.json`) on the 1000 wide starts
/// of seeds 5 000 000 + k: 99.8 % success in 203 steps, no episode with the
/// base past 0.15 rad (0.120 rad at most); here the first 100 (measured: 99 %,
/// 214 steps, 0.1200 rad).
#[test]
fn panda_policy_reaches_wide_starts_with_the_base_held() {
    let s = held_on_wide_starts("panda.toml", "panda.json", 100);
    assert!(s.success_rate >= 0.95, "{s:?}");
    assert!(s.mean_steps_to_goal < 300.0, "{s:?}");
}

/// `held_on_wide_starts` for a policy that holds the base itself: with the
/// layer on it changes < 5 % of the commands, and with the layer off the
/// same starts still succeed (>= 95 %) with no violation.
fn holds_the_base_itself(config: &str, policy: &str, episodes: usize) -> Summary {
    let s = held_on_wide_starts(config, policy, episodes);
    assert!(s.shielded_step_fraction < 0.05, "{s:?}");
    let mut cfg = RunConfig::from_file(root().join("configs").join(config)).unwrap();
    cfg.action.base_shield = f64::INFINITY;
    let p = Controller::from_checkpoint(&root().join("assets/policies").join(policy)).unwrap();
    let alone = evaluate(&starts(cfg, true), &p, episodes, 5_000_000, None).unwrap();
    eprintln!("without the layer: {alone:?}");
    assert_eq!(alone.episodes_base_over_threshold, 0, "{alone:?}");
    assert!(alone.success_rate >= 0.95, "{alone:?}");
    s
}

/// docs/RESULTS.md §10: the tumbling-target policy (`configs/tumbling.toml`:
/// a fixture on a client drifting at up to 0.02 m/s and tumbling at up to
/// 5 deg/s, held 0.5 s; seed 41's `best.json`) on the 1000 wide starts of
/// seeds 5 000 000 + k: 99.7 % success in 392 steps, no episode with the
/// base past 0.15 rad, the layer changing 1.0 % of the commands; here the
/// first 100 (measured: 100 %, 374 steps, 0.1031 rad, the layer 1.1 %; the
/// layer off: 100 %, 0 violations, 0.1175 rad).
#[test]
fn tumbling_policy_tracks_the_moving_fixture_and_holds_the_base_itself() {
    let cfg = RunConfig::from_file(root().join("configs/tumbling.toml")).unwrap();
    assert!(cfg.target.moving() && cfg.task.hold_time == 0.5);
    let s = holds_the_base_itself("tumbling.toml", "tumbling.json", 100);
    assert!(s.success_rate >= 0.95, "{s:?}");
    assert!(s.mean_steps_to_goal < 450.0, "{s:?}");
}

/// docs/RESULTS.md §10: the capture policy (`configs/capture.toml`: the
/// tumbling fixture at 2 cm / 0.05 rad, held 0.5 s; seed 41's `best.json`)
/// on the 1000 wide starts: 99.9 % in 579 steps, no violation; here the
/// first 100 (measured: 100 %, 541 steps, 0.1060 rad, the layer 1.1 %; the
/// layer off: 100 %, 0 violations).
#[test]
fn capture_policy_grasps_the_tumbling_fixture_within_2_cm() {
    let cfg = RunConfig::from_file(root().join("configs/capture.toml")).unwrap();
    assert_eq!(
        (cfg.task.success_position, cfg.task.success_orientation),
        (0.02, 0.05)
    );
    let s = holds_the_base_itself("capture.toml", "capture.json", 100);
    assert!(s.success_rate >= 0.95, "{s:?}");
    assert!(s.mean_steps_to_goal < 650.0, "{s:?}");
}

/// docs/RESULTS.md §10: the policy trained on drawn robots with noisy
/// sensing and delayed commands (`configs/uncertain.toml`; seed 45's
/// `best.json`) on the 1000 wide starts (robots, noise and delays drawn):
/// 99.8 % in 376 steps, no violation; here the first 100 (measured: 100 %,
/// 363 steps, 0.1120 rad, the layer 1.2 %; the layer off: 100 %, 0
/// violations), and at the ranges' corners (every factor high, every
/// factor low: 100 % each over 1000; the first 50 here).
#[test]
fn uncertain_policy_holds_on_drawn_robots_and_at_their_corners() {
    let s = holds_the_base_itself("uncertain.toml", "uncertain.json", 100);
    assert!(s.success_rate >= 0.95, "{s:?}");
    assert!(s.mean_steps_to_goal < 450.0, "{s:?}");
    for corner in ["high", "low"] {
        let mut cfg = RunConfig::from_file(root().join("configs/uncertain.toml")).unwrap();
        cfg.set("robot.draw", corner).unwrap();
        let p =
            Controller::from_checkpoint(&root().join("assets/policies/uncertain.json")).unwrap();
        let c = evaluate(&starts(cfg, true), &p, 50, 5_000_000, None).unwrap();
        eprintln!("{corner}: {c:?}");
        assert!(c.success_rate >= 0.9, "{corner}: {c:?}");
        assert_eq!(c.episodes_base_over_threshold, 0, "{corner}: {c:?}");
    }
}

/// docs/RESULTS.md §12: the policies trained against the client's body
/// with the robot's surfaces (`configs/tumbling_client.toml`, seed 42's
/// `best.json`; `configs/capture_client.toml`, seed 41's), the safety
/// layer keeping the distances and the base. On the first 50 report starts
/// (measured: tumbling 98 %, 393 steps, capture 98 %, 563 steps; neither
/// touched anything nor passed the base bound) they touch nothing.
#[test]
fn client_policies_reach_the_fixture_touching_nothing() {
    for (name, steps) in [("tumbling_client", 450.0), ("capture_client", 650.0)] {
        let s = held_on_wide_starts(&format!("{name}.toml"), &format!("{name}.json"), 50);
        let c = s.contact.as_ref().expect("contact is checked");
        assert_eq!(c.episodes, 0, "{name}: {s:?}");
        assert!(s.success_rate >= 0.9, "{name}: {s:?}");
        assert!(s.mean_steps_to_goal < steps, "{name}: {s:?}");
    }
}

/// docs/RESULTS.md §12: the Panda robot with its surfaces
/// (`configs/panda_contact.toml`, seed 35's `best.json`). On the first 50
/// report starts it touches nothing and reaches the target.
#[test]
fn panda_contact_policy_reaches_the_target_touching_nothing() {
    let s = held_on_wide_starts("panda_contact.toml", "panda_contact.json", 50);
    let c = s.contact.as_ref().expect("contact is checked");
    assert_eq!(c.episodes, 0, "{s:?}");
    assert!(s.success_rate >= 0.9, "{s:?}");
    assert!(s.mean_steps_to_goal < 350.0, "{s:?}");
}
