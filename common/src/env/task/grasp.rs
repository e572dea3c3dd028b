//! The grasp (`[grasp]`): the gripper closing when the tool reaches the
//! fixture, the client joined to the tool's body by a perfectly plastic
//! impulse ([`Joining`](crate::dynamics::Joining)), and the stack after it,
//! at rest and pointed or lost. The simulated robot carries the episode's
//! drawn client; the controller's robot (the safety layer's, the
//! baseline's) the nominal one. Both are put back at the next reset.

use super::{Env, EnvError};
use crate::dynamics::FreeBody;
use crate::env::capture::{
    client_inertia, pose_of, se3_of, GraspFailure, GraspStatus, Held, AT_LIMIT,
};
use crate::spatial::Se3;
use nalgebra::Vector3;
use rand::Rng;

impl Env {
    /// The grasp's state (`[grasp]`; `None` without one).
    pub fn grasp_status(&self) -> Option<GraspStatus> {
        self.grasp.as_ref().map(|g| g.status)
    }

    /// Whether the client is held.
    pub fn grasped(&self) -> bool {
        self.grasp.as_ref().is_some_and(|g| g.held.is_some())
    }

    /// The fixture's pose in the world while the client is held (the
    /// tool body's placement in `data` times the held offset).
    pub(super) fn held_fixture(&self, body_pose: &Se3) -> Option<Se3> {
        let held = self.grasp.as_ref()?.held.as_ref()?;
        Some(body_pose.compose(&se3_of(&held.fixture)))
    }

    /// The tool frame's body, where the client is held.
    pub(super) fn grasp_body(&self) -> Option<usize> {
        self.grasp.as_ref().map(|g| g.body)
    }

    /// Puts the robots' tool body back as it was before a grasp, and opens
    /// the gripper (every reset, before the robot is drawn).
    pub(super) fn release(&mut self) {
        let Some(g) = self.grasp.as_mut() else {
            return;
        };
        if let Some((sim, nominal)) = g.saved.take() {
            self.sim.restore_body(g.body, &sim);
            if let (Some(n), Some(saved)) = (self.nominal.as_mut(), nominal) {
                n.model.restore_body(g.body, &saved);
                n.data.invalidate_kinematics();
            }
        }
        g.held = None;
        g.commanded = false;
        g.status = GraspStatus::OPEN;
        if let Some(c) = self.contact.as_mut() {
            c.hold_client(false);
        }
    }

    /// Draws the episode's client (`grasp.mass_scale` times a factor of
    /// `grasp.mass_spread` on the mass, then on each moment; nothing drawn
    /// at a spread of 0).
    pub(super) fn draw_client(&mut self) {
        let (spread, scale) = (self.config.grasp.mass_spread, self.config.grasp.mass_scale);
        let Some(g) = self.grasp.as_mut() else {
            return;
        };
        g.factors = [scale; 4];
        if spread > 0.0 {
            for f in &mut g.factors {
                *f = scale * (1.0 + self.rng.random_range(-spread..=spread));
            }
        }
    }

    /// Closes the gripper now, wherever the tool is (for tests and tools;
    /// a step closes it only inside `[grasp]`'s envelope): the client
    /// joined to the tool's body as [`Env::step`] joins it. Returns the
    /// client as it was joined (its momentum before the grasp).
    pub fn close_grasp(&mut self) -> Result<Option<FreeBody>, EnvError> {
        let Some(g) = self.grasp.as_ref() else {
            return Ok(None);
        };
        if g.held.is_some() {
            return Ok(None);
        }
        let held = self.held_now(g.body);
        self.join(held, true)
    }

    /// How the client would be held if the gripper closed now.
    fn held_now(&self, body: usize) -> Held {
        let pose = self.sim.data().o_m_i[body];
        let fixture = Se3::from_quaternion(&self.target_rotation, self.target_position);
        Held {
            at: self.steps,
            client: pose_of(&pose.inv_compose(&self.client_frame())),
            fixture: pose_of(&pose.inv_compose(&fixture)),
        }
    }

