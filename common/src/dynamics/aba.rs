//! Articulated-body algorithm: forward dynamics `a = M(q)^-1 (tau - h(q, v))` in
//! O(n), with articulated inertias in world coordinates (see [`Data`]): no 6x6
//! inertia is ever transformed between frames.

use super::kinematics::{base_twist_world, forward_kinematics};
use super::rnea::gravity_acceleration;
use super::Data;
use crate::model::{Model, BASE_NV};
use crate::spatial::{Force, Motion};
use nalgebra::{DVector, Matrix6, Vector6};

/// `(&xs[i], &mut xs[p])` for `p < i` (a body and its parent).
#[inline]
fn pair_mut(xs: &mut [Matrix6<f64>], i: usize, p: usize) -> (&Matrix6<f64>, &mut Matrix6<f64>) {
    debug_assert!(p < i);
    let (head, tail) = xs.split_at_mut(i);
    (&tail[0], &mut head[p])
}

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
    data.v[0] = base_twist_world(data, v);
    data.c[0] = Motion::zero();
    for (i, body) in model.bodies.iter().enumerate() {
        if let Some(p) = body.parent {
            let vj = data.o_s[i] * v[body.idx_v];
            let vi = data.v[p] + vj;
            data.c[i] = vi.cross(&vj);
            data.v[i] = vi;
        }
        let inertia = &data.o_inertia[i];
        data.ia[i] = inertia.to_matrix();
        data.pa[i] = data.v[i]
            .cross_force(&inertia.mul_motion(&data.v[i]))
            .to_vector();
    }
    // Pass 2: articulated inertias, leaves to root. With U = I_A S, D = Sᵀ U,
    // u = tau - Sᵀ p_A: the parent receives I_A - U Uᵀ/D and
    // p_A + I_A c + U (u - Uᵀ c)/D (the second written without forming the first).
    for i in (1..model.bodies.len()).rev() {
        let body = &model.bodies[i];
        let s = data.o_s[i].to_vector();
        let c = data.c[i].to_vector();
        let p = body.parent.expect("non-root");
        let (child, parent) = pair_mut(&mut data.ia, i, p);
        let u: Vector6<f64> = *child * s;
        let d_inv = 1.0 / s.dot(&u);
        let uu = tau[body.idx_v] - s.dot(&data.pa[i]);
        let pa_art = data.pa[i] + *child * c + u * ((uu - u.dot(&c)) * d_inv);
        // parent += child - u uᵀ / D, one pass over the 36 entries.
        for col in 0..6 {
            let w = u[col] * d_inv;
            for row in 0..6 {
                parent[(row, col)] += child[(row, col)] - u[row] * w;
            }
        }
        data.u[i] = u;
        data.d_inv[i] = d_inv;
        data.uu[i] = uu;
        data.pa[p] += pa_art;
    }
    // Root: the free joint sees the whole articulated system. Its wrench and
    // acceleration are body-frame quantities; world coordinates here.
    let o_m_0 = data.o_m_i[0];
    let wrench = o_m_0.act_force(&Force::from_vector(&Vector6::from_column_slice(
        &tau[..BASE_NV],
    )));
    let a0 = data.ia[0]
        .cholesky()?
        .solve(&(wrench.to_vector() - data.pa[0]));
    let a0 = Motion::from_vector(&a0);
    data.a[0] = a0;
    let base = o_m_0.inv_act_motion(&(a0 - gravity_acceleration(model)));
    data.ddq.rows_mut(0, BASE_NV).copy_from(&base.to_vector());
    // Pass 3: accelerations, root to leaves.
    for i in 1..model.bodies.len() {
        let body = &model.bodies[i];
        let ai = data.a[body.parent.expect("non-root")] + data.c[i];
        let qdd = data.d_inv[i] * (data.uu[i] - data.u[i].dot(&ai.to_vector()));
        data.ddq[body.idx_v] = qdd;
        data.a[i] = ai + data.o_s[i] * qdd;
    }
    Some(&data.ddq)
}
