//! Every section of the run config, each parameter declared once (name,
//! type, default, unit, rule, doc) in a `section!` table.

use super::rules::*;
use super::section::section;
use super::ConfigError;
use crate::physics::Integrator;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

pub use super::bodies::*;

/// Which reward the environment pays.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RewardKind {
    /// The paper's scheduled reward (§4.2 table + eq. 10 + success bonus).
    Scheduled,
    /// Eq. 11: `-a e_p - b e_ee - c e_B` (+ eq. 10 penalty and bonus).
    Norm,
    /// Eq. 12: `-log(a e_p) - log(b e_ee) - log(c e_B)`, guarded against log 0.
    Log,
}

/// How the learning rate moves during training.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LrSchedule {
    /// `ppo.learning_rate` throughout; epochs stop at 1.5 x `ppo.target_kl`
    /// (SB3's rule, the paper's "max KL").
    Constant,
    /// rsl_rl's adaptive rule: after each epoch, the rate ÷ 1.5 when the
    /// epoch's mean approximate KL > 2 x `ppo.target_kl`, x 1.5 when <
    /// `target_kl` / 2 (within [1e-5, 1e-2]); `target_kl` is then a target,
    /// not a stop.
    AdaptiveKl,
    /// cleanrl's annealing: before each update the rate is
    /// `learning_rate x (1 - steps done / ppo.total_steps)`, falling linearly
    /// to 0 at `ppo.total_steps` (the config's, whatever `--steps` says);
    /// epochs still stop at 1.5 x `target_kl`.
    Linear,
    /// The linear rate times a factor in [1e-3, 1] that follows the KL: after
    /// an update the KL stop ended, the factor ÷ 1.5; after one that ran all
    /// its epochs with its last minibatch's KL < `target_kl` / 2, x 1.5
    /// (never above 1). The stop is kept, so the rate never exceeds the
    /// linear one and is the linear one until a stop first fires; it falls
    /// where minibatches of a small log-std would otherwise reach the stop
    /// after a few steps (rsl_rl's rule, bounded above by cleanrl's anneal).
    LinearKl,
}

/// What the policy observes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ObservationKind {
    /// The paper's vector (docs/DESIGN.md §4): 14 entries plus one per arm
    /// joint (20 for the UR5).
    Paper,
    /// The paper entries, then the target position (3) and quaternion (4), then
    /// optionally the arm joint rates and the wheel speeds.
    Extended,
}

/// The default folded arm pose [rad] (see [`ResetSection::home_joints`]).
pub const DEFAULT_HOME: [f64; 6] = [0.0, -1.2, -2.4, -2.4, 0.0, 0.0];

section! {
    /// `[physics]`: the physics step.
    "physics" PhysicsSection / PhysicsPatch {
        /// Physics step. Default 1/240 s: PyBullet's default, which the paper used.
        dt: f64 = 1.0 / 240.0, "s", Interval::open_closed(0.0, 0.1);
        /// `"semi_implicit_euler"` (PyBullet's and MuJoCo's scheme) or `"rk4"`
        /// (motor torques held over the step). Assumption.
        integrator: Integrator = Integrator::SemiImplicitEuler, "-", Any("\"semi_implicit_euler\" or \"rk4\"");
        /// Correct the base twist after each step so that the total momentum is
        /// conserved exactly (plus gravity's impulse). Assumption.
        conserve_momentum: bool = true, "-", BOOL;
        /// Robot description, relative to the folder of the config file that
        /// names it (absolute once read).
        urdf: PathBuf = PathBuf::from("../assets/rfsr.urdf"), "path", Any("a URDF file");
    }
}

