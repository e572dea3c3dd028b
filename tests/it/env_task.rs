//! The environment as the paper defines it and as learners use it: the target
//! is reachable (IK), the model-based baseline
//! solves the task within the cap, observations follow docs/DESIGN.md §4's layout, episodes end
//! as terminated or truncated (never confused), auto-reset keeps the final
//! observation, and seeded runs are bitwise reproducible.

use nalgebra::{UnitQuaternion, Vector3};
use rand::Rng;
use rfsr_common::config::{ObservationKind, RunConfig};
use rfsr_common::dynamics::{center_of_mass, forward_kinematics};
use rfsr_common::env::{solve_ik, BaselineController, Env, EnvError, IkSolver, VecEnv, UPRIGHT};
use rfsr_common::spatial::Se3;
use rfsr_common::Data;

/// From the paper's start (base at (0, 0, 0.35) m, level; arm folded), damped
/// least squares on the arm reaches the target within 1 mm and 0.01 rad.
#[test]
fn target_pose_is_reachable() {
    let env = Env::new(&rfsr_tests::shipped_config("paper"), 0, 0).unwrap();
    let (p, r) = env.target();
    let target = Se3::from_quaternion(&r, p);
    let arm: Vec<usize> = env.action_joints()[3..].to_vec();
    let ik = solve_ik(
        env.model(),
        &env.state().q,
        env.tool_frame(),
        &target,
        &arm,
        0.05,
        500,
    );
    eprintln!(
        "IK: {:.2e} m, {:.2e} rad after {} iterations",
        ik.position_error, ik.orientation_error, ik.iterations
    );
    assert!(ik.position_error < 1e-3 && ik.orientation_error < 0.01);
    // The start is at least 0.5 m from the target (docs/DESIGN.md §4).
    assert!(env.errors().position > 0.5);
}

/// The model-based baseline reaches the paper's success thresholds from the
/// default start within the 5000-step cap.
#[test]
fn baseline_controller_solves_the_task() {
    let mut env = Env::new(&rfsr_tests::shipped_config("paper"), 0, 0).unwrap();
    let mut ctl = BaselineController::new(&env);
    let mut worst_base: f64 = 0.0;
    let mut outcome = None;
    for _ in 0..5000 {
        let a = ctl.action(&mut env);
        let info = env.step(&a).unwrap();
        worst_base = worst_base.max(info.errors.base);
        if info.terminated || info.truncated {
            outcome = Some((info.terminated, env.steps(), info.errors));
            break;
        }
    }
    let (success, steps, errors) = outcome.expect("episode ended");
    eprintln!("baseline: success {success} after {steps} steps, worst base attitude {worst_base:.4} rad, final {errors:?}");
    assert!(success, "baseline reaches the goal");
    assert!(worst_base < 0.15);
}

/// `baseline.ik_start` on one wrist branch (wrist 2 negative) keeps the
/// baseline's plan on it from the wide starts, where the plan from the start
/// angles (wrist 2 at 0 +- 0.5) ends on either; the held plans still solve
/// the IK (tool within 1 mm and 0.01 rad of the target).
#[test]
fn baseline_ik_start_holds_the_wrist_branch() {
    let wide = rfsr_tests::wide_config();
    let mut held = wide.clone();
    held.baseline.ik_start = vec![0.0, -1.2, -2.4, -2.4, -1.57, 0.0];
    let wrist2 = |config: &RunConfig, seed: u64| {
        let mut env = Env::new(config, seed, 0).unwrap();
        let mut ctl = BaselineController::new(&env);
        ctl.action(&mut env);
        let plan = ctl.plan().expect("planned on the first action").clone();
        // The IK's own error measure at the plan (no iterations).
        let (model, arm) = (env.model(), &env.action_joints()[3..]);
        let (p, r) = env.target();
        let target = Se3::from_quaternion(&r, p);
        let e = IkSolver::new(model, arm).solve(model, &plan, env.tool_frame(), &target, 0.05, 0);
        let wrist2 = arm[4];
        (
            plan[model.bodies[wrist2 + 1].idx_q],
            e.position,
            e.orientation,
        )
    };
    let seeds = 7_100_000..7_100_012;
    let free: Vec<f64> = seeds.clone().map(|s| wrist2(&wide, s).0).collect();
    eprintln!("wrist 2 of the plans from the start angles: {free:.2?}");
    assert!(
        free.iter().any(|&w| w > 0.0),
        "some start plans on the other branch"
    );
    for s in seeds {
        let (w, position, orientation) = wrist2(&held, s);
        eprintln!("seed {s}: held wrist 2 {w:.2} rad, IK {position:.1e} m {orientation:.1e} rad");
        assert!(w < 0.0, "seed {s}: the held plan's wrist 2 is {w}");
        assert!(position < 1e-3 && orientation < 0.01);
    }
}

