//! Worker mode (`sim-worker --run ID --worker K`): the loop of
//! [`rfsr_common::worker`] over `ipc::Service`, started and supervised by
//! `learner train --workers N` (the learner's hidden `learner worker` takes the
//! same [`WorkerArgs`]). Exits 0 when the learner says stop, non-zero with one
//! line on stderr on any error, and by itself when the learner dies.

use std::path::PathBuf;

/// Worker-mode flags (one definition for `sim-worker` and `learner worker`).
#[derive(Clone, Debug, clap::Args)]
pub struct WorkerArgs {
    /// Worker mode: the run id the learner created the services under.
    #[arg(long, requires = "worker")]
    pub run: Option<String>,
    /// Worker mode: this worker's id (its seed stream).
    #[arg(long, requires = "run")]
    pub worker: Option<u32>,
    /// Worker mode: the run config (default configs/paper.toml).
    #[arg(long, default_value = "configs/paper.toml")]
    pub config: PathBuf,
    /// Worker mode: folder for this worker's snapshots.
    #[arg(long)]
    pub state_dir: Option<PathBuf>,
    /// Worker mode: `fresh`, `latest` (the latest snapshot) or `after:V` (the
    /// snapshot after the rollout of policy version V).
    #[arg(long, default_value = "fresh")]
    pub start: String,
    /// Worker mode, on a restart: the last sequence number the learner accepted.
    #[arg(long)]
    pub acked: Option<u64>,
}

/// Runs the worker the flags name until the learner says stop.
pub fn run(args: &WorkerArgs) -> anyhow::Result<()> {
    let (Some(run), Some(worker)) = (&args.run, args.worker) else {
        anyhow::bail!("nothing to do: give a subcommand (see --help) or --run ID --worker K");
    };
    // Ctrl-C reaches the whole process group; the learner decides when the
    // workers stop (it publishes stop), so the worker ignores the signal.
    let _ = ctrlc::set_handler(|| {});
    rfsr_common::worker::run_process(
        run,
        worker,
        &args.config,
        args.state_dir.clone(),
        &args.start,
        args.acked,
    )
    .map(|_| ())
    .map_err(anyhow::Error::msg)
}
