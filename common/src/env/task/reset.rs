//! The reset: each episode's robot draw (`[robot]`), start (`[reset]`),
//! target and its motion (`[target]`, checked for reach), command delay, the
//! client's mass (`grasp.mass_spread`) and first observation noise, all from
//! the environment's own random stream.

use super::observe::canonical;
use super::{Env, EnvError};
use crate::config::RobotDraw;
use crate::env::contact::Pairs;
use crate::env::ik::{reached, REACH_CHECK};
use crate::env::target::{random_direction, TargetMotion};
use crate::model::BodyScale;
use crate::spatial::Se3;
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

/// The tool orientation at the target: approach axis (tool x) along world +z,
/// tool y along world +x rotated by `roll` about the approach axis.
pub fn target_rotation(roll: f64) -> UnitQuaternion<f64> {
    let base = Matrix3::<f64>::from_columns(&[Vector3::z(), Vector3::x(), Vector3::y()]);
    UnitQuaternion::from_matrix(
        &(base * *Rotation3::from_axis_angle(&Vector3::x_axis(), roll).matrix()),
    )
}

/// A uniformly random axis times an angle uniform in [0, max].
fn random_rotation(rng: &mut impl Rng, max: f64) -> UnitQuaternion<f64> {
    if max == 0.0 {
        return UnitQuaternion::identity();
    }
    let axis = random_direction(rng);
    UnitQuaternion::from_scaled_axis(axis * rng.random_range(0.0..=max))
}

/// The base's start height [m, world z of its CoM]: the paper's start, the
/// base CoM at (0, 0, 0.35) m.
pub const BASE_HEIGHT: f64 = 0.35;

/// Targets a reset draws before the nominal one stands in
/// (`reset.reachable_targets`).
const REACH_DRAWS: usize = 100;

/// Starts a reset draws, with `contact.check`, before it keeps one that
/// touches.
const START_DRAWS: usize = 100;

/// Times along the episode at which a moving fixture's reach is checked
/// (evenly from 0 to the cap, both included).
const REACH_SAMPLES: usize = 5;

impl Env {
    /// Puts the random stream at the start of `(seed, stream)`: the next
    /// [`Env::reset`] draws the first episode of `Env::new(config, seed, stream)`.
    pub fn reseed(&mut self, seed: u64, stream: u64) {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        self.rng.set_stream(stream);
    }

    /// The first episode of a new environment: an error where a moving
    /// target finds no fixture within reach.
    pub(super) fn first_reset(&mut self) -> Result<(), EnvError> {
        let found = self.reset_drawing();
        if !found && self.client_redraws as usize == REACH_DRAWS {
            return Err(EnvError::Unreachable {
                key: "client.size",
                message: format!(
                    "in {REACH_DRAWS} draws the client always touched the robot at the start or swept \
                     into its bus during the episode: make the client smaller (client.size, \
                     client.panel_span), move the target away (task.target_position) or raise \
                     client.standoff"
                ),
            });
        }
        if !found && self.config.target.moving() {
            let c = &self.config;
            // The fixture's lever about the spin axis: the client body's
            // size where it has one, else target.spin_radius.
            let key = if self.client.is_some() {
                "client.size"
            } else {
                "target.spin_radius"
            };
            let horizon = if c.grasp.enabled {
                format!(
                    "the approach (grasp.approach_time = {} s)",
                    c.grasp.approach_time
                )
            } else {
                format!("the whole episode (task.max_steps = {})", c.task.max_steps)
            };
            return Err(EnvError::Unreachable {
                key,
                message: format!(
                    "no fixture drawn in {REACH_DRAWS} tries stays within the arm's reach for \
                     {horizon}: lower {key}, target.drift_speed or target.spin_rate, or shorten \
                     that time"
                ),
            });
        }
        Ok(())
    }

