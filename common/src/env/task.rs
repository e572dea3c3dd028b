//! One RFSR environment (docs/DESIGN.md §4): the paper's task on our simulator.
//!
//! Owns [`Env`]: reset (paper start or randomized), the action in [-1, 1]
//! (one entry per wheel, then per arm joint: [`Roles`]) scaled to wheel and
//! joint rate targets, the physics step, the three errors,
//! the observation and the reward, with *terminated* (success, or the base past
//! `task.base_limit`) and *truncated* (step cap) kept apart. A step reads: check
//! action, then `action.repeat` times: safety layer (`action.base_shield`,
//! opt-in) → scale → physics → kinematics → errors → reward → done flags.

use super::ik::{reached, IkSolver, UPRIGHT};
use super::paper_obs_dim;
use super::reward::{reward, Errors};
use super::roles::{RoleError, Roles};
use super::shield::{Shield, ShieldGains};
use super::target::{random_direction, TargetMotion};
use crate::config::{ObservationKind, RobotDraw, RunConfig};
use crate::dynamics::Data;
use crate::dynamics::{forward_kinematics_like, forward_kinematics_velocity, frame_placement};
use crate::model::BodyScale;
use crate::physics::{PhysicsError, Simulator, State};
use crate::spatial::{quaternion_of, Se3};
use crate::{Model, ModelError};
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

/// Everything of an [`Env`] that carries from one step to the next, so that a
/// restored environment continues bit for bit (worker restarts, `--resume`).
/// Derived data (tool pose, errors) is recomputed from it.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EnvSnapshot {
    /// Configuration (see [`State::q`]).
    pub q: Vec<f64>,
    /// Velocity (see [`State::v`]).
    pub v: Vec<f64>,
    /// Target position [m, world].
    pub target_position: [f64; 3],
    /// Target orientation, quaternion (x, y, z, w), world.
    pub target_rotation: [f64; 4],
    /// Previous clipped action.
    pub prev_action: Vec<f64>,
    /// Steps taken in the episode.
    pub steps: u32,
    /// The environment's random stream, at its position.
    pub rng: ChaCha8Rng,
    /// The episode's robot draw (`[robot]`): factors per body; absent when
    /// the robot is not randomized.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub robot: Option<Vec<BodyScale>>,
    /// The episode's target motion (`[target]`); absent when it stands still.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub motion: Option<TargetMotion>,
    /// Physics steps the tool has been within the thresholds (`task.hold_time`).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub held: u32,
    /// The observation noise drawn for the current step (standard normals,
    /// `[sensing]`); empty when sensing is perfect.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub noise: Vec<f64>,
    /// The episode's command delay and the commands in flight, oldest first
    /// (`sensing.action_delay`); absent when there is none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub delay: Option<(u32, Vec<f64>)>,
}

fn is_zero(x: &u32) -> bool {
    *x == 0
}

/// Why the environment could not be built or stepped.
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    /// The robot could not be loaded.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// A role in the config (`task.wheel_joints`, `task.arm_joints`,
    /// `task.tool_frame`) that the robot cannot take.
    #[error(transparent)]
    Role(#[from] RoleError),
    /// An action entry is NaN or infinite (never stepped).
    #[error("unable to step since action[{index}] = {value} is not finite")]
    NonFiniteAction {
        /// Its index.
        index: usize,
        /// Its value.
        value: f32,
    },
    /// The action has the wrong length.
    #[error("unable to step since the action has {got} entries, expected {expected}")]
    ActionLength {
        /// Its length.
        got: usize,
        /// What the robot takes.
        expected: usize,
    },
    /// The physics step failed.
    #[error(transparent)]
    Physics(#[from] PhysicsError),
    /// No target the config draws stays within the robot's reach.
    #[error("config key `{key}`: {message}")]
    Unreachable {
        /// The key to change.
        key: &'static str,
        /// What was tried.
        message: String,
    },
    /// A snapshot does not fit this robot.
    #[error("snapshot has nq = {nq}, nv = {nv}, which does not fit this robot")]
    Snapshot {
        /// Its configuration length.
        nq: usize,
        /// Its velocity length.
        nv: usize,
    },
    /// A batch snapshot has the wrong number of environments.
    #[error("snapshot holds {got} environments, expected {expected}")]
    SnapshotEnvs {
        /// In the snapshot.
        got: usize,
        /// Here.
        expected: usize,
    },
}

/// What a step reports besides the observation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepInfo {
    /// Reward of this step.
    pub reward: f64,
    /// The episode ended: success, or the base past `task.base_limit`.
    pub terminated: bool,
    /// Success: the episode ended in a goal state.
    pub success: bool,
    /// The step cap was reached without success.
    pub truncated: bool,
    /// Errors after the step.
    pub errors: Errors,
    /// How much the safety layer (`action.base_shield`) changed the action
    /// (L1, normalized units, summed over the step's `action.repeat` physics
    /// steps; 0 when it passed or is off).
    pub shield: f64,
    /// The largest base attitude error [rad] after any of the step's physics
    /// steps (`errors.base` is the last one's; equal when `action.repeat` = 1).
    pub worst_base: f64,
}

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

