//! The learner's integration tests, one binary (each test binary links
//! burn, iceoryx2 and zenoh again): a module per area, the shared helpers in
//! [`support`]. The remote workers' tests are a binary of their own
//! (`tests/remote/`): in one process with the rest, the file descriptors
//! the other runs leave open ran a relay test out of them (EMFILE at 20 000).

mod support;

mod async_mode;
mod cli;
mod eval_during_training;
mod full_disk;
mod fused;
mod learning;
mod pipeline;
mod resume;
mod shipped;
mod signals;
mod teacher;
mod worker_count;
