//! A sim worker's loop, the same in a `sim-worker` process (over
//! [`ipc::Service`](crate::transport::ipc::Service)) and in a thread of
//! single-process mode (over [`local::Service`](crate::transport::local::Service)):
//! wait for weights → step the environments, writing the rollout in place into
//! a loaned sample → publish → save a snapshot of the environments.
//!
//! Synchronisation: a worker publishes at most `rollouts_per_version` rollouts
//! with one policy version, then sleeps until newer weights arrive (1 =
//! synchronous PPO). The snapshot written after each rollout is collected and
//! before it is sent is what a restarted worker (or `learner train --resume`)
//! continues from: a rollout lost mid-collection is collected again bit for bit
//! (same state, stream and weights); one the learner holds is never collected
//! twice; one that died between snapshot and send (the learner says what it
//! accepted, `acked`) is replaced by the next.

use crate::env::{EnvConfig, EnvError};
use crate::policy::{Actor, NetworkSpec};
use crate::rollout::{ProducerSnapshot, RolloutProducer};
use crate::transport::{Service, TransportError, WorkerPort};
use burn::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// How long a worker sleeps between liveness checks while it waits for weights.
const POLL: Duration = Duration::from_millis(250);

/// Where a worker starts from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Start {
    /// Fresh environments from the seed.
    Fresh,
    /// The latest snapshot in the state folder (a restart after a crash).
    Latest,
    /// The snapshot taken right after publishing the rollout of this policy
    /// version (`learner train --resume`).
    AfterVersion(u64),
}

/// What a worker needs to run.
#[derive(Clone, Debug)]
pub struct WorkerOptions {
    /// Run id (names the services).
    pub run: String,
    /// Worker id (its seed stream).
    pub worker: u32,
    /// The run's config (environments and `[ppo]`).
    pub config: EnvConfig,
    /// Folder for snapshots (`worker-<id>.json`); none: no snapshots.
    pub state_dir: Option<PathBuf>,
    /// Where to start.
    pub start: Start,
    /// On a restart: the last sequence number the learner accepted from this
    /// worker.
    pub acked: Option<u64>,
}

/// Why a worker stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum WorkerError {
    /// Environments could not be built or stepped.
    #[error(transparent)]
    Env(#[from] EnvError),
    /// The transport failed.
    #[error(transparent)]
    Transport(#[from] TransportError),
    /// A snapshot could not be read or written.
    #[error("snapshot {path}: {detail}")]
    Snapshot {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        detail: String,
    },
    /// The learner is gone without saying stop.
    #[error("the learner of run {0} is gone; exiting")]
    LearnerGone(String),
    /// Weights do not fit this worker's network.
    #[error("weights with {got} actor parameters, expected {expected}")]
    Weights {
        /// Received.
        got: usize,
        /// Expected.
        expected: usize,
    },
}

/// What a worker did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct WorkerSummary {
    /// Rollouts published.
    pub rollouts: u64,
    /// Rollouts the learner's buffer did not take.
    pub undelivered: u64,
}

/// A worker's snapshot file: the producer and how many rollouts it published on
/// its current policy version.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct WorkerSnapshot {
    /// Rollouts published on `producer.policy_version`.
    pub published: usize,
    /// The producer.
    pub producer: ProducerSnapshot,
}

/// The snapshot file of `worker` in `dir`, and its predecessor.
pub fn snapshot_paths(dir: &Path, worker: u32) -> [PathBuf; 2] {
    [
        dir.join(format!("worker-{worker}.json")),
        dir.join(format!("worker-{worker}.prev.json")),
    ]
}

fn read_snapshot(path: &Path) -> Result<WorkerSnapshot, WorkerError> {
    let err = |detail: String| WorkerError::Snapshot {
        path: path.into(),
        detail,
    };
    let text = std::fs::read_to_string(path).map_err(|e| err(e.to_string()))?;
    serde_json::from_str(&text).map_err(|e| err(e.to_string()))
}

/// Writes `snap` atomically, keeping the previous one. The latest snapshot file
/// exists at every instant (old or new): the previous one is kept through a
/// link or copy, never by moving the latest away (a worker killed between two
/// renames once found no snapshot, restarted fresh and hung the run).
fn write_snapshot(dir: &Path, snap: &WorkerSnapshot) -> Result<(), WorkerError> {
    let [latest, prev] = snapshot_paths(dir, snap.producer.worker);
    let err = |path: &Path, e: std::io::Error| WorkerError::Snapshot {
        path: path.into(),
        detail: e.to_string(),
    };
    let tmp = latest.with_extension("json.tmp");
    let text = serde_json::to_string(snap).expect("snapshots serialize");
    std::fs::write(&tmp, text).map_err(|e| err(&tmp, e))?;
    if latest.exists() {
        let prev_tmp = prev.with_extension("json.tmp");
        let _ = std::fs::remove_file(&prev_tmp);
        if std::fs::hard_link(&latest, &prev_tmp).is_err() {
            std::fs::copy(&latest, &prev_tmp).map_err(|e| err(&prev_tmp, e))?;
        }
        std::fs::rename(&prev_tmp, &prev).map_err(|e| err(&prev, e))?;
    }
    std::fs::rename(&tmp, &latest).map_err(|e| err(&latest, e))
}

/// Finds the snapshot `start` asks for.
fn find_snapshot(
    dir: &Path,
    worker: u32,
    start: Start,
) -> Result<Option<WorkerSnapshot>, WorkerError> {
    let [latest, prev] = snapshot_paths(dir, worker);
    match start {
        Start::Fresh => Ok(None),
        Start::Latest => latest.exists().then(|| read_snapshot(&latest)).transpose(),
        Start::AfterVersion(v) => {
            for path in [&latest, &prev] {
                if path.exists() {
                    let s = read_snapshot(path)?;
                    if s.producer.policy_version == v {
                        return Ok(Some(s));
                    }
                }
            }
            Err(WorkerError::Snapshot {
                path: latest,
                detail: format!("no snapshot after a rollout of policy version {v}"),
            })
        }
    }
}