/// Quaternion as (x, y, z, w) with w >= 0 (one of the two signs, fixed).
fn canonical(q: &UnitQuaternion<f64>) -> [f64; 4] {
    let c = q.coords;
    let s = if c.w < 0.0 { -1.0 } else { 1.0 };
    [c.x * s, c.y * s, c.z * s, c.w * s]
}

/// The controller's own robot where the simulated one is drawn around it
/// (`[robot]`): the URDF's model and scratch for its dynamics.
#[derive(Debug)]
struct Nominal {
    model: Model,
    data: Data,
    /// The episode's factors, one per body (the simulated robot is the
    /// nominal one scaled by them).
    scales: Vec<BodyScale>,
}

/// One environment.
#[derive(Debug)]
pub struct Env {
    config: RunConfig,
    sim: Simulator,
    state: State,
    /// Which joints are wheels and arm, which frame is the tool.
    roles: Roles,
    /// Rate target [rad/s] of action 1 for each action entry.
    action_scale: Vec<f64>,
    /// Rate target [rad/s] of every joint, model order (0 where no role).
    targets: Vec<f64>,
    /// Torques [N m] the last physics step applied, every joint, model order.
    torques: Vec<f64>,
    target_position: Vector3<f64>,
    target_rotation: UnitQuaternion<f64>,
    prev_action: Vec<f64>,
    action: Vec<f64>,
    /// The step's clipped command, before the safety layer.
    command: Vec<f64>,
    /// The safety layer's buffers (`action.base_shield`).
    shield: Shield,
    steps: u32,
    errors: Errors,
    tool_pose: Se3,
    rng: ChaCha8Rng,
    /// Checks drawn targets (`reset.reachable_targets`).
    ik: Option<Box<IkSolver>>,
    /// The model's neutral configuration (the reset starts from it).
    neutral_q: nalgebra::DVector<f64>,
    /// Success thresholds: position [m], tool orientation [rad], base
    /// attitude [rad] (the config's, or a curriculum stage's: [`Env::set_stage`]).
    success: [f64; 3],
    /// The URDF's robot, where the simulated one is drawn (`[robot]`).
    nominal: Option<Box<Nominal>>,
    /// The episode's target motion (`[target]`; `None`: it stands).
    motion: Option<TargetMotion>,
    /// Physics steps in a row the tool has been within the thresholds.
    held: u32,
    /// Physics steps within the thresholds that make a success
    /// (`task.hold_time`; at least 1).
    hold_steps: u32,
    /// The reach check's warm start (a moving target's later poses).
    ik_warm: nalgebra::DVector<f64>,
    /// The current step's observation noise, standard normals in
    /// [`Env::observe`]'s order of use (empty: perfect sensing).
    noise: Vec<f64>,
    /// The episode's command delay [commands] (`sensing.action_delay`).
    delay: u32,
    /// Commands in flight, oldest first: `delay` of them, each one entry
    /// per action (room for the largest delay).
    in_flight: Vec<f64>,
}

impl Env {
    /// An environment for `config` with its own random stream `(seed, stream)`,
    /// reset to its first episode.
    pub fn new(config: &RunConfig, seed: u64, stream: u64) -> Result<Env, EnvError> {
        let model = Model::from_urdf_file(&config.physics.urdf)?;
        Env::with_model(config, model, seed, stream)
    }

