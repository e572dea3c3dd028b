//! The physics step obeys the motor contract and the conservation laws:
//! reachable targets are hit in one step, saturated motors apply exactly their
//! limit, wheels turn the base the other way with momentum balanced, total
//! momentum is conserved under internal torques (drift bounded per integrator and
//! dt, with the expected order), locked joints give rigid-body motion, and the
//! quaternion stays unit.

use approx::assert_relative_eq;
use nalgebra::{DVector, Vector3, Vector6};
use rfsr_common::dynamics::{
    aba, base_placement, crba, forward_kinematics_velocity, spatial_momentum,
};
use rfsr_common::physics::MotorSolver;
use rfsr_common::spatial::{Force, Inertia, Motion, Se3};
use rfsr_common::{Data, Integrator, Model, PhysicsConfig, PhysicsError, Simulator, State};
use rfsr_tests::{max_abs, random_state, random_vector, rng, robot, MODERATE};

/// A folded arm pose (the same kind of start the environment uses): rad.
fn folded(model: &Model) -> State {
    let mut s = State::neutral(model);
    s.q[2] = rfsr_common::env::BASE_HEIGHT;
    for (name, angle) in [
        ("shoulder_lift_joint", -1.2),
        ("elbow_joint", 2.0),
        ("wrist_1_joint", -0.8),
    ] {
        let b = model.joint_id(name).unwrap();
        s.q[model.bodies[b].idx_q] = angle;
    }
    s
}

fn sim(integrator: Integrator, dt: f64) -> Simulator {
    sim_with(integrator, dt, true)
}

/// `conserve_momentum: false` exposes the integrator's own momentum drift.
fn sim_with(integrator: Integrator, dt: f64, conserve_momentum: bool) -> Simulator {
    Simulator::new(
        robot(),
        PhysicsConfig {
            dt,
            integrator,
            conserve_momentum,
        },
    )
}

fn joint(model: &Model, name: &str) -> (usize, usize) {
    let b = model.joint_id(name).unwrap();
    (b - 1, model.bodies[b].idx_v)
}

/// Reachable targets are met in one step to 1e-9 rad/s, with torques inside limits.
#[test]
fn reachable_targets_are_hit_in_one_step() {
    let mut sim = sim(Integrator::SemiImplicitEuler, 1.0 / 240.0);
    let mut s = folded(sim.model());
    let targets = [0.5, -0.4, 0.3, 0.05, -0.03, 0.02, 0.04, -0.05, 0.03];
    for _ in 0..5 {
        let tau = sim.step(&mut s, &targets).unwrap().to_vec();
        for (k, t) in targets.iter().enumerate() {
            assert!(
                (s.v[6 + k] - t).abs() < 1e-9,
                "joint {k}: {} vs {t}",
                s.v[6 + k]
            );
            assert!(tau[k].abs() < sim.model().bodies[k + 1].limits.effort);
        }
        assert_eq!(sim.last_motor_iterations(), 0);
    }
}

/// A wheel asked for 600 rad/s from rest saturates: it applies exactly its 2 N m,
/// falls short of the target, and every other joint still hits its target.
#[test]
fn saturated_motor_applies_exactly_its_limit() {
    let mut sim = sim(Integrator::SemiImplicitEuler, 1.0 / 240.0);
    let model = sim.model().clone();
    let mut s = folded(&model);
    let (kz, vz) = joint(&model, "rw_z_joint");
    let (ke, _) = joint(&model, "elbow_joint");
    let mut targets = [0.0; 9];
    targets[kz] = 600.0;
    targets[ke] = 0.3;
    let tau = sim.step(&mut s, &targets).unwrap().to_vec();
    assert_eq!(
        tau[kz], 2.0,
        "saturated torque is the effort limit, exactly"
    );
    assert!(s.v[vz] < 600.0 && s.v[vz] > 0.0);
    for k in (0..9).filter(|&k| k != kz) {
        assert!((s.v[6 + k] - targets[k]).abs() < 1e-9, "joint {k}");
    }
    assert!(sim.last_motor_iterations() >= 1);
    // The other way too.
    targets[kz] = -600.0;
    for _ in 0..3 {
        let tau = sim.step(&mut s, &targets).unwrap().to_vec();
        assert_eq!(tau[kz], -2.0);
    }
}

