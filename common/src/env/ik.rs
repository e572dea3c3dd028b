//! Inverse kinematics of the arm by damped least squares on the model's frame
//! Jacobian, for an arm of any number of joints, within their limits (each
//! iterate is clamped into them) and, for an arm of more than six joints, with
//! its redundancy resolved toward a rest pose (the solve's start unless set:
//! [`IkSolver::set_rest`]) by a step in the task Jacobian's null space, with
//! the base held where it is (a kinematic question: can the tool
//! reach a pose from this base placement), and its free-floating form, where
//! the base moves as momentum conservation moves it (the robot's centre of
//! mass stays put). [`IkSolver`] keeps its buffers, so a solve allocates
//! nothing (the environment checks sampled targets with it on every reset);
//! [`solve_ik`] is the one-off form.

use crate::dynamics::{
    center_of_mass, forward_kinematics, frame_jacobian, frame_placement, ReferenceFrame,
};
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

/// What an [`IkSolver::solve`] ended with (its configuration: [`IkSolver::q`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IkErrors {
    /// Remaining position error [m].
    pub position: f64,
    /// Remaining orientation error [rad].
    pub orientation: f64,
    /// Iterations used.
    pub iterations: usize,
}

/// Whether a solve's remaining errors count as reaching the target: within
/// 1 mm and 0.01 rad (the reset's reachability check and the baseline's).
pub fn reached(position: f64, orientation: f64) -> bool {
    position < 1e-3 && orientation < 0.01
}

/// The share of the way to the rest pose a redundant arm's IK step moves in
/// the task's null space per iteration.
pub const NULL_GAIN: f64 = 0.1;

/// The base attitude (x, y, z, w) the task asks for: the identity.
pub const UPRIGHT: [f64; 4] = [0.0, 0.0, 0.0, 1.0];

/// How long a damped least-squares solve runs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IkSettings {
    /// The damping [m] (`lambda` of [`IkSolver::solve`]).
    pub lambda: f64,
    /// Iterations per solve.
    pub max_iterations: usize,
    /// Rounds of a free-floating solve ([`IkSolver::solve_free_floating`]:
    /// each moves the base by the arm's reaction, then solves again).
    pub rounds: usize,
}

/// The reset's reach check of a drawn target (`reset.reachable_targets`):
/// generous, since a target wrongly found unreachable is redrawn.
pub const REACH_CHECK: IkSettings = IkSettings {
    lambda: 0.05,
    max_iterations: 200,
    rounds: 10,
};

/// The baseline's plan: fewer iterations, since it solves again from its
/// last plan while it moves.
pub const BASELINE_PLAN: IkSettings = IkSettings {
    lambda: 0.05,
    max_iterations: 100,
    rounds: 1,
};

/// Damped least squares for a fixed set of joints, with its buffers.
#[derive(Clone, Debug)]
pub struct IkSolver {
    data: Data,
    /// Frame Jacobian, 6 x nv (world axes at the frame origin).
    jacobian: DMatrix<f64>,
    /// The moved joints' columns of it, 6 x joints.
    columns: DMatrix<f64>,
    /// Velocity and configuration index of each moved joint.
    idx_v: Vec<usize>,
    idx_q: Vec<usize>,
    /// Joint steps [rad].
    step: Vec<f64>,
    /// Angle limits of each moved joint [rad].
    lower: Vec<f64>,
    upper: Vec<f64>,
    /// The pose the redundancy is resolved toward [rad] (arms of > 6 joints),
    /// and whether it was set ([`IkSolver::set_rest`]) or is each solve's start.
    rest: Vec<f64>,
    rest_set: bool,
    /// The null-space step's joint motion [rad].
    null: Vec<f64>,
    q: DVector<f64>,
    /// The free-floating solve's start of each round.
    start: DVector<f64>,
}