    /// As [`Env::new`] with an already loaded model.
    pub fn with_model(
        config: &RunConfig,
        model: Model,
        seed: u64,
        stream: u64,
    ) -> Result<Env, EnvError> {
        let roles = Roles::resolve(&config.task, &model, &config.physics.urdf)?;
        let n = roles.action_dim();
        let action_scale = (0..n)
            .map(|k| {
                if k < roles.wheels {
                    config.action.wheel_speed
                } else {
                    config.action.joint_speed
                }
            })
            .collect();
        let state = State::neutral(&model);
        let neutral_q = state.q.clone();
        let ik = config
            .reset
            .reachable_targets
            .then(|| Box::new(IkSolver::new(&model, roles.arm())));
        let joints = model.n_joints();
        let nq = model.nq;
        let nominal = config.robot.randomized().then(|| {
            Box::new(Nominal {
                data: Data::new(&model),
                scales: vec![BodyScale::ONE; model.bodies.len()],
                model: model.clone(),
            })
        });
        let sim = Simulator::new(model, config.physics_config());
        let mut env = Env {
            config: config.clone(),
            sim,
            state,
            roles,
            action_scale,
            targets: vec![0.0; joints],
            torques: vec![0.0; joints],
            target_position: Vector3::zeros(),
            target_rotation: UnitQuaternion::identity(),
            prev_action: vec![0.0; n],
            action: vec![0.0; n],
            command: vec![0.0; n],
            shield: Shield::new(n),
            steps: 0,
            errors: Errors::default(),
            tool_pose: Se3::identity(),
            rng: ChaCha8Rng::seed_from_u64(seed),
            ik,
            neutral_q,
            // The final stage: the config's own thresholds.
            success: config.task.success_thresholds(config.task.stages() - 1),
            nominal,
            motion: None,
            held: 0,
            hold_steps: hold_steps(config),
            ik_warm: nalgebra::DVector::zeros(nq),
            noise: vec![
                0.0;
                if config.sensing.noisy() {
                    noise_len(config)
                } else {
                    0
                }
            ],
            delay: 0,
            in_flight: vec![0.0; config.sensing.action_delay as usize * n],
        };
        env.reseed(seed, stream);
        if !env.reset_drawing() && config.target.moving() {
            return Err(EnvError::Unreachable {
                key: "target.spin_radius",
                message: format!(
                    "no fixture drawn in {REACH_DRAWS} tries stays within the arm's reach for the whole \
                     episode (task.max_steps = {}): lower target.spin_radius, target.drift_speed, \
                     target.spin_rate or task.max_steps",
                    config.task.max_steps
                ),
            });
        }
        Ok(env)
    }

    /// Puts the random stream at the start of `(seed, stream)`: the next
    /// [`Env::reset`] draws the first episode of `Env::new(config, seed, stream)`.
    pub fn reseed(&mut self, seed: u64, stream: u64) {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        self.rng.set_stream(stream);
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
    fn reset_drawing(&mut self) -> bool {
        self.draw_robot();
        let c = &self.config;
        let model = self.nominal.as_ref().map_or(self.sim.model(), |n| &n.model);
        // In place: a reset inside the batch step allocates nothing.
        let s = &mut self.state;
        s.q.copy_from(&self.neutral_q);
        s.v.fill(0.0);
        s.q[2] = 0.35; // paper: base CoM at (0, 0, 0.35) m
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
        let tool = self.roles.tool;
        let draws = if self.ik.is_some() { REACH_DRAWS } else { 1 };
        let nominal = (
            Vector3::from(c.task.target_position),
            target_rotation(c.task.target_roll),
        );
        // A moving fixture is checked along the episode: at REACH_SAMPLES
        // times evenly from 0 to the cap, each solve from the one before.
        let moving = c.target.moving();
        let horizon = f64::from(c.task.max_steps) * c.physics.dt;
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
            let m = moving.then(|| TargetMotion::draw(&c.target, p, r, &mut self.rng));
            let reachable = match self.ik.as_mut() {
                None => true,
                Some(ik) => (0..samples).all(|k| {
                    let t = horizon * k as f64 / (samples.max(2) - 1) as f64;
                    let (tp, tr) = m.map_or((p, r), |m| m.pose_at(t));
                    let target = Se3::from_quaternion(&tr, tp);
                    let start = if k == 0 { &s.q } else { &self.ik_warm };
                    let e = if c.reset.free_floating_reach {
                        ik.solve_free_floating(model, start, UPRIGHT, tool, &target, 0.05, 200, 10)
                    } else {
                        ik.solve(model, start, tool, &target, 0.05, 200)
                    };
                    self.ik_warm.copy_from(ik.q());
                    reached(e.position, e.orientation)
                }),
            };
            if reachable {
                (position, rotation, motion, found) = (p, r, m, true);
                break;
            }
        }
        self.target_position = position;
        self.target_rotation = rotation;
        self.motion = motion;
        self.held = 0;
        let max_delay = c.sensing.action_delay;
        if max_delay > 0 {
            self.delay = self.rng.random_range(0..=max_delay);
        }
        self.in_flight.fill(0.0);
        self.prev_action.fill(0.0);
        self.steps = 0;
        self.update_errors();
        self.draw_noise();
        found
    }

