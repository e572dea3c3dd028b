//! The run config (`configs/*.toml`): physics, task, action scaling, reward,
//! resets and observation. Every field has a documented default, unit and source
//! (paper or assumption); unknown keys, wrong types and out-of-range values are
//! errors naming the key (and, from the TOML parser, the line).

use crate::physics::{Integrator, PhysicsConfig};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Why a config could not be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("unable to read the config {path} since {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The reason.
        source: std::io::Error,
    },
    /// Not valid TOML, an unknown key or a wrong type (the parser names the key
    /// and the line).
    #[error("unable to parse the config{} since {message}", path.as_ref().map(|p| format!(" {}", p.display())).unwrap_or_default())]
    Parse {
        /// The file, if read from one.
        path: Option<PathBuf>,
        /// The parser's message (with line and column).
        message: String,
    },
    /// A value outside its allowed range.
    #[error("config key `{key}` = {value} is out of range: {expected}")]
    OutOfRange {
        /// Dotted key, e.g. `reward.threshold`.
        key: &'static str,
        /// The value as written.
        value: String,
        /// What is allowed.
        expected: &'static str,
    },
}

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

/// What the policy observes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ObservationKind {
    /// The paper's 20-D vector (SPEC §4).
    Paper,
    /// The 20 paper entries, then the target position (3) and quaternion (4), then
    /// optionally joint rates (6) and wheel speeds (3).
    Extended,
}

/// `[physics]`: the physics step.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PhysicsSection {
    /// Step length [s]. Default 1/240 (PyBullet's default, which the paper used).
    pub dt: f64,
    /// `"semi_implicit_euler"` (default) or `"rk4"`. Assumption.
    pub integrator: Integrator,
    /// Correct the base twist each step so total momentum is conserved exactly.
    /// Default true. Assumption.
    pub conserve_momentum: bool,
    /// Robot description, relative to the config file's folder. Default
    /// `"../assets/rfsr.urdf"`.
    pub urdf: PathBuf,
}

impl Default for PhysicsSection {
    fn default() -> Self {
        let p = PhysicsConfig::default();
        Self {
            dt: p.dt,
            integrator: p.integrator,
            conserve_momentum: p.conserve_momentum,
            urdf: PathBuf::from("../assets/rfsr.urdf"),
        }
    }
}

/// `[task]`: target, success and episode length.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TaskSection {
    /// Target position in the world [m]. Default (-0.25, 0.6, 1.25) (paper).
    pub target_position: [f64; 3],
    /// Rotation of the tool about its approach axis at the target [rad]; the
    /// approach axis (the ee frame's x) points along world +z (grasp from below).
    /// Default 0: the tool's y axis along world +x. Assumption.
    pub target_roll: f64,
    /// Success when the position error is below this [m]. Default 0.15 (paper).
    pub success_position: f64,
    /// ... and the end-effector orientation error below this [rad]. Default 0.15 (paper).
    pub success_orientation: f64,
    /// ... and the base attitude error below this [rad]. Default 0.15 (paper).
    pub success_base: f64,
    /// Episode cap [steps]; reaching it truncates. Default 5000 (paper).
    pub max_steps: u32,
    /// The URDF frame that is the tool. Default `"ee_link"`.
    pub tool_frame: String,
    /// The reaction-wheel joints, in action order. Default rw_x/y/z_joint.
    pub wheel_joints: [String; 3],
    /// The arm joints, in action and observation order. Default the UR5's six.
    pub arm_joints: [String; 6],
}

impl Default for TaskSection {
    fn default() -> Self {
        Self {
            target_position: [-0.25, 0.6, 1.25],
            target_roll: 0.0,
            success_position: 0.15,
            success_orientation: 0.15,
            success_base: 0.15,
            max_steps: 5000,
            tool_frame: "ee_link".into(),
            wheel_joints: ["rw_x_joint", "rw_y_joint", "rw_z_joint"].map(String::from),
            arm_joints: [
                "shoulder_pan_joint",
                "shoulder_lift_joint",
                "elbow_joint",
                "wrist_1_joint",
                "wrist_2_joint",
                "wrist_3_joint",
            ]
            .map(String::from),
        }
    }
}

/// `[action]`: scaling of the policy's [-1, 1] outputs to motor rate targets.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ActionSection {
    /// Wheel rate target at action 1 [rad/s]. Default 600 (the wheels' limit). Assumption.
    pub wheel_speed: f64,
    /// Arm joint rate target at action 1 [rad/s]. Default 1.0. Assumption.
    pub joint_speed: f64,
}