#[test]
fn observation_follows_the_spec_layout() {
    let mut env = Env::new(&rfsr_tests::shipped_config("paper"), 0, 0).unwrap();
    let mut r = rand::rng();
    for _ in 0..50 {
        let a: Vec<f32> = (0..9).map(|_| r.random_range(-1.0..1.0)).collect();
        env.step(&a).unwrap();
    }
    let mut o = vec![0.0f32; env.obs_dim()];
    assert_eq!(o.len(), 20);
    env.observe(&mut o);
    let s = env.state();
    let q = rfsr_common::dynamics::base_rotation(s.q.as_slice());
    let sign = if q.w < 0.0 { -1.0 } else { 1.0 };
    for k in 0..4 {
        assert!((o[k] as f64 - sign * q.coords[k]).abs() < 1e-6);
    }
    for k in 0..6 {
        assert!(
            (o[4 + k] as f64 - s.q[10 + k]).abs() < 1e-6,
            "arm joint {k}"
        );
    }
    let tool = env.tool_pose();
    for k in 0..3 {
        assert!((o[10 + k] as f64 - tool.trans[k]).abs() < 1e-6);
        assert!((o[17 + k] as f64 - s.v[3 + k]).abs() < 1e-5);
    }
    let tq = UnitQuaternion::from_matrix(&tool.rot);
    let quat = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
        o[16] as f64,
        o[13] as f64,
        o[14] as f64,
        o[15] as f64,
    ));
    assert!(quat.angle_to(&tq) < 1e-5 && o[16] >= 0.0);
    // The errors agree with the observation.
    let (p, _) = env.target();
    assert!(
        ((p - Vector3::new(o[10] as f64, o[11] as f64, o[12] as f64)).norm()
            - env.errors().position)
            .abs()
            < 1e-5
    );
}

#[test]
fn extended_observation_carries_the_target() {
    let mut c = rfsr_tests::shipped_config("paper");
    c.observation.kind = ObservationKind::Extended;
    c.observation.joint_rates = true;
    c.observation.wheel_speeds = true;
    c.reset.target_position_noise = 0.05;
    c.validate().unwrap();
    let env = Env::new(&c, 3, 0).unwrap();
    let mut o = vec![0.0f32; env.obs_dim()];
    assert_eq!(o.len(), 20 + 7 + 6 + 3);
    env.observe(&mut o);
    let (p, _) = env.target();
    for k in 0..3 {
        assert_eq!(o[20 + k], p[k] as f32);
    }
    assert!((p - Vector3::new(-0.25, 0.6, 1.25)).amax() <= 0.05);
}

/// `observation.tool_errors`: the last 6 entries are the target's offset and
/// rotation seen from the tool, consistent with the world-frame errors: the
/// offset rotated back into the world is target - tool, the norms are the
/// position and orientation errors, and applying the rotation vector to the
/// tool's orientation gives the target's; `observation.fine_errors` appends
/// them squashed, `tanh(error / scale)`. Checked along a random motion.
#[test]
fn tool_errors_are_the_target_seen_from_the_tool() {
    let mut c = randomized();
    c.observation.tool_errors = true;
    c.observation.fine_errors = vec![0.01, 0.02];
    c.validate().unwrap();
    let mut env = Env::new(&c, 5, 1).unwrap();
    let d = env.obs_dim();
    assert_eq!(d, 20 + 7 + 6 + 6);
    let mut o = vec![0.0f32; d];
    let mut r = rfsr_tests::rng(7);
    for step in 0..120 {
        if step % 40 == 0 {
            env.reset();
        }
        let [p, w] = env.tool_errors();
        let tool = env.tool_pose();
        let (target, target_rot) = env.target();
        let e = env.errors();
        assert!((tool.rot * p - (target - tool.trans)).norm() < 1e-12);
        assert!((p.norm() - e.position).abs() < 1e-12);
        assert!(
            (w.norm() - e.orientation).abs() < 1e-9,
            "{} {}",
            w.norm(),
            e.orientation
        );
        let reached =
            rfsr_common::spatial::quaternion_of(&tool.rot) * UnitQuaternion::from_scaled_axis(w);
        assert!(reached.angle_to(&target_rot) < 1e-9);
        env.observe(&mut o);
        for k in 0..3 {
            assert_eq!(o[d - 12 + k], p[k] as f32);
            assert_eq!(o[d - 9 + k], w[k] as f32);
            assert_eq!(o[d - 6 + k], (p[k] / 0.01).tanh() as f32);
            assert_eq!(o[d - 3 + k], (w[k] / 0.02).tanh() as f32);
        }
        let a: Vec<f32> = (0..9).map(|_| r.random_range(-1.0..1.0)).collect();
        env.step(&a).unwrap();
    }
    // Only the extended observation takes them; the refusal names the key.
    c.observation.kind = ObservationKind::Paper;
    c.observation.tool_errors = false;
    c.reset.target_position_noise = 0.0;
    c.reset.target_orientation_noise = 0.0;
    let e = c.validate().unwrap_err().to_string();
    assert!(e.contains("observation.fine_errors"), "{e}");
}