section! {
    /// `[task]`: target, success and episode length.
    "task" TaskSection / TaskPatch {
        /// Target position in the world frame. Paper: (-0.25, 0.6, 1.25).
        target_position: [f64; 3] = [-0.25, 0.6, 1.25], "m, world", Finite;
        /// Rotation of the tool about its approach axis at the target. The
        /// approach axis (ee_link x) points along world +z: grasp from below
        /// (paper); at roll 0 the tool's y axis is world +x. Assumption.
        target_roll: f64 = 0.0, "rad", Finite;
        /// Success needs the tool position error below this. Paper: 0.15.
        success_position: f64 = 0.15, "m", Positive;
        /// ... and the tool orientation error below this. Paper: 0.15.
        success_orientation: f64 = 0.15, "rad", Positive;
        /// ... and the base attitude error below this. Paper: 0.15.
        success_base: f64 = 0.15, "rad", Positive;
        /// The base attitude error the motion must stay within at every step
        /// (not only at the end). Evaluation counts the episodes that pass it
        /// and calls a success *clean* when its base never did; training does
        /// not see it (see `base_limit`). 0.15: the paper's success bound.
        base_bound: f64 = 0.15, "rad", Positive;
        /// The base attitude bound as a termination (Constraints as
        /// Terminations): a step that leaves the base attitude error above this
        /// ends the episode, terminated without success, paying
        /// `reward.base_limit_penalty`. inf: no bound (the paper).
        base_limit: f64 = f64::INFINITY, "rad", PositiveOrInf;
        /// A tolerance curriculum (opt-in): multiples of the three success
        /// thresholds above, loosest first, each > 1 and below the one before.
        /// Training starts at the first multiple; when an evaluation during
        /// training (`ppo.eval_every`, which must be on) reaches
        /// `stage_advance` success at the current stage, the workers move to
        /// the next with the next weights; after the last multiple comes the
        /// thresholds themselves (the final stage). `best.json` is the best
        /// evaluation of the highest stage reached. Empty: none (the paper).
        success_stages: Vec<f64> = Vec::new(), "-", STAGES;
        /// The in-training evaluation's success rate that moves the curriculum
        /// (`success_stages`) to its next stage.
        stage_advance: f64 = 0.9, "-", Interval::open_closed(0.0, 1.0);
        /// Episode cap; reaching it truncates (not terminates). Paper: 5000.
        max_steps: u32 = 5000, "steps", AtLeast(1);
        /// How long the tool must stay within the thresholds (of the moving
        /// fixture, with the base held) before the episode succeeds: a grasp
        /// is a hold, not a touch. 0: the first step within them (the paper).
        hold_time: f64 = 0.0, "s", NonNegative;
        /// The URDF frame that is the tool.
        tool_frame: String = "ee_link".into(), "-", Named(|x: &String| !x.is_empty(), "a frame of the robot");
        /// The reaction-wheel joints, in action order (wheels come first):
        /// three or more revolute joints mounted on the base, whose axes span
        /// the three rotation directions (checked against the URDF when the
        /// environment is built). Observation and action sizes follow.
        wheel_joints: Vec<String> = ["rw_x_joint", "rw_y_joint", "rw_z_joint"].map(String::from).to_vec(), "-", WHEELS;
        /// The arm joints, in action and observation order: one or more
        /// revolute joints, each of which moves `tool_frame`.
        arm_joints: Vec<String> = [
            "shoulder_pan_joint",
            "shoulder_lift_joint",
            "elbow_joint",
            "wrist_1_joint",
            "wrist_2_joint",
            "wrist_3_joint",
        ]
        .map(String::from).to_vec(), "-", ARM;
    }
}

impl TaskSection {
    /// Stages of the tolerance curriculum: one per `success_stages` entry, then
    /// the thresholds themselves (1 without a curriculum).
    pub fn stages(&self) -> usize {
        self.success_stages.len() + 1
    }

    /// The success thresholds (position [m], tool orientation [rad], base
    /// attitude [rad]) at curriculum stage `stage`: the stage's multiple of
    /// the `success_*` values (1 at the final stage).
    pub fn success_thresholds(&self, stage: usize) -> [f64; 3] {
        let m = self.success_stages.get(stage).copied().unwrap_or(1.0);
        [
            self.success_position * m,
            self.success_orientation * m,
            self.success_base * m,
        ]
    }

    /// This task with stage `stage`'s thresholds as its own and no curriculum:
    /// what the evaluation during training runs at that stage.
    pub fn at_stage(&self, stage: usize) -> TaskSection {
        let [p, o, b] = self.success_thresholds(stage);
        TaskSection {
            success_position: p,
            success_orientation: o,
            success_base: b,
            success_stages: Vec::new(),
            ..self.clone()
        }
    }
}

