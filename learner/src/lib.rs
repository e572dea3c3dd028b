//! The learner as a library: the PPO update ([`ppo`]), single-process training
//! ([`train`]), checkpoints ([`checkpoint`]) and evaluation ([`eval`]). The `learner` binary parses flags and calls in here.

pub mod bench;
pub mod checkpoint;
pub mod eval;
pub mod plot;
pub mod ppo;
pub mod staging;
pub mod train;