#[test]
fn terminated_and_truncated_stay_distinct() {
    let mut c = rfsr_tests::shipped_config("paper");
    c.task.max_steps = 10;
    let mut env = Env::new(&c, 0, 0).unwrap();
    for k in 1..=10 {
        let info = env.step(&[0.0; 9]).unwrap();
        assert!(!info.terminated);
        assert_eq!(info.truncated, k == 10);
    }
    // Thresholds wide enough that the start already succeeds: terminated, not truncated.
    c.task.success_position = 10.0;
    c.task.success_orientation = 4.0;
    c.task.max_steps = 1;
    let mut env = Env::new(&c, 0, 0).unwrap();
    let info = env.step(&[0.0; 9]).unwrap();
    assert!(info.terminated && !info.truncated);
    assert!(info.reward > 50.0, "success bonus paid");
}

#[test]
fn non_finite_actions_are_rejected_before_stepping() {
    let mut env = Env::new(&rfsr_tests::shipped_config("paper"), 0, 0).unwrap();
    let before = env.state().clone();
    let mut a = [0.1f32; 9];
    a[2] = f32::NAN;
    assert!(matches!(
        env.step(&a),
        Err(EnvError::NonFiniteAction { index: 2, .. })
    ));
    a[2] = f32::INFINITY;
    assert!(env.step(&a).is_err());
    assert_eq!(env.state(), &before);
    assert_eq!(env.steps(), 0);
}

fn randomized() -> RunConfig {
    let mut c = rfsr_tests::shipped_config("paper");
    c.reset.joint_noise = 0.2;
    c.reset.base_attitude_noise = 0.1;
    c.reset.target_position_noise = 0.05;
    c.reset.target_orientation_noise = 0.1;
    c.observation.kind = ObservationKind::Extended;
    c.task.max_steps = 40;
    c.validate().unwrap();
    c
}

fn run(seed: u64) -> Vec<u64> {
    let mut v = VecEnv::new(&randomized(), 0..4, seed).unwrap();
    let mut r = rfsr_tests::rng(99);
    let mut trace: Vec<u64> = v.obs.iter().map(|x| u64::from(x.to_bits())).collect();
    for _ in 0..100 {
        let a: Vec<f32> = (0..36).map(|_| r.random_range(-1.0..1.0)).collect();
        v.step(&a).unwrap();
        trace.extend(v.obs.iter().map(|x| u64::from(x.to_bits())));
        trace.extend(v.rewards.iter().map(|x| x.to_bits()));
    }
    trace
}

#[test]
fn same_seed_same_trajectories_bit_for_bit() {
    assert_eq!(run(7), run(7));
    assert_ne!(run(7), run(8));
}

#[test]
fn auto_reset_keeps_the_final_observation() {
    let mut v = VecEnv::new(&randomized(), 0..3, 1).unwrap();
    let start: Vec<f32> = v.obs.clone();
    let d = v.obs_dim();
    for k in 1..=40 {
        let before = v.obs.clone();
        v.step(&[0.3f32; 27]).unwrap();
        if k < 40 {
            assert!(v.finished.is_empty());
            assert_ne!(before, v.obs);
        }
    }
    assert!(v.truncated.iter().all(|&t| t) && v.terminated.iter().all(|&t| !t));
    assert_eq!(v.finished.len(), 3);
    assert!(v.finished.iter().all(|e| e.length == 40 && !e.success));
    for i in 0..3 {
        // New episode: a fresh random start (different from the first one), and the
        // final observation is not the reset one.
        assert_ne!(v.obs[i * d..(i + 1) * d], start[i * d..(i + 1) * d]);
        assert_ne!(v.final_obs[i * d..(i + 1) * d], v.obs[i * d..(i + 1) * d]);
    }
}

