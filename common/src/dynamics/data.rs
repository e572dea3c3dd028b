//! Scratch memory of the dynamics algorithms, sized once for a model.

use crate::model::Model;
use crate::spatial::{Force, Inertia, Motion, Se3};
use nalgebra::{DMatrix, DVector, Matrix6, Vector6};

/// Per-body quantities and outputs of the algorithms, preallocated for one model.
/// Frames: `li_m_i[i]` is body `i` in its parent's frame, `o_m_i[i]` in the world;
/// motions and forces of body `i` are expressed in body `i`'s frame.
#[derive(Clone, Debug)]
pub struct Data {
    /// Body `i` in its parent's frame (root: in the world).
    pub li_m_i: Vec<Se3>,
    /// Body `i` in the world frame.
    pub o_m_i: Vec<Se3>,
    /// Spatial velocity of body `i` [m/s; rad/s], body frame.
    pub v: Vec<Motion>,
    /// Spatial acceleration of body `i` [m/s^2; rad/s^2], body frame (RNEA/ABA;
    /// includes the fictitious gravity acceleration).
    pub a: Vec<Motion>,
    /// Net spatial force transmitted by joint `i` [N; N m], body frame (RNEA).
    pub f: Vec<Force>,
    /// Composite inertia of the subtree at `i`, body frame (CRBA).
    pub ic: Vec<Inertia>,
    /// Joint-space mass matrix `M(q)` [kg, kg m, kg m^2], nv x nv (CRBA).
    pub mass_matrix: DMatrix<f64>,
    /// Generalized forces from RNEA [N, N m], length nv.
    pub tau: DVector<f64>,
    /// Generalized accelerations from ABA [m/s^2, rad/s^2], length nv.
    pub ddq: DVector<f64>,
    pub(crate) ia: Vec<Matrix6<f64>>,
    pub(crate) pa: Vec<Force>,
    pub(crate) u: Vec<Vector6<f64>>,
    pub(crate) d_inv: Vec<f64>,
    pub(crate) uu: Vec<f64>,
    pub(crate) c: Vec<Motion>,
}

impl Data {
    /// Scratch sized for `model`.
    pub fn new(model: &Model) -> Data {
        let n = model.bodies.len();
        Data {
            li_m_i: vec![Se3::identity(); n],
            o_m_i: vec![Se3::identity(); n],
            v: vec![Motion::zero(); n],
            a: vec![Motion::zero(); n],
            f: vec![Force::zero(); n],
            ic: vec![Inertia::zero(); n],
            mass_matrix: DMatrix::zeros(model.nv, model.nv),
            tau: DVector::zeros(model.nv),
            ddq: DVector::zeros(model.nv),
            ia: vec![Matrix6::zeros(); n],
            pa: vec![Force::zero(); n],
            u: vec![Vector6::zeros(); n],
            d_inv: vec![0.0; n],
            uu: vec![0.0; n],
            c: vec![Motion::zero(); n],
        }
    }
}