    /// Joins the client to the tool's body now, held as `held` says: the
    /// robots carry it (the simulated one the drawn client, the
    /// controller's the nominal one) and, where `impulse`, the velocities
    /// jump to those after a perfectly plastic joining of the client as
    /// `[target]` moves it (returned). Allocates nothing.
    pub(super) fn join(&mut self, held: Held, impulse: bool) -> Result<Option<FreeBody>, EnvError> {
        let time = self.time();
        let cfg = &self.config.client;
        let Some(g) = self.grasp.as_mut() else {
            return Ok(None);
        };
        let body = g.body;
        let client = client_inertia(cfg, &g.factors);
        let in_body = se3_of(&held.client);
        let free = impulse.then(|| {
            let frame = self.sim.data().o_m_i[body].compose(&in_body);
            let (fixture_velocity, spin) = self
                .motion
                .map_or((Vector3::zeros(), Vector3::zeros()), |m| {
                    m.velocity_at(time)
                });
            // The client's frame origin moves with the fixture's point
            // velocity plus the spin about it.
            FreeBody {
                inertia: client,
                placement: frame,
                velocity: fixture_velocity + spin.cross(&(frame.trans - self.target_position)),
                spin,
            }
        });
        if let Some(free) = &free {
            let (model, data) = self.sim.model_and_data();
            let (q, v) = (self.state.q.as_slice(), self.state.v.as_slice());
            g.joining.momentum(model, data, q, v, body, free);
        }
        let sim_saved = self.sim.model().body_inertia(body);
        self.sim.carry(body, &in_body.act_inertia(&client));
        let nominal_saved = self.nominal.as_mut().map(|n| {
            let saved = n.model.body_inertia(body);
            let nominal = client_inertia(cfg, &[1.0; 4]);
            n.model.carry(body, &in_body.act_inertia(&nominal));
            n.data.invalidate_kinematics();
            saved
        });
        g.saved = Some((sim_saved, nominal_saved));
        g.held = Some(held);
        g.status.held_since = Some(held.at);
        if free.is_some() {
            let (model, data) = self.sim.model_and_data();
            let (q, v) = (self.state.q.as_slice(), self.state.v.as_mut_slice());
            g.joining
                .solve(model, data, q, v)
                .map_err(|_| EnvError::Unreachable {
                    key: "client.mass",
                    message: "the robot holding the client has no positive definite mass matrix"
                        .into(),
                })?;
        }
        if let Some(c) = self.contact.as_mut() {
            c.hold_client(true);
        }
        self.update_errors();
        Ok(free)
    }

    /// The grasp's part of a physics step, after the kinematics and errors:
    /// the gripper closing at the fixture (a grasp, or a failure with its
    /// reason), or the held stack's rates and limits. Returns the step's
    /// reward from `[grasp]` and whether the episode ends in failure.
    pub(super) fn grasp_step(&mut self) -> Result<(f64, bool), EnvError> {
        let Some(g) = self.grasp.as_ref() else {
            return Ok((0.0, false));
        };
        let cfg = self.config.grasp.clone();
        if g.held.is_none() {
            if self.errors.position >= cfg.position {
                return Ok((0.0, false));
            }
            let body = g.body;
            let data = self.sim.data();
            let twist = data.v[body];
            let tool = self.tool_pose.trans;
            let tool_velocity = twist.lin + twist.ang.cross(&tool);
            let (fixture_velocity, spin) = self
                .motion
                .map_or((Vector3::zeros(), Vector3::zeros()), |m| {
                    m.velocity_at(self.time())
                });
            let failure = if self.errors.orientation > cfg.orientation {
                Some(GraspFailure::Misaligned)
            } else if (tool_velocity - fixture_velocity).norm() > cfg.speed {
                Some(GraspFailure::TooFast)
            } else if (twist.ang - spin).norm() > cfg.spin {
                Some(GraspFailure::Spinning)
            } else {
                None
            };
            if let Some(f) = failure {
                self.grasp.as_mut().expect("checked above").status.failure = Some(f);
                return Ok((0.0, true));
            }
            let held = self.held_now(body);
            self.join(held, true)?;
            return Ok((cfg.bonus, false));
        }
        let (rate, effort, wheel_margin) =
            (self.stack_rate(), self.arm_effort(), self.wheel_margin());
        let pointed = self.errors.base < self.success[2];
        let rest_rate = cfg.rest_rate.to_radians();
        let reward = -cfg.rate_weight * rate;
        let g = self.grasp.as_mut().expect("checked above");
        g.status.rate = rate;
        // The effort limit counts from the first command after the grasp.
        let effort = if g.commanded { effort } else { 0.0 };
        g.status.effort = effort;
        g.status.wheel_margin = wheel_margin;
        g.status.rest = if rate < rest_rate && pointed {
            g.status.rest + 1
        } else {
            0
        };
        let failure = if wheel_margin <= AT_LIMIT {
            Some(GraspFailure::WheelLimit)
        } else if effort >= 1.0 - 1e-9 {
            Some(GraspFailure::EffortLimit)
        } else {
            None
        };
        g.status.failure = failure;
        Ok((reward, failure.is_some()))
    }