impl Default for ActionSection {
    fn default() -> Self {
        Self {
            wheel_speed: 600.0,
            joint_speed: 1.0,
        }
    }
}

/// `[reward]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RewardSection {
    /// `"scheduled"` (default; paper), `"norm"` or `"log"`.
    pub kind: RewardKind,
    /// Error level separating the scheduled table's branches [m or rad]. Default 0.3 (paper).
    pub threshold: f64,
    /// Eq. 10 overall penalty factor. Default 0.25 (paper).
    pub penalty_scale: f64,
    /// Eq. 10 weight of |ω_B| [per rad/s]. Default 0.1 (paper).
    pub base_rate_weight: f64,
    /// Eq. 10 weight of |a_t - a_{t-1}| (normalised action units). Default 0.1 (paper).
    pub action_change_weight: f64,
    /// Paid once on success. Default 100. Assumption.
    pub success_bonus: f64,
    /// Eq. 11/12 weight `a` of the position error. Default 1. Assumption.
    pub a: f64,
    /// Eq. 11/12 weight `b` of the end-effector orientation error. Default 1. Assumption.
    pub b: f64,
    /// Eq. 11/12 weight `c` of the base attitude error. Default 1. Assumption.
    pub c: f64,
    /// Eq. 12 guard: each log's argument is at least this. Default 1e-3. Assumption.
    pub log_floor: f64,
}

impl Default for RewardSection {
    fn default() -> Self {
        Self {
            kind: RewardKind::Scheduled,
            threshold: 0.3,
            penalty_scale: 0.25,
            base_rate_weight: 0.1,
            action_change_weight: 0.1,
            success_bonus: 100.0,
            a: 1.0,
            b: 1.0,
            c: 1.0,
            log_floor: 1e-3,
        }
    }
}

/// `[reset]`: the start state of each episode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ResetSection {
    /// Arm joint angles at the start [rad], UR5 order (pan, lift, elbow, wrist 1-3).
    /// Default (0, -1.2, -2.4, -2.4, 0, 0): folded elbow-up, the tool 0.50 m from
    /// the target and 1.59 rad from its orientation. Assumption (the paper gives
    /// none; from the first choice, (0, -1.2, 2.0, -0.8, 0, 0) at 0.90 m, PPO
    /// did not learn: docs/RESULTS.md).
    pub home_joints: [f64; 6],
    /// Uniform noise on each arm joint at reset [rad], ±. Default 0.
    pub joint_noise: f64,
    /// Random base attitude at reset: rotation angle up to this [rad] about a
    /// random axis. Default 0.
    pub base_attitude_noise: f64,
    /// Uniform noise on each target coordinate [m], ±. Default 0.
    pub target_position_noise: f64,
    /// Random target orientation: rotation up to this [rad] about a random axis.
    /// Default 0.
    pub target_orientation_noise: f64,
}

impl Default for ResetSection {
    fn default() -> Self {
        Self {
            home_joints: DEFAULT_HOME,
            joint_noise: 0.0,
            base_attitude_noise: 0.0,
            target_position_noise: 0.0,
            target_orientation_noise: 0.0,
        }
    }
}

/// The default folded arm pose [rad] (see [`ResetSection::home_joints`]).
pub const DEFAULT_HOME: [f64; 6] = [0.0, -1.2, -2.4, -2.4, 0.0, 0.0];

/// `[observation]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ObservationSection {
    /// `"paper"` (default, 20-D) or `"extended"`.
    pub kind: ObservationKind,
    /// Extended only: append the 6 arm joint rates [rad/s]. Default false.
    pub joint_rates: bool,
    /// Extended only: append the 3 wheel speeds [rad/s]. Default false.
    pub wheel_speeds: bool,
}

impl Default for ObservationSection {
    fn default() -> Self {
        Self {
            kind: ObservationKind::Paper,
            joint_rates: false,
            wheel_speeds: false,
        }
    }
}