/// The wide starts (`configs/robust.toml`), with or without the IK check.
fn wide(reachable: bool) -> RunConfig {
    let mut c = rfsr_tests::wide_config();
    assert!(c.reset.reachable_targets);
    c.reset.reachable_targets = reachable;
    c
}

/// Whether a fresh solver (500 iterations, the start's joints) reaches the
/// environment's target within 1 mm and 0.01 rad.
fn reaches(env: &Env) -> bool {
    let (p, r) = env.target();
    let arm: Vec<usize> = env.action_joints()[3..].to_vec();
    let ik = solve_ik(
        env.model(),
        &env.state().q,
        env.tool_frame(),
        &Se3::from_quaternion(&r, p),
        &arm,
        0.05,
        500,
    );
    ik.position_error < 1e-3 && ik.orientation_error < 0.01
}

/// With `reset.reachable_targets`, every start's target is one the arm
/// reaches (checked again by a separate solve); the targets still spread over
/// the configured box; the base rate is within its bound and not zero.
/// Without the check some drawn targets are out of reach (what it filters).
#[test]
fn reachable_targets_are_reached_and_spread() {
    let c = wide(true);
    let nominal = nalgebra::Vector3::from(c.task.target_position);
    let (mut spread, mut reached) = (0.0f64, 0);
    for seed in 0..60 {
        let env = Env::new(&c, seed, 0).unwrap();
        let (p, _) = env.target();
        assert!((p - nominal).amax() <= 0.15 + 1e-12);
        spread = spread.max((p - nominal).amax());
        reached += usize::from(reaches(&env));
        let rate = env.state().v.fixed_rows::<3>(3).norm();
        assert!(rate > 0.0 && rate <= 0.02 + 1e-12, "{rate}");
    }
    assert_eq!(reached, 60, "every checked target is reachable");
    assert!(spread > 0.1, "targets spread over the box: {spread}");
    let unchecked = (0..60)
        .filter(|&seed| !reaches(&Env::new(&wide(false), seed, 0).unwrap()))
        .count();
    eprintln!("unchecked wide targets out of reach: {unchecked} / 60");
    assert!(unchecked > 0, "the check filters something");
}

/// A fresh free-floating solve (`IkSolver::solve_free_floating`: the base
/// upright and moved so that the centre of mass stays put, 500 iterations a
/// round): whether it reaches `env`'s target within 1 mm and 0.01 rad, and
/// how far the base moved [m].
fn reaches_free_floating(env: &Env) -> (bool, f64) {
    let (p, r) = env.target();
    let model = env.model();
    let mut ik = IkSolver::new(model, &env.action_joints()[3..]);
    let q0 = &env.state().q;
    let target = Se3::from_quaternion(&r, p);
    let e = ik.solve_free_floating(model, q0, UPRIGHT, env.tool_frame(), &target, 0.05, 500, 10);
    let q = ik.q();
    // The centre of mass stayed where it was (the rounds stop within 0.1 mm)
    // and the base is upright.
    let com = |q: &nalgebra::DVector<f64>| {
        let mut data = Data::new(model);
        forward_kinematics(model, &mut data, q.as_slice());
        center_of_mass(model, &data)
    };
    let drift = (com(q) - com(q0)).norm();
    assert!(drift < 1e-4, "{drift}");
    assert!((q.rows(3, 4) - nalgebra::DVector::from_row_slice(&UPRIGHT)).amax() < 1e-12);
    let moved = (q.rows(0, 3) - q0.rows(0, 3)).norm();
    (e.position < 1e-3 && e.orientation < 0.01, moved)
}

/// `reset.free_floating_reach`: the arm's reach with the base pushed back as
/// it reaches out is smaller than with the base held: some targets the
/// fixed-base check keeps are out of it; with the free-floating check every
/// start's target is reached by a separate free-floating solve, whose base
/// moved (by centimetres) and whose centre of mass stayed where it was.
#[test]
fn free_floating_reach_is_smaller_and_checked() {
    let held = wide(true);
    let out = (0..40)
        .filter(|&seed| !reaches_free_floating(&Env::new(&held, seed, 0).unwrap()).0)
        .count();
    eprintln!("fixed-base-checked wide targets out of the free-floating reach: {out} / 40");
    assert!(out > 0, "the free-floating reach is smaller");
    let mut c = wide(true);
    c.reset.free_floating_reach = true;
    let mut farthest = 0.0f64;
    for seed in 0..40 {
        let (reached, moved) = reaches_free_floating(&Env::new(&c, seed, 0).unwrap());
        assert!(reached, "seed {seed}: the checked target is reached");
        farthest = farthest.max(moved);
    }
    eprintln!("base moved up to {farthest:.3} m");
    assert!(farthest > 0.01, "the base is pushed back: {farthest}");
}