    /// Draws the next observation's noise (standard normals; nothing when
    /// sensing is perfect).
    fn draw_noise(&mut self) {
        for z in self.noise.iter_mut() {
            *z = self.rng.sample(StandardNormal);
        }
    }

    /// Kinematics of the current state -> tool pose and the three errors.
    fn update_errors(&mut self) {
        let (model, data) = self.sim.model_and_data();
        forward_kinematics_velocity(
            model,
            data,
            self.state.q.as_slice(),
            self.state.v.as_slice(),
        );
        self.tool_pose = frame_placement(model, data, self.roles.tool);
        let tool_rot = quaternion_of(&self.tool_pose.rot);
        let base_rot = quaternion_of(&data.o_m_i[0].rot);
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
        };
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
        if let Some(m) = &self.motion {
            (self.target_position, self.target_rotation) = m.pose_at(self.time());
        }
        self.update_errors();
        let t = &self.config.task;
        let e = &self.errors;
        let [sp, so, sb] = self.success;
        let within = e.position < sp && e.orientation < so && e.base < sb;
        self.held = if within { self.held + 1 } else { 0 };
        let success = self.held >= self.hold_steps;
        let violated = !success && e.base > t.base_limit;
        info.reward += reward(
            &self.config.reward,
            e,
            &self.action,
            &self.prev_action,
            success,
        );
        if violated {
            info.reward -= self.config.reward.base_limit_penalty;
        }
        self.prev_action.copy_from_slice(&self.action);
        info.success = success;
        info.terminated = success || violated;
        info.truncated = !info.terminated && self.steps >= t.max_steps;
        info.errors = self.errors;
        info.worst_base = info.worst_base.max(e.base);
        Ok(())
    }

    /// The safety layer (`action.base_shield`) on `self.action`; the size of
    /// its change (0 when off or when the command passed).
    fn apply_shield(&mut self) -> f64 {
        let a = &self.config.action;
        if !a.base_shield.is_finite() {
            return 0.0;
        }
        let gains = ShieldGains {
            bound: a.base_shield,
            gain: a.shield_gain,
            arm_weight: a.shield_arm_weight,
        };
        let dt = self.config.physics.dt;
        let (model, data) = match self.nominal.as_mut() {
            Some(n) => {
                // The controller's model at the same state: the simulator's
                // placements (kept current after every step) with its own inertias.
                forward_kinematics_like(&n.model, &mut n.data, self.sim.data());
                (&n.model, &mut n.data)
            }
            None => self.sim.model_and_data(),
        };
        self.shield.apply(
            model,
            data,
            &self.state,
            &self.roles.joints,
            &self.action_scale,
            self.roles.wheels,
            dt,
            &gains,
            &mut self.action,
        )
    }

    /// Succeeds at curriculum stage `stage`'s thresholds (`task.success_stages`;
    /// the final stage, the config's own thresholds, is where a new
    /// environment starts; training workers take the stage with the weights).
    pub fn set_stage(&mut self, stage: usize) {
        self.success = self.config.task.success_thresholds(stage);
    }

    /// Length of the observation vector.
    pub fn obs_dim(&self) -> usize {
        obs_dim(&self.config)
    }

    /// Writes the observation (docs/DESIGN.md §4 order) into `out` (length [`Env::obs_dim`]):
    /// base quaternion (x, y, z, w; w >= 0), the arm joint angles [rad], tool
    /// position [m, world], tool quaternion (x, y, z, w; w >= 0), base angular
    /// velocity [rad/s, base frame]; extended: target position and quaternion,
    /// then optionally the target's linear [m/s] and angular [rad/s] velocity
    /// (world), arm joint rates and wheel speeds [rad/s], the tool
    /// errors in the tool frame ([`Env::tool_errors`]) and those errors
    /// squashed (`observation.fine_errors`: `tanh(error / scale)`, unitless).
    /// With `[sensing]` noise, every entry is as the sensors report it (the
    /// tool errors from the noisy tool and target poses).
    pub fn observe(&self, out: &mut [f32]) {
        let model = self.sim.model();
        let q = &self.state.q;
        let v = &self.state.v;
        let n = &self.config.sensing;
        let mut sensor = Sensor(self.noise.iter());
        let base = sensor.turn(
            crate::dynamics::base_rotation(q.as_slice()),
            n.attitude_noise,
        );
        let (wheels, arm) = self.roles.joints.split_at(self.roles.wheels);
        let mut k = 0;
        let mut put = |x: f64| {
            out[k] = x as f32;
            k += 1;
        };
        canonical(&base).into_iter().for_each(&mut put);
        for &j in arm {
            put(sensor.add(q[model.bodies[j + 1].idx_q], n.joint_noise));
        }
        let tool_position = sensor.add3(self.tool_pose.trans, n.position_noise);
        let tool_rotation = sensor.turn(quaternion_of(&self.tool_pose.rot), n.attitude_noise);
        tool_position.iter().for_each(|&x| put(x));
        canonical(&tool_rotation).into_iter().for_each(&mut put);
        let rate = sensor.add3(v.fixed_rows::<3>(3).into_owned(), n.rate_noise);
        rate.iter().for_each(|&x| put(x));
        let target_position = sensor.add3(self.target_position, n.position_noise);
        let target_rotation = sensor.turn(self.target_rotation, n.attitude_noise);
        let (lin, ang) = self.target_velocity();
        let lin = sensor.add3(lin, n.velocity_noise);
        let ang = sensor.add3(ang, n.rate_noise);
        let o = &self.config.observation;
        if o.kind != ObservationKind::Extended {
            return;
        }
        target_position.iter().for_each(|&x| put(x));
        canonical(&target_rotation).into_iter().for_each(&mut put);
        if o.target_velocity {
            lin.iter().chain(ang.iter()).for_each(|&x| put(x));
        }
        // Every rate draws its noise, observed or not.
        for &j in arm {
            let x = sensor.add(v[model.bodies[j + 1].idx_v], n.rate_noise);
            if o.joint_rates {
                put(x);
            }
        }
        for &j in wheels {
            let x = sensor.add(v[model.bodies[j + 1].idx_v], n.rate_noise);
            if o.wheel_speeds {
                put(x);
            }
        }
        if o.tool_errors || !o.fine_errors.is_empty() {
            let tool = if self.noise.is_empty() {
                self.tool_pose
            } else {
                Se3::from_quaternion(&tool_rotation, tool_position)
            };
            let [p, r] = tool_errors(&tool, &target_position, &target_rotation);
            if o.tool_errors {
                p.iter().chain(r.iter()).for_each(|&x| put(x));
            }
            if let &[sp, so] = o.fine_errors.as_slice() {
                p.iter().for_each(|&x| put((x / sp).tanh()));
                r.iter().for_each(|&x| put((x / so).tanh()));
            }
        }
    }

    /// The tool's errors in the tool frame: the target position minus the
    /// tool's [m], and the rotation from the tool's orientation to the
    /// target's as a rotation vector [rad] (norm = [`Errors::orientation`]).
    pub fn tool_errors(&self) -> [Vector3<f64>; 2] {
        tool_errors(
            &self.tool_pose,
            &self.target_position,
            &self.target_rotation,
        )
    }

    /// What the next steps depend on (see [`EnvSnapshot`]).
    pub fn snapshot(&self) -> EnvSnapshot {
        let r = self.target_rotation.quaternion();
        EnvSnapshot {
            q: self.state.q.as_slice().to_vec(),
            v: self.state.v.as_slice().to_vec(),
            target_position: self.target_position.into(),
            target_rotation: [r.i, r.j, r.k, r.w],
            prev_action: self.prev_action.clone(),
            steps: self.steps,
            rng: self.rng.clone(),
            robot: self.nominal.as_ref().map(|n| n.scales.clone()),
            motion: self.motion,
            held: self.held,
            noise: self.noise.clone(),
            delay: (self.config.sensing.action_delay > 0).then(|| {
                let n = self.command.len();
                (
                    self.delay,
                    self.in_flight[..self.delay as usize * n].to_vec(),
                )
            }),
        }
    }

    /// Continues from `snap` (taken from an environment of the same config).
    pub fn restore(&mut self, snap: &EnvSnapshot) -> Result<(), EnvError> {
        let model = self.sim.model();
        let robot_fits = match (&self.nominal, &snap.robot) {
            (Some(n), Some(scales)) => scales.len() == n.scales.len(),
            (None, None) => true,
            _ => false,
        };
        if snap.q.len() != model.nq
            || snap.v.len() != model.nv
            || snap.prev_action.len() != self.prev_action.len()
            || !robot_fits
        {
            return Err(EnvError::Snapshot {
                nq: snap.q.len(),
                nv: snap.v.len(),
            });
        }
        let [x, y, z, w] = snap.target_rotation;
        self.target_position = Vector3::from(snap.target_position);
        self.target_rotation = UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(w, x, y, z));
        self.prev_action.copy_from_slice(&snap.prev_action);
        self.steps = snap.steps;
        self.motion = snap.motion;
        self.held = snap.held;
        if snap.noise.len() != self.noise.len() {
            return Err(EnvError::Snapshot {
                nq: snap.q.len(),
                nv: snap.v.len(),
            });
        }
        self.noise.copy_from_slice(&snap.noise);
        match &snap.delay {
            Some((d, queue))
                if queue.len() == *d as usize * self.command.len()
                    && queue.len() <= self.in_flight.len() =>
            {
                self.delay = *d;
                self.in_flight[..queue.len()].copy_from_slice(queue);
            }
            None if self.in_flight.is_empty() => self.delay = 0,
            _ => {
                return Err(EnvError::Snapshot {
                    nq: snap.q.len(),
                    nv: snap.v.len(),
                })
            }
        }
        self.rng = snap.rng.clone();
        if let (Some(n), Some(scales)) = (self.nominal.as_mut(), &snap.robot) {
            n.scales.copy_from_slice(scales);
            self.sim.scale_model(&n.model, &n.scales);
        }
        self.sim.data_mut().invalidate_kinematics();
        self.set_state(State {
            q: nalgebra::DVector::from_column_slice(&snap.q),
            v: nalgebra::DVector::from_column_slice(&snap.v),
        });
        Ok(())
    }

    /// The robot's state.
    pub fn state(&self) -> &State {
        &self.state
    }

    /// Replaces the robot's state (for tests and tools); errors are recomputed.
    pub fn set_state(&mut self, state: State) {
        self.state = state;
        self.update_errors();
    }

    /// Errors of the current state.
    pub fn errors(&self) -> Errors {
        self.errors
    }

    /// The last step's command as the motors got it: the action clipped to
    /// [-1, 1], after the safety layer (`action.base_shield`) where it is on.
    pub fn applied_action(&self) -> &[f64] {
        &self.action
    }

    /// Joint torques [N m] the last physics step applied: every joint, model
    /// (URDF) order (the base's wrench excluded).
    pub fn torques(&self) -> &[f64] {
        &self.torques
    }

    /// Number of actions: one per wheel, then one per arm joint.
    pub fn action_dim(&self) -> usize {
        self.action.len()
    }

    /// Which joints are wheels and arm, which frame is the tool.
    pub fn roles(&self) -> &Roles {
        &self.roles
    }

    /// Steps taken in this episode.
    pub fn steps(&self) -> u32 {
        self.steps
    }

    /// The current target: position [m] and tool orientation (world).
    pub fn target(&self) -> (Vector3<f64>, UnitQuaternion<f64>) {
        (self.target_position, self.target_rotation)
    }

    /// The episode's target motion (`[target]`); `None` while it stands.
    pub fn target_motion(&self) -> Option<&TargetMotion> {
        self.motion.as_ref()
    }

    /// The target fixture's twist now: linear [m/s] and angular [rad/s]
    /// velocity, world (zero while it stands).
    pub fn target_velocity(&self) -> (Vector3<f64>, Vector3<f64>) {
        self.motion
            .map_or((Vector3::zeros(), Vector3::zeros()), |m| {
                m.velocity_at(self.time())
            })
    }

    /// A moving target's client centre now [m, world]; `None` at rest.
    pub fn target_client_centre(&self) -> Option<Vector3<f64>> {
        self.motion.map(|m| m.centre_at(self.time()))
    }

    /// The episode's command delay [commands] (`sensing.action_delay`).
    pub fn action_delay(&self) -> u32 {
        self.delay
    }

    /// Time since the episode began [s] (physics steps times `physics.dt`).
    pub fn time(&self) -> f64 {
        f64::from(self.steps) * self.config.physics.dt
    }

    /// The tool's world placement.
    pub fn tool_pose(&self) -> Se3 {
        self.tool_pose
    }

    /// The tool frame's index in the model.
    pub fn tool_frame(&self) -> usize {
        self.roles.tool
    }

    /// Model joint index (body - 1) of each action entry: the wheels, then the arm.
    pub fn action_joints(&self) -> &[usize] {
        &self.roles.joints
    }

    /// Rate target [rad/s] at action 1 for each action entry.
    pub fn action_scales(&self) -> &[f64] {
        &self.action_scale
    }

    /// The config.
    pub fn config(&self) -> &RunConfig {
        &self.config
    }

    /// The simulator (the simulated robot's model, scratch).
    pub fn simulator(&mut self) -> &mut Simulator {
        &mut self.sim
    }

    /// The controller's robot model: the URDF's (where `[robot]` draws the
    /// simulated one around it, this stays the nominal one; the simulated
    /// one is [`Env::simulated_model`]).
    pub fn model(&self) -> &Model {
        self.nominal.as_ref().map_or(self.sim.model(), |n| &n.model)
    }

    /// The robot the simulator steps this episode.
    pub fn simulated_model(&self) -> &Model {
        self.sim.model()
    }

    /// The episode's robot factors per body (`[robot]`); `None` when the
    /// robot is not randomized.
    pub fn robot_scales(&self) -> Option<&[BodyScale]> {
        self.nominal.as_ref().map(|n| n.scales.as_slice())
    }

    /// The controller's model with scratch for its dynamics (kinematics not
    /// kept current: run them for the state at hand).
    pub fn controller_model_and_data(&mut self) -> (&Model, &mut Data) {
        match self.nominal.as_mut() {
            Some(n) => (&n.model, &mut n.data),
            None => self.sim.model_and_data(),
        }
    }
}