/// `[ppo]`: the learner (paper §4.3 where it speaks, stable-baselines3's
/// defaults where it is silent; SPEC §5).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PpoSection {
    /// Steps per environment per update ("buffer size"). Paper: 512.
    pub n_steps: usize,
    /// Environments stepped together by one worker. Default 8. Assumption.
    pub envs_per_worker: usize,
    /// Discount. Default 0.99 (SB3).
    pub gamma: f64,
    /// GAE λ. Default 0.95 (SB3).
    pub gae_lambda: f64,
    /// PPO clip range. Paper: 0.2.
    pub clip: f64,
    /// Adam learning rate. Paper: 3e-4.
    pub learning_rate: f64,
    /// Adam ε. Default 1e-5 (SB3).
    pub adam_eps: f64,
    /// Passes over each rollout. Default 10 (SB3).
    pub epochs: usize,
    /// Minibatch size [samples]. Default 64 (SB3).
    pub minibatch: usize,
    /// Value-loss coefficient. Default 0.5 (SB3).
    pub vf_coef: f64,
    /// Entropy coefficient. Default 0.0 (SB3).
    pub ent_coef: f64,
    /// Global gradient-norm clip. Default 0.5 (SB3).
    pub max_grad_norm: f64,
    /// Epochs stop once the approximate KL exceeds 1.5 x this. Paper: 0.075.
    pub target_kl: f64,
    /// Initial log-std of the Gaussian policy. Default 0 (SB3).
    pub log_std_init: f64,
    /// Hidden layer widths of actor and critic. Paper: [128, 64, 64].
    pub hidden: Vec<usize>,
    /// Normalized observations are clipped to ±this. Default 10 (SB3).
    pub obs_clip: f64,
    /// Environment steps to train for (all environments together). Default 5e6.
    pub total_steps: u64,
    /// A checkpoint every this many updates. Default 10.
    pub checkpoint_every: usize,
    /// Seed of the run. Default 0.
    pub seed: u64,
    /// Sim worker processes `learner train` starts unless `--workers` or
    /// `--single-process` says otherwise. Default 2 (one per core here).
    pub workers: usize,
    /// Policy versions a rollout may lag behind the learner. 0 (default):
    /// synchronous PPO, as the paper; k > 0: each worker may publish up to k + 1
    /// rollouts on one version while the learner trains (asynchronous).
    pub max_policy_lag: usize,
}

impl Default for PpoSection {
    fn default() -> Self {
        Self {
            n_steps: 512,
            envs_per_worker: 8,
            gamma: 0.99,
            gae_lambda: 0.95,
            clip: 0.2,
            learning_rate: 3e-4,
            adam_eps: 1e-5,
            epochs: 10,
            minibatch: 64,
            vf_coef: 0.5,
            ent_coef: 0.0,
            max_grad_norm: 0.5,
            target_kl: 0.075,
            log_std_init: 0.0,
            hidden: vec![128, 64, 64],
            obs_clip: 10.0,
            total_steps: 5_000_000,
            checkpoint_every: 10,
            seed: 0,
            workers: 2,
            max_policy_lag: 0,
        }
    }
}

/// A whole run config. Sections the environment does not own (e.g. `[ppo]`)
/// are added by the crates that use them.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EnvConfig {
    /// Another config file this one starts from (relative to this file's
    /// folder): its keys, overridden by this file's. Resolved by
    /// [`EnvConfig::from_file`]; never written back (a run folder keeps the
    /// merged config).
    #[serde(skip_serializing)]
    pub extends: Option<PathBuf>,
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
    /// Observation.
    pub observation: ObservationSection,
    /// Learner.
    pub ppo: PpoSection,
}

/// The TOML table of the config file `path`, merged over the one it `extends`;
/// each file's keys and types are checked on its own text first, so errors
/// name that file and line.
fn merged_table(path: &Path, depth: usize) -> Result<toml::Table, ConfigError> {
    let parse = |message: String| ConfigError::Parse {
        path: Some(path.to_path_buf()),
        message,
    };
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let own: EnvConfig = toml::from_str(&text).map_err(|e| parse(e.to_string()))?;
    let mut table: toml::Table = toml::from_str(&text).map_err(|e| parse(e.to_string()))?;
    let dir = std::path::absolute(path.parent().unwrap_or(Path::new("."))).map_err(|source| {
        ConfigError::Io {
            path: path.to_path_buf(),
            source,
        }
    })?;
    if table.get("physics").and_then(|p| p.get("urdf")).is_some() && own.physics.urdf.is_relative()
    {
        let full = dir.join(&own.physics.urdf).to_string_lossy().into_owned();
        table["physics"]["urdf"] = toml::Value::String(full);
    }
    let Some(base) = own.extends else {
        return Ok(table);
    };
    table.remove("extends");
    if depth >= 8 {
        return Err(parse(format!(
            "`extends` goes more than 8 files deep (a cycle?) at {}",
            base.display()
        )));
    }
    let mut merged = merged_table(&dir.join(base), depth + 1)?;
    merge(&mut merged, table);
    Ok(merged)
}

