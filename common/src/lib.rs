//! rfsr as a library.
//!
//! Everything the two binaries (`sim-worker`, `learner`) do lives here so that tests
//! reach it: spatial algebra ([`spatial`]), the robot model loaded from URDF
//! ([`model`]), floating-base rigid-body dynamics in Pinocchio's conventions
//! ([`dynamics`]), the physics step with coupled implicit velocity motors
//! ([`physics`]), the RFSR environment ([`env`]), the run config ([`config`]),
//! the policy network ([`policy`]), learning numerics ([`rl`]), rollouts
//! ([`rollout`]), the iceoryx2 pipeline ([`transport`]) and its link to workers
//! on other machines ([`link`]), the sim worker and its contract with the
//! learner ([`worker`]) and durable file writes ([`fsio`]).
//! All physical quantities are SI (m, kg, s, rad, N, N m) in f64.

pub mod config;
pub mod dynamics;
pub mod env;
pub mod fsio;
pub mod link;
pub mod model;
pub mod physics;
pub mod policy;
pub mod rl;
pub mod rollout;
pub mod spatial;
pub mod transport;
pub mod worker;

pub use dynamics::Data;
pub use model::{Model, ModelError};
pub use physics::{Integrator, PhysicsConfig, PhysicsError, Simulator, State};

/// An error and its causes, each once, joined by ": " (what anyhow's `{:#}`
/// prints): for errors that travel as text (a worker's exit line).
pub fn error_chain(e: &dyn std::error::Error) -> String {
    let mut out = e.to_string();
    let mut cause = e.source();
    while let Some(c) = cause {
        out.push_str(": ");
        out.push_str(&c.to_string());
        cause = c.source();
    }
    out
}