    /// Draws the episode's robot (`[robot]`): one factor set per body, the
    /// simulator's model rescaled from the nominal one. Draw order: base mass,
    /// base inertia, each wheel's inertia, each arm body's mass, each motor's
    /// effort (wheels, then arm); a key at 0 draws nothing.
    fn draw_robot(&mut self) {
        let Some(nominal) = self.nominal.as_mut() else {
            return;
        };
        let r = &self.config.robot;
        let rng = &mut self.rng;
        let mut factor = |x: f64| -> f64 {
            match r.draw {
                _ if x == 0.0 => 1.0,
                RobotDraw::Uniform => 1.0 + rng.random_range(-x..=x),
                RobotDraw::High => 1.0 + x,
                RobotDraw::Low => 1.0 - x,
            }
        };
        let scales = &mut nominal.scales;
        scales.fill(BodyScale::ONE);
        scales[0].mass = factor(r.base_mass);
        scales[0].inertia = factor(r.base_inertia);
        let (wheels, arm) = self.roles.joints.split_at(self.roles.wheels);
        for &j in wheels {
            scales[j + 1].inertia = factor(r.wheel_inertia);
        }
        for &j in arm {
            let s = factor(r.link_mass);
            scales[j + 1].mass = s;
            scales[j + 1].inertia = s;
        }
        for &j in wheels.iter().chain(arm) {
            scales[j + 1].effort = factor(r.effort);
        }
        self.sim.scale_model(&nominal.model, scales);
    }

    /// Starts a new episode: the paper's start, plus the config's randomization.
    pub fn reset(&mut self) {
        self.reset_drawing();
    }

    /// [`Env::reset`]; false when no drawn target passed the reach check
    /// (the nominal target, at rest, stands in).
    pub(super) fn reset_drawing(&mut self) -> bool {
        self.release();
        self.draw_robot();
        self.draw_clear_start();
        let c = &self.config;
        let model = self.nominal.as_ref().map_or(self.sim.model(), |n| &n.model);
        let s = &self.state;
        let tool = self.roles.tool;
        // A client body is checked against the robot (with contact.check).
        let client_checked = self.client.is_some() && self.contact.is_some();
        let draws = if self.ik.is_some() || client_checked {
            REACH_DRAWS
        } else {
            1
        };
        let nominal = (
            Vector3::from(c.task.target_position),
            target_rotation(c.task.target_roll),
        );
        // A moving fixture is checked along the episode: at REACH_SAMPLES
        // times evenly from 0 to the cap, each solve from the one before.
        let moving = c.target.moving();
        let mut horizon = f64::from(c.task.max_steps) * c.physics.dt;
        if c.grasp.enabled {
            // Once held, the fixture no longer moves on its own.
            horizon = horizon.min(c.grasp.approach_time);
        }
        let samples = if moving { REACH_SAMPLES } else { 1 };
        // The nominal target, at rest, stands when no draw is reachable.
        let (mut position, mut rotation) = nominal;
        let mut motion = None;
        let mut found = false;
        for _ in 0..draws {
            let mut p = nominal.0;
            if c.reset.target_position_noise > 0.0 {
                let n = c.reset.target_position_noise;
                for k in 0..3 {
                    p[k] += self.rng.random_range(-n..=n);
                }
            }
            let r = random_rotation(&mut self.rng, c.reset.target_orientation_noise) * nominal.1;
            let lever = self.client.as_ref().map(|b| b.lever);
            let m = moving.then(|| TargetMotion::draw(&c.target, p, r, lever, &mut self.rng));
            let reachable = match self.ik.as_mut() {
                None => true,
                Some(ik) => (0..samples).all(|k| {
                    let t = horizon * k as f64 / (samples.max(2) - 1) as f64;
                    let (tp, tr) = m.map_or((p, r), |m| m.pose_at(t));
                    let target = Se3::from_quaternion(&tr, tp);
                    let start = if k == 0 { &s.q } else { &self.ik_warm };
                    let free = c.reset.free_floating_reach;
                    let e = ik.solve_with(model, start, tool, &target, &REACH_CHECK, free);
                    self.ik_warm.copy_from(ik.q());
                    reached(e.position, e.orientation)
                }),
            };
            // The client clear of the whole robot at the start, and of its
            // bus and wheels (which the arm cannot move away) along the
            // episode, the base where it starts.
            let clear = !reachable
                || match (self.client.as_ref(), self.contact.as_mut()) {
                    (Some(body), Some(check)) => (0..samples).all(|k| {
                        let t = horizon * k as f64 / (samples.max(2) - 1) as f64;
                        let (tp, tr) = m.map_or((p, r), |m| m.pose_at(t));
                        let which = if k == 0 {
                            Pairs::All
                        } else {
                            Pairs::ClientBase
                        };
                        !check.touching(model, s.q.as_slice(), &body.frame(&tp, &tr), which)
                    }),
                    _ => true,
                };
            if !clear {
                self.client_redraws += 1;
            }
            if reachable && clear {
                (position, rotation, motion, found) = (p, r, m, true);
                break;
            }
        }
        self.begin_episode(position, rotation, motion);
        found
    }