/// The step's observation noise as [`Env::observe`] uses it: each call takes
/// the next standard normal(s) times the deviation; with none left (perfect
/// sensing) it returns its input untouched.
struct Sensor<'a>(std::slice::Iter<'a, f64>);

impl Sensor<'_> {
    fn add(&mut self, x: f64, sigma: f64) -> f64 {
        self.0.next().map_or(x, |z| x + z * sigma)
    }

    fn add3(&mut self, x: Vector3<f64>, sigma: f64) -> Vector3<f64> {
        Vector3::new(
            self.add(x.x, sigma),
            self.add(x.y, sigma),
            self.add(x.z, sigma),
        )
    }

    /// `q` turned by a rotation vector of three normals times `sigma` [rad].
    fn turn(&mut self, q: UnitQuaternion<f64>, sigma: f64) -> UnitQuaternion<f64> {
        if self.0.len() == 0 {
            return q;
        }
        UnitQuaternion::from_scaled_axis(self.add3(Vector3::zeros(), sigma)) * q
    }
}

/// The errors of a tool at `tool` to a target (`position` [m], `rotation`,
/// world) in the tool frame: position [m] and rotation vector [rad].
fn tool_errors(
    tool: &Se3,
    position: &Vector3<f64>,
    rotation: &UnitQuaternion<f64>,
) -> [Vector3<f64>; 2] {
    let p = tool.rot.transpose() * (position - tool.trans);
    let r = (quaternion_of(&tool.rot).inverse() * rotation).scaled_axis();
    [p, r]
}