section! {
    /// `[action]`: scaling of the policy's [-1, 1] outputs to motor rate targets.
    "action" ActionSection / ActionPatch {
        /// Wheel rate target at action +-1 (600 rad/s is the wheels' limit).
        /// Assumption; configs/paper.toml sets 60 (docs/RESULTS.md §1).
        wheel_speed: f64 = 600.0, "rad/s", Positive;
        /// Arm joint rate target at action +-1. Assumption; configs/paper.toml
        /// sets 2 (docs/RESULTS.md §1).
        joint_speed: f64 = 1.0, "rad/s", Positive;
        /// The base-attitude safety layer: each step's command is moved, where
        /// needed, to the nearest one (the wheels first) whose base rate keeps
        /// `d|e_B|/dt <= shield_gain (base_shield - |e_B|)` by momentum
        /// conservation (`common/src/env/shield.rs`). inf: off
        /// (the paper: the policy's command goes to the motors as it is).
        base_shield: f64 = f64::INFINITY, "rad", PositiveOrInf;
        /// How fast the base error may approach `base_shield`.
        shield_gain: f64 = 2.0, "1/s", Positive;
        /// The arm's share of a correction against the wheels' (1: as much per
        /// normalized action unit; 0: wheels only).
        shield_arm_weight: f64 = 0.1, "-", NonNegative;
        /// Physics steps each command is held for (a zero-order hold, MuJoCo's
        /// `frame_skip`, rsl_rl's decimation): one `Env::step` runs this many
        /// physics steps, checks success and the base limit after each (the
        /// episode ends at the first that meets either), and returns the sum
        /// of their rewards. Step counts (`task.max_steps`, evaluation's mean
        /// steps) stay in physics steps; `ppo.n_steps` and `ppo.total_steps`
        /// count commands. Paper: 1 (a command every 1/240 s).
        repeat: u32 = 1, "physics steps", AtLeast(1);
    }
}

section! {
    /// `[reward]`.
    "reward" RewardSection / RewardPatch {
        /// `"scheduled"` (paper §4.2 table + eq. 10 + bonus), `"norm"` (eq. 11)
        /// or `"log"` (eq. 12).
        kind: RewardKind = RewardKind::Scheduled, "-", Any("\"scheduled\", \"norm\" or \"log\"");
        /// Error level between the scheduled table's "small" and "large"
        /// branches. Paper: 0.3.
        threshold: f64 = 0.3, "m or rad", Positive;
        /// Eq. 10 overall penalty factor: r -= penalty_scale (base_rate_weight
        /// |w_B| + action_change_weight |a_t - a_t-1|). Paper: 0.25.
        penalty_scale: f64 = 0.25, "-", NonNegative;
        /// Eq. 10 weight of the base angular rate |w_B|. Paper: 0.1.
        base_rate_weight: f64 = 0.1, "1/(rad/s)", NonNegative;
        /// Eq. 10 weight of the action change (normalized action units). Paper: 0.1.
        action_change_weight: f64 = 0.1, "-", NonNegative;
        /// Paid once, on the successful step. Assumption.
        success_bonus: f64 = 100.0, "-", Finite;
        /// Subtracted once, on the step that passes `task.base_limit`. It must
        /// outweigh what the rest of the episode would have cost (the step
        /// rewards are negative), or ending early pays.
        base_limit_penalty: f64 = 0.0, "-", NonNegative;
        /// Subtracted per unit of change the safety layer makes to a command
        /// (L1, normalized action units, each physics step): the policy pays
        /// for leaning on the layer, so it learns to hold the base itself and
        /// the layer stays the guarantee (CBF-RL's filter penalty). 0: free.
        shield_weight: f64 = 0.0, "1/(action unit)", NonNegative;
        /// Eq. 11/12 weight `a` of the position error. Assumption (paper: a constant).
        a: f64 = 1.0, "1/m", Positive;
        /// Eq. 11/12 weight `b` of the tool orientation error. Assumption.
        b: f64 = 1.0, "1/rad", Positive;
        /// Eq. 11/12 weight `c` of the base attitude error. Assumption.
        c: f64 = 1.0, "1/rad", Positive;
        /// Eq. 12 guard: each log's argument is at least this. Assumption.
        log_floor: f64 = 1e-3, "-", Positive;
    }
}

