//! [`RunConfig`]: the whole config, the rules between its keys, and what
//! the rest of the crate derives from it.

use super::rules::*;
use super::sections::*;
use super::ConfigError;
use crate::physics::PhysicsConfig;
use serde::{Deserialize, Serialize};

/// A whole run config: the environment's sections, the learner's and the baseline's.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunConfig {
    /// The physics step.
    pub physics: PhysicsSection,
    /// Target and success.
    pub task: TaskSection,
    /// Action scaling.
    pub action: ActionSection,
    /// Reward.
    pub reward: RewardSection,
    /// Resets.
    pub reset: ResetSection,
    /// The target's motion.
    pub target: TargetSection,
    /// Observation.
    pub observation: ObservationSection,
    /// The simulated robot's draw around the URDF's.
    pub robot: RobotSection,
    /// Observation noise and command delay.
    pub sensing: SensingSection,
    /// The robot's surfaces: distances and contact.
    pub contact: ContactSection,
    /// The body the target fixture is on.
    pub client: ClientSection,
    /// The capture: the client joined to the tool.
    pub grasp: GraspSection,
    /// Learner.
    pub ppo: PpoSection,
    /// The model-based baseline controller.
    pub baseline: BaselineSection,
}

impl RunConfig {
    /// Reaction wheels: the first entries of the action (`task.wheel_joints`).
    pub fn wheels(&self) -> usize {
        self.task.wheel_joints.len()
    }

    /// Arm joints: the action's entries after the wheels (`task.arm_joints`).
    pub fn arm_joints(&self) -> usize {
        self.task.arm_joints.len()
    }

    /// Length of the action: the wheels, then the arm joints.
    pub fn action_dim(&self) -> usize {
        self.wheels() + self.arm_joints()
    }

    /// The paper's setup with the repository's robot (for tests and tools).
    pub fn paper() -> RunConfig {
        let mut c = RunConfig::default();
        c.physics.urdf = crate::model::default_urdf_path();
        c
    }