/// Targets a reset draws before the nominal one stands in
/// (`reset.reachable_targets`).
const REACH_DRAWS: usize = 100;

/// Times along the episode at which a moving fixture's reach is checked
/// (evenly from 0 to the cap, both included).
const REACH_SAMPLES: usize = 5;

/// Physics steps within the thresholds that make a success: `task.hold_time`
/// in steps (rounded up), at least 1.
fn hold_steps(config: &RunConfig) -> u32 {
    ((config.task.hold_time / config.physics.dt - 1e-9).ceil() as u32).max(1)
}

/// Standard normals one observation's noise takes (`[sensing]`): base
/// attitude 3, arm angles, tool position 3 and attitude 3, base rate 3,
/// target position 3, attitude 3, linear and angular velocity 6, arm rates,
/// wheel speeds; every group draws, observed or not, so the stream does not
/// depend on the observation's options.
fn noise_len(config: &RunConfig) -> usize {
    24 + 2 * config.arm_joints() + config.wheels()
}

/// The name of each observation entry for `config`, in [`Env::observe`]'s
/// order (length [`obs_dim`]): `base_q{x,y,z,w}`, `angle/<arm joint>`
/// [rad], `tool_{x,y,z}` [m, world], `tool_q{x,y,z,w}`, `base_w{x,y,z}`
/// [rad/s, base frame]; extended: `target_{x,y,z}`, `target_q{x,y,z,w}`,
/// `target_v{x,y,z}` [m/s] and `target_w{x,y,z}` [rad/s, world], `rate/<arm
/// joint>` and `rate/<wheel joint>` [rad/s], `error_{x,y,z}` [m] and
/// `error_r{x,y,z}` [rad] (tool frame), `fine_error_{x,y,z,rx,ry,rz}`
/// (tanh-squashed, unitless). What an exported policy's metadata carries.
pub fn obs_names(config: &RunConfig) -> Vec<String> {
    let xyz = |prefix: &str| ["x", "y", "z"].map(|a| format!("{prefix}{a}"));
    let quat = |prefix: &str| ["x", "y", "z", "w"].map(|a| format!("{prefix}q{a}"));
    let task = &config.task;
    let mut names: Vec<String> = quat("base_").into();
    names.extend(task.arm_joints.iter().map(|j| format!("angle/{j}")));
    names.extend(xyz("tool_"));
    names.extend(quat("tool_"));
    names.extend(xyz("base_w"));
    let o = &config.observation;
    if o.kind == ObservationKind::Extended {
        names.extend(xyz("target_"));
        names.extend(quat("target_"));
        if o.target_velocity {
            names.extend(xyz("target_v"));
            names.extend(xyz("target_w"));
        }
        if o.joint_rates {
            names.extend(task.arm_joints.iter().map(|j| format!("rate/{j}")));
        }
        if o.wheel_speeds {
            names.extend(task.wheel_joints.iter().map(|j| format!("rate/{j}")));
        }
        if o.tool_errors {
            names.extend(xyz("error_"));
            names.extend(xyz("error_r"));
        }
        if !o.fine_errors.is_empty() {
            names.extend(xyz("fine_error_"));
            names.extend(xyz("fine_error_r"));
        }
    }
    names
}

/// Observation length for `config`.
pub fn obs_dim(config: &RunConfig) -> usize {
    let o = &config.observation;
    let paper = paper_obs_dim(config.arm_joints());
    match o.kind {
        ObservationKind::Paper => paper,
        ObservationKind::Extended => {
            paper
                + 7
                + if o.target_velocity { 6 } else { 0 }
                + if o.joint_rates {
                    config.arm_joints()
                } else {
                    0
                }
                + if o.wheel_speeds { config.wheels() } else { 0 }
                + if o.tool_errors { 6 } else { 0 }
                + if o.fine_errors.is_empty() { 0 } else { 6 }
        }
    }
}