section! {
    /// `[reset]`: the start state of each episode.
    "reset" ResetSection / ResetPatch {
        /// Arm joint angles at reset, arm_joints order: folded elbow-up, the tool
        /// 0.50 m from the target and 1.59 rad from its orientation. Assumption
        /// (the paper gives none; from the first choice, (0, -1.2, 2.0, -0.8, 0,
        /// 0) at 0.90 m, PPO did not learn: docs/RESULTS.md §1).
        /// One angle per `task.arm_joints` entry.
        home_joints: Vec<f64> = DEFAULT_HOME.to_vec(), "rad", Finite;
        /// Uniform noise on each arm joint at reset, +-. 0: the paper's fixed start.
        joint_noise: f64 = 0.0, "rad", NonNegative;
        /// Random base attitude at reset: a rotation up to this angle about a
        /// random axis.
        base_attitude_noise: f64 = 0.0, "rad", Interval::ANGLE;
        /// Uniform noise on each target coordinate, +-.
        target_position_noise: f64 = 0.0, "m", NonNegative;
        /// Random target orientation: a rotation up to this angle about a random axis.
        target_orientation_noise: f64 = 0.0, "rad", Interval::ANGLE;
        /// Random initial base angular rate: a uniformly random axis times a
        /// rate uniform in [0, this] (base frame; the rest of the robot at rest).
        base_rate_noise: f64 = 0.0, "rad/s", NonNegative;
        /// Keep only targets the arm can reach: each drawn target is solved by
        /// damped least squares (the arm from its start angles, the base held at
        /// its start attitude, damping 0.05, 200 iterations, joint limits not
        /// applied) and kept when the tool gets within 1 mm and 0.01 rad; else a
        /// new one is drawn (after 100 misses the nominal target is used).
        reachable_targets: bool = false, "-", BOOL;
        /// With `reachable_targets`: check each target for the free-floating
        /// robot instead, the base at its desired attitude and moved where
        /// momentum conservation puts it (the centre of mass of the start
        /// fixed; `IkSolver::solve_free_floating`, at most 10 rounds). An arm
        /// reaching out pushes the base back (by up to 0.16 m from the wide
        /// starts), so a target at the edge of the fixed-base reach is out of
        /// the free-floating one. false: the fixed-base check (as before).
        free_floating_reach: bool = false, "-", BOOL;
    }
}

/// Where in its range the target's motion (`[target]`) is drawn.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MotionDraw {
    /// Speed and rate each uniform in `[0, max]` (training).
    Uniform,
    /// Speed and rate at their maxima, directions still random (a sweep's
    /// point: success at exactly this spin rate).
    Max,
}

section! {
    /// `[target]`: the target as a grasp fixture on a client body that
    /// drifts and tumbles (a satellite or debris to capture). Per episode,
    /// from the episode's stream: the centre drifts at a constant velocity
    /// (random direction) and the body spins at a constant rate about a
    /// random axis through its centre, the fixture `spin_radius` from that
    /// axis, so its point moves on a circle and its orientation turns with
    /// the body. The reset's drawn target is the fixture at t = 0. All 0: the
    /// paper's static target, no draws.
    "target" TargetSection / TargetPatch {
        /// Largest drift speed of the client's centre.
        drift_speed: f64 = 0.0, "m/s", Interval::closed(0.0, 1.0);
        /// Largest spin rate of the client (Envisat tumbles at about 1.6
        /// deg/s; capture studies plan for up to about 5).
        spin_rate: f64 = 0.0, "deg/s", Interval::closed(0.0, 90.0);
        /// The fixture's distance from the spin axis.
        spin_radius: f64 = 0.0, "m", Interval::closed(0.0, 1.0);
        /// `"uniform"` (speed and rate uniform in `[0, max]`) or `"max"`
        /// (both at their maxima, directions random).
        draw: MotionDraw = MotionDraw::Uniform, "-", Any("\"uniform\" or \"max\"");
    }
}

