//! The environment's state and how it is built: [`Env`] with its buffers,
//! the errors it reports, and what the rest of the crate reads of it.

use super::super::capture::{client_momentum, wheel_budget, Grasp};
use super::super::client::ClientBody;
use super::super::contact::{Contact, ContactCheck};
use super::super::ik::IkSolver;
use super::super::observation::ObsLayout;
use super::super::reward::Errors;
use super::super::roles::{RoleError, Roles};
use super::super::shield::Shield;
use super::super::target::TargetMotion;
use crate::config::RunConfig;
use crate::dynamics::Data;
use crate::model::BodyScale;
use crate::physics::{PhysicsError, Simulator, State};
use crate::spatial::Se3;
use crate::{Model, ModelError};
use nalgebra::{UnitQuaternion, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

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
    /// The client brings more angular momentum than the wheels can store.
    #[error(
        "config key `client.inertia`: a drawn client brings up to {brought:.3} N m s of angular \
         momentum (its spin at target.spin_rate, its drift at target.drift_speed, \
         grasp.mass_spread included), more than the wheels can store along their weakest \
         direction ({budget:.3} N m s, at their speed limit or action.wheel_speed, whichever \
         is lower): make the client lighter or slower"
    )]
    Budget {
        /// The client's largest angular momentum [N m s].
        brought: f64,
        /// The wheels' budget [N m s].
        budget: f64,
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
    /// The step's distances and deepest penetration over its physics steps
    /// (`[contact]`; [`Contact::NONE`] when not checked).
    pub contact: Contact,
}

/// The controller's own robot where the simulated one is drawn around it
/// (`[robot]`): the URDF's model and scratch for its dynamics.
#[derive(Debug)]
pub(super) struct Nominal {
    pub(super) model: Model,
    pub(super) data: Data,
    /// The episode's factors, one per body (the simulated robot is the
    /// nominal one scaled by them).
    pub(super) scales: Vec<BodyScale>,
}

/// One environment.
#[derive(Debug)]
pub struct Env {
    pub(super) config: RunConfig,
    /// The observation, group by group (`[observation]`, `[sensing]`).
    pub(super) layout: ObsLayout,
    pub(super) sim: Simulator,
    pub(super) state: State,
    /// Which joints are wheels and arm, which frame is the tool.
    pub(super) roles: Roles,
    /// Rate target [rad/s] of action 1 for each action entry.
    pub(super) action_scale: Vec<f64>,
    /// Rate target [rad/s] of every joint, model order (0 where no role).
    pub(super) targets: Vec<f64>,
    /// Torques [N m] the last physics step applied, every joint, model order.
    pub(super) torques: Vec<f64>,
    pub(super) target_position: Vector3<f64>,
    pub(super) target_rotation: UnitQuaternion<f64>,
    pub(super) prev_action: Vec<f64>,
    pub(super) action: Vec<f64>,
    /// The step's clipped command, before the safety layer.
    pub(super) command: Vec<f64>,
    /// The safety layer's buffers (`action.base_shield`).
    pub(super) shield: Shield,
    pub(super) steps: u32,
    pub(super) errors: Errors,
    pub(super) tool_pose: Se3,
    pub(super) rng: ChaCha8Rng,
    /// Checks drawn targets (`reset.reachable_targets`).
    pub(super) ik: Option<Box<IkSolver>>,
    /// The model's neutral configuration (the reset starts from it).
    pub(super) neutral_q: nalgebra::DVector<f64>,
    /// Success thresholds: position [m], tool orientation [rad], base
    /// attitude [rad] (the config's, or a curriculum stage's: [`Env::set_stage`]).
    pub(super) success: [f64; 3],
    /// The URDF's robot, where the simulated one is drawn (`[robot]`).
    pub(super) nominal: Option<Box<Nominal>>,
    /// The episode's target motion (`[target]`; `None`: it stands).
    pub(super) motion: Option<TargetMotion>,
    /// Physics steps in a row the tool has been within the thresholds.
    pub(super) held: u32,
    /// Physics steps within the thresholds that make a success
    /// (`task.hold_time`; at least 1).
    pub(super) hold_steps: u32,
    /// The reach check's warm start (a moving target's later poses).
    pub(super) ik_warm: nalgebra::DVector<f64>,
    /// The current step's observation noise, standard normals in
    /// [`Env::observe`]'s order of use (empty: perfect sensing).
    pub(super) noise: Vec<f64>,
    /// The episode's command delay [commands] (`sensing.action_delay`).
    pub(super) delay: u32,
    /// Commands in flight, oldest first: `delay` of them, each one entry
    /// per action (room for the largest delay).
    pub(super) in_flight: Vec<f64>,
    /// The robot's surfaces (`[contact]`; `None`: not checked).
    pub(super) contact: Option<Box<ContactCheck>>,
    /// The distances after the last physics step or reset (`[contact]`).
    pub(super) contact_now: Contact,
    /// Starts drawn again because they touched (`contact.check`), since
    /// the environment was built.
    pub(super) start_redraws: u32,
    /// The body the fixture is on (`[client]`; `None`: the fixture alone).
    pub(super) client: Option<ClientBody>,
    /// Targets drawn again because the client would touch the robot at the
    /// start or sweep into its bus (`[client]` with `contact.check`).
    pub(super) client_redraws: u32,
    /// The capture (`[grasp]`; `None`: the client is never held).
    pub(super) grasp: Option<Box<Grasp>>,
}

/// Each action entry's full-scale rate [rad/s]: the wheels', then the arm's.
fn action_scales(config: &RunConfig, roles: &Roles) -> Vec<f64> {
    (0..roles.action_dim())
        .map(|k| {
            if k < roles.wheels {
                config.action.wheel_speed
            } else {
                config.action.joint_speed
            }
        })
        .collect()
}

