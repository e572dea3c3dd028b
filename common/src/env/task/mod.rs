//! One RFSR environment (docs/DESIGN.md §4): the paper's task on our simulator.
//!
//! Owns [`Env`]: reset (paper start or randomized), the action in [-1, 1]
//! (one entry per wheel, then per arm joint: [`Roles`]) scaled to wheel and
//! joint rate targets, the physics step, the three errors,
//! the observation and the reward, with *terminated* (success, or the base past
//! `task.base_limit`) and *truncated* (step cap) kept apart. A step reads: check
//! action, then `action.repeat` times: safety layer (`action.base_shield`,
//! opt-in) → scale → physics → kinematics → errors → reward → done flags.
//!
//! By role: [`Env`] and how it is built (`setup`), the reset (`reset`), the
//! step (`step`), the observation (`observe`), the snapshot (`snapshot`),
//! the capture (`grasp`).

mod grasp;
mod observe;
mod reset;
mod setup;
mod snapshot;
mod step;

pub use reset::{target_rotation, BASE_HEIGHT};
pub use setup::{Env, EnvError, StepInfo};
pub use snapshot::{EnvSnapshot, GraspSnapshot};
