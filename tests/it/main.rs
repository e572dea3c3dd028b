//! rfsr's workspace-level integration tests of the library, one binary: a
//! module per law or area, the shared helpers in the `rfsr_tests` library
//! (`tests/lib.rs`).

mod collision;
mod contact;
mod dynamics_laws;
mod env_config;
mod env_task;
mod fuzz_inputs;
mod grasp;
mod moving_target;
mod obs_bounds;
mod observation;
mod physics_step;
mod randomize;
mod shield;
mod step_allocates_nothing;
mod urdf_errors;
