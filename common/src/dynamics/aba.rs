//! Articulated-body algorithm: forward dynamics `a = M(q)^-1 (tau - h(q, v))` in O(n).

use super::kinematics::{forward_kinematics, joint_motion};
use super::rnea::base_gravity_acceleration;
use super::Data;
use crate::model::{JointKind, Model, BASE_NV};
use crate::spatial::{Force, Motion};
use nalgebra::{DVector, Vector3, Vector6};

/// Forward dynamics: generalized accelerations [m/s^2, rad/s^2] for torques `tau`
/// (base wrench in the base frame, then joint torques) at `(q, v)`, in `data.ddq`.
/// Returns `None` only if the base's articulated inertia is not positive definite
/// (impossible for a validated model with finite state).
pub fn aba<'a>(
    model: &Model,
    data: &'a mut Data,
    q: &[f64],
    v: &[f64],
    tau: &[f64],
) -> Option<&'a DVector<f64>> {
    forward_kinematics(model, data, q);
    // Pass 1: velocities, bias accelerations, rigid-body inertias and bias forces.
    for (i, body) in model.bodies.iter().enumerate() {
        let inertia = &body.inertia;
        let vi = match body.parent {
            None => {
                data.c[i] = Motion::zero();
                Motion::new(
                    Vector3::new(v[0], v[1], v[2]),
                    Vector3::new(v[3], v[4], v[5]),
                )
            }
            Some(p) => {
                let vj = joint_motion(&body.kind) * v[body.idx_v];
                let vi = data.li_m_i[i].inv_act_motion(&data.v[p]) + vj;
                data.c[i] = vi.cross(&vj);
                vi
            }
        };
        data.v[i] = vi;
        data.ia[i] = inertia.to_matrix();
        data.pa[i] = vi.cross_force(&inertia.mul_motion(&vi));
    }
    // Pass 2: articulated inertias, leaves to root.
    for i in (1..model.bodies.len()).rev() {
        let body = &model.bodies[i];
        let JointKind::Revolute { axis } = body.kind else {
            continue;
        };
        let ia = data.ia[i];
        let u: Vector6<f64> = ia.fixed_view::<6, 3>(0, 3) * axis;
        let d_inv = 1.0 / axis.dot(&u.fixed_rows::<3>(3));
        let uu = tau[body.idx_v] - axis.dot(&data.pa[i].ang);
        let ia_art = ia - u * u.transpose() * d_inv;
        let pa_art = data.pa[i].to_vector() + ia_art * data.c[i].to_vector() + u * (uu * d_inv);
        data.u[i] = u;
        data.d_inv[i] = d_inv;
        data.uu[i] = uu;
        let p = body.parent.expect("non-root");
        let li = data.li_m_i[i];
        data.ia[p] += li.act_inertia_matrix(&ia_art);
        let up = li.act_force(&Force::from_vector(&pa_art));
        data.pa[p] += up;
    }
    // Root: the free joint sees the whole articulated system.
    let g = base_gravity_acceleration(model, data);
    let rhs = Vector6::from_column_slice(&tau[..BASE_NV]) - data.pa[0].to_vector();
    let a0 = data.ia[0].cholesky()?.solve(&rhs);
    data.a[0] = Motion::from_vector(&a0);
    data.ddq
        .rows_mut(0, BASE_NV)
        .copy_from(&(a0 - g.to_vector()));
    // Pass 3: accelerations, root to leaves.
    for i in 1..model.bodies.len() {
        let body = &model.bodies[i];
        let p = body.parent.expect("non-root");
        let ai = data.li_m_i[i].inv_act_motion(&data.a[p]) + data.c[i];
        let qdd = data.d_inv[i] * (data.uu[i] - data.u[i].dot(&ai.to_vector()));
        data.ddq[body.idx_v] = qdd;
        data.a[i] = ai + joint_motion(&body.kind) * qdd;
    }
    Some(&data.ddq)
}
