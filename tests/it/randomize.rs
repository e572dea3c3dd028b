//! The robot drawn around its URDF (`[robot]`) is a robot in its own right:
//! scaling a model's masses, inertias and efforts equals loading a URDF written
//! with the scaled numbers (1e-12), momentum stays conserved on it, the
//! environment's draws are deterministic per stream and survive a snapshot,
//! the controller keeps the nominal model, and bad ranges are config errors
//! naming the key.

use rand::Rng;
use rfsr_common::config::{RobotDraw, RunConfig};
use rfsr_common::dynamics::{aba, crba, forward_kinematics_velocity, spatial_momentum};
use rfsr_common::env::Env;
use rfsr_common::model::BodyScale;
use rfsr_common::{Data, Model, Simulator, State};
use rfsr_common::{Integrator, PhysicsConfig};
use rfsr_tests::{max_abs, random_state, random_vector, rng, MODERATE};
use std::path::PathBuf;

fn urdf_path(name: &str) -> PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../assets/{name}.urdf"))
}

/// Factors in [0.7, 1.3] for every body (the root's effort factor unused).
fn random_scales(model: &Model, seed: u64) -> Vec<BodyScale> {
    let mut r = rng(seed);
    model
        .bodies
        .iter()
        .map(|_| BodyScale {
            mass: r.random_range(0.7..1.3),
            inertia: r.random_range(0.7..1.3),
            effort: r.random_range(0.7..1.3),
        })
        .collect()
}

/// The URDF at `path` with each link's mass and inertia tensor and each
/// movable joint's effort multiplied by its body's factors, as text.
fn scaled_urdf(path: &PathBuf, model: &Model, scales: &[BodyScale]) -> String {
    let mut robot = urdf_rs::read_file(path).unwrap();
    for link in &mut robot.links {
        let body = model.frames[model.frame_id(&link.name).unwrap()].body;
        let s = scales[body];
        let i = &mut link.inertial;
        i.mass.value *= s.mass;
        for x in [
            &mut i.inertia.ixx,
            &mut i.inertia.ixy,
            &mut i.inertia.ixz,
            &mut i.inertia.iyy,
            &mut i.inertia.iyz,
            &mut i.inertia.izz,
        ] {
            *x *= s.inertia;
        }
    }
    for joint in &mut robot.joints {
        if let Some(b) = model.joint_id(&joint.name) {
            joint.limit.effort *= scales[b].effort;
        }
    }
    urdf_rs::write_to_string(&robot).unwrap()
}

fn close(a: f64, b: f64, what: &str) {
    assert!(
        a == b || (a - b).abs() <= 1e-12 * (1.0 + a.abs().max(b.abs())),
        "{what}: {a:e} vs {b:e}"
    );
}

/// A model scaled in place equals the model loaded from the URDF written with
/// the scaled numbers: every body's mass, centre of mass, rotational inertia
/// (off-diagonal terms included) and principal moments, every effort, to
/// 1e-12 relative; and so do the mass matrix and ABA on 20 random states.
#[test]
fn scaled_model_equals_the_urdf_written_with_its_numbers() {
    for (seed, name) in [(1, "rfsr"), (2, "panda")] {
        let path = urdf_path(name);
        let nominal = Model::from_urdf_file(&path).unwrap();
        let scales = random_scales(&nominal, seed);
        let mut scaled = nominal.clone();
        scaled.scale_from(&nominal, &scales);
        let written = Model::from_urdf_str(&scaled_urdf(&path, &nominal, &scales)).unwrap();
        assert_eq!(scaled.bodies.len(), written.bodies.len());
        for (a, b) in scaled.bodies.iter().zip(&written.bodies) {
            let what = format!("{name} body {}", a.name);
            close(a.inertia.mass, b.inertia.mass, &what);
            for k in 0..3 {
                close(a.inertia.com[k], b.inertia.com[k], &what);
                close(a.principal.moments[k], b.principal.moments[k], &what);
                for l in 0..3 {
                    close(
                        a.inertia.rot_inertia[(k, l)],
                        b.inertia.rot_inertia[(k, l)],
                        &what,
                    );
                }
            }
            close(a.limits.effort, b.limits.effort, &what);
        }
        // Something did change: the masses differ from the URDF's.
        assert!((scaled.total_mass() - nominal.total_mass()).abs() > 1e-3);
        let (mut da, mut db) = (Data::new(&scaled), Data::new(&written));
        let mut r = rng(seed + 10);
        for _ in 0..20 {
            let s = random_state(&scaled, &mut r, MODERATE);
            let tau = random_vector(scaled.nv, &mut r, 5.0);
            let ma = crba(&scaled, &mut da, s.q.as_slice()).clone();
            let mb = crba(&written, &mut db, s.q.as_slice()).clone();
            let scale = 1.0 + ma.amax();
            assert!((&ma - &mb).amax() <= 1e-12 * scale, "{name}: mass matrix");
            let aa = aba(
                &scaled,
                &mut da,
                s.q.as_slice(),
                s.v.as_slice(),
                tau.as_slice(),
            )
            .unwrap()
            .clone();
            let ab = aba(
                &written,
                &mut db,
                s.q.as_slice(),
                s.v.as_slice(),
                tau.as_slice(),
            )
            .unwrap()
            .clone();
            assert!(
                max_abs(&(&aa - &ab)) <= 1e-10 * (1.0 + max_abs(&aa)),
                "{name}: ABA"
            );
        }
    }
}