    /// The episode's start with its target drawn: the target, the action
    /// delay, the client, the errors, the contact distances and the first
    /// noise.
    fn begin_episode(
        &mut self,
        position: Vector3<f64>,
        rotation: UnitQuaternion<f64>,
        motion: Option<TargetMotion>,
    ) {
        self.target_position = position;
        self.target_rotation = rotation;
        self.motion = motion;
        self.held = 0;
        let max_delay = self.config.sensing.action_delay;
        if max_delay > 0 {
            self.delay = self.rng.random_range(0..=max_delay);
        }
        self.in_flight.fill(0.0);
        self.draw_client();
        self.prev_action.fill(0.0);
        self.steps = 0;
        self.update_errors();
        self.refresh_contact();
        self.draw_noise();
    }

    /// [`Env::draw_start`] until the start touches nothing (with
    /// `contact.check`; at most [`START_DRAWS`] draws, the last one kept).
    fn draw_clear_start(&mut self) {
        self.draw_start();
        if self.contact.is_none() {
            return;
        }
        // The robot alone: the client is placed with the target, after.
        let client = Se3::identity();
        for _ in 1..START_DRAWS {
            let model = self.sim.model();
            let check = self.contact.as_mut().expect("checked above");
            if !check.touching(model, self.state.q.as_slice(), &client, Pairs::Robot) {
                return;
            }
            self.start_redraws += 1;
            self.draw_start();
        }
    }

    /// The episode's start state (`[reset]`): the paper's start (base CoM at
    /// [`BASE_HEIGHT`], the home joint angles), plus the drawn base attitude,
    /// joint angles and base rate. In place: a reset inside the batch step
    /// allocates nothing.
    fn draw_start(&mut self) {
        let c = &self.config;
        let model = self.nominal.as_ref().map_or(self.sim.model(), |n| &n.model);
        let s = &mut self.state;
        s.q.copy_from(&self.neutral_q);
        s.v.fill(0.0);
        s.q[2] = BASE_HEIGHT;
        let base = random_rotation(&mut self.rng, c.reset.base_attitude_noise);
        s.q.rows_mut(3, 4).copy_from_slice(&canonical(&base));
        for (k, &angle) in c.reset.home_joints.iter().enumerate() {
            let noise = if c.reset.joint_noise > 0.0 {
                self.rng
                    .random_range(-c.reset.joint_noise..=c.reset.joint_noise)
            } else {
                0.0
            };
            s.q[model.bodies[self.roles.arm()[k] + 1].idx_q] = angle + noise;
        }
        if c.reset.base_rate_noise > 0.0 {
            let rate = random_rotation(&mut self.rng, c.reset.base_rate_noise).scaled_axis();
            s.v.fixed_rows_mut::<3>(3).copy_from(&rate);
        }
    }

    /// Draws the next observation's noise (standard normals; nothing when
    /// sensing is perfect).
    pub(super) fn draw_noise(&mut self) {
        for z in self.noise.iter_mut() {
            *z = self.rng.sample(StandardNormal);
        }
    }
}