impl TargetSection {
    /// Whether the target moves.
    pub fn moving(&self) -> bool {
        self.drift_speed > 0.0 || self.spin_rate > 0.0
    }
}

section! {
    /// `[sensing]`: what stands between the robot and the policy. Gaussian
    /// noise on each observation group (standard deviations; drawn every
    /// step from the environment's stream; the tool's errors in the
    /// observation follow from the noisy tool and target poses), and a delay
    /// of the policy's commands drawn per episode. All 0: perfect sensing,
    /// no delay, no draws.
    "sensing" SensingSection / SensingPatch {
        /// On each coordinate of the tool and target positions.
        position_noise: f64 = 0.0, "m", NonNegative;
        /// On each orientation (base, tool, target): a rotation whose
        /// rotation-vector components each have this deviation.
        attitude_noise: f64 = 0.0, "rad", NonNegative;
        /// On each arm joint angle.
        joint_noise: f64 = 0.0, "rad", NonNegative;
        /// On each rate: the base's angular velocity, the arm joint rates,
        /// the wheel speeds, the target's angular velocity.
        rate_noise: f64 = 0.0, "rad/s", NonNegative;
        /// On each coordinate of the target's linear velocity.
        velocity_noise: f64 = 0.0, "m/s", NonNegative;
        /// Largest delay of the commands: per episode a delay of 0 to this
        /// many commands (uniform), the motors getting the command that many
        /// steps old (zero rates before the episode's first ones arrive). The
        /// safety layer acts on the command the motors get.
        action_delay: u32 = 0, "commands", Between(0, MAX_DELAY);
    }
}

/// The longest command delay `sensing.action_delay` allows (the buffer).
pub const MAX_DELAY: u64 = 2;

impl SensingSection {
    /// Whether any observation noise is on.
    pub fn noisy(&self) -> bool {
        [
            self.position_noise,
            self.attitude_noise,
            self.joint_noise,
            self.rate_noise,
            self.velocity_noise,
        ]
        .iter()
        .any(|&x| x > 0.0)
    }
}

/// Where in its range each factor of `[robot]` is drawn.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RobotDraw {
    /// Uniform in `[1 - x, 1 + x]`, each factor on its own (training).
    Uniform,
    /// Every factor at `1 + x`: the heaviest robot with the strongest motors.
    High,
    /// Every factor at `1 - x`: the lightest robot with the weakest motors.
    Low,
}

section! {
    /// `[robot]`: the robot the simulator steps, drawn per episode around
    /// the URDF's numbers from the episode's random stream. The controller's
    /// own model (the safety layer's momentum prediction, the baseline's IK
    /// and wheel control, the reset's reach check) stays the URDF's, as a
    /// real robot's owner knows only its datasheet. Each key is a relative
    /// error `x`: a factor in `[1 - x, 1 + x]` on the URDF's value, with every
    /// derived quantity (merged inertias, centres of mass, principal axes)
    /// recomputed. 0 everywhere: the URDF's robot, no draws.
    "robot" RobotSection / RobotPatch {
        /// On the base's mass (every link fixed to the floating base; their
        /// centres of mass stay put). One factor per episode.
        base_mass: f64 = 0.0, "fraction", Interval::FRACTION;
        /// On the base's rotational inertia (each of its links' about its own
        /// centre of mass), drawn apart from the mass. One factor per episode.
        base_inertia: f64 = 0.0, "fraction", Interval::FRACTION;
        /// On each arm body's mass and rotational inertia together (one factor
        /// per `task.arm_joints` entry: its link and all fixed to it).
        link_mass: f64 = 0.0, "fraction", Interval::FRACTION;
        /// On each wheel's rotational inertia (one factor per
        /// `task.wheel_joints` entry; its mass unchanged).
        wheel_inertia: f64 = 0.0, "fraction", Interval::FRACTION;
        /// On each motor's effort limit (one factor per wheel and arm joint).
        effort: f64 = 0.0, "fraction", Interval::FRACTION;
        /// `"uniform"` (each factor on its own, uniform in its range), `"high"`
        /// (every factor at 1 + x) or `"low"` (every factor at 1 - x): the
        /// corners, for evaluation.
        draw: RobotDraw = RobotDraw::Uniform, "-", Any("\"uniform\", \"high\" or \"low\"");
    }
}