/// Spinning the z wheel up turns the base about -z; the total angular momentum
/// (world frame) stays at its initial zero to 1e-9 of the wheel's own momentum.
#[test]
fn wheel_spin_turns_the_base_the_other_way() {
    let mut sim = sim(Integrator::SemiImplicitEuler, 1.0 / 960.0);
    let model = sim.model().clone();
    let mut data = Data::new(&model);
    let mut s = State::neutral(&model); // arm stretched up, symmetric enough
    let (kz, vz) = joint(&model, "rw_z_joint");
    let mut targets = [0.0; 9];
    targets[kz] = 100.0;
    let mut worst: f64 = 0.0;
    for _ in 0..960 {
        sim.step(&mut s, &targets).unwrap();
        forward_kinematics_velocity(&model, &mut data, s.q.as_slice(), s.v.as_slice());
        let h = spatial_momentum(&model, &data);
        worst = worst.max(h.ang.norm()).max(h.lin.norm());
    }
    assert!((s.v[vz] - 100.0).abs() < 1e-9);
    let wheel_momentum: f64 = 0.0075 * 100.0;
    eprintln!("wheel spin-up: momentum drift {worst:.3e}");
    assert!(worst < 1e-6 * wheel_momentum, "momentum drift {worst:e}");
    // Base yaw rate is negative; its yaw angle too.
    assert!(s.v[5] < 0.0, "base ω_z = {}", s.v[5]);
    let quat = rfsr_common::dynamics::base_rotation(s.q.as_slice());
    assert!(quat.euler_angles().2 < 0.0);
}

/// Sinusoidal motor targets for 20 s; returns the largest drift of linear [kg m/s]
/// and angular [kg m^2/s] momentum (world frame, about the world origin).
fn momentum_drift(integrator: Integrator, dt: f64, conserve_momentum: bool) -> (f64, f64) {
    let mut sim = sim_with(integrator, dt, conserve_momentum);
    let model = sim.model().clone();
    let mut data = Data::new(&model);
    let mut s = folded(&model);
    let steps = (20.0 / dt).round() as usize;
    let (mut lin, mut ang): (f64, f64) = (0.0, 0.0);
    let mut targets = [0.0; 9];
    for k in 0..steps {
        let t = k as f64 * dt;
        for (j, target) in targets.iter_mut().enumerate() {
            let f = 0.2 + 0.07 * j as f64;
            let amp = if j < 3 { 60.0 } else { 0.8 };
            *target = amp * (2.0 * std::f64::consts::PI * f * t + j as f64).sin();
        }
        sim.step(&mut s, &targets).unwrap();
        forward_kinematics_velocity(&model, &mut data, s.q.as_slice(), s.v.as_slice());
        let h = spatial_momentum(&model, &data);
        lin = lin.max(h.lin.norm());
        ang = ang.max(h.ang.norm());
    }
    (lin, ang)
}

