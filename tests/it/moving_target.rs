//! The moving target, the hold, the noisy sensing and the delayed commands,
//! as the environment steps them: the fixture follows its drawn motion and the
//! observation carries its twist, success waits for `task.hold_time`, noise
//! has the stated spread and leaves the physics alone, a delay of d commands
//! shifts them by d, every draw survives a snapshot, static configs draw
//! nothing new, and bad values are errors naming the key.

use rfsr_common::config::RunConfig;
use rfsr_common::env::{Env, EnvError};
use std::path::Path;

fn config(name: &str) -> RunConfig {
    RunConfig::from_file(
        Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../configs/{name}.toml")),
    )
    .unwrap()
}

/// `configs/tumbling.toml` with short episodes.
fn tumbling() -> RunConfig {
    let mut c = config("tumbling");
    c.task.max_steps = 400;
    c.validate().unwrap();
    c
}

/// The fixture is where its motion puts it after every step (position 1e-12 m,
/// orientation 1e-12 rad), it moves, and the observation's target entries
/// are its pose and twist.
#[test]
fn the_fixture_follows_its_motion() {
    let c = tumbling();
    let mut env = Env::new(&c, 3, 0).unwrap();
    let m = *env.target_motion().expect("a moving target");
    let start = env.target().0;
    let action = vec![0.0f32; env.action_dim()];
    let mut obs = vec![0.0f32; env.obs_dim()];
    let arm = c.arm_joints();
    // Paper part (14 + arm), then target position (3) and quaternion (4), then the twist.
    let at = 14 + arm;
    for _ in 0..60 {
        env.step(&action).unwrap();
        let (p, r) = m.pose_at(env.time());
        let (tp, tr) = env.target();
        assert!((tp - p).norm() < 1e-12);
        assert!(tr.angle_to(&r) < 1e-12);
        env.observe(&mut obs);
        let (lin, ang) = m.velocity_at(env.time());
        for k in 0..3 {
            assert!((f64::from(obs[at + k]) - tp[k]).abs() < 1e-6);
            assert!((f64::from(obs[at + 7 + k]) - lin[k]).abs() < 1e-6);
            assert!((f64::from(obs[at + 10 + k]) - ang[k]).abs() < 1e-6);
        }
    }
    assert!((env.target().0 - start).norm() > 1e-4, "the fixture moved");
}

/// With thresholds every state meets, success comes at the first physics
/// step without a hold and after exactly `hold_time / dt` steps with one.
#[test]
fn success_waits_for_the_hold() {
    for (hold, steps) in [(0.0, 1), (0.5, 120)] {
        let mut c = tumbling();
        c.task.success_position = 100.0;
        c.task.success_orientation = 100.0;
        c.task.success_base = 100.0;
        c.task.hold_time = hold;
        c.validate().unwrap();
        let mut env = Env::new(&c, 0, 0).unwrap();
        let action = vec![0.0f32; env.action_dim()];
        let mut n = 0;
        loop {
            let info = env.step(&action).unwrap();
            n += 1;
            if info.terminated {
                assert!(info.success);
                break;
            }
            assert!(n < 1000);
        }
        assert_eq!(env.steps(), steps, "hold {hold} s");
        assert_eq!(n, steps.div_ceil(c.action.repeat), "commands");
    }
}

/// Observation noise has its stated deviation (within 10 % over 2400
/// samples), averages out, and leaves the physics untouched: a noisy and a
/// noiseless environment of the same seed step the same states.
#[test]
fn noise_has_its_spread_and_leaves_the_physics_alone() {
    // A target at rest (one long episode: no reset draws between the two).
    let mut quiet = tumbling();
    quiet.target = Default::default();
    quiet.task.max_steps = 100_000;
    quiet.validate().unwrap();
    let mut noisy = quiet.clone();
    noisy.sensing.position_noise = 0.01;
    noisy.sensing.rate_noise = 0.02;
    noisy.validate().unwrap();
    let (mut a, mut b) = (
        Env::new(&quiet, 1, 0).unwrap(),
        Env::new(&noisy, 1, 0).unwrap(),
    );
    let action = vec![0.1f32; a.action_dim()];
    let (mut oa, mut ob) = (vec![0.0f32; a.obs_dim()], vec![0.0f32; b.obs_dim()]);
    let arm = quiet.arm_joints();
    let (mut pos, mut rate) = (Vec::new(), Vec::new());
    for _ in 0..400 {
        a.step(&action).unwrap();
        b.step(&action).unwrap();
        assert_eq!(a.state(), b.state(), "noise must not reach the physics");
        a.observe(&mut oa);
        b.observe(&mut ob);
        for k in 0..3 {
            pos.push(f64::from(ob[4 + arm + k] - oa[4 + arm + k])); // tool position
            pos.push(f64::from(ob[14 + arm + k] - oa[14 + arm + k])); // target position
            rate.push(f64::from(ob[11 + arm + k] - oa[11 + arm + k])); // base rate
        }
    }
    for (d, sigma) in [(&pos, 0.01), (&rate, 0.02)] {
        let n = d.len() as f64;
        let mean = d.iter().sum::<f64>() / n;
        let std = (d.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n).sqrt();
        assert!((std / sigma - 1.0).abs() < 0.1, "std {std} vs {sigma}");
        assert!(mean.abs() < 4.0 * sigma / n.sqrt(), "mean {mean}");
    }
}

