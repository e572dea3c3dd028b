//! The dynamics algorithms obey the laws that relate them, on random states of
//! both shipped robots (seeded; the UR5 with three wheels, the Panda with four),
//! and agree with Pinocchio's on the Panda robot: ABA = (CRBA + RNEA)⁻¹, RNEA = Lagrange/Euler-Poincaré
//! equations of the kinetic energy by finite differences, Jacobians = finite
//! differences of forward kinematics, kinetic energy and momentum = mass matrix.

use approx::assert_relative_eq;
use nalgebra::{DMatrix, DVector, Vector3};
use rfsr_common::dynamics::{
    aba, crba, difference, forward_kinematics, forward_kinematics_velocity, frame_jacobian,
    frame_placement, frame_velocity, integrate, kinetic_energy, nonlinear_effects, rnea,
    spatial_momentum, ReferenceFrame,
};
use rfsr_common::spatial::{Force, Motion};
use rfsr_common::{Data, Model};
use rfsr_tests::{max_abs, random_state, random_vector, rng, robots, FAST, MODERATE};

/// ABA solves `M a + h = tau` exactly: residual below 1e-9 relative to |tau| + |h|,
/// including fast spins (base 5 rad/s, wheels 600 rad/s), with and without gravity.
#[test]
fn aba_inverts_crba_plus_rnea() {
    for mut model in robots() {
        let mut r = rng(1);
        for trial in 0..200 {
            model.gravity = if trial % 2 == 0 {
                Vector3::zeros()
            } else {
                Vector3::new(0.3, -1.0, -9.81)
            };
            let mut data = Data::new(&model);
            let speeds = if trial % 3 == 0 { FAST } else { MODERATE };
            let s = random_state(&model, &mut r, speeds);
            let tau = random_vector(model.nv, &mut r, 20.0);
            let a = aba(
                &model,
                &mut data,
                s.q.as_slice(),
                s.v.as_slice(),
                tau.as_slice(),
            )
            .unwrap()
            .clone();
            let m = crba(&model, &mut data, s.q.as_slice()).clone();
            let h = nonlinear_effects(&model, &mut data, s.q.as_slice(), s.v.as_slice()).clone();
            let residual = &m * &a + &h - &tau;
            let scale = 1.0 + max_abs(&tau) + max_abs(&h);
            assert!(
                max_abs(&residual) < 1e-9 * scale,
                "trial {trial}: residual {residual}"
            );
            // And RNEA at ABA's accelerations gives the torques back.
            let back = rnea(
                &model,
                &mut data,
                s.q.as_slice(),
                s.v.as_slice(),
                a.as_slice(),
            )
            .clone();
            assert!(max_abs(&(back - &tau)) < 1e-9 * scale, "trial {trial}");
            // M is symmetric positive definite.
            assert_relative_eq!(m.clone(), m.transpose(), epsilon = 1e-12);
            assert!(m.cholesky().is_some());
        }
    }
}

/// Kinetic energy T(q, v) from body velocities alone.
fn energy(model: &Model, data: &mut Data, q: &[f64], v: &[f64]) -> f64 {
    forward_kinematics_velocity(model, data, q, v);
    kinetic_energy(model, data)
}

/// Potential energy of gravity [J]: -Σ m g·c.
fn potential(model: &Model, data: &mut Data, q: &[f64]) -> f64 {
    forward_kinematics(model, data, q);
    model
        .bodies
        .iter()
        .enumerate()
        .map(|(i, b)| -b.inertia.mass * model.gravity.dot(&data.o_m_i[i].act_point(&b.inertia.com)))
        .sum()
}

/// Generalized momentum p = ∂T/∂v by central differences (T is quadratic in v, so
/// the difference is exact up to rounding).
fn momentum_fd(model: &Model, data: &mut Data, q: &[f64], v: &DVector<f64>) -> DVector<f64> {
    let h = 1e-3;
    DVector::from_fn(model.nv, |k, _| {
        let (mut vp, mut vm) = (v.clone(), v.clone());
        vp[k] += h;
        vm[k] -= h;
        (energy(model, data, q, vp.as_slice()) - energy(model, data, q, vm.as_slice())) / (2.0 * h)
    })
}

/// `q ⊕ dq` for a generalized displacement `dq` (length nv).
fn plus(model: &Model, q: &[f64], dq: &DVector<f64>) -> DVector<f64> {
    let mut out = DVector::zeros(model.nq);
    integrate(model, q, dq.as_slice(), 1.0, out.as_mut_slice());
    out
}

