//! Worker mode (`sim-worker --run ID --worker K`): the loop of
//! [`rfsr_common::worker`] over `ipc::Service`, started and supervised by
//! `learner train --workers N`. Exits 0 when the learner says stop, non-zero
//! with one line on stderr on any error, and by itself when the learner dies.

use std::path::{Path, PathBuf};

/// Runs worker `worker` of run `run` until the learner says stop.
pub fn run(
    run: &str,
    worker: u32,
    config: &Path,
    state_dir: Option<PathBuf>,
    start: &str,
    acked: Option<u64>,
) -> anyhow::Result<()> {
    // Ctrl-C reaches the whole process group; the learner decides when the
    // workers stop (it publishes stop), so the worker ignores the signal.
    let _ = ctrlc::set_handler(|| {});
    rfsr_common::worker::run_process(run, worker, config, state_dir, start, acked)
        .map(|_| ())
        .map_err(anyhow::Error::msg)
}
