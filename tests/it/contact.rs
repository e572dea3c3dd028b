//! Contact as an outcome (`[contact]`): a penetration ends the episode (or
//! is paid for and reported), names its pair, starts that touch are drawn
//! again, and the check changes nothing where nothing touches.

use nalgebra::Vector3;
use rfsr_common::collision::PairGroup;
use rfsr_common::config::{ContactRule, RunConfig};
use rfsr_common::env::Env;
use rfsr_common::State;
use rfsr_tests::wide_config;

fn paper() -> RunConfig {
    let mut c = RunConfig::paper();
    c.contact.check = true;
    c
}

/// The paper robot with its elbow folded back so far that the forearm
/// passes through the bus (found by hand, checked below).
fn through_the_bus(env: &Env) -> State {
    let mut s = env.state().clone();
    let model = env.model();
    for (name, angle) in [("shoulder_lift_joint", 0.4), ("elbow_joint", 2.6)] {
        let body = model.joint_id(name).unwrap();
        s.q[model.bodies[body].idx_q] = angle;
    }
    s.v.fill(0.0);
    s
}

#[test]
fn a_penetration_ends_the_episode_naming_its_pair() {
    let mut env = Env::new(&paper(), 0, 0).unwrap();
    let state = through_the_bus(&env);
    env.set_state(state);
    let info = env.step(&vec![0.0; env.action_dim()]).unwrap();
    assert!(info.terminated && !info.success && !info.truncated);
    let c = info.contact;
    assert!(c.touching() && c.depth > 0.01, "{c:?}");
    let (a, b, group) = c.pair.unwrap();
    assert_eq!(group, PairGroup::ArmBase);
    let set = env.collision_set().unwrap();
    assert_eq!(set.name(b.into()), "satellite_0", "{}", set.name(a.into()));
    assert!(c.smallest[PairGroup::ArmBase as usize] < 0.0);
}

#[test]
fn continue_reports_the_penetration_and_pays_the_penalty() {
    let mut rewards = Vec::new();
    for penalty in [0.0, 2.5] {
        let mut c = paper();
        c.contact.on_contact = ContactRule::Continue;
        c.contact.penalty = penalty;
        let mut env = Env::new(&c, 0, 0).unwrap();
        let state = through_the_bus(&env);
        env.set_state(state);
        let info = env.step(&vec![0.0; env.action_dim()]).unwrap();
        assert!(!info.terminated && info.contact.touching());
        rewards.push(info.reward);
    }
    // One physics step per command in the paper's config.
    assert!((rewards[0] - rewards[1] - 2.5).abs() < 1e-12, "{rewards:?}");
}

#[test]
fn starts_that_touch_are_drawn_again() {
    let mut c = wide_config();
    c.contact.check = true;
    let mut env = Env::new(&c, 3, 0).unwrap();
    let mut data = rfsr_common::Data::new(env.model());
    let set = env.collision_set().unwrap().clone();
    let mut out = set.scratch();
    for _ in 0..300 {
        env.reset();
        rfsr_common::dynamics::forward_kinematics(env.model(), &mut data, env.state().q.as_slice());
        set.distances(
            &data.o_m_i,
            &rfsr_common::spatial::Se3::identity(),
            1.0,
            &mut out,
        );
        let least = set.smallest(&out);
        assert!(least.iter().all(|&d| d > 0.0), "a start touches: {least:?}");
    }
    // The wide starts fold the wrist into the shoulder now and then.
    assert!(env.start_redraws() > 0);
}

/// Where nothing touches, the check is only a measurement: the paper's
/// fixed start with random commands gives the same observations, rewards
/// and ends with and without it.
#[test]
fn the_check_changes_nothing_where_nothing_touches() {
    let run = |check: bool| {
        let mut c = RunConfig::paper();
        c.contact.check = check;
        c.contact.on_contact = ContactRule::Continue;
        let mut env = Env::new(&c, 1, 0).unwrap();
        let mut obs = vec![0.0f32; env.obs_dim()];
        let mut out = Vec::new();
        let mut touched = false;
        for k in 0..400 {
            let a: Vec<f32> = (0..env.action_dim())
                .map(|j| ((k * 7 + j * 3) % 11) as f32 / 5.0 - 1.0)
                .collect();
            let info = env.step(&a).unwrap();
            touched |= info.contact.touching();
            env.observe(&mut obs);
            out.push((obs.clone(), info.reward, info.terminated, info.truncated));
        }
        (out, touched)
    };
    let (with, touched) = run(true);
    assert!(!touched, "the commands must not reach a contact");
    assert_eq!(with, run(false).0);
}

fn with_client() -> RunConfig {
    rfsr_tests::shipped_config("client")
}

