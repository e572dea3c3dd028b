//! The learner as a library: the PPO update ([`ppo`]) and single-process training
//! ([`train`]). The `learner` binary parses flags and calls in here.

pub mod ppo;
pub mod train;