    /// A command begins: with the client held, the effort limit counts
    /// from now.
    pub(super) fn grasp_command(&mut self) {
        if let Some(g) = self.grasp.as_mut() {
            g.commanded |= g.held.is_some();
        }
    }

    /// Physics steps at rest that make a success (`grasp.rest_time`,
    /// rounded up; at least 1).
    pub fn rest_steps(&self) -> u32 {
        super::setup::physics_steps(self.config.grasp.rest_time, self.config.physics.dt)
    }

    /// Each wheel's angular momentum about its axis now, `I_w ω_w` [N m s]
    /// (`task.wheel_joints` order): what the wheels have taken in.
    pub fn wheel_momenta(&self) -> impl Iterator<Item = f64> + '_ {
        let model = self.sim.model();
        self.roles.joints[..self.roles.wheels]
            .iter()
            .map(move |&j| {
                let b = &model.bodies[j + 1];
                let axial = match b.kind {
                    crate::model::JointKind::Revolute { axis } => {
                        axis.dot(&(b.inertia.rot_inertia * axis))
                    }
                    _ => 0.0,
                };
                axial * self.state.v[b.idx_v]
            })
    }

    /// The fastest body's angular rate now, the wheels excepted [rad/s,
    /// world] (after the step's kinematics).
    pub fn stack_rate(&self) -> f64 {
        let data = self.sim.data();
        let wheels = &self.roles.joints[..self.roles.wheels];
        (0..self.sim.model().bodies.len())
            .filter(|&b| b == 0 || !wheels.contains(&(b - 1)))
            .map(|b| data.v[b].ang.norm())
            .fold(0.0, f64::max)
    }

    /// The largest arm joint torque of the last physics step over its
    /// effort limit (1: at the limit).
    fn arm_effort(&self) -> f64 {
        let model = self.sim.model();
        self.roles.joints[self.roles.wheels..]
            .iter()
            .map(|&j| self.torques[j].abs() / model.bodies[j + 1].limits.effort)
            .fold(0.0, f64::max)
    }

    /// The wheels' smallest speed margin now, `1 - |speed| / fastest` (1
    /// without wheels), `fastest` the speed limit or the rate target at
    /// action ±1, whichever is lower: a wheel driven that fast takes in no
    /// more momentum.
    pub(super) fn wheel_margin(&self) -> f64 {
        let model = self.sim.model();
        self.roles.joints[..self.roles.wheels]
            .iter()
            .zip(&self.action_scale)
            .map(|(&j, &command)| {
                let b = &model.bodies[j + 1];
                1.0 - self.state.v[b.idx_v].abs() / b.limits.velocity.min(command)
            })
            .fold(1.0, f64::min)
    }
}
