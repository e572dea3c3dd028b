//! The RFSR environment (docs/DESIGN.md §4): task, rewards, vectorized stepping,
//! inverse kinematics, the model-based baseline controller and the
//! base-attitude safety layer, for any robot whose roles the config names
//! ([`Roles`]). The sizes they share live here, so that no two of them
//! import each other.

mod baseline;
mod bounds;
mod ik;
mod reward;
mod roles;
mod shield;
mod target;
mod task;
mod vec;

pub use crate::config::{
    ActionSection, ConfigError, ObservationKind, ObservationSection, PhysicsSection, PpoSection,
    ResetSection, RewardKind, RewardSection, RunConfig, TaskSection, DEFAULT_HOME,
};
pub use baseline::BaselineController;
pub use bounds::ObsBounds;
pub use ik::{reached, solve_ik, IkErrors, IkResult, IkSolver, UPRIGHT};
pub use reward::{penalty, reward, scheduled, Errors};
pub use roles::{RoleError, Roles};
pub use shield::{barrier, Barrier, Projector, Shield, ShieldGains};
pub use target::TargetMotion;
pub use task::{obs_dim, obs_names, target_rotation, Env, EnvError, EnvSnapshot, StepInfo};
pub use vec::{VecEnv, VecEnvSnapshot};

/// Length of the paper's observation for an arm of `arm_joints` joints: base
/// quaternion (4), arm joint angles, tool position (3), tool quaternion (4),
/// base angular velocity (3). 20 for the UR5.
pub const fn paper_obs_dim(arm_joints: usize) -> usize {
    4 + arm_joints + 3 + 4 + 3
}
