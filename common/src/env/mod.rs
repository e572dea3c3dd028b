//! The RFSR environment (docs/DESIGN.md §4): task, rewards, vectorized stepping,
//! inverse kinematics and the model-based baseline controller.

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
pub use task::{
    obs_dim, target_rotation, Env, EnvError, EnvSnapshot, StepInfo, ACTION_DIM, PAPER_OBS_DIM,
};
pub use vec::{VecEnv, VecEnvSnapshot};
