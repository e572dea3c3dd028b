//! The learner as a library: the PPO update ([`ppo`]), training ([`train`]),
//! checkpoints ([`checkpoint`]), evaluation ([`eval`]) and run comparison ([`compare`]). The `learner` binary parses flags and calls in here.

pub mod bench;
pub mod checkpoint;
pub mod compare;
pub mod eval;
pub mod plot;
pub mod ppo;
pub mod staging;
pub mod train;
