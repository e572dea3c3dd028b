//! Contact as an outcome (`[contact]`): a penetration ends the episode (or
//! is paid for and reported), names its pair, starts that touch are drawn
//! again, and the check changes nothing where nothing touches.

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
