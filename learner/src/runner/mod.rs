//! The training loop (docs/DESIGN.md §5, §6), the same for worker threads and worker
//! processes: per update it gathers the workers' rollouts, assembles the batch,
//! runs the PPO update, publishes the new weights, records the metrics and
//! checkpoints when due. Each stage is a method of [`Runner`]; the state they
//! work on is the [`RunState`] of `checkpoint`; the workers are the
//! [`Supervisor`]'s; the rollouts live in the [`RolloutStore`].
//!
//! Run folder: `config.toml` (the merged config), `run.json`, `metrics.jsonl`
//! and `metrics.csv`, `checkpoint.json` with `optimizer-<update>-*.bpk`,
//! `workers/` (worker snapshots), training-curve PNGs. `--resume` continues bit
//! for bit where the checkpoint was.
//!
//! By role: `options` (what to train, what came of it), `control` (the stop
//! signal, the non-finite guard, evaluation, curriculum and plateau),
//! `remote` (the workers on other machines, one type whose no-op stands in
//! without the `remote` feature), `train` (setting a run up and down),
//! `update_loop` (the loop, a method per stage).

mod control;
mod options;
mod remote;
mod train;
mod update_loop;

pub use control::{
    best_eval, curriculum_stage, default_run_dir, evaluation, plateau, stop_on_signal,
    NonFiniteGuard,
};
pub use options::{Outcome, RemoteWorkers, Timing, TrainOptions};
pub use train::train;
