//! The step: the command checked and delayed, then `action.repeat` times
//! safety layer → scale → physics → kinematics → errors → reward → done
//! flags.

use super::{Env, EnvError, StepInfo};
use crate::dynamics::{forward_kinematics_like, forward_kinematics_velocity, frame_placement};
use crate::env::contact::Contact;
use crate::env::reward::{reward, Errors};
use crate::env::shield::ShieldGains;
use crate::spatial::quaternion_of;

impl Env {
    /// Kinematics of the current state -> tool pose and the three errors.
    /// A held client's fixture (the target) moves with the tool's body.
    pub(super) fn update_errors(&mut self) {
        let (model, data) = self.sim.model_and_data();
        forward_kinematics_velocity(
            model,
            data,
            self.state.q.as_slice(),
            self.state.v.as_slice(),
        );
        self.tool_pose = frame_placement(model, data, self.roles.tool);
        let base_rot = quaternion_of(&data.o_m_i[0].rot);
        let body_pose = self.grasp_body().map(|b| self.sim.data().o_m_i[b]);
        if let Some(fixture) = body_pose.and_then(|p| self.held_fixture(&p)) {
            self.target_position = fixture.trans;
            self.target_rotation = quaternion_of(&fixture.rot);
        }
        let tool_rot = quaternion_of(&self.tool_pose.rot);
        self.errors = Errors {
            position: (self.target_position - self.tool_pose.trans).norm(),
            orientation: (self.target_rotation * tool_rot.inverse()).angle(),
            base: base_rot.angle(),
            base_rate: self.state.v.fixed_rows::<3>(3).norm(),
        };
    }

    /// Applies `action` ([`Env::action_dim`] entries in [-1, 1]; clipped; NaN/inf rejected before
    /// anything moves) for `action.repeat` physics steps, each with the safety
    /// layer where `action.base_shield` is set; the episode ends at the first
    /// physics step that succeeds, passes the base limit or reaches the cap.
    pub fn step(&mut self, action: &[f32]) -> Result<StepInfo, EnvError> {
        if action.len() != self.action.len() {
            return Err(EnvError::ActionLength {
                got: action.len(),
                expected: self.action.len(),
            });
        }
        if let Some((index, &value)) = action.iter().enumerate().find(|(_, a)| !a.is_finite()) {
            return Err(EnvError::NonFiniteAction { index, value });
        }
        for (c, &a) in self.command.iter_mut().zip(action) {
            *c = f64::from(a).clamp(-1.0, 1.0);
        }
        if self.delay > 0 {
            // The motors get the oldest command in flight; this one joins the queue.
            let n = self.command.len();
            let queue = &mut self.in_flight[..self.delay as usize * n];
            queue.rotate_left(n);
            let newest = queue.len() - n;
            queue[newest..].swap_with_slice(&mut self.command);
        }
        let mut info = StepInfo {
            reward: 0.0,
            terminated: false,
            success: false,
            truncated: false,
            errors: self.errors,
            shield: 0.0,
            worst_base: 0.0,
            contact: Contact::NONE,
        };
        self.grasp_command();
        for _ in 0..self.config.action.repeat {
            self.physics_step(&mut info)?;
            if info.terminated || info.truncated {
                break;
            }
        }
        self.draw_noise();
        Ok(info)
    }

    /// One physics step of [`Env::step`] with the clipped command, its
    /// outcome added to `info`.
    fn physics_step(&mut self, info: &mut StepInfo) -> Result<(), EnvError> {
        self.action.copy_from_slice(&self.command);
        let change = self.apply_shield();
        info.shield += change;
        if change > 0.0 {
            info.reward -= self.config.reward.shield_weight * change;
        }
        for (k, &j) in self.roles.joints.iter().enumerate() {
            self.targets[j] = self.action[k] * self.action_scale[k];
        }
        let applied = self.sim.step(&mut self.state, &self.targets)?;
        self.torques.copy_from_slice(applied);
        self.steps += 1;
        match &self.motion {
            Some(m) if !self.grasped() => {
                (self.target_position, self.target_rotation) = m.pose_at(self.time());
            }
            _ => {}
        }
        self.update_errors();
        // A penetration that ends the episode is no success.
        let mut ends_in_contact = false;
        let client = match self.contact {
            Some(_) => self.client_frame(),
            None => crate::spatial::Se3::identity(),
        };
        if let Some(c) = self.contact.as_mut() {
            let now = c.check(self.sim.data(), &client);
            self.contact_now = now;
            if now.touching() {
                info.reward -= c.penalty;
                ends_in_contact = c.ends;
            }
            info.contact.merge(&now);
        }
        let (grasp_reward, grasp_lost) = self.grasp_step()?;
        info.reward += grasp_reward;
        let t = &self.config.task;
        let e = &self.errors;
        let [sp, so, sb] = self.success;
        let within = e.position < sp && e.orientation < so && e.base < sb;
        self.held = if within { self.held + 1 } else { 0 };
        // With `[grasp]`, success is the held stack at rest and pointed.
        let done = match self.grasp_status() {
            Some(g) => g.rest >= self.rest_steps(),
            None => self.held >= self.hold_steps,
        };
        let success = done && !ends_in_contact && !grasp_lost;
        let violated = !success && e.base > t.base_limit;
        info.reward += reward(
            &self.config.reward,
            e,
            &self.action,
            &self.prev_action,
            success,
        );
        // A failed capture costs what passing the base limit does: ending
        // the episode must not be cheaper than carrying on.
        if violated || grasp_lost {
            info.reward -= self.config.reward.base_limit_penalty;
        }
        self.prev_action.copy_from_slice(&self.action);
        info.success = success;
        info.terminated = success || violated || ends_in_contact || grasp_lost;
        info.truncated = !info.terminated && self.steps >= t.max_steps;
        info.errors = self.errors;
        info.worst_base = info.worst_base.max(e.base);
        Ok(())
    }

    /// The safety layer on `self.action`: the base-attitude barrier
    /// (`action.base_shield`) and the distance barriers (`contact.shield`),
    /// together; the size of its change (0 when off or when the command
    /// passed).
    fn apply_shield(&mut self) -> f64 {
        let a = &self.config.action;
        let keep = self.contact.as_ref().is_some_and(|c| c.keep.is_some());
        if !a.base_shield.is_finite() && !keep {
            return 0.0;
        }
        let gains = a.base_shield.is_finite().then_some(ShieldGains {
            bound: a.base_shield,
            gain: a.shield_gain,
            arm_weight: a.shield_arm_weight,
        });
        let dt = self.config.physics.dt;
        // The client's frame and twist, for the distance barriers only.
        let client = keep.then(|| (self.client_frame(), self.target_velocity()));
        let (model, data) = match self.nominal.as_mut() {
            Some(n) => {
                // The controller's model at the same state: the simulator's
                // placements (kept current after every step) with its own inertias.
                forward_kinematics_like(&n.model, &mut n.data, self.sim.data());
                (&n.model, &mut n.data)
            }
            None => self.sim.model_and_data(),
        };
        let joints = &self.roles.joints;
        if !self
            .shield
            .prepare(model, data, &self.state, joints, &self.action_scale, dt)
        {
            return 0.0;
        }
        if let (Some(c), Some((frame, (velocity, spin)))) = (self.contact.as_mut(), client) {
            let twist = (&self.target_position, &velocity, &spin);
            c.keep_distances(model, data, &frame, twist, joints, &mut self.shield);
        }
        self.shield.apply(
            &self.state,
            &self.action_scale,
            self.roles.wheels,
            gains.as_ref(),
            &mut self.action,
        )
    }
}
