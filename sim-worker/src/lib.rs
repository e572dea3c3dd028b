//! The sim-worker as a library: each `sim-worker` subcommand is a module with a
//! `run` function (`join`: a worker on another machine), so tests and other tools can call them directly. Worker mode
//! (`sim-worker --run ID --worker K ...`) is `rfsr_common::worker`: the learner
//! and this binary meet only through `rfsr_common`.

pub mod bench;
pub mod bench_ipc;
pub mod dynamics;
pub mod join;
pub mod replay;

use anyhow::Context;
use rfsr_common::model::default_urdf_path;
use rfsr_common::Model;
use std::path::Path;

/// Loads the robot from `urdf`, or the repository's `assets/rfsr.urdf`.
pub fn load_model(urdf: Option<&Path>) -> anyhow::Result<Model> {
    let path = urdf
        .map(Path::to_path_buf)
        .unwrap_or_else(default_urdf_path);
    Model::from_urdf_file(&path)
        .context("unable to start since the robot model could not be loaded")
}