impl IkSolver {
    /// A solver moving `joints` (model joint indices, body - 1) of `model`.
    pub fn new(model: &Model, joints: &[usize]) -> IkSolver {
        IkSolver {
            data: Data::new(model),
            jacobian: DMatrix::zeros(6, model.nv),
            columns: DMatrix::zeros(6, joints.len()),
            idx_v: joints.iter().map(|&k| model.bodies[k + 1].idx_v).collect(),
            idx_q: joints.iter().map(|&k| model.bodies[k + 1].idx_q).collect(),
            step: vec![0.0; joints.len()],
            lower: joints
                .iter()
                .map(|&k| model.bodies[k + 1].limits.lower)
                .collect(),
            upper: joints
                .iter()
                .map(|&k| model.bodies[k + 1].limits.upper)
                .collect(),
            rest: vec![0.0; joints.len()],
            rest_set: false,
            null: vec![0.0; joints.len()],
            q: DVector::zeros(model.nq),
            start: DVector::zeros(model.nq),
        }
    }

    /// The configuration of the last solve.
    pub fn q(&self) -> &DVector<f64> {
        &self.q
    }

    /// The angles [rad] (one per moved joint) an arm of more than six joints
    /// keeps near while it reaches; `None`: each solve's start.
    pub fn set_rest(&mut self, rest: Option<&[f64]>) {
        self.rest_set = rest.is_some();
        if let Some(r) = rest {
            self.rest.copy_from_slice(r);
        }
    }

    /// Moves the joints from `q0` so that frame `frame` reaches `target`
    /// (world). Damping `lambda`, steps limited to 0.2 rad, each iterate
    /// clamped into the joints' limits; stops when both errors are below 1e-6
    /// or after `max_iterations`. With more than six joints each step also
    /// moves the arm toward the rest pose within the null space of the task
    /// ([`NULL_GAIN`] of the way per iteration).
    pub fn solve(
        &mut self,
        model: &Model,
        q0: &DVector<f64>,
        frame: usize,
        target: &Se3,
        lambda: f64,
        max_iterations: usize,
    ) -> IkErrors {
        self.q.copy_from(q0);
        if !self.rest_set {
            for (r, &i) in self.rest.iter_mut().zip(&self.idx_q) {
                *r = q0[i];
            }
        }
        let redundant = self.idx_v.len() > 6;
        let mut it = 0;
        loop {
            forward_kinematics(model, &mut self.data, self.q.as_slice());
            let m = frame_placement(model, &self.data, frame);
            // Error twist, world axes at the frame origin.
            let rot_err = Se3::new(target.rot * m.rot.transpose(), nalgebra::Vector3::zeros())
                .log()
                .ang;
            let e = Motion::new(target.trans - m.trans, rot_err);
            let (pe, oe) = (e.lin.norm(), e.ang.norm());
            if (pe < 1e-6 && oe < 1e-6) || it >= max_iterations {
                return IkErrors {
                    position: pe,
                    orientation: oe,
                    iterations: it,
                };
            }
            frame_jacobian(
                model,
                &self.data,
                frame,
                ReferenceFrame::LocalWorldAligned,
                &mut self.jacobian,
            );
            for (c, &v) in self.idx_v.iter().enumerate() {
                self.columns.set_column(c, &self.jacobian.column(v));
            }
            let mut a = Matrix6::zeros();
            for c in 0..self.idx_v.len() {
                let col = Vector6::from_iterator(self.columns.column(c).iter().copied());
                a += col * col.transpose();
            }
            a += Matrix6::identity() * (lambda * lambda);
            let chol = a.cholesky().expect("damped system is SPD");
            let y = chol.solve(&e.to_vector());
            for (c, s) in self.step.iter_mut().enumerate() {
                *s = self.columns.column(c).dot(&y);
            }
            if redundant {
                // z = k (rest - q), less its part the task sees:
                // z - Jᵀ (J Jᵀ + λ² I)⁻¹ J z.
                let mut jz = Vector6::zeros();
                for (c, (z, (&i, &r))) in self
                    .null
                    .iter_mut()
                    .zip(self.idx_q.iter().zip(&self.rest))
                    .enumerate()
                {
                    *z = NULL_GAIN * (r - self.q[i]);
                    jz += Vector6::from_iterator(self.columns.column(c).iter().copied()) * *z;
                }
                let w = chol.solve(&jz);
                for (c, (s, z)) in self.step.iter_mut().zip(&self.null).enumerate() {
                    *s += z - self.columns.column(c).dot(&w);
                }
            }
            let largest = self.step.iter().fold(1e-12f64, |m, s| m.max(s.abs()));
            let scale = (0.2 / largest).min(1.0);
            for (c, (&i, s)) in self.idx_q.iter().zip(&self.step).enumerate() {
                self.q[i] = (self.q[i] + scale * s).clamp(self.lower[c], self.upper[c]);
            }
            it += 1;
        }
    }