/// The controller's kinematics taken from the drawn robot's
/// (`forward_kinematics_like`: placements copied, its own inertias) equal
/// its own forward kinematics bit for bit.
#[test]
fn kinematics_like_the_drawn_robot_equal_the_nominal_ones() {
    let nominal = Model::from_urdf_file(urdf_path("panda")).unwrap();
    let mut drawn = nominal.clone();
    drawn.scale_from(&nominal, &random_scales(&nominal, 5));
    let (mut dd, mut dn, mut like) = (Data::new(&drawn), Data::new(&nominal), Data::new(&nominal));
    let mut r = rng(6);
    for _ in 0..10 {
        let s = random_state(&nominal, &mut r, MODERATE);
        rfsr_common::dynamics::forward_kinematics(&drawn, &mut dd, s.q.as_slice());
        rfsr_common::dynamics::forward_kinematics(&nominal, &mut dn, s.q.as_slice());
        rfsr_common::dynamics::forward_kinematics_like(&nominal, &mut like, &dd);
        assert_eq!(like.o_m_i, dn.o_m_i);
        assert_eq!(like.o_inertia, dn.o_inertia);
        assert_eq!(like.o_s, dn.o_s);
        assert_ne!(dd.o_inertia, dn.o_inertia, "the drawn robot differs");
    }
}

/// Factors of 1 give the URDF's model bit for bit, after any other draw.
#[test]
fn unit_factors_give_the_urdf_model_back_exactly() {
    for name in ["rfsr", "panda"] {
        let nominal = Model::from_urdf_file(urdf_path(name)).unwrap();
        let mut m = nominal.clone();
        m.scale_from(&nominal, &random_scales(&nominal, 3));
        m.scale_from(&nominal, &vec![BodyScale::ONE; nominal.bodies.len()]);
        for (a, b) in m.bodies.iter().zip(&nominal.bodies) {
            assert_eq!(a.inertia, b.inertia);
            assert_eq!(a.principal, b.principal);
            assert_eq!(a.limits, b.limits);
        }
    }
}

/// Sinusoidal motor targets for 5 s on a drawn Panda robot; the largest
/// momentum (world, about the origin; zero at the start) as the model loaded
/// from the written URDF computes it.
fn drift_on_drawn_robot(integrator: Integrator, dt: f64, conserve: bool) -> f64 {
    let path = urdf_path("panda");
    let nominal = Model::from_urdf_file(&path).unwrap();
    let scales = random_scales(&nominal, 4);
    let written = Model::from_urdf_str(&scaled_urdf(&path, &nominal, &scales)).unwrap();
    let config = PhysicsConfig {
        dt,
        integrator,
        conserve_momentum: conserve,
    };
    let mut sim = Simulator::new(nominal.clone(), config);
    sim.scale_model(&nominal, &scales);
    let mut data = Data::new(&written);
    let mut s = State::neutral(&nominal);
    s.q[BASE_Z] = rfsr_common::env::BASE_HEIGHT;
    let n = nominal.n_joints();
    let mut targets = vec![0.0; n];
    let mut worst: f64 = 0.0;
    for k in 0..(5.0 / dt).round() as usize {
        let t = k as f64 * dt;
        for (j, target) in targets.iter_mut().enumerate() {
            let wheel = nominal.bodies[j + 1].name.starts_with("rw_");
            let amp = if wheel { 60.0 } else { 0.8 };
            *target =
                amp * (2.0 * std::f64::consts::PI * (0.2 + 0.07 * j as f64) * t + j as f64).sin();
        }
        sim.step(&mut s, &targets).unwrap();
        forward_kinematics_velocity(&written, &mut data, s.q.as_slice(), s.v.as_slice());
        let h = spatial_momentum(&written, &data);
        worst = worst.max(h.lin.norm()).max(h.ang.norm());
    }
    worst
}

const BASE_Z: usize = 2;

/// Momentum is conserved on a drawn robot: RK4 without the correction drifts
/// below 1e-7 in 5 s (its own truncation error; the nominal robot's bound is
/// of that order), and the default correction holds it below 1e-10, both as
/// the robot of the written URDF measures it (a derived quantity left stale
/// by the scaling would show here as drift).
#[test]
fn momentum_is_conserved_on_a_drawn_robot() {
    let rk4 = drift_on_drawn_robot(Integrator::Rk4, 1.0 / 960.0, false);
    eprintln!("drawn Panda, RK4 dt 1/960, no correction: max momentum {rk4:.3e}");
    assert!(rk4 < 1e-7, "RK4 drift {rk4:e}");
    let corrected = drift_on_drawn_robot(Integrator::SemiImplicitEuler, 1.0 / 240.0, true);
    eprintln!("drawn Panda, Euler + correction: max momentum {corrected:.3e}");
    assert!(corrected < 1e-10, "corrected drift {corrected:e}");
}

