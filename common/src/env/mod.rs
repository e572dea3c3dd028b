//! The RFSR environment (docs/DESIGN.md §4): task, rewards, vectorized stepping,
//! inverse kinematics, the model-based baseline controller and the
//! base-attitude safety layer, for any robot whose roles the config names
//! ([`Roles`]), and the observation's layout ([`ObsLayout`]) that every
//! view of the observation derives from.

mod baseline;
mod bounds;
mod capture;
mod client;
mod contact;
mod ik;
mod observation;
mod reward;
mod roles;
mod shield;
mod target;
mod task;
mod vec;

pub use baseline::BaselineController;
pub use bounds::ObsBounds;
pub use capture::{client_momentum, wheel_budget, GraspFailure, GraspStatus, Held};
pub use client::ClientBody;
pub use contact::{collision_set, Contact, ContactCheck};
pub use ik::{
    reached, solve_ik, IkErrors, IkResult, IkSettings, IkSolver, BASELINE_PLAN, REACH_CHECK,
    UPRIGHT,
};
pub use observation::{obs_dim, obs_names, Bound, NoiseDraw, ObsGroup, ObsLayout, Quantity};
pub use reward::{penalty, reward, scheduled, Errors};
pub use roles::{RoleError, Roles};
pub use shield::{barrier, Barrier, MomentumMap, Projector, Shield, ShieldGains};
pub use target::TargetMotion;
pub use task::{target_rotation, Env, EnvError, EnvSnapshot, GraspSnapshot, StepInfo, BASE_HEIGHT};
pub use vec::{VecEnv, VecEnvSnapshot};
