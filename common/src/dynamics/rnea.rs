//! Recursive Newton-Euler inverse dynamics: `tau = M(q) a + h(q, v)`.

use super::kinematics::{forward_kinematics, joint_motion};
use super::Data;
use crate::model::{Model, BASE_NV};
use crate::spatial::{Force, Motion};
use nalgebra::{DVector, Vector3};

/// Gravity as the fictitious spatial acceleration of the base frame: the world's
/// `-g` [m/s^2] expressed in the base frame.
#[inline]
pub(crate) fn base_gravity_acceleration(model: &Model, data: &Data) -> Motion {
    Motion::new(
        -(data.o_m_i[0].rot.transpose() * model.gravity),
        Vector3::zeros(),
    )
}

/// Inverse dynamics. Returns `tau` [N, N m] (length nv: base wrench in the base frame,
/// then joint torques) that produces accelerations `a` at state `(q, v)`.
/// Result in `data.tau`; also fills `data.v`, `data.a`, `data.f`.
pub fn rnea<'a>(
    model: &Model,
    data: &'a mut Data,
    q: &[f64],
    v: &[f64],
    a: &[f64],
) -> &'a DVector<f64> {
    forward_kinematics(model, data, q);
    rnea_from_placements(model, data, v, a);
    &data.tau
}

/// `h(q, v)`: Coriolis, centrifugal and gravity forces (RNEA with `a = 0`), in
/// `data.tau`.
pub fn nonlinear_effects<'a>(
    model: &Model,
    data: &'a mut Data,
    q: &[f64],
    v: &[f64],
) -> &'a DVector<f64> {
    forward_kinematics(model, data, q);
    rnea_passes(model, data, v, None);
    &data.tau
}

/// RNEA assuming `data.li_m_i`/`o_m_i` already hold the kinematics of `q`.
pub(crate) fn rnea_from_placements(model: &Model, data: &mut Data, v: &[f64], a: &[f64]) {
    rnea_passes(model, data, v, Some(a));
}

fn rnea_passes(model: &Model, data: &mut Data, v: &[f64], a: Option<&[f64]>) {
    let acc = |k: usize| a.map_or(0.0, |a| a[k]);
    let g = base_gravity_acceleration(model, data);
    for (i, body) in model.bodies.iter().enumerate() {
        let inertia = &body.inertia;
        let (vi, ai) = match body.parent {
            None => (
                Motion::new(
                    Vector3::new(v[0], v[1], v[2]),
                    Vector3::new(v[3], v[4], v[5]),
                ),
                Motion::new(
                    Vector3::new(acc(0), acc(1), acc(2)),
                    Vector3::new(acc(3), acc(4), acc(5)),
                ) + g,
            ),
            Some(p) => {
                let s = joint_motion(&body.kind);
                let li = &data.li_m_i[i];
                let vj = s * v[body.idx_v];
                let vi = li.inv_act_motion(&data.v[p]) + vj;
                let ai = li.inv_act_motion(&data.a[p]) + s * acc(body.idx_v) + vi.cross(&vj);
                (vi, ai)
            }
        };
        data.v[i] = vi;
        data.a[i] = ai;
        data.f[i] = inertia.mul_motion(&ai) + vi.cross_force(&inertia.mul_motion(&vi));
    }
    for i in (1..model.bodies.len()).rev() {
        let body = &model.bodies[i];
        let fi = data.f[i];
        data.tau[body.idx_v] = joint_motion(&body.kind).dot(&fi);
        let p = body.parent.expect("non-root");
        let up: Force = data.li_m_i[i].act_force(&fi);
        data.f[p] += up;
    }
    let f0 = data.f[0].to_vector();
    data.tau.rows_mut(0, BASE_NV).copy_from(&f0);
}