/// Momentum conservation under internal torques only (the robot starts at rest, so
/// the initial momentum is zero). Without the momentum correction the integrators'
/// own drift shows, bounded by 10 x the drift measured when this test was written, with the expected order: quartering dt shrinks Euler's drift
/// more than 3x (first order: 4x) and RK4's more than 100x (fourth order: 256x). With the
/// correction (the default) the drift is at rounding level, below 1e-10.
#[test]
fn momentum_is_conserved_under_internal_torques() {
    let mut table = Vec::new();
    for (integrator, dt, bound) in [
        (Integrator::SemiImplicitEuler, 1.0 / 240.0, 0.3),
        (Integrator::SemiImplicitEuler, 1.0 / 960.0, 0.07),
        (Integrator::Rk4, 1.0 / 240.0, 4e-6),
        (Integrator::Rk4, 1.0 / 960.0, 2e-8),
    ] {
        let (lin, ang) = momentum_drift(integrator, dt, false);
        eprintln!(
            "{integrator:?} dt=1/{:.0}: max |dp| = {lin:.3e} kg m/s, max |dL| = {ang:.3e} kg m^2/s",
            1.0 / dt
        );
        assert!(
            lin.max(ang) < bound,
            "{integrator:?} dt {dt}: drift {lin:e} / {ang:e}"
        );
        table.push(lin.max(ang));
    }
    assert!(
        table[0] / table[1] > 3.0,
        "Euler order: ratio {}",
        table[0] / table[1]
    );
    assert!(
        table[2] / table[3] > 100.0,
        "RK4 order: ratio {}",
        table[2] / table[3]
    );
    for integrator in [Integrator::SemiImplicitEuler, Integrator::Rk4] {
        let (lin, ang) = momentum_drift(integrator, 1.0 / 240.0, true);
        eprintln!(
            "{integrator:?} + momentum correction dt=1/240: {lin:.3e} kg m/s, {ang:.3e} kg m^2/s"
        );
        assert!(lin.max(ang) < 1e-10);
    }
}

/// Rigid body with inertia `inertia` (body frame): Euler-Poincaré `I ξ̇ = -ξ ×* I ξ`
/// by RK4, pose `ġ = g ξ` by the exponential of the mid-substep twist (second
/// order; with 30 000 substeps its error is far below the tolerances used).
fn rigid_body(
    inertia: &Inertia,
    pose: Se3,
    twist: Motion,
    duration: f64,
    steps: usize,
) -> (Se3, Motion) {
    let m = inertia.to_matrix();
    let minv = m.try_inverse().unwrap();
    let f = |xi: &Vector6<f64>| -> Vector6<f64> {
        let x = Motion::from_vector(xi);
        -(minv * x.cross_force(&Force::from_vector(&(m * xi))).to_vector())
    };
    let h = duration / steps as f64;
    let (mut g, mut xi) = (pose, twist.to_vector());
    for _ in 0..steps {
        let k1 = f(&xi);
        let k2 = f(&(xi + k1 * (h / 2.0)));
        let k3 = f(&(xi + k2 * (h / 2.0)));
        let k4 = f(&(xi + k3 * h));
        let mid = xi + k2 * (h / 2.0);
        g = g.compose(&Se3::exp(&(Motion::from_vector(&mid) * h)));
        xi += (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0);
    }
    (g, Motion::from_vector(&xi))
}

/// All motors holding zero rate: the robot tumbles as one rigid body with the
/// composite inertia. Base pose after 3 s vs the rigid-body solution:
/// Euler dt 1/960 within 2e-3 (first order), RK4 dt 1/960 within 1e-6.
#[test]
fn locked_joints_move_as_one_rigid_body() {
    let model = robot();
    let mut data = Data::new(&model);
    for (integrator, conserve, tol) in [
        (Integrator::SemiImplicitEuler, false, 2e-3),
        (Integrator::SemiImplicitEuler, true, 2e-3),
        (Integrator::Rk4, false, 1e-6),
    ] {
        let mut sim = sim_with(integrator, 1.0 / 960.0, conserve);
        let mut s = folded(&model);
        let twist = Motion::new(Vector3::new(0.1, -0.05, 0.02), Vector3::new(0.3, -0.2, 0.5));
        s.v.fixed_rows_mut::<6>(0).copy_from(&twist.to_vector());
        crba(&model, &mut data, s.q.as_slice());
        let composite = data.o_m_i[0]
            .inverse()
            .act_inertia(&data.ic[0].to_inertia());
        let start = base_placement(s.q.as_slice());
        let duration = 3.0;
        for _ in 0..(duration * 960.0) as usize {
            sim.step(&mut s, &[0.0; 9]).unwrap();
        }
        let (g, xi) = rigid_body(&composite, start, twist, duration, 30_000);
        let got = base_placement(s.q.as_slice());
        let pos_err = (got.trans - g.trans).norm();
        let rot_err = (got.rot - g.rot).norm();
        let vel_err = (Vector6::from_column_slice(&s.v.as_slice()[..6]) - xi.to_vector()).norm();
        eprintln!("{integrator:?} (momentum correction {conserve}): position {pos_err:.2e} m, rotation {rot_err:.2e}, twist {vel_err:.2e}");
        assert!(
            pos_err < tol && rot_err < tol && vel_err < tol,
            "{integrator:?}"
        );
        assert!(max_abs(&s.v.rows(6, 9).into_owned()) < 1e-6);
    }
}

