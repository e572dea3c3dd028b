//! The RFSR environment (docs/DESIGN.md §4): task, rewards, vectorized stepping,
//! inverse kinematics, the model-based baseline controller and the
//! base-attitude safety layer. The sizes they share live here, so that no two
//! of them import each other.

mod baseline;
mod ik;
mod reward;
mod shield;
mod task;
mod vec;

pub use crate::config::{
    ActionSection, ConfigError, ObservationKind, ObservationSection, PhysicsSection, PpoSection,
    ResetSection, RewardKind, RewardSection, RunConfig, TaskSection, DEFAULT_HOME,
};
pub use baseline::BaselineController;
pub use ik::{reached, solve_ik, IkErrors, IkResult, IkSolver, UPRIGHT};
pub use reward::{penalty, reward, scheduled, Errors};
pub use shield::{barrier, project, shield_action, Barrier, ShieldGains};
pub use task::{obs_dim, target_rotation, Env, EnvError, EnvSnapshot, StepInfo};
pub use vec::{VecEnv, VecEnvSnapshot};

/// Reaction wheels: the first entries of the action.
pub const WHEELS: usize = 3;
/// Arm joints: the action's entries after the wheels, and the observation's
/// joint angles.
pub const ARM_JOINTS: usize = 6;
/// Number of actions: the wheels, then the arm joints.
pub const ACTION_DIM: usize = WHEELS + ARM_JOINTS;
/// Length of the paper's observation: base quaternion (4), arm joint angles,
/// tool position (3), tool quaternion (4), base angular velocity (3).
pub const PAPER_OBS_DIM: usize = 4 + ARM_JOINTS + 3 + 4 + 3;