    /// [`IkSolver::solve`] with `settings`, or with `free_floating`
    /// [`IkSolver::solve_free_floating`] from the upright base.
    pub fn solve_with(
        &mut self,
        model: &Model,
        q0: &DVector<f64>,
        frame: usize,
        target: &Se3,
        settings: &IkSettings,
        free_floating: bool,
    ) -> IkErrors {
        if free_floating {
            self.solve_free_floating(
                model,
                q0,
                UPRIGHT,
                frame,
                target,
                settings.lambda,
                settings.max_iterations,
                settings.rounds,
            )
        } else {
            self.solve(
                model,
                q0,
                frame,
                target,
                settings.lambda,
                settings.max_iterations,
            )
        }
    }

    /// [`IkSolver::solve`] for a free-floating robot at rest: the base turned
    /// to attitude `base` (x, y, z, w) and moved so that the robot's centre
    /// of mass stays where it is at `q0` (with no linear momentum the centre
    /// of mass cannot move, so an arm reaching out pushes the base back).
    /// Alternates an arm solve with the base moved under it until the centre
    /// of mass is within 0.1 mm of its place (at most `rounds` solves); the
    /// errors are those with the base where the last round put it.
    #[allow(clippy::too_many_arguments)]
    pub fn solve_free_floating(
        &mut self,
        model: &Model,
        q0: &DVector<f64>,
        base: [f64; 4],
        frame: usize,
        target: &Se3,
        lambda: f64,
        max_iterations: usize,
        rounds: usize,
    ) -> IkErrors {
        forward_kinematics(model, &mut self.data, q0.as_slice());
        let com = center_of_mass(model, &self.data);
        // Out of `self` while `solve` borrows it (an empty vector: no allocation).
        let mut start = std::mem::replace(&mut self.start, DVector::zeros(0));
        start.copy_from(q0);
        start.rows_mut(3, 4).copy_from_slice(&base);
        let mut e = self.solve(model, &start, frame, target, lambda, max_iterations);
        for _ in 1..rounds.max(1) {
            forward_kinematics(model, &mut self.data, self.q.as_slice());
            let shift = com - center_of_mass(model, &self.data);
            if shift.norm() < 1e-4 {
                break;
            }
            start.copy_from(&self.q);
            for k in 0..3 {
                start[k] += shift[k];
            }
            e = self.solve(model, &start, frame, target, lambda, max_iterations);
        }
        self.start = start;
        e
    }
}

/// Moves `joints` (model joint indices, body - 1) from `q0` so that frame `frame`
/// reaches `target` (world): [`IkSolver::solve`] once, with a new solver.
pub fn solve_ik(
    model: &Model,
    q0: &DVector<f64>,
    frame: usize,
    target: &Se3,
    joints: &[usize],
    lambda: f64,
    max_iterations: usize,
) -> IkResult {
    let mut solver = IkSolver::new(model, joints);
    let e = solver.solve(model, q0, frame, target, lambda, max_iterations);
    IkResult {
        q: solver.q,
        position_error: e.position,
        orientation_error: e.orientation,
        iterations: e.iterations,
    }
}
