//! The learner's integration tests, one binary (each test binary links
//! burn, iceoryx2 and zenoh again): a module per area, the shared helpers in
//! [`support`].

mod support;

mod async_mode;
mod cli;
mod eval_during_training;
mod full_disk;
mod fused;
mod learning;
mod pipeline;
mod remote;
mod remote_auth;
mod resume;
mod shipped;
mod signals;
mod teacher;
mod worker_count;