/// `task.base_limit`: a step that takes the base past it ends the episode,
/// terminated but not a success, and pays `reward.base_limit_penalty` once on
/// top of the step's reward; without the limit the same step goes on.
#[test]
fn base_limit_terminates_without_success() {
    let spin = [1.0f32, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    let mut free = Env::new(&rfsr_tests::shipped_config("paper"), 0, 0).unwrap();
    let mut c = rfsr_tests::shipped_config("paper");
    c.task.base_limit = 0.02;
    c.reward.base_limit_penalty = 50.0;
    c.validate().unwrap();
    let mut bounded = Env::new(&c, 0, 0).unwrap();
    for k in 1.. {
        let a = free.step(&spin).unwrap();
        let b = bounded.step(&spin).unwrap();
        assert!(!a.terminated && !a.success && !b.success);
        if b.terminated {
            assert!(b.errors.base > 0.02 && !b.truncated, "step {k}");
            assert!((a.reward - b.reward - 50.0).abs() < 1e-9, "{a:?} {b:?}");
            return;
        }
        assert_eq!(a.reward, b.reward);
        assert!(k < 2000, "the wheels turn the base past 0.02 rad");
    }
}

/// `action.repeat = n` is `n` physics steps with the command held: the same
/// states bit for bit as `n` single steps, their rewards summed, the worst base
/// error over them, and the episode ending at the physics step that ends it
/// (the cap, here, which counts physics steps).
#[test]
fn action_repeat_holds_the_command_for_its_physics_steps() {
    let mut c = randomized();
    c.action.base_shield = 0.12;
    c.task.max_steps = 30;
    let mut held = c.clone();
    held.action.repeat = 4;
    held.validate().unwrap();
    let mut single = Env::new(&c, 3, 0).unwrap();
    let mut repeated = Env::new(&held, 3, 0).unwrap();
    let mut r = rfsr_tests::rng(5);
    for call in 1..=8u32 {
        let a: [f32; 9] = std::array::from_fn(|_| r.random_range(-1.0..1.0));
        let b = repeated.step(&a).unwrap();
        let (mut reward, mut worst, mut shield) = (0.0, 0.0f64, 0.0);
        let mut last = None;
        for _ in 0..4 {
            let s = single.step(&a).unwrap();
            reward += s.reward;
            worst = worst.max(s.errors.base);
            shield += s.shield;
            let done = s.terminated || s.truncated;
            last = Some(s);
            if done {
                break;
            }
        }
        let s = last.unwrap();
        assert_eq!(repeated.state(), single.state(), "call {call}");
        assert_eq!(repeated.steps(), single.steps());
        assert_eq!(b.reward, reward);
        assert_eq!((b.worst_base, b.shield), (worst, shield));
        assert_eq!(b.errors.base, s.errors.base);
        assert_eq!((b.terminated, b.truncated), (s.terminated, s.truncated));
        // 30 is not a multiple of 4: the eighth call stops after two.
        assert_eq!(b.truncated, call == 8, "call {call}");
        assert_eq!(repeated.steps(), (4 * call).min(30));
    }
    held.action.repeat = 0;
    let err = held.validate().unwrap_err().to_string();
    assert!(err.contains("action.repeat"), "{err}");
}

/// Every shipped config names each observation entry once, in the order
/// `observe` writes them: as many names as entries, none twice, the paper's
/// groups first; the Panda's joints under their own names.
#[test]
fn observation_names_cover_every_entry() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs");
    let mut seen = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().and_then(|e| e.to_str()) != Some("toml") {
            continue;
        }
        let c = rfsr_common::config::RunConfig::from_file(&path).unwrap();
        let names = rfsr_common::env::obs_names(&c);
        assert_eq!(
            names.len(),
            rfsr_common::env::obs_dim(&c),
            "{}",
            path.display()
        );
        let unique: std::collections::HashSet<_> = names.iter().collect();
        assert_eq!(unique.len(), names.len(), "{}: {names:?}", path.display());
        assert_eq!(names[..4], ["base_qx", "base_qy", "base_qz", "base_qw"]);
        assert!(names.contains(&format!("angle/{}", c.task.arm_joints[0])));
        seen += 1;
    }
    assert!(seen >= 10, "{seen} configs");
    let panda = rfsr_common::env::obs_names(&rfsr_tests::panda_config());
    assert!(panda.iter().any(|n| n == "rate/panda_joint7"), "{panda:?}");
}
