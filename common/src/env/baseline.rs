//! The model-based baseline the paper contrasts learning with, emitting the same
//! 9-D actions a policy does:
//!
//! - **arm**: inverse kinematics (damped least squares on the model's Jacobian,
//!   [`solve_ik`]) from the current state, re-planned every few steps so the base's
//!   reaction motion is compensated; the arm joints track the IK solution with
//!   a proportional rate command;
//! - **wheels**: the base's angular velocity follows from momentum conservation,
//!   `v_b = M_bb⁻¹ (H_b - M_bj θ̇)`; given the arm rates, the three wheel rates
//!   are solved from its angular rows so that the base turns back toward its
//!   desired attitude (proportional feedback).
//!
//! A straight resolved-rate law on the generalized Jacobian (tool twist and base
//! rate stacked, nine equations in nine rates) was tried first: from the paper's
//! start its Cartesian path drives the elbow into its ±π limit and stalls 0.6 m
//! short, so the arm is steered in joint space toward a kinematic solution instead.

use super::ik::solve_ik;
use super::task::{Env, ACTION_DIM};
use crate::dynamics::crba;
use crate::spatial::Se3;
use nalgebra::{DVector, Matrix3, SMatrix, SVector, Vector3};

/// Gains of the baseline controller.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BaselineGains {
    /// Arm joint tracking gain [1/s].
    pub joint: f64,
    /// Cap on the arm joint rate vector's largest entry [rad/s].
    pub max_joint_rate: f64,
    /// Base attitude gain [1/s].
    pub base: f64,
    /// Cap on the commanded base angular rate [rad/s].
    pub max_base_rate: f64,
    /// Steps between IK re-plans.
    pub replan_every: u32,
}

impl Default for BaselineGains {
    fn default() -> Self {
        Self {
            joint: 2.0,
            max_joint_rate: 0.8,
            base: 2.0,
            max_base_rate: 0.3,
            replan_every: 24,
        }
    }
}

/// The controller (its IK plan and the step count).
#[derive(Debug)]
pub struct BaselineController {
    gains: BaselineGains,
    plan: Option<DVector<f64>>,
    steps: u32,
}

impl BaselineController {
    /// A controller for `env`'s robot.
    pub fn new(_env: &Env, gains: BaselineGains) -> BaselineController {
        BaselineController {
            gains,
            plan: None,
            steps: 0,
        }
    }

    /// Forgets the plan (call at the start of each episode).
    pub fn reset(&mut self) {
        self.plan = None;
        self.steps = 0;
    }

    /// The action [-1, 1]^9 for `env`'s current state (scaled down as a whole
    /// vector if any entry would exceed 1, so the direction is kept).
    pub fn action(&mut self, env: &mut Env) -> [f32; ACTION_DIM] {
        let g = self.gains;
        let state = env.state().clone();
        let joints = *env.action_joints();
        let scales = *env.action_scales();
        let arm = &joints[3..];
        // Arm: track an IK solution for the current base pose.
        if self.plan.is_none() || self.steps % g.replan_every == 0 {
            let (p, r) = env.target();
            let start = self.plan.clone().unwrap_or_else(|| state.q.clone());
            let mut q0 = state.q.clone();
            for &k in arm {
                let i = env.model().bodies[k + 1].idx_q;
                q0[i] = start[i];
            }
            let ik = solve_ik(
                env.model(),
                &q0,
                env.tool_frame(),
                &Se3::from_quaternion(&r, p),
                arm,
                0.05,
                100,
            );
            self.plan = Some(ik.q);
        }
        self.steps += 1;
        let plan = self.plan.as_ref().expect("planned above");
        let mut rates = [0.0; ACTION_DIM];
        for (slot, &k) in arm.iter().enumerate() {
            let i = env.model().bodies[k + 1].idx_q;
            rates[3 + slot] = g.joint * (plan[i] - state.q[i]);
        }
        let peak = rates[3..].iter().fold(0.0f64, |m, x| m.max(x.abs()));
        if peak > g.max_joint_rate {
            rates[3..]
                .iter_mut()
                .for_each(|x| *x *= g.max_joint_rate / peak);
        }
        // Wheels: base angular rate from momentum conservation, solved for the wheels.
        let (model, data) = env.simulator().model_and_data();
        let m = crba(model, data, state.q.as_slice()).clone();
        let base_rot = Se3::new(data.o_m_i[0].rot, Vector3::zeros());
        let mbb: SMatrix<f64, 6, 6> = m.fixed_view::<6, 6>(0, 0).into_owned();
        let chol = mbb.cholesky().expect("mass matrix is SPD");
        let h_b = (&m * &state.v).rows(0, 6).into_owned();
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
        for slot in 3..ACTION_DIM {
            rhs -= w(slot).fixed_rows::<3>(3) * rates[slot];
        }
        let ww = Matrix3::from_columns(&[0, 1, 2].map(|s| w(s).fixed_rows::<3>(3).into_owned()));
        let wheel = ww.lu().solve(&rhs).unwrap_or_else(Vector3::zeros);
        rates[..3].copy_from_slice(wheel.as_slice());
        let mut action = [0.0f64; ACTION_DIM];
        for k in 0..ACTION_DIM {
            action[k] = rates[k] / scales[k];
        }
        let peak = action.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        let shrink = if peak > 1.0 { 1.0 / peak } else { 1.0 };
        action.map(|x| (x * shrink) as f32)
    }
}