/// Runs the worker until the learner says stop, `stop` is set, or the learner
/// dies.
pub fn run_worker<S: Service>(
    opts: &WorkerOptions,
    stop: &AtomicBool,
) -> Result<WorkerSummary, WorkerError> {
    let p = &opts.config.ppo;
    let mut producer = RolloutProducer::new(
        &opts.config,
        opts.worker,
        p.envs_per_worker,
        p.n_steps,
        p.seed,
    )?;
    // A restored worker has already published `published` rollouts on the
    // snapshot's version: it does not publish on that version again.
    let mut resumed = None;
    if let Some(dir) = &opts.state_dir {
        std::fs::create_dir_all(dir).map_err(|e| WorkerError::Snapshot {
            path: dir.clone(),
            detail: e.to_string(),
        })?;
        let found = find_snapshot(dir, opts.worker, opts.start)?;
        // Starting over while the learner holds this worker's rollouts would
        // publish sequence numbers it has seen (dropped as duplicates): a hang.
        if let (None, Some(a @ 1..)) = (&found, opts.acked) {
            return Err(WorkerError::Snapshot {
                path: dir.clone(),
                detail: format!(
                    "no snapshot of worker {} to continue from, but the learner holds its rollouts up to {a}",
                    opts.worker
                ),
            });
        }
        if let Some(snap) = found {
            producer.restore(&snap.producer)?;
            // A snapshot ahead of what the learner accepted belongs to a rollout
            // that died between snapshot and send: publish on this version again.
            let lost = opts.acked.is_some_and(|a| snap.producer.sequence > a);
            let published = if lost { 0 } else { snap.published };
            resumed = Some((snap.producer.policy_version, published));
        }
    }
    let layout = producer.layout();
    let spec = NetworkSpec {
        obs_dim: layout.obs_dim,
        act_dim: layout.act_dim,
        hidden: p.hidden.clone(),
        log_std_init: 0.0,
    };
    let template = Actor::new(&spec, &Device::flex());
    let expected = template.num_params();
    let port = WorkerPort::<S>::open(&opts.run, opts.worker, layout.len())?;
    let per_version = p.max_policy_lag + 1;
    let mut version: Option<u64> = resumed.map(|r| r.0);
    let mut published = resumed.map_or(0, |r| r.1);
    // Weights are installed only once they arrive, even on a resumed version.
    let mut installed = false;
    let mut summary = WorkerSummary::default();
    while !stop.load(Ordering::SeqCst) {
        let must_wait = !installed || published >= per_version;
        let timeout = if must_wait { POLL } else { Duration::ZERO };
        if let Some(w) = port.receive_weights(timeout)? {
            if w.stop {
                break;
            }
            if w.actor.len() != expected {
                return Err(WorkerError::Weights {
                    got: w.actor.len(),
                    expected,
                });
            }
            if !installed || version.is_none_or(|v| w.version > v) {
                if version != Some(w.version) {
                    published = 0;
                }
                producer.set_flat_policy(template.clone(), &w.actor, w.normalizer, w.version);
                version = Some(w.version);
                installed = true;
            }
        }
        if !installed || published >= per_version {
            if !port.learner_alive() {
                return Err(WorkerError::LearnerGone(opts.run.clone()));
            }
            continue;
        }
        // The snapshot is written after collecting and before sending: a
        // rollout the learner holds is always covered by the snapshot a restart
        // continues from.
        let delivered = port.publish(|buf| -> Result<_, WorkerError> {
            let header = producer.collect(buf)?;
            if let Some(dir) = &opts.state_dir {
                write_snapshot(
                    dir,
                    &WorkerSnapshot {
                        published: published + 1,
                        producer: producer.snapshot(),
                    },
                )?;
            }
            Ok(header)
        })??;
        summary.rollouts += 1;
        summary.undelivered += u64::from(!delivered);
        published += 1;
    }
    Ok(summary)
}

/// Parses a `--start` value: `fresh`, `latest` or `after:V`.
pub fn parse_start(s: &str) -> Option<Start> {
    match s {
        "fresh" => Some(Start::Fresh),
        "latest" => Some(Start::Latest),
        _ => s
            .strip_prefix("after:")
            .and_then(|v| v.parse().ok())
            .map(Start::AfterVersion),
    }
}

/// Worker mode of a process (`sim-worker --run ID --worker K ...`): reads the
/// config, runs [`run_worker`] over `ipc::Service` and reports on stderr.
pub fn run_process(
    run: &str,
    worker: u32,
    config: &Path,
    state_dir: Option<PathBuf>,
    start: &str,
    acked: Option<u64>,
) -> Result<WorkerSummary, String> {
    let start = parse_start(start)
        .ok_or_else(|| format!("--start {start}: expected fresh, latest or after:V"))?;
    let config = EnvConfig::from_file(config).map_err(|e| e.to_string())?;
    let opts = WorkerOptions {
        run: run.into(),
        worker,
        config,
        state_dir,
        start,
        acked,
    };
    let summary = run_worker::<crate::transport::ipc::Service>(&opts, &AtomicBool::new(false))
        .map_err(|e| format!("sim worker {worker} of run {run}: {e}"))?;
    eprintln!(
        "sim worker {worker}: {} rollouts published ({} not delivered)",
        summary.rollouts, summary.undelivered
    );
    Ok(summary)
}
