//! The model-based baseline the paper contrasts learning with, emitting the same
//! actions a policy does (one per wheel, then one per arm joint), for any robot
//! the config's roles describe:
//!
//! - **arm**: inverse kinematics (damped least squares on the model's Jacobian,
//!   [`IkSolver`], within the joint limits; an arm of more than six joints keeps
//!   near the episode's start pose) from the current state (the episode's first solve from
//!   `baseline.ik_start` where set: which wrist branch the plans keep),
//!   re-planned every few steps from the last solution so the base's reaction
//!   motion is compensated; the arm joints track the IK solution with a
//!   proportional rate command; a moving target (`[target]`) is solved where
//!   it will be one plan ahead, and the arm rates that carry the tool with
//!   the fixture's twist (damped least squares on the tool Jacobian) are
//!   added as feed-forward;
//! - **wheels**: the base's angular velocity follows from momentum conservation,
//!   `v_b = M_bb⁻¹ (H_b - M_bj θ̇)`; given the arm rates, the wheel rates are
//!   solved from its angular rows so that the base turns back toward its
//!   desired attitude (proportional feedback): three wheels exactly, more by
//!   the least-norm solution (the pseudo-inverse of their 3 x n columns).
//!
//! A straight resolved-rate law on the generalized Jacobian (tool twist and base
//! rate stacked, nine equations in nine rates for the paper's robot) was tried first: from the paper's
//! start its Cartesian path drives the elbow into its ±π limit and stalls 0.6 m
//! short, so the arm is steered in joint space toward a kinematic solution instead.
//!
//! - **the grasp** (`[grasp]`): the tool first aligns at a pre-grasp pose
//!   6 cm back from the fixture along its approach axis, then closes in at
//!   about 2 cm/s relative to it (the gripper closes on arrival, inside the
//!   envelope only if aligned and slow); where it aims follows from the
//!   tool's errors now, nothing remembered, so a policy can clone it;
//! - **after a grasp** (`[grasp]`): the arm comes to rest (its rates
//!   decaying with a 0.5 s time constant, gently enough for its motors) and the
//!   wheels' law above, with the stack's momentum (the controller's model
//!   carries the nominal client), brings the base, and with it every body,
//!   to rest at its attitude: the client's momentum moves into the wheels.
//!
//! Gains and caps: the config's `[baseline]` section ([`BaselineSection`]).

use super::ik::{reached, IkSolver, BASELINE_PLAN};
use super::task::Env;
use crate::config::BaselineSection;
use crate::dynamics::{crba, frame_jacobian, ReferenceFrame};
use crate::spatial::Se3;
use nalgebra::{DMatrix, DVector, Matrix3, Matrix3xX, SMatrix, SVector, Vector3};

/// The controller (its IK solver and plan, and the step count).
#[derive(Debug)]
pub struct BaselineController {
    gains: BaselineSection,
    ik: IkSolver,
    plan: Option<DVector<f64>>,
    steps: u32,
}

/// With `[grasp]`, the tool first aligns this far back from the fixture
/// along its approach axis [m] (the gripper closes on arrival, so it must
/// arrive aligned) ...
const PRE_GRASP: f64 = 0.06;

/// After the grasp, the arm joints' rates decay with this time constant [s].
const HOLD_SETTLE: f64 = 0.5;

/// ... once its orientation error is below this share of
/// `grasp.orientation` ...
const ALIGNED: f64 = 0.5;

/// ... then closes in, each plan aiming this much nearer than the tool is
/// [m] (with the joint gain's 2/s, about 2 cm/s: within `grasp.speed`'s
/// default 0.05 m/s), down to 2 cm past the fixture so that it arrives.
const CLOSING_LEAD: f64 = 0.01;

impl BaselineController {
    /// A controller for `env`'s robot, with its config's `[baseline]` settings.
    pub fn new(env: &Env) -> BaselineController {
        BaselineController {
            gains: env.config().baseline.clone(),
            ik: IkSolver::new(env.model(), env.roles().arm()),
            plan: None,
            steps: 0,
        }
    }

    /// Forgets the plan (call at the start of each episode).
    pub fn reset(&mut self) {
        self.plan = None;
        self.steps = 0;
    }

    /// The configuration the arm tracks now (the last IK solution; `None`
    /// before the episode's first action).
    pub fn plan(&self) -> Option<&DVector<f64>> {
        self.plan.as_ref()
    }

