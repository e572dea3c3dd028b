//! Scratch memory of the dynamics algorithms, sized once for a model.

use crate::model::Model;
use crate::spatial::{Force, Inertia, InertiaSum, Motion, Se3};
use nalgebra::{DMatrix, DVector, Matrix6, Vector6};

/// Per-body quantities and outputs of the algorithms, preallocated for one model.
///
/// The algorithms work in *world coordinates* (Featherstone's inertial-frame
/// spatial vectors): `v[i]`, `a[i]`, `f[i]`, `o_s[i]`, `o_inertia[i]` and `ic[i]`
/// are all expressed in the world frame at the world origin. That removes every
/// parent-to-child transform of 6x6 inertias from the recursions; generalized
/// quantities (`q`, `v`, `tau`, `M`) stay in Pinocchio's conventions.
#[derive(Clone, Debug)]
pub struct Data {
    /// Body `i` in the world frame.
    pub o_m_i: Vec<Se3>,
    /// Inertia of body `i`, world coordinates.
    pub o_inertia: Vec<Inertia>,
    /// Motion subspace (unit-rate twist) of joint `i`, world coordinates (root: unused).
    pub o_s: Vec<Motion>,
    /// Spatial velocity of body `i` [m/s; rad/s], world coordinates (`lin` is the
    /// velocity of the body-fixed point at the world origin).
    pub v: Vec<Motion>,
    /// Spatial acceleration of body `i` [m/s^2; rad/s^2], world coordinates (RNEA,
    /// ABA; includes the fictitious acceleration `-g`).
    pub a: Vec<Motion>,
    /// Net spatial force on the subtree at `i` through joint `i` [N; N m], world
    /// coordinates (RNEA).
    pub f: Vec<Force>,
    /// Composite inertia of the subtree at `i`, world coordinates (CRBA).
    pub ic: Vec<InertiaSum>,
    /// Joint-space mass matrix `M(q)` [kg, kg m, kg m^2], nv x nv (CRBA).
    pub mass_matrix: DMatrix<f64>,
    /// Generalized forces from RNEA [N, N m], length nv.
    pub tau: DVector<f64>,
    /// Generalized accelerations from ABA [m/s^2, rad/s^2], length nv.
    pub ddq: DVector<f64>,
    pub(crate) ia: Vec<Matrix6<f64>>,
    pub(crate) pa: Vec<Vector6<f64>>,
    pub(crate) u: Vec<Vector6<f64>>,
    pub(crate) d_inv: Vec<f64>,
    pub(crate) uu: Vec<f64>,
    pub(crate) c: Vec<Motion>,
    /// The configuration the kinematics above were computed for (a memo: forward
    /// kinematics of the same `q`, bit for bit, is not recomputed).
    pub(crate) kinematics_q: Vec<f64>,
    pub(crate) kinematics_valid: bool,
}

impl Data {
    /// Scratch sized for `model`.
    pub fn new(model: &Model) -> Data {
        let n = model.bodies.len();
        Data {
            o_m_i: vec![Se3::identity(); n],
            o_inertia: vec![Inertia::zero(); n],
            o_s: vec![Motion::zero(); n],
            v: vec![Motion::zero(); n],
            a: vec![Motion::zero(); n],
            f: vec![Force::zero(); n],
            ic: vec![InertiaSum::default(); n],
            mass_matrix: DMatrix::zeros(model.nv, model.nv),
            tau: DVector::zeros(model.nv),
            ddq: DVector::zeros(model.nv),
            ia: vec![Matrix6::zeros(); n],
            pa: vec![Vector6::zeros(); n],
            u: vec![Vector6::zeros(); n],
            d_inv: vec![0.0; n],
            uu: vec![0.0; n],
            c: vec![Motion::zero(); n],
            kinematics_q: vec![0.0; model.nq],
            kinematics_valid: false,
        }
    }

    /// Forgets the memoised kinematics (benchmarks use this to time full work).
    pub fn invalidate_kinematics(&mut self) {
        self.kinematics_valid = false;
    }
}