/// RNEA agrees with the equations of motion derived from the Lagrangian by finite
/// differences only (no shared dynamics code): for the joints
/// `tau = d/dt ∂T/∂θ̇ − ∂T/∂θ + ∂V/∂θ`, for the floating base (body-frame quasi-
/// velocities, Euler-Poincaré) `f = d/dt p_b + v_b ×* p_b + ∇V`. Tolerance 1e-6
/// relative to the torque scale (central differences, h = 1e-5 s in time).
#[test]
fn rnea_matches_lagrangian_finite_differences() {
    for mut model in robots() {
        let mut r = rng(2);
        for trial in 0..30 {
            model.gravity = if trial % 2 == 0 {
                Vector3::zeros()
            } else {
                Vector3::new(0.0, 0.0, -9.81)
            };
            let mut data = Data::new(&model);
            let s = random_state(&model, &mut r, MODERATE);
            let a = random_vector(model.nv, &mut r, 5.0);
            let q = s.q.as_slice();
            let tau = rnea(&model, &mut data, q, s.v.as_slice(), a.as_slice()).clone();

            // d/dt p along q(t) = q ⊕ (v t + a t²/2), v(t) = v + a t.
            let dt = 1e-5;
            let at = |t: f64| {
                let disp = &s.v * t + &a * (0.5 * t * t);
                let qt = plus(&model, q, &disp);
                let vt = &s.v + &a * t;
                (qt, vt)
            };
            let (qp, vp) = at(dt);
            let (qm, vm) = at(-dt);
            let dp = (momentum_fd(&model, &mut data, qp.as_slice(), &vp)
                - momentum_fd(&model, &mut data, qm.as_slice(), &vm))
                / (2.0 * dt);
            let p = momentum_fd(&model, &mut data, q, &s.v);
            // ∂(T - V)/∂q in the chart q ⊕ δ (right/body-frame perturbation for the base).
            let hq = 1e-6;
            let dl = DVector::from_fn(model.nv, |k, _| {
                let mut e = DVector::zeros(model.nv);
                e[k] = hq;
                let (qa, qb) = (plus(&model, q, &e), plus(&model, q, &-e));
                let l = |m: &Model, d: &mut Data, qq: &DVector<f64>| {
                    energy(m, d, qq.as_slice(), s.v.as_slice()) - potential(m, d, qq.as_slice())
                };
                (l(&model, &mut data, &qa) - l(&model, &mut data, &qb)) / (2.0 * hq)
            });
            let mut expected = &dp - &dl;
            // Base: add the Euler-Poincaré term v_b ×* p_b (T does not depend on the base
            // pose, so dl's base part is the gravity gradient only).
            let vb = Motion::from_vector(&s.v.fixed_rows::<6>(0).into_owned());
            let pb = Force::from_vector(&p.fixed_rows::<6>(0).into_owned());
            let ep = vb.cross_force(&pb).to_vector();
            for k in 0..6 {
                expected[k] += ep[k];
            }
            let scale = 1.0 + max_abs(&tau);
            let err = max_abs(&(&expected - &tau));
            assert!(
                err < 1e-6 * scale,
                "trial {trial}: error {err:e}, scale {scale}\n{expected}\n{tau}"
            );
        }
    }
}

/// Frame Jacobians equal central finite differences of forward kinematics
/// (`log(M(-h)⁻¹ M(h)) / 2h`, h = 1e-6): 1e-7 relative to |v|, for the tool,
/// a wrist and the base, in both reference frames.
#[test]
fn frame_jacobians_match_finite_differences() {
    for model in robots() {
        let mut data = Data::new(&model);
        let mut r = rng(3);
        let mut j = DMatrix::zeros(6, model.nv);
        for trial in 0..50 {
            let s = random_state(&model, &mut r, MODERATE);
            let q = s.q.as_slice();
            let frames = if model.name == "rfsr" {
                ["ee_link", "wrist_2_link", "satellite", "upper_arm_link"]
            } else {
                ["panda_tcp", "panda_link5", "satellite", "panda_link2"]
            };
            for name in frames {
                let f = model.frame_id(name).unwrap();
                let h = 1e-6;
                let mp = {
                    forward_kinematics(&model, &mut data, plus(&model, q, &(&s.v * h)).as_slice());
                    frame_placement(&model, &data, f)
                };
                let mm = {
                    forward_kinematics(&model, &mut data, plus(&model, q, &(&s.v * -h)).as_slice());
                    frame_placement(&model, &data, f)
                };
                let fd_local = mm.inv_compose(&mp).log() * (0.5 / h);
                forward_kinematics_velocity(&model, &mut data, q, s.v.as_slice());
                let rot = frame_placement(&model, &data, f).rot;
                let fd_world = Motion::new(rot * fd_local.lin, rot * fd_local.ang);
                for (reference, fd) in [
                    (ReferenceFrame::Local, fd_local),
                    (ReferenceFrame::LocalWorldAligned, fd_world),
                ] {
                    frame_jacobian(&model, &data, f, reference, &mut j);
                    let jv = &j * &s.v;
                    let scale = 1.0 + max_abs(&s.v);
                    let err = max_abs(
                        &(jv.clone() - DVector::from_column_slice(fd.to_vector().as_slice())),
                    );
                    assert!(
                        err < 1e-7 * scale,
                        "trial {trial} {name} {reference:?}: {err:e}"
                    );
                    let fv = frame_velocity(&model, &data, f, reference).to_vector();
                    assert_relative_eq!(
                        DVector::from_column_slice(fv.as_slice()),
                        jv,
                        epsilon = 1e-10 * scale
                    );
                }
            }
        }
    }
}

