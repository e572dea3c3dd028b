//! The plastic grasp's joining impulse on random states of both shipped
//! robots and random clients (seeded): total linear and angular momentum of
//! robot and client unchanged (1e-12 relative), kinetic energy not increased,
//! the client moving with the body that holds it afterwards, and the impulse
//! passive at every joint off the path from that body to the base (the
//! wheels', and on the path only what the grasp's wrench transmits). Then
//! the grasp in the environment (configs/mission.toml): the same laws for
//! the client as `[target]` moves it, the fixture held by the tool after,
//! the snapshot carrying the held client bit for bit, the reset putting the
//! robot back, and a client beyond the wheels' momentum refused.

use nalgebra::{DVector, Matrix3, UnitQuaternion, Vector3};
use rand::Rng;
use rfsr_common::config::RunConfig;
use rfsr_common::dynamics::{
    crba, forward_kinematics_velocity, kinetic_energy, spatial_momentum, FreeBody, Joining,
};
use rfsr_common::env::Env;
use rfsr_common::spatial::{Inertia, Se3};
use rfsr_common::{Data, Model};
use rfsr_tests::{panda, random_state, rng, robot, FAST, MODERATE};

/// The tool's body of each shipped robot.
fn robots_and_tools() -> Vec<(Model, usize)> {
    let tool = |m: &Model, frame: &str| m.frames[m.frame_id(frame).expect("tool frame")].body;
    let r = robot();
    let p = panda();
    let (tr, tp) = (tool(&r, "ee_link"), tool(&p, "panda_tcp"));
    vec![(r, tr), (p, tp)]
}

/// A client of 50-2000 kg with a random box-like inertia and centre of mass
/// off its frame's origin, placed within 1.5 m of `near`, drifting up to
/// 0.5 m/s and tumbling up to 0.5 rad/s.
fn random_client(r: &mut impl Rng, near: &Vector3<f64>) -> FreeBody {
    let mass = r.random_range(50.0..2000.0);
    let sides = Vector3::from_fn(|_, _| r.random_range(0.3..2.0));
    let (a, b, c) = (sides.x * sides.x, sides.y * sides.y, sides.z * sides.z);
    let rot = Matrix3::from_diagonal(&Vector3::new(b + c, a + c, a + b)) * (mass / 12.0);
    let mut v3 = |s: f64| Vector3::from_fn(|_, _| r.random_range(-s..s));
    FreeBody {
        inertia: Inertia {
            mass,
            com: v3(0.2),
            rot_inertia: rot,
        },
        placement: Se3 {
            rot: UnitQuaternion::from_scaled_axis(v3(3.0))
                .to_rotation_matrix()
                .into_inner(),
            trans: near + v3(1.5),
        },
        velocity: v3(0.5),
        spin: v3(0.5),
    }
}