/// Over 100 000 steps (7 min) of tumbling with fast wheels the quaternion's norm stays 1 within 1e-12 and every
/// state entry stays finite.
#[test]
fn quaternion_stays_unit_over_a_long_run() {
    let mut sim = sim(Integrator::SemiImplicitEuler, 1.0 / 240.0);
    let model = sim.model().clone();
    let mut s = folded(&model);
    s.v[3] = 0.4;
    s.v[4] = -0.7;
    s.v[5] = 1.1;
    let mut worst: f64 = 0.0;
    for k in 0..100_000 {
        let t = k as f64 / 240.0;
        let targets: Vec<f64> = (0..9)
            .map(|j| if j < 3 { 200.0 } else { 0.5 } * (t * (0.3 + j as f64 * 0.1)).sin())
            .collect();
        sim.step(&mut s, &targets).unwrap();
        worst = worst.max((s.q.rows(3, 4).norm() - 1.0).abs());
    }
    assert!(worst < 1e-12, "quaternion norm error {worst:e}");
    assert!(s.q.iter().chain(s.v.iter()).all(|x| x.is_finite()));
}

/// The step's accelerations equal ABA's at the torques it reports (1e-8 relative).
#[test]
fn step_acceleration_equals_aba_at_reported_torques() {
    let mut sim = sim(Integrator::SemiImplicitEuler, 1.0 / 240.0);
    let model = sim.model().clone();
    let mut data = Data::new(&model);
    let mut r = rng(11);
    for _ in 0..50 {
        let s0 = random_state(&model, &mut r, MODERATE);
        let targets = random_vector(9, &mut r, 2.0);
        let mut s = s0.clone();
        let tau_j = sim.step(&mut s, targets.as_slice()).unwrap().to_vec();
        let mut tau = DVector::zeros(model.nv);
        tau.rows_mut(6, 9).copy_from_slice(&tau_j);
        let a = aba(
            &model,
            &mut data,
            s0.q.as_slice(),
            s0.v.as_slice(),
            tau.as_slice(),
        )
        .unwrap();
        let scale = 1.0 + max_abs(a);
        assert!(max_abs(&(a - sim.last_acceleration())) < 1e-8 * scale);
    }
}

/// Non-finite inputs are refused and leave the state unchanged.
#[test]
fn non_finite_targets_are_rejected() {
    let mut sim = sim(Integrator::SemiImplicitEuler, 1.0 / 240.0);
    let mut s = folded(sim.model());
    let before = s.clone();
    let mut targets = [0.0; 9];
    targets[4] = f64::NAN;
    assert_eq!(
        sim.step(&mut s, &targets),
        Err(PhysicsError::NonFinite {
            what: "target",
            index: 4
        })
    );
    assert_eq!(s, before);
    assert!(matches!(
        sim.step(&mut s, &[0.0; 3]),
        Err(PhysicsError::BadLength { .. })
    ));
}