    /// The action in [-1, 1] for `env`'s current state (scaled down as a whole
    /// vector if any entry would exceed 1, so the direction is kept).
    pub fn action(&mut self, env: &mut Env) -> Vec<f32> {
        let state = env.state().clone();
        let joints = env.action_joints().to_vec();
        let scales = env.action_scales().to_vec();
        let wheels = env.roles().wheels;
        let n = joints.len();
        let arm = &joints[wheels..];
        // Held (`[grasp]`): the arm holds still and the wheels take in the
        // stack's momentum, turning the base back to its attitude.
        let held = env.grasped();
        // Arm: track an IK solution for the current base pose.
        if !held && (self.plan.is_none() || self.steps % self.gains.replan_every == 0) {
            self.replan(env, &state.q, arm);
        }
        let g = &self.gains;
        self.steps += 1;
        let mut rates = vec![0.0; n];
        if held {
            // The joints brought to rest gently after the grasp's impulse
            // (at once would take more than their effort limits).
            let c = env.config();
            let decay = (-f64::from(c.action.repeat) * c.physics.dt / HOLD_SETTLE).exp();
            for (slot, &k) in arm.iter().enumerate() {
                rates[wheels + slot] = state.v[env.model().bodies[k + 1].idx_v] * decay;
            }
        } else if let Some(plan) = self.plan.as_ref() {
            for (slot, &k) in arm.iter().enumerate() {
                let i = env.model().bodies[k + 1].idx_q;
                rates[wheels + slot] = g.joint * (plan[i] - state.q[i]);
            }
        }
        let moving = env.target_motion().is_some() && !held;
        let (lin, ang) = env.target_velocity();
        let tool = env.tool_frame();
        let (model, data) = env.controller_model_and_data();
        let m: DMatrix<f64> = crba(model, data, state.q.as_slice()).clone();
        if moving {
            feed_forward(model, data, tool, arm, (&lin, &ang), &mut rates[wheels..]);
        }
        let peak = rates[wheels..].iter().fold(0.0f64, |m, x| m.max(x.abs()));
        if peak > g.max_joint_rate {
            rates[wheels..]
                .iter_mut()
                .for_each(|x| *x *= g.max_joint_rate / peak);
        }
        wheel_commands(g, data, &m, &state.v, &joints, wheels, &mut rates);
        let action: Vec<f64> = (0..n).map(|k| rates[k] / scales[k]).collect();
        let peak = action.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        let shrink = if peak > 1.0 { 1.0 / peak } else { 1.0 };
        action.iter().map(|&x| (x * shrink) as f32).collect()
    }

    /// A new plan: the IK solution that puts the tool on the target (ahead
    /// of a moving one; back from the fixture until aligned with a grasp),
    /// from the last plan, the configured start or the current angles.
    fn replan(&mut self, env: &Env, q: &DVector<f64>, arm: &[usize]) {
        let g = &self.gains;
        let angles = |q: &DVector<f64>| -> Vec<f64> {
            arm.iter()
                .map(|&k| q[env.model().bodies[k + 1].idx_q])
                .collect()
        };
        if self.plan.is_none() {
            // The episode's start pose: where a redundant arm keeps near.
            self.ik.set_rest(Some(&angles(q)));
        }
        // A moving fixture: where it will be one plan ahead.
        let (mut p, r) = match env.target_motion() {
            Some(m) => {
                let c = env.config();
                let ahead = f64::from(g.replan_every * c.action.repeat) * c.physics.dt;
                m.pose_at(env.time() + ahead)
            }
            None => env.target(),
        };
        let grasp = &env.config().grasp;
        if grasp.enabled {
            // The pre-grasp pose until aligned there, then in along the
            // approach axis (the tool's x), aiming CLOSING_LEAD nearer
            // than the tool is (a function of the errors alone, so that
            // a policy observing them can learn it).
            let e = env.errors();
            let back =
                if e.position < PRE_GRASP + 0.01 && e.orientation < ALIGNED * grasp.orientation {
                    (e.position - CLOSING_LEAD).clamp(-0.02, PRE_GRASP)
                } else {
                    PRE_GRASP
                };
            p -= r * Vector3::x() * back;
        }
        let target = Se3::from_quaternion(&r, p);
        let ik = &mut self.ik;
        // The solve from `start`'s arm angles and the current base.
        let mut solve = |start: &[f64]| {
            let mut q0 = q.clone();
            for (&k, &a) in arm.iter().zip(start) {
                q0[env.model().bodies[k + 1].idx_q] = a;
            }
            let e = ik.solve_with(
                env.model(),
                &q0,
                env.tool_frame(),
                &target,
                &BASELINE_PLAN,
                false,
            );
            (ik.q().clone(), reached(e.position, e.orientation))
        };
        let (plan, _) = match &self.plan {
            Some(plan) => solve(&angles(plan)),
            None if g.ik_start.is_empty() => solve(&angles(q)),
            None => match solve(&g.ik_start) {
                held @ (_, true) => held,
                _ => solve(&angles(q)),
            },
        };
        self.plan = Some(plan);
    }
}