/// Kinetic energy from body velocities equals ½ vᵀ M v; the base rows of M v are the
/// system's momentum in the base frame (1e-9 relative).
#[test]
fn energy_and_momentum_match_mass_matrix() {
    for model in robots() {
        let mut data = Data::new(&model);
        let mut r = rng(4);
        for _ in 0..100 {
            let s = random_state(&model, &mut r, FAST);
            let m = crba(&model, &mut data, s.q.as_slice()).clone();
            forward_kinematics_velocity(&model, &mut data, s.q.as_slice(), s.v.as_slice());
            let t = kinetic_energy(&model, &data);
            assert_relative_eq!(t, 0.5 * s.v.dot(&(&m * &s.v)), max_relative = 1e-10);
            let h_world = spatial_momentum(&model, &data);
            let h_base = data.o_m_i[0].inv_act_force(&h_world).to_vector();
            let mv = &m * &s.v;
            let scale = 1.0 + max_abs(&mv);
            for k in 0..6 {
                assert!((h_base[k] - mv[k]).abs() < 1e-10 * scale);
            }
        }
    }
}

/// `integrate` and `difference` are inverse (1e-10), and the quaternion stays unit.
#[test]
fn integrate_and_difference_are_inverse() {
    for model in robots() {
        let mut r = rng(5);
        for _ in 0..100 {
            let s = random_state(&model, &mut r, MODERATE);
            let q1 = plus(&model, s.q.as_slice(), &s.v);
            let mut back = DVector::zeros(model.nv);
            difference(&model, s.q.as_slice(), q1.as_slice(), back.as_mut_slice());
            assert!(max_abs(&(back - &s.v)) < 1e-10);
            assert_relative_eq!(q1.rows(3, 4).norm(), 1.0, epsilon = 1e-14);
        }
    }
}

/// rfsr's forward dynamics (ABA) and mass matrix (CRBA) of the Panda robot
/// equal Pinocchio's (`tests/data/panda_pinocchio.json`, written by
/// `scripts/pinocchio_reference.py`) on 24 random states, a third of them fast
/// spins: 1e-9 relative to the largest entry. The joints are matched by name
/// (Pinocchio orders them depth first, rfsr by depth).
#[test]
fn panda_dynamics_match_pinocchio() {
    let model = rfsr_tests::panda();
    let mut data = Data::new(&model);
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("data/panda_pinocchio.json");
    let text = std::fs::read_to_string(&path).expect("the Pinocchio reference is there");
    let reference: serde_json::Value = serde_json::from_str(&text).expect("valid JSON");
    let order: Vec<&str> = reference["joint_order"]
        .as_array()
        .unwrap()
        .iter()
        .map(|n| n.as_str().unwrap())
        .collect();
    // Velocity index in rfsr of each of Pinocchio's velocity entries.
    let mut to_rfsr: Vec<usize> = (0..6).collect();
    for name in &order {
        to_rfsr.push(model.bodies[model.joint_id(name).unwrap()].idx_v);
    }
    let numbers = |v: &serde_json::Value| -> Vec<f64> {
        v.as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect()
    };
    let cases = reference["cases"].as_array().unwrap();
    assert_eq!(cases.len(), 24);
    for (k, case) in cases.iter().enumerate() {
        let mut q = DVector::zeros(model.nq);
        let mut v = DVector::zeros(model.nv);
        let mut tau = DVector::zeros(model.nv);
        q.rows_mut(0, 7).copy_from_slice(&numbers(&case["q_base"]));
        v.rows_mut(0, 6).copy_from_slice(&numbers(&case["v_base"]));
        tau.rows_mut(0, 6)
            .copy_from_slice(&numbers(&case["tau_base"]));
        let mut want = DVector::zeros(model.nv);
        want.rows_mut(0, 6)
            .copy_from_slice(&numbers(&case["a_base"]));
        for name in &order {
            let body = &model.bodies[model.joint_id(name).unwrap()];
            q[body.idx_q] = case["q"][name].as_f64().unwrap();
            v[body.idx_v] = case["v"][name].as_f64().unwrap();
            tau[body.idx_v] = case["tau"][name].as_f64().unwrap();
            want[body.idx_v] = case["a"][name].as_f64().unwrap();
        }
        let a = aba(
            &model,
            &mut data,
            q.as_slice(),
            v.as_slice(),
            tau.as_slice(),
        )
        .unwrap()
        .clone();
        let scale = 1.0 + max_abs(&want);
        assert!(
            max_abs(&(&a - &want)) < 1e-9 * scale,
            "case {k}: ABA differs from Pinocchio's by {:e}",
            max_abs(&(&a - &want))
        );
        let m = crba(&model, &mut data, q.as_slice()).clone();
        let rows = case["mass_matrix"].as_array().unwrap();
        let mut worst = 0.0f64;
        for (i, row) in rows.iter().enumerate() {
            for (j, x) in numbers(row).into_iter().enumerate() {
                worst = worst.max((m[(to_rfsr[i], to_rfsr[j])] - x).abs());
            }
        }
        assert!(
            worst < 1e-9 * (1.0 + m.amax()),
            "case {k}: mass matrix differs by {worst:e}"
        );
    }
}