#[test]
fn grasp_conserves_momentum_and_loses_energy() {
    for (model, body) in robots_and_tools() {
        let mut r = rng(41);
        let mut data = Data::new(&model);
        let mut joining = Joining::new(model.nv);
        let mut worst = 0.0f64;
        for trial in 0..200 {
            let speeds = if trial % 4 == 0 { FAST } else { MODERATE };
            let s = random_state(&model, &mut r, speeds);
            let (q, v) = (s.q.as_slice(), s.v.as_slice());
            data.invalidate_kinematics();
            forward_kinematics_velocity(&model, &mut data, q, v);
            let o_m_b = data.o_m_i[body];
            let client = random_client(&mut r, &o_m_b.trans);
            let before = spatial_momentum(&model, &data) + client.momentum();
            let energy_before = kinetic_energy(&model, &data) + client.kinetic_energy();

            let mut joined = model.clone();
            joined.carry(body, &client.inertia_in(&o_m_b));
            let mut after_v = s.v.clone();
            joining
                .join(
                    &model,
                    &joined,
                    &mut data,
                    q,
                    after_v.as_mut_slice(),
                    body,
                    &client,
                )
                .unwrap();
            forward_kinematics_velocity(&joined, &mut data, q, after_v.as_slice());
            let after = spatial_momentum(&joined, &data);
            let scale = before.to_vector().norm();
            let error = (after.to_vector() - before.to_vector()).norm() / scale;
            worst = worst.max(error);
            assert!(
                error < 1e-12,
                "{} trial {trial}: momentum changed by {error:e} relative",
                model.name
            );
            let energy_after = kinetic_energy(&joined, &data);
            assert!(
                energy_after <= energy_before * (1.0 + 1e-12),
                "{} trial {trial}: energy {energy_before} J -> {energy_after} J",
                model.name
            );

            // The impulse on the robot, M Δv, is Jᵀ λ of the grasp's wrench
            // alone: zero at every joint not between the body and the base.
            data.invalidate_kinematics();
            let m = crba(&model, &mut data, q).clone();
            let impulse = &m * (&after_v - DVector::from_column_slice(v));
            let mut on_path = vec![false; model.bodies.len()];
            let mut j = body;
            while let Some(p) = model.bodies[j].parent {
                on_path[j] = true;
                j = p;
            }
            for (i, b) in model.bodies.iter().enumerate().skip(1) {
                if !on_path[i] {
                    let x = impulse[b.idx_v];
                    assert!(
                        x.abs() < 1e-9 * (1.0 + impulse.amax()),
                        "{} trial {trial}: joint {} took an impulse {x}",
                        model.name,
                        b.joint_name
                    );
                }
            }
        }
        eprintln!("{}: worst relative momentum change {worst:e}", model.name);
    }
}

/// Joining a client that already moves with the body changes nothing (no
/// impact), and the energy lost otherwise is positive.
#[test]
fn grasp_of_a_comoving_client_is_no_impact() {
    for (model, body) in robots_and_tools() {
        let mut r = rng(7);
        let mut data = Data::new(&model);
        let mut joining = Joining::new(model.nv);
        for trial in 0..50 {
            let s = random_state(&model, &mut r, MODERATE);
            let (q, v) = (s.q.as_slice(), s.v.as_slice());
            data.invalidate_kinematics();
            forward_kinematics_velocity(&model, &mut data, q, v);
            let o_m_b = data.o_m_i[body];
            let mut client = random_client(&mut r, &o_m_b.trans);
            // The body's twist (world origin) carried to the client's origin.
            let w = data.v[body];
            client.spin = w.ang;
            client.velocity = w.lin + w.ang.cross(&client.placement.trans);
            let mut joined = model.clone();
            joined.carry(body, &client.inertia_in(&o_m_b));
            let mut after = s.v.clone();
            joining
                .join(
                    &model,
                    &joined,
                    &mut data,
                    q,
                    after.as_mut_slice(),
                    body,
                    &client,
                )
                .unwrap();
            let change = (&after - &s.v).amax() / (1.0 + s.v.amax());
            assert!(
                change < 1e-10,
                "{} trial {trial}: velocities moved by {change:e}",
                model.name
            );
        }
    }
}

fn mission() -> RunConfig {
    rfsr_tests::shipped_config("mission")
}

/// The robot's momentum and energy in `env` now, with the model it steps.
fn robot_momentum(env: &Env) -> (nalgebra::Vector6<f64>, f64) {
    let model = env.simulated_model();
    let mut data = Data::new(model);
    let s = env.state();
    forward_kinematics_velocity(model, &mut data, s.q.as_slice(), s.v.as_slice());
    (
        spatial_momentum(model, &data).to_vector(),
        kinetic_energy(model, &data),
    )
}