/// The Panda task with every `[robot]` range on.
fn randomized() -> RunConfig {
    let mut c = rfsr_tests::panda_config();
    c.robot.base_mass = 0.2;
    c.robot.base_inertia = 0.2;
    c.robot.link_mass = 0.1;
    c.robot.wheel_inertia = 0.1;
    c.robot.effort = 0.1;
    c.task.max_steps = 30;
    c.validate().unwrap();
    c
}

/// Runs `env` for `steps` steps of a fixed action; the observations.
fn run(env: &mut Env, steps: usize) -> Vec<Vec<f32>> {
    let action = vec![0.3f32; env.action_dim()];
    rfsr_tests::observe_run(env, &action, steps)
}

/// Each episode draws its robot from the stream: within the ranges, new per
/// episode, the same for the same `(seed, stream)`; the controller's model
/// stays the URDF's; a snapshot taken mid-run continues bit for bit.
#[test]
fn episodes_draw_their_robot_deterministically() {
    let c = randomized();
    let urdf = Model::from_urdf_file(&c.physics.urdf).unwrap();
    let mut env = Env::new(&c, 7, 3).unwrap();
    let first = env.robot_scales().unwrap().to_vec();
    let roles = env.roles().clone();
    let base = first[0];
    assert!((base.mass - 1.0).abs() <= 0.2 && base.mass != 1.0);
    assert!((base.inertia - 1.0).abs() <= 0.2 && base.inertia != base.mass);
    for &j in &roles.joints[..roles.wheels] {
        let s = first[j + 1];
        assert_eq!(s.mass, 1.0);
        assert!((s.inertia - 1.0).abs() <= 0.1 && (s.effort - 1.0).abs() <= 0.1);
    }
    for &j in roles.arm() {
        let s = first[j + 1];
        assert_eq!(s.mass, s.inertia);
        assert!((s.mass - 1.0).abs() <= 0.1 && (s.effort - 1.0).abs() <= 0.1);
    }
    for (a, b) in env.model().bodies.iter().zip(&urdf.bodies) {
        assert_eq!(a.inertia, b.inertia, "the controller's model is the URDF's");
    }
    assert!((env.simulated_model().total_mass() - urdf.total_mass()).abs() > 1e-6);
    env.reset();
    assert_ne!(
        env.robot_scales().unwrap(),
        first.as_slice(),
        "a new robot per episode"
    );
    let again = Env::new(&c, 7, 3).unwrap();
    assert_eq!(again.robot_scales().unwrap(), first.as_slice());
    // Mid-run snapshot: a fresh environment restored from it continues the same.
    let mut a = Env::new(&c, 7, 4).unwrap();
    run(&mut a, 45);
    let snap = a.snapshot();
    assert!(snap.robot.is_some());
    let mut b = Env::new(&c, 99, 0).unwrap();
    b.restore(&snap).unwrap();
    assert_eq!(run(&mut a, 80), run(&mut b, 80));
    assert_eq!(a.snapshot(), b.snapshot());
}

/// The corners: `"high"` puts every factor at 1 + x, `"low"` at 1 - x.
#[test]
fn corner_draws_sit_at_the_ends_of_the_ranges() {
    for (draw, sign) in [(RobotDraw::High, 1.0), (RobotDraw::Low, -1.0)] {
        let mut c = randomized();
        c.robot.draw = draw;
        let env = Env::new(&c, 0, 0).unwrap();
        let s = env.robot_scales().unwrap();
        assert_eq!(s[0].mass, 1.0 + sign * 0.2);
        assert_eq!(s[0].inertia, 1.0 + sign * 0.2);
        for &j in env.roles().arm() {
            assert_eq!(s[j + 1].mass, 1.0 + sign * 0.1);
            assert_eq!(s[j + 1].effort, 1.0 + sign * 0.1);
        }
    }
}

/// A range that could make a mass or an effort <= 0 is an error naming its key.
#[test]
fn ranges_that_reach_zero_are_config_errors() {
    for key in [
        "base_mass",
        "base_inertia",
        "link_mass",
        "wheel_inertia",
        "effort",
    ] {
        for bad in ["1.0", "-0.1"] {
            let text = format!("[robot]\n{key} = {bad}\n");
            let e = RunConfig::from_toml_str(&text).unwrap_err().to_string();
            assert!(e.contains(&format!("robot.{key}")), "{e}");
        }
    }
    let ok = RunConfig::from_toml_str("[robot]\nbase_mass = 0.99\n").unwrap();
    assert!(ok.robot.randomized());
}