/// With a delay of d commands the motors get the command of d steps before
/// (zero rates before the first ones arrive); each delay 0..=2 is drawn.
#[test]
fn a_delay_shifts_the_commands() {
    let mut c = tumbling();
    c.sensing.action_delay = 2;
    // Without the safety layer the motors get the delayed command as it is.
    c.action.base_shield = f64::INFINITY;
    c.validate().unwrap();
    let mut seen = [false; 3];
    for seed in 0..40 {
        let mut env = Env::new(&c, seed, 0).unwrap();
        let d = env.action_delay() as usize;
        seen[d] = true;
        let n = env.action_dim();
        let commands: Vec<Vec<f32>> = (0..5)
            .map(|k| {
                (0..n)
                    .map(|j| 0.1 * (k + 1) as f32 + 0.01 * j as f32)
                    .collect()
            })
            .collect();
        for (k, a) in commands.iter().enumerate() {
            env.step(a).unwrap();
            let expected: Vec<f64> = if k >= d {
                commands[k - d].iter().map(|&x| f64::from(x)).collect()
            } else {
                vec![0.0; n]
            };
            assert_eq!(
                env.applied_action(),
                expected.as_slice(),
                "delay {d}, step {k}"
            );
        }
    }
    assert_eq!(seen, [true; 3], "every delay is drawn");
}

/// Everything drawn (target motion, robot, noise, delay, the hold count)
/// continues bit for bit from a snapshot taken mid-episode.
#[test]
fn every_draw_survives_a_snapshot() {
    let mut c = config("uncertain");
    c.task.max_steps = 400;
    c.validate().unwrap();
    let run = |env: &mut Env, steps: usize| -> Vec<Vec<f32>> {
        let action: Vec<f32> = (0..env.action_dim())
            .map(|j| 0.2 - 0.05 * j as f32)
            .collect();
        rfsr_tests::observe_run(env, &action, steps)
    };
    let mut a = Env::new(&c, 11, 2).unwrap();
    run(&mut a, 70);
    let snap = a.snapshot();
    assert!(snap.motion.is_some() && snap.robot.is_some());
    assert!(!snap.noise.is_empty() && snap.delay.is_some());
    let mut b = Env::new(&c, 5, 9).unwrap();
    b.restore(&snap).unwrap();
    assert_eq!(run(&mut a, 150), run(&mut b, 150));
    assert_eq!(a.snapshot(), b.snapshot());
}

/// The paper's config draws nothing new and its snapshot carries none of
/// the new fields (so its checkpoints read as before).
#[test]
fn static_configs_draw_nothing_new() {
    let env = Env::new(&RunConfig::paper(), 0, 0).unwrap();
    assert!(env.target_motion().is_none() && env.robot_scales().is_none());
    assert_eq!(env.action_delay(), 0);
    let json = serde_json::to_string(&env.snapshot()).unwrap();
    for key in ["motion", "robot", "noise", "delay", "held"] {
        assert!(!json.contains(&format!("\"{key}\"")), "{key} in {json}");
    }
}

/// Bad values are config errors naming the key.
#[test]
fn bad_values_name_their_key() {
    for (text, key) in [
        ("[sensing]\naction_delay = 3\n", "sensing.action_delay"),
        (
            "[sensing]\nposition_noise = -0.1\n",
            "sensing.position_noise",
        ),
        ("[sensing]\nrate_noise = -1.0\n", "sensing.rate_noise"),
        ("[target]\nspin_rate = -1.0\n", "target.spin_rate"),
        ("[target]\nspin_radius = 2.0\n", "target.spin_radius"),
        ("[task]\nhold_time = -0.5\n", "task.hold_time"),
        (
            "[target]\nspin_rate = 2.0\n[observation]\nkind = \"extended\"\n",
            "observation.target_velocity",
        ),
    ] {
        let e = RunConfig::from_toml_str(text).unwrap_err().to_string();
        assert!(e.contains(key), "{text}: {e}");
    }
    // A fixture 1 m off an axis it turns about at 5 deg/s for the paper's
    // 5000 steps (20.8 s): it sweeps 1.8 m of arc, and no draw stays in reach.
    let mut c = tumbling();
    c.task.max_steps = 5000;
    c.target.spin_radius = 1.0;
    c.target.draw = rfsr_common::config::MotionDraw::Max;
    c.validate().unwrap();
    match Env::new(&c, 0, 0) {
        Err(e @ EnvError::Unreachable { .. }) => {
            assert!(e.to_string().contains("target.spin_radius"), "{e}")
        }
        Err(e) => panic!("expected an unreachable-target error, got {e}"),
        Ok(_) => panic!("expected an unreachable-target error, got an environment"),
    }
}