/// Overrides `base` with `top`, section by section.
fn merge(base: &mut toml::Table, top: toml::Table) {
    for (key, value) in top {
        match (base.get_mut(&key), value) {
            (Some(toml::Value::Table(b)), toml::Value::Table(t)) => merge(b, t),
            (_, value) => {
                base.insert(key, value);
            }
        }
    }
}

fn check(
    ok: bool,
    key: &'static str,
    value: impl ToString,
    expected: &'static str,
) -> Result<(), ConfigError> {
    if ok {
        Ok(())
    } else {
        Err(ConfigError::OutOfRange {
            key,
            value: value.to_string(),
            expected,
        })
    }
}

fn positive(x: f64) -> bool {
    x.is_finite() && x > 0.0
}

fn non_negative(x: f64) -> bool {
    x.is_finite() && x >= 0.0
}

impl EnvConfig {
    /// Parses TOML text and validates it.
    pub fn from_toml_str(text: &str) -> Result<EnvConfig, ConfigError> {
        let config: EnvConfig = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: None,
            message: e.to_string(),
        })?;
        config.validate()?;
        Ok(config)
    }

    /// Reads a config file; `physics.urdf` is resolved against the folder of the
    /// file that names it; `extends = "other.toml"` starts from another file
    /// (up to 8 deep).
    pub fn from_file(path: impl AsRef<Path>) -> Result<EnvConfig, ConfigError> {
        let path = path.as_ref();
        let table = merged_table(path, 0)?;
        let mut config: EnvConfig =
            toml::Value::Table(table)
                .try_into()
                .map_err(|e: toml::de::Error| ConfigError::Parse {
                    path: Some(path.to_path_buf()),
                    message: e.to_string(),
                })?;
        config.extends = None;
        if config.physics.urdf.is_relative() {
            // The default, relative to the file read.
            let dir = path.parent().unwrap_or(Path::new("."));
            config.physics.urdf = dir.join(&config.physics.urdf);
        }
        config.validate()?;
        // Absolute, so that a copy of the config (a run folder's config.toml)
        // names the same file wherever it lies.
        if let Ok(full) = std::fs::canonicalize(&config.physics.urdf) {
            config.physics.urdf = full;
        }
        Ok(config)
    }

    /// The paper's setup with the repository's robot (for tests and tools).
    pub fn paper() -> EnvConfig {
        let mut c = EnvConfig::default();
        c.physics.urdf = crate::model::default_urdf_path();
        c
    }

    /// Checks every range; the first violation is the error.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let p = &self.physics;
        check(
            positive(p.dt) && p.dt <= 0.1,
            "physics.dt",
            p.dt,
            "a step in (0, 0.1] s",
        )?;
        let t = &self.task;
        check(
            t.target_position.iter().all(|x| x.is_finite()),
            "task.target_position",
            format!("{:?}", t.target_position),
            "finite coordinates [m]",
        )?;
        check(
            t.target_roll.is_finite(),
            "task.target_roll",
            t.target_roll,
            "a finite angle [rad]",
        )?;
        check(
            positive(t.success_position),
            "task.success_position",
            t.success_position,
            "> 0 m",
        )?;
        check(
            positive(t.success_orientation),
            "task.success_orientation",
            t.success_orientation,
            "> 0 rad",
        )?;
        check(
            positive(t.success_base),
            "task.success_base",
            t.success_base,
            "> 0 rad",
        )?;
        check(t.max_steps > 0, "task.max_steps", t.max_steps, ">= 1 step")?;
        let a = &self.action;
        check(
            positive(a.wheel_speed),
            "action.wheel_speed",
            a.wheel_speed,
            "> 0 rad/s",
        )?;
        check(
            positive(a.joint_speed),
            "action.joint_speed",
            a.joint_speed,
            "> 0 rad/s",
        )?;
        let r = &self.reward;
        check(
            positive(r.threshold),
            "reward.threshold",
            r.threshold,
            "> 0",
        )?;
        check(
            non_negative(r.penalty_scale),
            "reward.penalty_scale",
            r.penalty_scale,
            ">= 0",
        )?;
        check(
            non_negative(r.base_rate_weight),
            "reward.base_rate_weight",
            r.base_rate_weight,
            ">= 0",
        )?;
        check(
            non_negative(r.action_change_weight),
            "reward.action_change_weight",
            r.action_change_weight,
            ">= 0",
        )?;
        check(
            r.success_bonus.is_finite(),
            "reward.success_bonus",
            r.success_bonus,
            "finite",
        )?;
        check(positive(r.a), "reward.a", r.a, "> 0")?;
        check(positive(r.b), "reward.b", r.b, "> 0")?;
        check(positive(r.c), "reward.c", r.c, "> 0")?;
        check(
            positive(r.log_floor),
            "reward.log_floor",
            r.log_floor,
            "> 0",
        )?;
        let s = &self.reset;
        check(
            s.home_joints.iter().all(|x| x.is_finite()),
            "reset.home_joints",
            format!("{:?}", s.home_joints),
            "finite angles [rad]",
        )?;
        check(
            non_negative(s.joint_noise),
            "reset.joint_noise",
            s.joint_noise,
            ">= 0 rad",
        )?;
        check(
            non_negative(s.base_attitude_noise) && s.base_attitude_noise <= std::f64::consts::PI,
            "reset.base_attitude_noise",
            s.base_attitude_noise,
            "in [0, pi] rad",
        )?;
        check(
            non_negative(s.target_position_noise),
            "reset.target_position_noise",
            s.target_position_noise,
            ">= 0 m",
        )?;
        check(
            non_negative(s.target_orientation_noise)
                && s.target_orientation_noise <= std::f64::consts::PI,
            "reset.target_orientation_noise",
            s.target_orientation_noise,
            "in [0, pi] rad",
        )?;
        let l = &self.ppo;
        check(l.n_steps > 0, "ppo.n_steps", l.n_steps, ">= 1")?;
        check(
            l.envs_per_worker > 0,
            "ppo.envs_per_worker",
            l.envs_per_worker,
            ">= 1",
        )?;
        check(
            l.gamma > 0.0 && l.gamma <= 1.0,
            "ppo.gamma",
            l.gamma,
            "in (0, 1]",
        )?;
        check(
            (0.0..=1.0).contains(&l.gae_lambda),
            "ppo.gae_lambda",
            l.gae_lambda,
            "in [0, 1]",
        )?;
        check(positive(l.clip), "ppo.clip", l.clip, "> 0")?;
        check(
            positive(l.learning_rate),
            "ppo.learning_rate",
            l.learning_rate,
            "> 0",
        )?;
        check(positive(l.adam_eps), "ppo.adam_eps", l.adam_eps, "> 0")?;
        check(l.epochs > 0, "ppo.epochs", l.epochs, ">= 1")?;
        check(l.minibatch > 0, "ppo.minibatch", l.minibatch, ">= 1")?;
        check(non_negative(l.vf_coef), "ppo.vf_coef", l.vf_coef, ">= 0")?;
        check(non_negative(l.ent_coef), "ppo.ent_coef", l.ent_coef, ">= 0")?;
        check(
            positive(l.max_grad_norm),
            "ppo.max_grad_norm",
            l.max_grad_norm,
            "> 0",
        )?;
        check(positive(l.target_kl), "ppo.target_kl", l.target_kl, "> 0")?;
        check(
            l.log_std_init.is_finite(),
            "ppo.log_std_init",
            l.log_std_init,
            "finite",
        )?;
        check(
            !l.hidden.is_empty() && l.hidden.iter().all(|&h| h > 0),
            "ppo.hidden",
            format!("{:?}", l.hidden),
            "one or more widths >= 1",
        )?;
        check(positive(l.obs_clip), "ppo.obs_clip", l.obs_clip, "> 0")?;
        check(l.total_steps > 0, "ppo.total_steps", l.total_steps, ">= 1")?;
        check(
            l.checkpoint_every > 0,
            "ppo.checkpoint_every",
            l.checkpoint_every,
            ">= 1",
        )?;
        check(
            (1..=64).contains(&l.workers),
            "ppo.workers",
            l.workers,
            "1 to 64",
        )?;
        check(
            l.max_policy_lag <= 16,
            "ppo.max_policy_lag",
            l.max_policy_lag,
            "0 to 16",
        )?;
        let o = &self.observation;
        let extras = o.joint_rates || o.wheel_speeds;
        check(
            o.kind == ObservationKind::Extended || !extras,
            "observation.joint_rates",
            extras,
            "only with observation.kind = \"extended\"",
        )?;
        let randomized_target = s.target_position_noise > 0.0 || s.target_orientation_noise > 0.0;
        check(
            o.kind == ObservationKind::Extended || !randomized_target,
            "observation.kind",
            "\"paper\"",
            "\"extended\" when the target is randomized (the policy must see it)",
        )?;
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
    }
}