/// Refuses a grasp whose client can bring more angular momentum than the
/// wheels can store (`EnvError::Budget`).
fn check_budget(
    config: &RunConfig,
    model: &Model,
    roles: &Roles,
    client: Option<&ClientBody>,
) -> Result<(), EnvError> {
    let budget = wheel_budget(
        model,
        &roles.joints[..roles.wheels],
        config.action.wheel_speed,
    );
    let robot_mass: f64 = model.bodies.iter().map(|b| b.inertia.mass).sum();
    let lever = client.map_or(0.0, |c| c.lever);
    let brought = client_momentum(config, robot_mass, lever);
    if brought > budget {
        return Err(EnvError::Budget { brought, budget });
    }
    Ok(())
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
        let action_scale = action_scales(config, &roles);
        let state = State::neutral(&model);
        let neutral_q = state.q.clone();
        let ik = config
            .reset
            .reachable_targets
            .then(|| Box::new(IkSolver::new(&model, roles.arm())));
        let joints = model.n_joints();
        let nq = model.nq;
        let client = ClientBody::new(&config.client);
        let contact = ContactCheck::new(
            &config.contact,
            &model,
            &roles,
            &config.reset.home_joints,
            client.as_ref().map_or(&[], |c| c.colliders.as_slice()),
        )
        .map(Box::new);
        // The controllers' robot: the URDF's where the simulated one is
        // drawn, or carries a drawn client (`[grasp]`).
        let nominal = (config.robot.randomized() || config.grasp.enabled).then(|| {
            Box::new(Nominal {
                data: Data::new(&model),
                scales: vec![BodyScale::ONE; model.bodies.len()],
                model: model.clone(),
            })
        });
        let grasp = config
            .grasp
            .enabled
            .then(|| Box::new(Grasp::new(model.frames[roles.tool].body, model.nv)));
        if grasp.is_some() {
            check_budget(config, &model, &roles, client.as_ref())?;
        }
        let sim = Simulator::new(model, config.physics_config());
        let layout = ObsLayout::new(config);
        let noise_len = if config.sensing.noisy() {
            layout.noise_len()
        } else {
            0
        };
        let mut env = Env {
            config: config.clone(),
            layout,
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
            shield: Shield::new(
                n,
                contact
                    .as_ref()
                    .filter(|c| c.keep.is_some())
                    .map_or(0, |c| c.pair_count()),
            ),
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
            noise: vec![0.0; noise_len],
            delay: 0,
            in_flight: vec![0.0; config.sensing.action_delay as usize * n],
            contact,
            contact_now: Contact::NONE,
            start_redraws: 0,
            client,
            client_redraws: 0,
            grasp,
        };
        env.reseed(seed, stream);
        env.first_reset()?;
        Ok(env)
    }

    /// Succeeds at curriculum stage `stage`'s thresholds (`task.success_stages`;
    /// the final stage, the config's own thresholds, is where a new
    /// environment starts; training workers take the stage with the weights).
    pub fn set_stage(&mut self, stage: usize) {
        self.success = self.config.task.success_thresholds(stage);
    }

    /// Length of the observation vector.
    pub fn obs_dim(&self) -> usize {
        self.layout.dim()
    }

    /// The observation's layout, group by group.
    pub fn layout(&self) -> &ObsLayout {
        &self.layout
    }

    /// The robot's state.
    pub fn state(&self) -> &State {
        &self.state
    }

    /// Replaces the robot's state (for tests and tools); errors are recomputed.
    pub fn set_state(&mut self, state: State) {
        self.state = state;
        self.update_errors();
        self.refresh_contact();
    }

    /// The current state's distances (`contact.check`), for the observation
    /// and the safety layer's next step.
    pub(super) fn refresh_contact(&mut self) {
        if self.contact.is_none() {
            return;
        }
        let client = self.client_frame();
        if let Some(c) = self.contact.as_mut() {
            self.contact_now = c.check(self.sim.data(), &client);
        }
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
        if let Some(body) = self.grasp_body().filter(|_| self.grasped()) {
            // Held: the fixture moves with the tool's body.
            let twist = self.sim.data().v[body];
            return (
                twist.lin + twist.ang.cross(&self.target_position),
                twist.ang,
            );
        }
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

    /// The pairs the contact check measures (`[contact]`; `None`: not checked).
    pub fn collision_set(&self) -> Option<&crate::collision::CollisionSet> {
        self.contact.as_ref().map(|c| c.set())
    }

    /// Starts drawn again because they touched (`contact.check`), since
    /// the environment was built.
    pub fn start_redraws(&self) -> u32 {
        self.start_redraws
    }

    /// Targets drawn again because the client would touch the robot at the
    /// start or sweep into its bus during the episode, since the
    /// environment was built.
    pub fn client_redraws(&self) -> u32 {
        self.client_redraws
    }

    /// The client's body (`[client]`), if it has one.
    pub fn client(&self) -> Option<&ClientBody> {
        self.client.as_ref()
    }

    /// The client's frame now (world); identity without a body.
    pub fn client_frame(&self) -> Se3 {
        self.client.as_ref().map_or(Se3::identity(), |c| {
            c.frame(&self.target_position, &self.target_rotation)
        })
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

/// Physics steps within the thresholds that make a success: `task.hold_time`
/// in steps (rounded up), at least 1.
fn hold_steps(config: &RunConfig) -> u32 {
    physics_steps(config.task.hold_time, config.physics.dt)
}

/// A duration `time` [s] in physics steps of `dt` [s]: rounded up, at
/// least 1.
pub(super) fn physics_steps(time: f64, dt: f64) -> u32 {
    ((time / dt - 1e-9).ceil() as u32).max(1)
}
