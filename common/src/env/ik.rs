//! Inverse kinematics of the arm by damped least squares on the model's frame
//! Jacobian, with the base held where it is (a kinematic question: can the tool
//! reach a pose from this base placement).

use crate::dynamics::{forward_kinematics, frame_jacobian, frame_placement, ReferenceFrame};
use crate::spatial::{Motion, Se3};
use crate::{Data, Model};
use nalgebra::{DMatrix, DVector, Matrix6, Vector6};

/// Result of [`solve_ik`].
#[derive(Clone, Debug)]
pub struct IkResult {
    /// The configuration found (only the listed joints changed).
    pub q: DVector<f64>,
    /// Remaining position error [m].
    pub position_error: f64,
    /// Remaining orientation error [rad].
    pub orientation_error: f64,
    /// Iterations used.
    pub iterations: usize,
}

/// Moves `joints` (model joint indices, body - 1) from `q0` so that frame `frame`
/// reaches `target` (world). Damped least squares with damping `lambda`,
/// steps limited to 0.2 rad; stops when both errors are below 1e-6 or after
/// `max_iterations`.
pub fn solve_ik(
    model: &Model,
    q0: &DVector<f64>,
    frame: usize,
    target: &Se3,
    joints: &[usize],
    lambda: f64,
    max_iterations: usize,
) -> IkResult {
    let mut data = Data::new(model);
    let mut q = q0.clone();
    let mut j = DMatrix::zeros(6, model.nv);
    let mut it = 0;
    loop {
        forward_kinematics(model, &mut data, q.as_slice());
        let m = frame_placement(model, &data, frame);
        // Error twist, world axes at the frame origin.
        let rot_err = Se3::new(target.rot * m.rot.transpose(), nalgebra::Vector3::zeros())
            .log()
            .ang;
        let e = Motion::new(target.trans - m.trans, rot_err);
        let (pe, oe) = (e.lin.norm(), e.ang.norm());
        if (pe < 1e-6 && oe < 1e-6) || it >= max_iterations {
            return IkResult {
                q,
                position_error: pe,
                orientation_error: oe,
                iterations: it,
            };
        }
        frame_jacobian(
            model,
            &data,
            frame,
            ReferenceFrame::LocalWorldAligned,
            &mut j,
        );
        let cols: Vec<usize> = joints.iter().map(|&k| model.bodies[k + 1].idx_v).collect();
        let jj = DMatrix::from_fn(6, cols.len(), |r, c| j[(r, cols[c])]);
        let a: Matrix6<f64> = Matrix6::from_iterator((&jj * jj.transpose()).iter().copied())
            + Matrix6::identity() * (lambda * lambda);
        let y = a
            .cholesky()
            .expect("damped system is SPD")
            .solve(&Vector6::from_column_slice(e.to_vector().as_slice()));
        let dtheta = jj.transpose() * DVector::from_column_slice(y.as_slice());
        let scale = (0.2 / dtheta.amax().max(1e-12)).min(1.0);
        for (c, &k) in joints.iter().enumerate() {
            q[model.bodies[k + 1].idx_q] += scale * dtheta[c];
        }
        it += 1;
    }
}
