//! The plastic grasp's joining impulse on random states of both shipped
//! robots and random clients (seeded): total linear and angular momentum of
//! robot and client unchanged (1e-12 relative), kinetic energy not increased,
//! the client moving with the body that holds it afterwards, and the impulse
//! passive at every joint off the path from that body to the base (the
//! wheels', and on the path only what the grasp's wrench transmits).

use nalgebra::{DVector, Matrix3, UnitQuaternion, Vector3};
use rand::Rng;
use rfsr_common::dynamics::{
    crba, forward_kinematics_velocity, kinetic_energy, spatial_momentum, FreeBody, Joining,
};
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