impl RobotSection {
    /// Whether any factor can differ from 1.
    pub fn randomized(&self) -> bool {
        [
            self.base_mass,
            self.base_inertia,
            self.link_mass,
            self.wheel_inertia,
            self.effort,
        ]
        .iter()
        .any(|&x| x > 0.0)
    }
}

section! {
    /// `[observation]`.
    "observation" ObservationSection / ObservationPatch {
        /// `"paper"` (14 + arm joints: 20 for the UR5) or `"extended"` (the paper's entries, then the target
        /// position and quaternion; required when the target is randomized).
        kind: ObservationKind = ObservationKind::Paper, "-", Any("\"paper\" or \"extended\"");
        /// Extended only: append the arm joint rates (one per `task.arm_joints` entry).
        joint_rates: bool = false, "-", BOOL;
        /// Extended only: append the wheel speeds (one per `task.wheel_joints` entry).
        wheel_speeds: bool = false, "-", BOOL;
        /// Extended only: append the target fixture's linear velocity [m/s,
        /// world] and angular velocity [rad/s, world] (6): what a tracking
        /// camera gives; required when the target moves (`[target]`).
        target_velocity: bool = false, "-", BOOL;
        /// Extended only: append the tool's errors in its own frame: the
        /// target position minus the tool's [m] (3), then the rotation from the
        /// tool to the target orientation as a rotation vector [rad] (3; its
        /// norm is the orientation error). Their differences are what precision
        /// needs; the rest of the observation gives them only in world terms.
        tool_errors: bool = false, "-", BOOL;
        /// Extended only: `[position scale [m], orientation scale [rad]]`:
        /// append the tool's errors in its own frame (as `tool_errors`) each
        /// squashed as `tanh(error / scale)` (6): near the target, where the
        /// raw errors are a small fraction of their spread in the observation
        /// normalizer, these still span most of [-1, 1], so the policy's mean
        /// can resolve the last centimetres. Empty: none.
        fine_errors: Vec<f64> = Vec::new(), "m, rad", Named(|x: &Vec<f64>| x.is_empty() || (x.len() == 2 && x.iter().all(|&s| positive(s))), "empty or [position scale, orientation scale], each finite and > 0");
        /// Extended only, with `contact.check`: append the smallest signed
        /// distance of each pair group (`arm_base`, `arm_self`, `client`)
        /// after the last physics step, each at most `contact.cutoff` (a
        /// group without pairs reads the cutoff).
        contact_distances: bool = false, "-", BOOL;
    }
}