    /// Checks every range, then the rules between keys; the first violation is
    /// the error.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.check_sections()?;
        self.check_joints()?;
        self.check_observation()?;
        self.check_client()?;
        let o = &self.observation;
        check(
            o.target_velocity || !self.target.moving(),
            "observation.target_velocity",
            false,
            "true when the target moves (`target.drift_speed` or `target.spin_rate` > 0: the policy must see its motion)",
        )?;
        Ok(())
    }

    /// Each section's own ranges.
    fn check_sections(&self) -> Result<(), ConfigError> {
        self.physics.check_ranges()?;
        self.task.check_ranges()?;
        self.action.check_ranges()?;
        self.reward.check_ranges()?;
        self.reset.check_ranges()?;
        self.target.check_ranges()?;
        self.observation.check_ranges()?;
        self.robot.check_ranges()?;
        self.sensing.check_ranges()?;
        self.contact.check_ranges()?;
        self.client.check_ranges()?;
        self.grasp.check_ranges()?;
        self.ppo.check_ranges()?;
        self.baseline.check_ranges()?;
        Ok(())
    }

    /// The joints' roles and the per-joint lists' lengths.
    fn check_joints(&self) -> Result<(), ConfigError> {
        let arm = self.task.arm_joints.len();
        check(
            self.reset.home_joints.len() == arm,
            "reset.home_joints",
            &self.reset.home_joints,
            format!("one angle per task.arm_joints entry ({arm})"),
        )?;
        check(
            self.baseline.ik_start.is_empty() || self.baseline.ik_start.len() == arm,
            "baseline.ik_start",
            &self.baseline.ik_start,
            format!("empty or one angle per task.arm_joints entry ({arm})"),
        )?;
        let mut names: Vec<&String> = self
            .task
            .wheel_joints
            .iter()
            .chain(&self.task.arm_joints)
            .collect();
        names.sort();
        if let Some(w) = names.windows(2).find(|w| w[0] == w[1]) {
            check(false, "task.arm_joints", w[0], "each joint in one role, once (it is also named elsewhere in task.wheel_joints / task.arm_joints)")?;
        }
        Ok(())
    }

    /// What the observation needs (the extended kind for its options and a
    /// randomized target, the contact check for its distances) and the
    /// settings that need another.
    fn check_observation(&self) -> Result<(), ConfigError> {
        let o = &self.observation;
        let extras = [
            ("observation.joint_rates", o.joint_rates),
            ("observation.wheel_speeds", o.wheel_speeds),
            ("observation.target_velocity", o.target_velocity),
            ("observation.tool_errors", o.tool_errors),
            ("observation.fine_errors", !o.fine_errors.is_empty()),
            ("observation.contact_distances", o.contact_distances),
        ];
        if let Some(&(key, _)) = extras.iter().find(|e| e.1) {
            check(
                o.kind == ObservationKind::Extended,
                key,
                "set",
                "only with observation.kind = \"extended\"",
            )?;
        }
        check(
            self.task.success_stages.is_empty() || self.ppo.eval_every > 0,
            "task.success_stages",
            &self.task.success_stages,
            "empty unless ppo.eval_every > 0 (the evaluations during training move the stages)",
        )?;
        let s = &self.reset;
        let randomized_target = s.target_position_noise > 0.0 || s.target_orientation_noise > 0.0;
        check(
            o.kind == ObservationKind::Extended || !randomized_target,
            "observation.kind",
            "paper",
            "\"extended\" when the target is randomized (the policy must see it)",
        )?;
        check(
            self.contact.check || !o.contact_distances,
            "observation.contact_distances",
            true,
            "false unless contact.check is true (the distances are the check's)",
        )?;
        check(
            self.contact.check || !self.contact.shield,
            "contact.shield",
            true,
            "false unless contact.check is true (the layer keeps the distances the check measures)",
        )?;
        Ok(())
    }

    /// The client's body and the grasp that joins it.
    fn check_client(&self) -> Result<(), ConfigError> {
        let o = &self.observation;
        let c = &self.client;
        if c.has_body() {
            check(
                c.size.iter().all(|&x| x > 0.0),
                "client.size",
                c.size,
                "all three > 0 (or all 0: no body)",
            )?;
            check(
                self.target.spin_radius == 0.0,
                "target.spin_radius",
                self.target.spin_radius,
                "0 with a client body (the body's size and client.standoff set the fixture's lever)",
            )?;
            check(
                c.panel_span == 0.0 || c.panel_span > c.size[1],
                "client.panel_span",
                c.panel_span,
                format!("0 or more than the bus's client.size[1] = {} m", c.size[1]),
            )?;
        }
        if self.grasp.enabled {
            check(
                c.has_body() && c.mass > 0.0 && c.inertia.iter().all(|&x| x > 0.0),
                "grasp.enabled",
                true,
                "false unless the client has a body with a mass (client.size, client.mass > 0, client.inertia each > 0): the grasp joins it to the tool",
            )?;
            check(
                o.kind == ObservationKind::Extended,
                "grasp.enabled",
                true,
                "only with observation.kind = \"extended\" (the policy sees the grasp's state)",
            )?;
        }
        Ok(())
    }

    /// The physics settings as the simulator takes them.
    pub fn physics_config(&self) -> PhysicsConfig {
        PhysicsConfig {
            dt: self.physics.dt,
            integrator: self.physics.integrator,
            conserve_momentum: self.physics.conserve_momentum,
        }
    }

    /// Whether resets are randomized at all.
    pub fn randomized(&self) -> bool {
        let s = &self.reset;
        s.joint_noise > 0.0
            || s.base_attitude_noise > 0.0
            || s.target_position_noise > 0.0
            || s.target_orientation_noise > 0.0
            || s.base_rate_noise > 0.0
    }

    /// The same config with the paper's fixed start (no randomization at reset).
    pub fn fixed_start(mut self) -> RunConfig {
        let s = &mut self.reset;
        s.joint_noise = 0.0;
        s.base_attitude_noise = 0.0;
        s.target_position_noise = 0.0;
        s.target_orientation_noise = 0.0;
        s.base_rate_noise = 0.0;
        self
    }
}
