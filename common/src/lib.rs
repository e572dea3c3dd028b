//! rfsr as a library, in layers that each consumer takes as features.
//!
//! Always: spatial algebra ([`spatial`]), the robot model loaded from URDF
//! ([`model`]), floating-base rigid-body dynamics in Pinocchio's conventions
//! ([`dynamics`]), the physics step with coupled implicit velocity motors
//! ([`physics`]), distances between surfaces ([`collision`]), the RFSR
//! environment ([`env`]), the run config ([`config`]),
//! learning numerics ([`rl`]), durable file writes ([`fsio`]) and every
//! iceoryx2 name of a run ([`names`]).
//! Feature `nn` (burn): the policy network ([`policy`]) and its checkpoint file
//! ([`checkpoint`]). Feature `onnx` (prost): the policy as an ONNX graph
//! ([`onnx`]). Feature `render` (plotters): the staging drawing
//! ([`staging`]). Feature `pipeline` (iceoryx2): rollouts ([`rollout`]), the
//! transport ([`transport`]) and the sim worker ([`worker`]). Feature `remote`
//! (zenoh): workers on other machines ([`link`]).
//! All physical quantities are SI (m, kg, s, rad, N, N m) in f64.

#[cfg(feature = "nn")]
pub mod checkpoint;
pub mod collision;
pub mod config;
pub mod dynamics;
pub mod env;
pub mod fsio;
#[cfg(feature = "remote")]
pub mod link;
pub mod model;
pub mod names;
#[cfg(feature = "onnx")]
pub mod onnx;
pub mod physics;
#[cfg(feature = "nn")]
pub mod policy;
pub mod rl;
#[cfg(feature = "pipeline")]
pub mod rollout;
pub mod spatial;
#[cfg(feature = "render")]
pub mod staging;
#[cfg(feature = "pipeline")]
pub mod transport;
#[cfg(feature = "pipeline")]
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