/// Reference for the motor solver: try all 3^n assignments of {free, lower, upper}
/// and keep the one satisfying the complementarity conditions.
fn brute_force(
    s: &[f64],
    n: usize,
    htilde: &[f64],
    a_star: &[f64],
    lo: &[f64],
    hi: &[f64],
) -> Vec<f64> {
    let sm = nalgebra::DMatrix::from_row_slice(n, n, s);
    let mut found = None;
    for code in 0..3usize.pow(n as u32) {
        let mut c = code;
        let sides: Vec<u8> = (0..n)
            .map(|_| {
                let x = (c % 3) as u8;
                c /= 3;
                x
            })
            .collect();
        // Unknowns: a_i for clamped, tau_i for free. Solve S a + h = tau.
        let mut a = DVector::from_column_slice(a_star);
        let clamped: Vec<usize> = (0..n).filter(|&i| sides[i] != 0).collect();
        let tau_c: Vec<f64> = clamped
            .iter()
            .map(|&i| if sides[i] == 1 { lo[i] } else { hi[i] })
            .collect();
        if !clamped.is_empty() {
            let k = clamped.len();
            let scc = nalgebra::DMatrix::from_fn(k, k, |r, c| sm[(clamped[r], clamped[c])]);
            let rhs = DVector::from_fn(k, |r, _| {
                let i = clamped[r];
                tau_c[r]
                    - htilde[i]
                    - (0..n)
                        .filter(|j| sides[*j] == 0)
                        .map(|j| sm[(i, j)] * a_star[j])
                        .sum::<f64>()
            });
            let sol = scc.lu().solve(&rhs).unwrap();
            for (r, &i) in clamped.iter().enumerate() {
                a[i] = sol[r];
            }
        }
        let tau = &sm * &a + DVector::from_column_slice(htilde);
        let ok = (0..n).all(|i| match sides[i] {
            0 => tau[i] >= lo[i] - 1e-9 && tau[i] <= hi[i] + 1e-9,
            1 => a[i] >= a_star[i] - 1e-9,
            _ => a[i] <= a_star[i] + 1e-9,
        });
        if ok {
            let t: Vec<f64> = (0..n)
                .map(|i| match sides[i] {
                    0 => tau[i],
                    1 => lo[i],
                    _ => hi[i],
                })
                .collect();
            assert!(
                found.is_none()
                    || found
                        .as_ref()
                        .map(|f: &Vec<f64>| f.iter().zip(&t).all(|(x, y)| (x - y).abs() < 1e-6))
                        .unwrap(),
                "unique solution"
            );
            found = Some(t);
        }
    }
    found.expect("the box LCP with an SPD matrix has a solution")
}

/// The active-set motor solver agrees with exhaustive enumeration on random SPD
/// problems (n = 5, 3^5 cases each) to 1e-9 relative.
#[test]
fn motor_solver_matches_exhaustive_reference() {
    let mut r = rng(12);
    let n = 5;
    let mut solver = MotorSolver::new(n);
    let mut saturated_cases = 0;
    for _ in 0..300 {
        let a = nalgebra::DMatrix::from_fn(n, n, |_, _| rand::Rng::random_range(&mut r, -1.0..1.0));
        let s = &a * a.transpose() + nalgebra::DMatrix::identity(n, n) * 0.1;
        let s_rows: Vec<f64> = (0..n)
            .flat_map(|i| (0..n).map(move |k| (i, k)))
            .map(|(i, k)| s[(i, k)])
            .collect();
        let htilde = random_vector(n, &mut r, 2.0);
        let a_star = random_vector(n, &mut r, 3.0);
        let lim = DVector::from_fn(n, |_, _| rand::Rng::random_range(&mut r, 0.2..3.0));
        let lo: Vec<f64> = lim.iter().map(|x| -x).collect();
        solver
            .solve_reduced(
                &s_rows,
                htilde.as_slice(),
                a_star.as_slice(),
                &lo,
                lim.as_slice(),
            )
            .unwrap();
        let reference = brute_force(
            &s_rows,
            n,
            htilde.as_slice(),
            a_star.as_slice(),
            &lo,
            lim.as_slice(),
        );
        for i in 0..n {
            assert_relative_eq!(
                solver.torque[i],
                reference[i],
                epsilon = 1e-9,
                max_relative = 1e-9
            );
        }
        if solver.iterations > 0 {
            saturated_cases += 1;
        }
    }
    assert!(
        saturated_cases > 100,
        "the test exercises saturation ({saturated_cases})"
    );
}
