//! `sim-worker join --connect ENDPOINT`: a worker on another machine joins the
//! run listening there ([`rfsr_common::link::join`]) and reports on stderr what
//! it joined and, at the end, what it did. Ctrl-C leaves the run (the learner
//! counts the worker as lost and waits for another to join in its place). A
//! worker that loses the learner (its connection cut, say) joins the same run
//! again, until `--timeout` passes without an answer.

use rfsr_common::link::{build_id, join, JoinOptions, LinkError};
use rfsr_common::worker::WorkerError;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// Joins, works until the run ends, reports.
pub fn run(
    connect: String,
    timeout: f64,
    run: Option<String>,
    zenoh_config: Option<PathBuf>,
) -> anyhow::Result<()> {
    anyhow::ensure!(
        timeout.is_finite() && timeout > 0.0,
        "--timeout must be a positive number of seconds"
    );
    let stop = Arc::new(AtomicBool::new(false));
    let on_signal = stop.clone();
    let _ = ctrlc::set_handler(move || on_signal.store(true, Ordering::SeqCst));
    let opts = JoinOptions {
        connect: connect.clone(),
        timeout: Duration::from_secs_f64(timeout),
        run,
        zenoh_config,
        build: build_id(option_env!("RFSR_GIT_COMMIT").filter(|c| !c.is_empty())),
        domain: None,
        tamper: None,
    };
    eprintln!(
        "joining the run at {connect} (up to {timeout:.0} s) as {}",
        opts.build
    );
    let mut opts = opts;
    let joined = loop {
        let joined = join(&opts, &stop, |r| {
            eprintln!(
                "joined run {} at {connect}: worker {} of {}, {} bytes of config, {} bytes of robot description",
                r.run,
                r.slot,
                r.workers,
                r.config.len(),
                r.urdf.len()
            );
        });
        match joined {
            Err(LinkError::Worker(WorkerError::LearnerGone(run))) => {
                eprintln!("lost the learner of run {run}; joining it again (up to {timeout:.0} s)");
                opts.run = Some(run);
            }
            other => break other?,
        }
    };
    eprintln!(
        "sim worker {} of run {}: {} rollouts published ({} not delivered); {}",
        joined.reply.slot,
        joined.reply.run,
        joined.summary.rollouts,
        joined.summary.undelivered,
        if stop.load(Ordering::SeqCst) {
            "left on Ctrl-C"
        } else {
            "the run ended"
        }
    );
    Ok(())
}
