//! Composite-rigid-body algorithm: the joint-space mass matrix `M(q)`, with
//! composite inertias in world coordinates (see [`Data`]).

use super::kinematics::forward_kinematics;
use super::Data;
use crate::model::{Model, BASE_NV};
use nalgebra::DMatrix;

/// Mass matrix at `q` (both triangles filled) in `data.mass_matrix`, nv x nv
/// [kg, kg m, kg m^2]; also fills `data.ic` (composite inertias, world).
pub fn crba<'a>(model: &Model, data: &'a mut Data, q: &[f64]) -> &'a DMatrix<f64> {
    forward_kinematics(model, data, q);
    crba_from_placements(model, data);
    &data.mass_matrix
}

/// CRBA assuming `data` already holds the kinematics of the configuration.
pub fn crba_from_placements(model: &Model, data: &mut Data) {
    for (ic, inertia) in data.ic.iter_mut().zip(&data.o_inertia) {
        *ic = inertia.into();
    }
    for i in (1..model.bodies.len()).rev() {
        let p = model.bodies[i].parent.expect("non-root");
        let child = data.ic[i];
        data.ic[p] += &child;
    }
    let o_m_0 = data.o_m_i[0];
    let m = &mut data.mass_matrix;
    let base = o_m_0.inverse().act_inertia(&data.ic[0].to_inertia());
    m.fixed_view_mut::<BASE_NV, BASE_NV>(0, 0)
        .copy_from(&base.to_matrix());
    for i in 1..model.bodies.len() {
        let iv = model.bodies[i].idx_v;
        let f = data.ic[i].mul_motion(&data.o_s[i]);
        m[(iv, iv)] = data.o_s[i].dot(&f);
        let mut j = model.bodies[i].parent.expect("non-root");
        while let Some(p) = model.bodies[j].parent {
            let jv = model.bodies[j].idx_v;
            let x = data.o_s[j].dot(&f);
            m[(jv, iv)] = x;
            m[(iv, jv)] = x;
            j = p;
        }
        let fb = o_m_0.inv_act_force(&f).to_vector();
        m.fixed_view_mut::<BASE_NV, 1>(0, iv).copy_from(&fb);
        m.fixed_view_mut::<1, BASE_NV>(iv, 0)
            .copy_from(&fb.transpose());
    }
}