section! {
    /// `[ppo]`: the learner (paper §4.3 where it speaks, stable-baselines3's
    /// defaults where it is silent; docs/DESIGN.md §5).
    "ppo" PpoSection / PpoPatch {
        /// Steps per environment per update (the paper's "buffer size"). Paper: 512.
        n_steps: usize = 512, "steps", AtLeast(1);
        /// Environments per update, all workers together (a learning parameter:
        /// the workers split them; the worker count changes speed, never
        /// results). Assumption.
        envs: usize = 8, "environments", Between(1, 4096);
        /// Discount. Paper silent; SB3.
        gamma: f64 = 0.99, "-", Interval::open_closed(0.0, 1.0);
        /// GAE lambda. SB3.
        gae_lambda: f64 = 0.95, "-", Interval::closed(0.0, 1.0);
        /// PPO clip range. Paper: 0.2.
        clip: f64 = 0.2, "-", Positive;
        /// Adam learning rate. Paper: 3e-4.
        learning_rate: f64 = 3e-4, "-", Positive;
        /// `"constant"` (SB3, the paper), `"linear"` (cleanrl: falls linearly
        /// to 0 at `total_steps`, KL stop kept), `"adaptive_kl"` (rsl_rl:
        /// the rate follows the KL to `target_kl`, no early stop) or
        /// `"linear_kl"` (the linear rate, lowered by a factor while updates
        /// end at the KL stop; KL stop kept).
        lr_schedule: LrSchedule = LrSchedule::Constant, "-", Any("\"constant\", \"linear\", \"adaptive_kl\" or \"linear_kl\"");
        /// Adam epsilon. SB3.
        adam_eps: f64 = 1e-5, "-", Positive;
        /// Adam as one fused pass per parameter tensor (learner/src/fused/adam.rs)
        /// instead of burn's tensor operations: the same arithmetic, bit for
        /// bit (tested), faster. false: burn's own Adam.
        fused_adam: bool = true, "-", BOOL;
        /// Forward and backward of both networks as fused kernels
        /// (learner/src/fused: linear + bias + tanh per layer, the PPO losses'
        /// gradients by hand) instead of burn's autodiff operations: the same
        /// losses, equal within f32 rounding (tested), faster. false: burn's
        /// autodiff, for comparison.
        fused_update: bool = true, "-", BOOL;
        /// Threads of the fused update: each minibatch is cut into two fixed
        /// halves, run side by side on 2 threads or one after the other on 1,
        /// the same arithmetic either way (a resource: it changes speed, never
        /// results).
        learner_threads: usize = 2, "threads", Between(1, 2);
        /// Passes over each batch. SB3.
        epochs: usize = 10, "-", AtLeast(1);
        /// Minibatch size. SB3: 64.
        minibatch: usize = 64, "samples", AtLeast(1);
        /// Value-loss coefficient. SB3.
        vf_coef: f64 = 0.5, "-", NonNegative;
        /// Entropy coefficient. SB3.
        ent_coef: f64 = 0.0, "-", NonNegative;
        /// Global gradient-norm clip (actor and critic together). SB3.
        max_grad_norm: f64 = 0.5, "-", Positive;
        /// Epochs stop once the approximate KL of a minibatch exceeds 1.5 x
        /// this (SB3's rule). Paper: "max KL 0.075".
        target_kl: f64 = 0.075, "-", Positive;
        /// Initial log-std of the Gaussian policy. SB3.
        log_std_init: f64 = 0.0, "ln(action units)", Finite;
        /// Floor on the log-std: after each Adam step the parameter is
        /// clamped to it (workers sample, and both loss paths compute, with
        /// the clamped value). `-inf`: none (SB3).
        log_std_min: f64 = f64::NEG_INFINITY, "ln(action units)", FiniteOrNegInf;
        /// Behaviour-cloning warm start (DAPG's first stage): before the first
        /// update of a new run, the model-based baseline controller runs this
        /// many episodes from the training starts (environment seed `seed`,
        /// streams from 2^32 on: disjoint from the training environments' and
        /// from the evaluation's); the observation normalizer learns their
        /// observations, the actor's mean is fitted to the baseline's actions
        /// and the critic to its discounted returns (mean squared errors,
        /// Adam). 0: off (the paper: PPO from scratch).
        bc_episodes: usize = 0, "episodes", Between(0, 100_000);
        /// Passes of the warm start over its samples (minibatches of
        /// `ppo.minibatch`).
        bc_epochs: usize = 20, "-", AtLeast(1);
        /// Adam learning rate of the warm start.
        bc_learning_rate: f64 = 1e-3, "-", Positive;
        /// Rounds of the warm start: 1, behaviour cloning of the baseline's own
        /// episodes; each further round (DAgger, Ross et al. 2011) runs
        /// `bc_episodes` episodes more with the cloned policy acting
        /// (deterministically; each cut at twice the baseline's longest
        /// episode), labels every state it visits with the baseline's action there, and fits again on all samples so far (`bc_epochs`
        /// passes), so the clone learns to recover from its own mistakes.
        bc_rounds: usize = 1, "-", Between(1, 20);
        /// Hidden layer widths of actor and critic (tanh). Paper: 128-64-64.
        hidden: Vec<usize> = vec![128, 64, 64], "units", Named(|x: &Vec<usize>| !x.is_empty() && x.iter().all(|&h| h > 0), "one or more widths >= 1");
        /// Normalized observations are clipped to +-this. SB3.
        obs_clip: f64 = 10.0, "std devs", Positive;
        /// Training budget, all environments together (`--steps` overrides).
        total_steps: u64 = 5_000_000, "env steps", AtLeast(1);
        /// A checkpoint every this many updates (and at the end).
        checkpoint_every: usize = 10, "updates", AtLeast(1);
        /// Seed of the run (`--seed` overrides).
        seed: u64 = 0, "-", Any("any");
        /// Sim worker processes `learner train` starts unless `--workers` or
        /// `--single-process` says otherwise: a resource (one per core here), not
        /// a learning parameter. They must divide `ppo.envs`.
        workers: usize = 2, "processes", Between(1, 64);
        /// A deterministic evaluation every this many updates (and after the
        /// last): the policy's mean action on fixed starts drawn from
        /// `ppo.eval_seed`, never from the training environments' streams;
        /// logged as `eval/*` in the metrics, the best policy so far kept as
        /// `best.json` in the run folder (SB3's EvalCallback). 0: off.
        eval_every: usize = 10, "updates", Any(">= 0 (0: off)");
        /// Episodes per evaluation on a config with randomized starts (one
        /// on a fixed start: the episodes would all be the same).
        eval_episodes: usize = 10, "episodes", AtLeast(1);
        /// Evaluation episode k starts from environment seed `eval_seed + k`
        /// (training environments use `ppo.seed`, one stream each; the two
        /// must not meet: a run whose seed is in `eval_seed ..
        /// eval_seed + eval_episodes` is refused).
        eval_seed: u64 = 1_000_000, "-", Any("any");
        /// Opt-in early stop on a plateau: training ends (with a checkpoint)
        /// once this many evaluations in a row did not beat the best one. 0:
        /// never.
        eval_patience: usize = 0, "evaluations", Any(">= 0 (0: never stop early)");
        /// Policy versions a rollout may lag behind the learner. 0: synchronous
        /// PPO, as the paper; k > 0: each worker may publish up to k + 1
        /// rollouts on one version while the learner trains (asynchronous).
        max_policy_lag: usize = 0, "versions", Between(0, 16);
        /// TensorBoard event files in the run folder beside `metrics.jsonl`
        /// (`tensorboard --logdir runs`): every logged scalar under
        /// cleanrl's groups (`charts/`, `losses/`, `eval/`), the env steps as
        /// the step axis. false: none.
        tensorboard: bool = true, "-", BOOL;
    }
}

