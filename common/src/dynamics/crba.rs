//! Composite-rigid-body algorithm: the joint-space mass matrix `M(q)`.

use super::kinematics::{forward_kinematics, joint_motion};
use super::Data;
use crate::model::{Model, BASE_NV};
use nalgebra::DMatrix;

/// Mass matrix at `q` (both triangles filled) in `data.mass_matrix`, nv x nv
/// [kg, kg m, kg m^2]; also fills `data.ic` (composite inertias).
pub fn crba<'a>(model: &Model, data: &'a mut Data, q: &[f64]) -> &'a DMatrix<f64> {
    forward_kinematics(model, data, q);
    crba_from_placements(model, data);
    &data.mass_matrix
}

/// CRBA assuming `data.li_m_i` already holds the kinematics of the configuration.
pub fn crba_from_placements(model: &Model, data: &mut Data) {
    for (ic, body) in data.ic.iter_mut().zip(&model.bodies) {
        *ic = body.inertia;
    }
    for i in (1..model.bodies.len()).rev() {
        let p = model.bodies[i].parent.expect("non-root");
        let moved = data.li_m_i[i].act_inertia(&data.ic[i]);
        data.ic[p] = data.ic[p].add(&moved);
    }
    let m = &mut data.mass_matrix;
    m.fixed_view_mut::<BASE_NV, BASE_NV>(0, 0)
        .copy_from(&data.ic[0].to_matrix());
    for i in 1..model.bodies.len() {
        let body = &model.bodies[i];
        let iv = body.idx_v;
        let mut f = data.ic[i].mul_motion(&joint_motion(&body.kind));
        m[(iv, iv)] = joint_motion(&body.kind).dot(&f);
        let mut j = i;
        while let Some(p) = model.bodies[j].parent {
            f = data.li_m_i[j].act_force(&f);
            j = p;
            let bj = &model.bodies[j];
            if bj.parent.is_none() {
                let fv = f.to_vector();
                m.fixed_view_mut::<BASE_NV, 1>(0, iv).copy_from(&fv);
                m.fixed_view_mut::<1, BASE_NV>(iv, 0)
                    .copy_from(&fv.transpose());
            } else {
                let x = joint_motion(&bj.kind).dot(&f);
                m[(bj.idx_v, iv)] = x;
                m[(iv, bj.idx_v)] = x;
            }
        }
    }
}
