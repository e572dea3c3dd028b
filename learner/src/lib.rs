//! The learner as a library, one file per role (after rsl_rl's split):
//! [`runner`] (the training loop: gather → assemble batch → update → record →
//! checkpoint → publish), [`ppo`] (the algorithm; [`fused`]: its fused Adam), [`storage`] (rollout
//! validation, slots, batch assembly with GAE), [`metrics`] (records, episode
//! window, metrics files), [`supervisor`] (starting, restarting and stopping
//! the workers), [`checkpoint`] (the run state, saved and restored), and the
//! tools around training: [`eval`], [`sweep`], [`compare`], [`plot`],
//! [`bench`]; [`teacher`] (the behaviour-cloning warm start from the baseline);
//! [`tensorboard`] (the run's TensorBoard event file). The `learner` binary parses flags and calls in here.

pub mod batch;
pub mod bench;
pub mod checkpoint;
pub mod compare;
pub mod eval;
pub mod fused;
#[cfg(test)]
mod fused_against_burn;
pub mod metrics;
pub mod plot;
pub mod ppo;
pub mod runner;
pub mod schedule;
pub mod storage;
pub mod supervisor;
pub mod sweep;
pub mod teacher;
pub mod tensorboard;