section! {
    /// `[baseline]`: the model-based controller (common/src/env/baseline.rs):
    /// `learner eval --controller baseline` and the behaviour-cloning warm start's
    /// teacher (`ppo.bc_episodes`).
    "baseline" BaselineSection / BaselinePatch {
        /// Arm joint tracking gain: each arm rate is this times the joint's
        /// distance to the IK solution. Assumption.
        joint: f64 = 2.0, "1/s", Positive;
        /// Cap on the arm's largest joint rate (the vector is scaled down as a
        /// whole). Assumption.
        max_joint_rate: f64 = 0.8, "rad/s", Positive;
        /// Base attitude gain: the base is turned back at this times its
        /// attitude error. Assumption.
        base: f64 = 2.0, "1/s", Positive;
        /// Cap on the commanded base angular rate. Assumption.
        max_base_rate: f64 = 0.3, "rad/s", Positive;
        /// Commands (env steps) between IK re-plans (each starts from the last
        /// solution).
        replan_every: u32 = 24, "steps", AtLeast(1);
        /// Arm angles (arm_joints order) the episode's first IK solve starts
        /// from. Empty: the episode's start angles. The UR5's wrist has two
        /// branches for a tool pose (wrist 2 positive or negative, wrist 1 and
        /// 3 turned by pi), and the home pose's wrist 2 = 0 lies between them,
        /// so a solve from the start angles ends on either; a start on one
        /// branch keeps each plan on it (a solve that misses by more than
        /// 1 mm or 0.01 rad from there falls back to the start angles).
        ik_start: Vec<f64> = Vec::new(), "rad", Named(|x: &Vec<f64>| x.iter().all(|v| v.is_finite()), "empty or one finite angle per task.arm_joints entry");
    }
}
