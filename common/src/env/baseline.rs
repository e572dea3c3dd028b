//! The model-based baseline the paper contrasts learning with, emitting the same
//! 9-D actions a policy does:
//!
//! - **arm**: inverse kinematics (damped least squares on the model's Jacobian,
//!   [`solve_ik`]) from the current state (the episode's first solve from
//!   `baseline.ik_start` where set: which wrist branch the plans keep),
//!   re-planned every few steps from the last solution so the base's reaction
//!   motion is compensated; the arm joints track the IK solution with a
//!   proportional rate command;
//! - **wheels**: the base's angular velocity follows from momentum conservation,
//!   `v_b = M_bb⁻¹ (H_b - M_bj θ̇)`; given the arm rates, the three wheel rates
//!   are solved from its angular rows so that the base turns back toward its
//!   desired attitude (proportional feedback).
//!
//! A straight resolved-rate law on the generalized Jacobian (tool twist and base
//! rate stacked, nine equations in nine rates) was tried first: from the paper's
//! start its Cartesian path drives the elbow into its ±π limit and stalls 0.6 m
//! short, so the arm is steered in joint space toward a kinematic solution instead.
//!
//! Gains and caps: the config's `[baseline]` section ([`BaselineSection`]).

use super::ik::{reached, solve_ik};
use super::task::Env;
use super::{ACTION_DIM, WHEELS};
use crate::config::BaselineSection;
use crate::dynamics::crba;
use crate::spatial::Se3;
use nalgebra::{DVector, Matrix3, SMatrix, SVector, Vector3};

/// The controller (its IK plan and the step count).
#[derive(Debug)]
pub struct BaselineController {
    gains: BaselineSection,
    plan: Option<DVector<f64>>,
    steps: u32,
}

impl BaselineController {
    /// A controller for `env`'s robot, with its config's `[baseline]` settings.
    pub fn new(env: &Env) -> BaselineController {
        BaselineController {
            gains: env.config().baseline.clone(),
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

    /// The action [-1, 1]^9 for `env`'s current state (scaled down as a whole
    /// vector if any entry would exceed 1, so the direction is kept).
    pub fn action(&mut self, env: &mut Env) -> [f32; ACTION_DIM] {
        let g = &self.gains;
        let state = env.state().clone();
        let joints = *env.action_joints();
        let scales = *env.action_scales();
        let arm = &joints[WHEELS..];
        // Arm: track an IK solution for the current base pose.
        if self.plan.is_none() || self.steps % g.replan_every == 0 {
            let (p, r) = env.target();
            let target = Se3::from_quaternion(&r, p);
            // The solve from `start`'s arm angles and the current base.
            let solve = |start: &[f64]| {
                let mut q0 = state.q.clone();
                for (&k, &a) in arm.iter().zip(start) {
                    q0[env.model().bodies[k + 1].idx_q] = a;
                }
                solve_ik(env.model(), &q0, env.tool_frame(), &target, arm, 0.05, 100)
            };
            let angles = |q: &DVector<f64>| -> Vec<f64> {
                arm.iter()
                    .map(|&k| q[env.model().bodies[k + 1].idx_q])
                    .collect()
            };
            let ik = match &self.plan {
                Some(plan) => solve(&angles(plan)),
                None if g.ik_start.is_empty() => solve(&angles(&state.q)),
                None => {
                    let held = solve(&g.ik_start);
                    if reached(held.position_error, held.orientation_error) {
                        held
                    } else {
                        solve(&angles(&state.q))
                    }
                }
            };
            self.plan = Some(ik.q);
        }
        self.steps += 1;
        let plan = self.plan.as_ref().expect("planned above");
        let mut rates = [0.0; ACTION_DIM];
        for (slot, &k) in arm.iter().enumerate() {
            let i = env.model().bodies[k + 1].idx_q;
            rates[WHEELS + slot] = g.joint * (plan[i] - state.q[i]);
        }
        let peak = rates[WHEELS..].iter().fold(0.0f64, |m, x| m.max(x.abs()));
        if peak > g.max_joint_rate {
            rates[WHEELS..]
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
        for slot in WHEELS..ACTION_DIM {
            rhs -= w(slot).fixed_rows::<3>(3) * rates[slot];
        }
        let ww = Matrix3::from_columns(&[0, 1, 2].map(|s| w(s).fixed_rows::<3>(3).into_owned()));
        let wheel = ww.lu().solve(&rhs).unwrap_or_else(Vector3::zeros);
        rates[..WHEELS].copy_from_slice(wheel.as_slice());
        let mut action = [0.0f64; ACTION_DIM];
        for k in 0..ACTION_DIM {
            action[k] = rates[k] / scales[k];
        }
        let peak = action.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        let shrink = if peak > 1.0 { 1.0 / peak } else { 1.0 };
        action.map(|x| (x * shrink) as f32)
    }
}
