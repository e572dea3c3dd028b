//! Recursive Newton-Euler inverse dynamics: `tau = M(q) a + h(q, v)`, with the
//! recursions in world coordinates (see [`Data`]).

use super::kinematics::{base_twist_world, forward_kinematics};
use super::Data;
use crate::model::{Model, BASE_NV};
use crate::spatial::Motion;
use nalgebra::{DVector, Vector3};

/// Gravity as a fictitious spatial acceleration in world coordinates: `-g`.
#[inline]
pub(crate) fn gravity_acceleration(model: &Model) -> Motion {
    Motion::new(-model.gravity, Vector3::zeros())
}

/// Inverse dynamics. Returns `tau` [N, N m] (length nv: base wrench in the base
/// frame, then joint torques) that produces accelerations `a` at state `(q, v)`.
/// Result in `data.tau`; also fills `data.v`, `data.a`, `data.f`.
pub fn rnea<'a>(
    model: &Model,
    data: &'a mut Data,
    q: &[f64],
    v: &[f64],
    a: &[f64],
) -> &'a DVector<f64> {
    forward_kinematics(model, data, q);
    rnea_passes(model, data, v, Some(a));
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

fn rnea_passes(model: &Model, data: &mut Data, v: &[f64], a: Option<&[f64]>) {
    let acc = |k: usize| a.map_or(0.0, |a| a[k]);
    data.v[0] = base_twist_world(data, v);
    let base_acc = [acc(0), acc(1), acc(2), acc(3), acc(4), acc(5)];
    data.a[0] = base_twist_world(data, &base_acc) + gravity_acceleration(model);
    for (i, body) in model.bodies.iter().enumerate() {
        if let Some(p) = body.parent {
            let s = data.o_s[i];
            let vj = s * v[body.idx_v];
            let vi = data.v[p] + vj;
            data.a[i] = data.a[p] + s * acc(body.idx_v) + vi.cross(&vj);
            data.v[i] = vi;
        }
        let inertia = &data.o_inertia[i];
        let (vi, ai) = (data.v[i], data.a[i]);
        data.f[i] = inertia.mul_motion(&ai) + vi.cross_force(&inertia.mul_motion(&vi));
    }
    for i in (1..model.bodies.len()).rev() {
        let body = &model.bodies[i];
        let fi = data.f[i];
        data.tau[body.idx_v] = data.o_s[i].dot(&fi);
        data.f[body.parent.expect("non-root")] += fi;
    }
    let f0 = data.o_m_i[0].inv_act_force(&data.f[0]).to_vector();
    data.tau.rows_mut(0, BASE_NV).copy_from(&f0);
}