/// The client's frame puts the fixture `standoff` in front of the centre of
/// the bus's -z face, the approach axis along the client's z, at every
/// instant of a tumbling, drifting episode; the client is checked against
/// the robot (pairs of the `client` group) and starts clear of it.
#[test]
fn the_client_body_carries_the_fixture_and_is_checked() {
    let c = with_client();
    let mut env = Env::new(&c, 5, 0).unwrap();
    let body = env.client().unwrap().clone();
    assert_eq!(body.colliders.len(), 3, "the bus and two panels");
    let set = env.collision_set().unwrap().clone();
    assert!(set.pairs().iter().any(|p| p.group == PairGroup::Client));
    for _ in 0..200 {
        let (p, r) = env.target();
        let frame = env.client_frame();
        let face = frame.act_point(&Vector3::new(0.0, 0.0, -0.5 * c.client.size[2]));
        let approach = r * Vector3::x();
        assert!((p + approach * c.client.standoff - face).norm() < 1e-12);
        assert!((frame.rot.column(2) - approach).norm() < 1e-12);
        let info = env.step(&vec![0.0; env.action_dim()]).unwrap();
        if info.terminated || info.truncated {
            env.reset();
        }
    }
    assert!(env.target_motion().is_some(), "the client tumbles");
}

/// Bad input: a client body with `target.spin_radius` set, a negative size,
/// panels shorter than the bus, a negative margin, the distance layer
/// without the check, and a client that always touches the robot.
#[test]
fn a_bad_client_is_refused_naming_its_key() {
    let refused = |edit: &dyn Fn(&mut RunConfig), key: &str| {
        let mut c = with_client();
        edit(&mut c);
        let message = match c.validate() {
            Err(e) => e.to_string(),
            Ok(()) => Env::new(&c, 0, 0).map(|_| ()).unwrap_err().to_string(),
        };
        assert!(message.contains(key), "{key}: {message}");
    };
    refused(&|c| c.target.spin_radius = 0.1, "target.spin_radius");
    refused(&|c| c.client.size = [1.0, -1.0, 1.0], "client.size");
    refused(&|c| c.client.panel_span = 0.5, "client.panel_span");
    refused(&|c| c.contact.margin = -0.01, "contact.margin");
    refused(
        &|c| {
            c.contact.check = false;
            c.contact.shield = true
        },
        "contact.shield",
    );
    // A 3 m bus whose face is 0.1 m beyond the target: it engulfs the arm.
    refused(&|c| c.client.size = [3.0, 3.0, 3.0], "client.size");
}

/// The safety layer keeps its distance: arm commands that fold the arm
/// into the bus and into itself penetrate without it; with `contact.shield`
/// every checked pair stays at least `contact.margin` apart, or half its
/// home distance where that is less (to 2 mm: the barrier is a one-step
/// linearization).
#[test]
fn the_safety_layer_keeps_the_margin() {
    let margin = 0.03;
    let run = |shield: bool, action: &[f32]| {
        let mut c = paper();
        c.contact.on_contact = ContactRule::Continue;
        c.contact.shield = shield;
        c.contact.margin = margin;
        c.task.max_steps = 100_000;
        let mut env = Env::new(&c, 0, 0).unwrap();
        let set = env.collision_set().unwrap().clone();
        let mut out = set.scratch();
        let mut data = rfsr_common::Data::new(env.model());
        // The smallest distance over the run, and the worst shortfall from
        // each pair's kept distance.
        let (mut least, mut short, mut changed) = (f64::INFINITY, f64::NEG_INFINITY, 0.0);
        for _ in 0..1500 {
            changed += env.step(action).unwrap().shield;
            rfsr_common::dynamics::forward_kinematics(
                env.model(),
                &mut data,
                env.state().q.as_slice(),
            );
            set.distances(
                &data.o_m_i,
                &rfsr_common::spatial::Se3::identity(),
                1.0,
                &mut out,
            );
            for (k, d) in out.pairs.iter().enumerate() {
                least = least.min(d.distance);
                short = short.max(margin.min(0.5 * set.home_distance(k)) - d.distance);
            }
        }
        (least, short, changed)
    };
    let mut reached = 0;
    for joints in [
        [0.0, 1.0, 1.0, 0.0, 0.0, 0.0],
        [0.5, -1.0, 0.6, 1.0, 0.0, 0.3],
        [0.0, 0.0, 1.0, 1.0, 1.0, 0.0],
    ] {
        let mut action = vec![0.0f32; 3];
        action.extend(joints.map(|x: f64| x as f32));
        let (free, _, _) = run(false, &action);
        let (kept, short, changed) = run(true, &action);
        println!("commands {joints:?}: least distance {free:.4} m without the layer, {kept:.4} m with it, short of the kept distance by at most {short:.4} m");
        reached += usize::from(free < 0.0);
        assert!(changed > 0.0 && kept > 0.0, "{joints:?}: {kept} m");
        assert!(short < 0.002, "{joints:?}: {short} m short");
    }
    assert_eq!(
        reached, 3,
        "the commands must reach a contact without the layer"
    );
}
