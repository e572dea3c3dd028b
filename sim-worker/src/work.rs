//! Worker mode (`sim-worker --run ID --worker K`): the loop of
//! [`rfsr_common::worker`] over `ipc::Service`, started and supervised by
//! `learner train --workers N`. Exits 0 when the learner says stop, non-zero
//! with one line on stderr on any error, and by itself when the learner dies.

use anyhow::Context;
use rfsr_common::env::EnvConfig;
use rfsr_common::transport::ipc;
use rfsr_common::worker::{run_worker, Start, WorkerOptions};
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

/// Parses `--start`: `fresh`, `latest` or `after:V`.
pub fn parse_start(s: &str) -> anyhow::Result<Start> {
    match s {
        "fresh" => Ok(Start::Fresh),
        "latest" => Ok(Start::Latest),
        _ => s
            .strip_prefix("after:")
            .and_then(|v| v.parse().ok())
            .map(Start::AfterVersion)
            .with_context(|| format!("--start {s}: expected fresh, latest or after:V")),
    }
}

/// Runs worker `worker` of run `run` until the learner says stop.
pub fn run(
    run: &str,
    worker: u32,
    config: &Path,
    state_dir: Option<PathBuf>,
    start: &str,
) -> anyhow::Result<()> {
    let start = parse_start(start)?;
    let config = EnvConfig::from_file(config)?;
    let opts = WorkerOptions {
        run: run.into(),
        worker,
        config,
        state_dir,
        start,
    };
    // Ctrl-C reaches the whole process group; the learner decides when the
    // workers stop (it publishes stop), so the worker ignores the signal.
    let _ = ctrlc::set_handler(|| {});
    let summary = run_worker::<ipc::Service>(&opts, &AtomicBool::new(false))
        .with_context(|| format!("sim worker {worker} of run {run}"))?;
    eprintln!(
        "sim worker {worker}: {} rollouts published ({} not delivered)",
        summary.rollouts, summary.undelivered
    );
    Ok(())
}
