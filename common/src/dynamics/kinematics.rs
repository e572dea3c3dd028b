//! Forward kinematics, frame placements, velocities and Jacobians, and
//! integration/difference on the configuration manifold (R^3 x SO(3) x R^n).

use super::Data;
use crate::model::{JointKind, Model, BASE_NQ, BASE_NV};
use crate::spatial::{axis_angle, Motion, Se3};
use nalgebra::{DMatrix, Quaternion, UnitQuaternion, Vector3};

/// The frame in which a Jacobian or velocity is expressed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ReferenceFrame {
    /// The frame's own axes, at its origin (Pinocchio `LOCAL`).
    Local,
    /// World axes, at the frame's origin (Pinocchio `LOCAL_WORLD_ALIGNED`).
    LocalWorldAligned,
}

/// Base placement `o_m_0` from `q[0..7]` (position [m], quaternion x, y, z, w).
#[inline]
pub fn base_placement(q: &[f64]) -> Se3 {
    let quat = UnitQuaternion::from_quaternion(Quaternion::new(q[6], q[3], q[4], q[5]));
    Se3::from_quaternion(&quat, Vector3::new(q[0], q[1], q[2]))
}

/// The motion subspace `S` of a 1-DOF body (unit rate), in its own frame.
#[inline]
pub fn joint_motion(kind: &JointKind) -> Motion {
    match kind {
        JointKind::Revolute { axis } => Motion::new(Vector3::zeros(), *axis),
        JointKind::Free => Motion::zero(),
    }
}

/// Fills `data.li_m_i` and `data.o_m_i` for configuration `q` (length nq).
pub fn forward_kinematics(model: &Model, data: &mut Data, q: &[f64]) {
    debug_assert_eq!(q.len(), model.nq);
    for (i, body) in model.bodies.iter().enumerate() {
        match (&body.kind, body.parent) {
            (JointKind::Revolute { axis }, Some(p)) => {
                let m = &body.placement;
                let li = Se3::new(m.rot * axis_angle(axis, q[body.idx_q]), m.trans);
                data.li_m_i[i] = li;
                data.o_m_i[i] = data.o_m_i[p].compose(&li);
            }
            _ => {
                let m = base_placement(q);
                data.li_m_i[i] = m;
                data.o_m_i[i] = m;
            }
        }
    }
}

/// Forward kinematics plus body velocities `data.v` for velocity `v` (length nv).
pub fn forward_kinematics_velocity(model: &Model, data: &mut Data, q: &[f64], v: &[f64]) {
    forward_kinematics(model, data, q);
    for (i, body) in model.bodies.iter().enumerate() {
        data.v[i] = match body.parent {
            None => Motion::new(
                Vector3::new(v[0], v[1], v[2]),
                Vector3::new(v[3], v[4], v[5]),
            ),
            Some(p) => {
                data.li_m_i[i].inv_act_motion(&data.v[p]) + joint_motion(&body.kind) * v[body.idx_v]
            }
        };
    }
}

/// World placement of frame `frame` (after [`forward_kinematics`]).
#[inline]
pub fn frame_placement(model: &Model, data: &Data, frame: usize) -> Se3 {
    let f = &model.frames[frame];
    data.o_m_i[f.body].compose(&f.placement)
}

/// Spatial velocity of frame `frame` (after [`forward_kinematics_velocity`]).
pub fn frame_velocity(
    model: &Model,
    data: &Data,
    frame: usize,
    reference: ReferenceFrame,
) -> Motion {
    let f = &model.frames[frame];
    let local = f.placement.inv_act_motion(&data.v[f.body]);
    match reference {
        ReferenceFrame::Local => local,
        ReferenceFrame::LocalWorldAligned => {
            let r = frame_placement(model, data, frame).rot;
            Motion::new(r * local.lin, r * local.ang)
        }
    }
}

/// The 6 x nv Jacobian of frame `frame`: `J v` is the frame's spatial velocity
/// `[m/s; rad/s]` in `reference` (after [`forward_kinematics`]). `out` must be 6 x nv.
pub fn frame_jacobian(
    model: &Model,
    data: &Data,
    frame: usize,
    reference: ReferenceFrame,
    out: &mut DMatrix<f64>,
) {
    debug_assert_eq!(out.shape(), (6, model.nv));
    out.fill(0.0);
    let o_m_f = frame_placement(model, data, frame);
    let world_axes = reference == ReferenceFrame::LocalWorldAligned;
    let set_column = |out: &mut DMatrix<f64>, col: usize, m: Motion| {
        let m = if world_axes {
            Motion::new(o_m_f.rot * m.lin, o_m_f.rot * m.ang)
        } else {
            m
        };
        out.fixed_view_mut::<6, 1>(0, col).copy_from(&m.to_vector());
    };
    let mut j = model.frames[frame].body;
    loop {
        let f_m_j = o_m_f.inv_compose(&data.o_m_i[j]);
        let body = &model.bodies[j];
        match body.parent {
            Some(p) => {
                set_column(out, body.idx_v, f_m_j.act_motion(&joint_motion(&body.kind)));
                j = p;
            }
            None => {
                let x = f_m_j.motion_matrix();
                for k in 0..BASE_NV {
                    set_column(out, k, Motion::from_vector(&x.column(k).into_owned()));
                }
                break;
            }
        }
    }
}

/// The base part of `q ⊕ (v dt)`: the SE(3) exponential of the body twist.
fn integrate_base(q: &[f64], v: &[f64], dt: f64) -> [f64; BASE_NQ] {
    let xi = Motion::new(
        Vector3::new(v[0], v[1], v[2]),
        Vector3::new(v[3], v[4], v[5]),
    ) * dt;
    let trans = base_placement(q).act_point(&Se3::exp(&xi).trans);
    let quat = UnitQuaternion::from_quaternion(Quaternion::new(q[6], q[3], q[4], q[5]))
        * UnitQuaternion::from_scaled_axis(xi.ang);
    let c = quat.into_inner().coords; // (x, y, z, w), unit
    [trans.x, trans.y, trans.z, c.x, c.y, c.z, c.w]
}

/// `out = q ⊕ (v dt)`: the base moves by the SE(3) exponential of its body twist,
/// joints by `dt` times their rates. The quaternion stays unit (renormalised).
pub fn integrate(model: &Model, q: &[f64], v: &[f64], dt: f64, out: &mut [f64]) {
    out[..BASE_NQ].copy_from_slice(&integrate_base(q, v, dt));
    for b in &model.bodies[1..] {
        out[b.idx_q] = q[b.idx_q] + dt * v[b.idx_v];
    }
}

/// `q = q ⊕ (v dt)` in place (see [`integrate`]).
pub fn integrate_in_place(model: &Model, q: &mut [f64], v: &[f64], dt: f64) {
    let base = integrate_base(q, v, dt);
    q[..BASE_NQ].copy_from_slice(&base);
    for b in &model.bodies[1..] {
        q[b.idx_q] += dt * v[b.idx_v];
    }
}

/// `out = q1 ⊖ q0`: the velocity (for unit time) that [`integrate`] takes from `q0`
/// to `q1` (base part via the SE(3) logarithm).
pub fn difference(model: &Model, q0: &[f64], q1: &[f64], out: &mut [f64]) {
    let d = base_placement(q0).inv_compose(&base_placement(q1)).log();
    out[..BASE_NV].copy_from_slice(d.to_vector().as_slice());
    for b in &model.bodies[1..] {
        out[b.idx_v] = q1[b.idx_q] - q0[b.idx_q];
    }
}