/// Adds to `rates` (the arm's slots) the arm rates that move the tool
/// `tool` with the fixture's twist `(lin, ang)` [m/s, rad/s; world]: damped
/// least squares on the tool Jacobian's arm columns.
fn feed_forward(
    model: &crate::Model,
    data: &crate::Data,
    tool: usize,
    arm: &[usize],
    (lin, ang): (&Vector3<f64>, &Vector3<f64>),
    rates: &mut [f64],
) {
    // Feed-forward: the arm rates that move the tool with the fixture
    // (damped least squares on the tool Jacobian's arm columns).
    let mut jac = DMatrix::zeros(6, model.nv);
    frame_jacobian(
        model,
        data,
        tool,
        ReferenceFrame::LocalWorldAligned,
        &mut jac,
    );
    let cols = DMatrix::from_fn(6, arm.len(), |r, c| {
        jac[(r, model.bodies[arm[c] + 1].idx_v)]
    });
    let twist = DVector::from_column_slice(&[lin.x, lin.y, lin.z, ang.x, ang.y, ang.z]);
    let gram = &cols * cols.transpose() + DMatrix::identity(6, 6) * FEED_FORWARD_DAMPING.powi(2);
    if let Some(chol) = gram.cholesky() {
        let ff = cols.transpose() * chol.solve(&twist);
        for slot in 0..arm.len() {
            rates[slot] += ff[slot];
        }
    }
}

/// The wheels' rates [rad/s] into `rates[..wheels]`: the base's angular
/// rate that momentum conservation leaves with the arm's `rates`, turned
/// toward the attitude by the gains, solved for the wheels (`m` the mass
/// matrix, `v` the generalized velocity).
fn wheel_commands(
    g: &BaselineSection,
    data: &crate::Data,
    m: &DMatrix<f64>,
    v: &DVector<f64>,
    joints: &[usize],
    wheels: usize,
    rates: &mut [f64],
) {
    let n = joints.len();
    // Wheels: base angular rate from momentum conservation, solved for the wheels.
    let base_rot = Se3::new(data.o_m_i[0].rot, Vector3::zeros());
    let mbb: SMatrix<f64, 6, 6> = m.fixed_view::<6, 6>(0, 0).into_owned();
    let chol = mbb.cholesky().expect("mass matrix is SPD");
    let h_b = (m * v).rows(0, 6).into_owned();
    let c: SVector<f64, 6> = chol.solve(&SVector::<f64, 6>::from_column_slice(h_b.as_slice()));
    let w = |slot: usize| -> SVector<f64, 6> {
        chol.solve(&m.fixed_view::<6, 1>(0, 6 + joints[slot]).into_owned())
    };
    let mut omega_des = base_rot.log().ang * -g.base;
    if omega_des.norm() > g.max_base_rate {
        omega_des *= g.max_base_rate / omega_des.norm();
    }
    // ω_b = c_ω - Σ_arm W_ω θ̇ - W_ω,wheels θ̇_w  =>  W_ω,wheels θ̇_w = rhs.
    let mut rhs: Vector3<f64> = c.fixed_rows::<3>(3).into_owned() - omega_des;
    for slot in wheels..n {
        rhs -= w(slot).fixed_rows::<3>(3) * rates[slot];
    }
    let wheel = wheel_rates(
        &Matrix3xX::from_columns(
            &(0..wheels)
                .map(|s| w(s).fixed_rows::<3>(3).into_owned())
                .collect::<Vec<_>>(),
        ),
        &rhs,
    );
    rates[..wheels].copy_from_slice(wheel.as_slice());
}

/// Damping of the feed-forward's least squares [m, rad]: keeps the rates
/// bounded near singular arm poses.
const FEED_FORWARD_DAMPING: f64 = 0.05;

/// The wheel rates `x` with `ww x = rhs` (`ww`: 3 x n, each wheel's effect on
/// the base's angular rate): for three wheels the exact solve, for more the
/// least-norm one, `wwᵀ (ww wwᵀ)⁻¹ rhs`; zero where the wheels cannot (a
/// singular `ww`).
fn wheel_rates(ww: &Matrix3xX<f64>, rhs: &Vector3<f64>) -> DVector<f64> {
    let n = ww.ncols();
    if n == 3 {
        let square: Matrix3<f64> = ww.fixed_columns::<3>(0).into_owned();
        let x = square.lu().solve(rhs).unwrap_or_else(Vector3::zeros);
        return DVector::from_column_slice(x.as_slice());
    }
    let gram: Matrix3<f64> = ww * ww.transpose();
    match gram.cholesky() {
        Some(chol) => ww.transpose() * chol.solve(rhs),
        None => DVector::zeros(n),
    }
}