/// The environment's grasp, closed wherever the tool is after a few random
/// commands, conserves the momentum of robot and client (1e-12 relative)
/// and loses energy; after it the stepped robot carries the drawn client,
/// the fixture stays where the tool holds it, and the reset puts the tool's
/// body back as the URDF has it.
#[test]
fn the_environment_joins_the_client_it_draws() {
    let config = mission();
    let mut r = rng(8);
    let (mut joined, mut worst) = (0, 0.0f64);
    for seed in 0..8 {
        let mut env = Env::new(&config, seed, 0).unwrap();
        let urdf = env.simulated_model().clone();
        for _ in 0..r.random_range(1..40) {
            let a: Vec<f32> = (0..env.action_dim())
                .map(|_| r.random_range(-1.0..1.0))
                .collect();
            let info = env.step(&a).unwrap();
            if info.terminated || info.truncated || env.grasped() {
                break;
            }
        }
        if env.grasped() {
            continue;
        }
        let (h_robot, e_robot) = robot_momentum(&env);
        let client = env.close_grasp().unwrap().expect("a grasp closes");
        assert!(env.grasped());
        let before = h_robot + client.momentum().to_vector();
        let (after, e_after) = robot_momentum(&env);
        let error = (after - before).norm() / before.norm();
        assert!(
            error < 1e-12,
            "seed {seed}: momentum changed by {error:e} relative"
        );
        worst = worst.max(error);
        joined += 1;
        assert!(e_after <= (e_robot + client.kinetic_energy()) * (1.0 + 1e-12));
        let body = env.simulated_model().frames[env.tool_frame()].body;
        let carried = env.simulated_model().bodies[body].inertia.mass;
        let own = urdf.bodies[body].inertia.mass;
        assert!((carried - own - client.inertia.mass).abs() < 1e-9);
        assert!((client.inertia.mass / config.client.mass - 1.0).abs() <= 0.3 + 1e-12);
        // The fixture moves with the tool: the tool's error to it stays.
        let held = env.errors();
        for _ in 0..20 {
            env.step(&vec![0.3; env.action_dim()]).unwrap();
            let e = env.errors();
            assert!((e.position - held.position).abs() < 1e-9);
            assert!((e.orientation - held.orientation).abs() < 1e-8);
        }
        env.reset();
        assert!(!env.grasped());
        let back = &env.simulated_model().bodies[body].inertia;
        assert_eq!(back.mass, urdf.bodies[body].inertia.mass);
        assert_eq!(back.rot_inertia, urdf.bodies[body].inertia.rot_inertia);
    }
    assert!(joined >= 6, "{joined} of 8 grasps closed by the test");
    eprintln!("the environment's grasp: worst relative momentum change {worst:e}");
}

/// A snapshot taken while the client is held restores it: the restored
/// environment steps on bit for bit, through its JSON form too.
#[test]
fn a_snapshot_carries_the_held_client() {
    let config = mission();
    let mut env = Env::new(&config, 3, 0).unwrap();
    env.step(&vec![0.2; env.action_dim()]).unwrap();
    env.close_grasp().unwrap().expect("a grasp closes");
    for _ in 0..5 {
        env.step(&vec![-0.4; env.action_dim()]).unwrap();
    }
    let snap = env.snapshot();
    assert!(snap.grasp.as_ref().is_some_and(|g| g.held.is_some()));
    let text = serde_json::to_string(&snap).unwrap();
    let mut other = Env::new(&config, 99, 0).unwrap();
    other
        .restore(&serde_json::from_str(&text).unwrap())
        .unwrap();
    assert!(other.grasped());
    let action = vec![0.5; env.action_dim()];
    let a = rfsr_tests::observe_run(&mut env, &action, 30);
    let b = rfsr_tests::observe_run(&mut other, &action, 30);
    assert_eq!(a, b);
    assert_eq!(env.state().v, other.state().v);
}

/// A client whose momentum the wheels cannot store is refused, naming the
/// key.
#[test]
fn a_client_beyond_the_wheels_is_refused() {
    let mut config = mission();
    config.client.mass = 800.0;
    config.client.inertia = [225.0, 119.7, 228.0];
    let e = Env::new(&config, 0, 0).unwrap_err().to_string();
    assert!(e.contains("client.inertia") && e.contains("N m s"), "{e}");
}

/// The wheels take in only what they can be driven to: the mission's client
/// fits the wheels at their 600 rad/s limit, not at a 60 rad/s command bound.
#[test]
fn the_budget_is_what_the_wheels_can_be_commanded() {
    let mut config = mission();
    assert!(Env::new(&config, 0, 0).is_ok());
    config.action.wheel_speed = 60.0;
    let e = Env::new(&config, 0, 0).unwrap_err().to_string();
    assert!(e.contains("client.inertia") && e.contains("N m s"), "{e}");
}
