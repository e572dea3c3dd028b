//! A sim worker: its contract with the learner ([`WorkerArgs`], the one
//! definition of the worker flags that `learner train` writes and `sim-worker` /
//! `learner worker` parse) and its loop, the same in a `sim-worker` process (over
//! [`ipc::Service`](crate::transport::ipc::Service)) and in a thread of
//! single-process mode (over [`local::Service`](crate::transport::local::Service)):
//! wait for weights → step the environments, writing the rollout in place into
//! a loaned sample → save a snapshot of the environments → publish.
//!
//! The environments are the run's (`ppo.envs`), split evenly over the workers:
//! worker k of N steps environments `k * E/N .. (k + 1) * E/N` ([`env_range`]),
//! each on the random stream of its global index, so the worker count changes
//! who steps an environment, never what it does.
//!
//! Synchronisation: a worker publishes at most `rollouts_per_version` rollouts
//! with one policy version, then sleeps until newer weights arrive (1 =
//! synchronous PPO). The snapshot written after each rollout is collected and
//! before it is sent is what a restarted worker (or `learner train --resume`)
//! continues from: a rollout lost mid-collection is collected again bit for bit
//! (same state, streams and weights); one the learner holds is never collected
//! twice; one that died between snapshot and send (the learner says what it
//! accepted, `acked`) is collected again from the snapshot before it (the
//! previous file, kept for this), also bit for bit.

use crate::config::{ConfigError, RunConfig};
use crate::env::EnvError;
use crate::policy::{Actor, NetworkSpec};
use crate::rollout::{ProducerSnapshot, RolloutHeader, RolloutProducer};
use crate::transport::{Service, TransportError, WorkerPort};
use burn::prelude::*;
use std::ffi::OsString;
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

impl std::str::FromStr for Start {
    type Err = String;

    /// `fresh`, `latest` or `after:V`.
    fn from_str(s: &str) -> Result<Start, String> {
        match s {
            "fresh" => Ok(Start::Fresh),
            "latest" => Ok(Start::Latest),
            _ => s
                .strip_prefix("after:")
                .and_then(|v| v.parse().ok())
                .map(Start::AfterVersion)
                .ok_or_else(|| format!("`{s}`: expected fresh, latest or after:V")),
        }
    }
}

impl std::fmt::Display for Start {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Start::Fresh => f.write_str("fresh"),
            Start::Latest => f.write_str("latest"),
            Start::AfterVersion(v) => write!(f, "after:{v}"),
        }
    }
}

/// The worker flags: what `learner train` passes to each worker process
/// (`sim-worker --run ID --worker K ...`, or `learner worker ...`). One
/// definition: [`WorkerArgs::to_args`] writes them, clap parses them back.
#[derive(Clone, Debug, PartialEq, Eq, clap::Args)]
pub struct WorkerArgs {
    /// Worker mode: the run id the learner created the services under.
    #[arg(long)]
    pub run: String,
    /// Worker mode: this worker's index (0-based).
    #[arg(long)]
    pub worker: u32,
    /// Worker mode: how many workers share the run's `ppo.envs` environments.
    #[arg(long, default_value_t = 1)]
    pub workers: u32,
    /// Worker mode: the run config.
    #[arg(long)]
    pub config: PathBuf,
    /// Worker mode: folder for this worker's snapshots (none: no snapshots).
    #[arg(long)]
    pub state_dir: Option<PathBuf>,
    /// Worker mode: `fresh`, `latest` (the latest snapshot) or `after:V` (the
    /// snapshot after the rollout of policy version V).
    #[arg(long, default_value_t = Start::Fresh)]
    pub start: Start,
    /// Worker mode, on a restart: the last sequence number the learner accepted.
    #[arg(long)]
    pub acked: Option<u64>,
}

impl WorkerArgs {
    /// The command-line words that parse back into `self`.
    pub fn to_args(&self) -> Vec<OsString> {
        let mut out: Vec<OsString> = vec![
            "--run".into(),
            self.run.clone().into(),
            "--worker".into(),
            self.worker.to_string().into(),
            "--workers".into(),
            self.workers.to_string().into(),
            "--config".into(),
            self.config.clone().into(),
            "--start".into(),
            self.start.to_string().into(),
        ];
        if let Some(dir) = &self.state_dir {
            out.extend(["--state-dir".into(), dir.clone().into()]);
        }
        if let Some(a) = self.acked {
            out.extend(["--acked".into(), a.to_string().into()]);
        }
        out
    }
}

/// Why the run's environments cannot be split over its workers.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
#[error("unable to split ppo.envs = {envs} environments over {workers} workers: the worker count must divide it (e.g. {divisors})", divisors = divisors(*envs))]
pub struct SplitError {
    /// `ppo.envs`.
    pub envs: usize,
    /// The worker count.
    pub workers: usize,
}

fn divisors(n: usize) -> String {
    let d: Vec<String> = (1..=n.min(64))
        .filter(|k| n % k == 0)
        .map(|k| k.to_string())
        .collect();
    d.join(", ")
}

/// The global indices of the environments worker `worker` of `workers` steps
/// (an even split of `envs`).
pub fn env_range(
    envs: usize,
    workers: usize,
    worker: usize,
) -> Result<std::ops::Range<usize>, SplitError> {
    if workers == 0 || envs % workers != 0 || worker >= workers {
        return Err(SplitError { envs, workers });
    }
    let per = envs / workers;
    Ok(worker * per..(worker + 1) * per)
}

/// What a worker needs to run.
#[derive(Clone, Debug)]
pub struct WorkerOptions {
    /// Run id (names the services).
    pub run: String,
    /// Worker index.
    pub worker: u32,
    /// Workers sharing the run's environments.
    pub workers: u32,
    /// The run's config (environments and `[ppo]`).
    pub config: RunConfig,
    /// Folder for snapshots (`worker-<id>.json`); none: no snapshots.
    pub state_dir: Option<PathBuf>,
    /// Where to start.
    pub start: Start,
    /// On a restart: the last sequence number the learner accepted from this
    /// worker.
    pub acked: Option<u64>,
    /// Fault injection for tests (none in every rfsr binary): called on each
    /// rollout after it is collected and before it is sent, with the count
    /// of rollouts sent before it. The learner's validation tests corrupt
    /// one field of a rollout with it.
    pub tamper: Option<Tamper>,
}

/// A test's corruption of an outgoing rollout: (rollouts sent before it,
/// its header, its buffer).
pub type Tamper = fn(u64, &mut RolloutHeader, &mut [f32]);

/// Why a worker stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum WorkerError {
    /// Environments could not be built or stepped.
    #[error(transparent)]
    Env(#[from] EnvError),
    /// The transport failed.
    #[error(transparent)]
    Transport(#[from] TransportError),
    /// The config could not be read.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The environments do not split over the workers.
    #[error(transparent)]
    Split(#[from] SplitError),
    /// A snapshot could not be read or written.
    #[error("unable to use the snapshot {path} since {detail}")]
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
    let text = crate::fsio::read_bounded(path, crate::fsio::Limit::RunFile)
        .map_err(|e| err(e.to_string()))?;
    serde_json::from_str(&text).map_err(|e| err(e.to_string()))
}

/// Writes `snap` atomically and durably, keeping the previous one. The latest
/// snapshot file exists at every instant (old or new): the previous one is kept
/// through a link or copy, never by moving the latest away (a worker killed
/// between two renames once found no snapshot, restarted fresh and hung the run).
fn write_snapshot(dir: &Path, snap: &WorkerSnapshot) -> Result<(), WorkerError> {
    let [latest, prev] = snapshot_paths(dir, snap.producer.worker);
    let err = |path: &Path, e: &dyn std::fmt::Display| WorkerError::Snapshot {
        path: path.into(),
        detail: e.to_string(),
    };
    if latest.exists() {
        let prev_tmp = prev.with_extension("json.tmp");
        let _ = std::fs::remove_file(&prev_tmp);
        if std::fs::hard_link(&latest, &prev_tmp).is_err() {
            std::fs::copy(&latest, &prev_tmp).map_err(|e| err(&prev_tmp, &e))?;
        }
        std::fs::rename(&prev_tmp, &prev).map_err(|e| err(&prev, &e))?;
    }
    let text = serde_json::to_string(snap).expect("snapshots serialize");
    crate::fsio::write_atomic(&latest, text.as_bytes())
        .map_err(|e| err(&latest, &crate::error_chain(&e)))
}

/// Finds the snapshot `start` asks for. A restart (`Latest`) told what the
/// learner accepted (`acked`) continues from the snapshot right after that
/// rollout: the latest one, or the previous one when the worker died between
/// writing the latest and sending its rollout (then the lost rollout is
/// collected again from the state it was collected from, bit for bit).
fn find_snapshot(
    dir: &Path,
    worker: u32,
    start: Start,
    acked: Option<u64>,
) -> Result<Option<WorkerSnapshot>, WorkerError> {
    let [latest, prev] = snapshot_paths(dir, worker);
    match start {
        Start::Fresh => Ok(None),
        Start::Latest => {
            let Some(newest) = latest
                .exists()
                .then(|| read_snapshot(&latest))
                .transpose()?
            else {
                return Ok(None);
            };
            match acked {
                Some(a) if newest.producer.sequence > a => {
                    if prev.exists() {
                        let before = read_snapshot(&prev)?;
                        if before.producer.sequence == a {
                            return Ok(Some(before));
                        }
                    }
                    // The first rollout died unsent: the fresh start is the
                    // state it was collected from.
                    if a == 0 && newest.producer.sequence == 1 {
                        return Ok(None);
                    }
                    Ok(Some(newest))
                }
                _ => Ok(Some(newest)),
            }
        }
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
/// dies: [`prepare`]s its environments, opens its port in the run's domain and
/// [`serve`]s. A worker on another machine opens its port in a domain of its
/// own and starts its link before serving (`link::join`).
pub fn run_worker<S: Service>(
    opts: &WorkerOptions,
    stop: &AtomicBool,
) -> Result<WorkerSummary, WorkerError> {
    let prepared = prepare(opts)?;
    let port = WorkerPort::<S>::open(&opts.run, opts.worker, prepared.rollout_len())?;
    serve(opts, prepared, &port, Learner::Port, stop)
}

/// A worker's environments and network, ready to serve: restored from the
/// latest fitting snapshot where the options say so.
pub struct Prepared {
    producer: RolloutProducer,
    /// The policy version of the restored snapshot and the rollouts it had
    /// published on it: the worker does not publish on that version again.
    resumed: Option<(u64, usize)>,
    /// The actor the received weights are loaded into.
    template: Actor,
}

impl Prepared {
    /// Length of one rollout sample ([`crate::rollout::RolloutLayout::len`]).
    pub fn rollout_len(&self) -> usize {
        self.producer.layout().len()
    }

    /// Continues the sequence numbers after `acked`, the last the learner
    /// accepted from this worker's slot (a worker joining in a lost one's place).
    pub fn continue_after(&mut self, acked: u64) {
        self.producer.continue_after(acked);
    }
}

/// How a serving worker knows that its learner is alive.
pub enum Learner<'a> {
    /// Through the port: the learner's iceoryx2 node (a local worker).
    Port,
    /// Through a flag its link clears (a remote worker, from the learner's
    /// liveliness token); checked every round, even while weights arrive,
    /// since the learner has given its slot to whoever joins next.
    Flag(&'a AtomicBool),
}

/// Builds the worker's environments and restores its snapshot (see the
/// module's doc for which one).
pub fn prepare(opts: &WorkerOptions) -> Result<Prepared, WorkerError> {
    let envs = env_range(
        opts.config.ppo.envs,
        opts.workers as usize,
        opts.worker as usize,
    )?;
    let mut producer = RolloutProducer::new(&opts.config, opts.worker, envs)?;
    let mut resumed = None;
    if let Some(dir) = &opts.state_dir {
        std::fs::create_dir_all(dir).map_err(|e| WorkerError::Snapshot {
            path: dir.clone(),
            detail: e.to_string(),
        })?;
        let found = find_snapshot(dir, opts.worker, opts.start, opts.acked)?;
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
            // A snapshot still ahead of what the learner accepted (no snapshot
            // of the state before the lost rollout): publish on this version
            // again, the lost rollout replaced by the next.
            let lost = opts.acked.is_some_and(|a| snap.producer.sequence > a);
            let published = if lost { 0 } else { snap.published };
            resumed = Some((snap.producer.policy_version, published));
        }
    }
    let template = Actor::new(&NetworkSpec::of(&opts.config), &Device::flex());
    Ok(Prepared {
        producer,
        resumed,
        template,
    })
}

/// The worker's loop on an opened port: wait for weights → collect into the
/// loaned sample → snapshot → send, until the learner says stop, `stop` is
/// set, or the learner is gone.
pub fn serve<S: Service>(
    opts: &WorkerOptions,
    prepared: Prepared,
    port: &WorkerPort<S>,
    learner: Learner<'_>,
    stop: &AtomicBool,
) -> Result<WorkerSummary, WorkerError> {
    let Prepared {
        mut producer,
        resumed,
        template,
    } = prepared;
    let expected = template.num_params();
    let per_version = opts.config.ppo.max_policy_lag + 1;
    let mut version: Option<u64> = resumed.map(|r| r.0);
    let mut published = resumed.map_or(0, |r| r.1);
    // Weights are installed only once they arrive, even on a resumed version.
    let mut installed = false;
    let mut summary = WorkerSummary::default();
    while !stop.load(Ordering::SeqCst) {
        if let Learner::Flag(alive) = learner {
            if !alive.load(Ordering::SeqCst) {
                return Err(WorkerError::LearnerGone(opts.run.clone()));
            }
        }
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
                producer.set_stage(w.stage as usize);
                version = Some(w.version);
                installed = true;
            }
        }
        if !installed || published >= per_version {
            if matches!(learner, Learner::Port) && !port.learner_alive() {
                return Err(WorkerError::LearnerGone(opts.run.clone()));
            }
            continue;
        }
        // The snapshot is written after collecting and before sending: a
        // rollout the learner holds is always covered by the snapshot a restart
        // continues from.
        let delivered = port.publish(|buf| -> Result<_, WorkerError> {
            let mut header = producer.collect(buf)?;
            if let Some(tamper) = opts.tamper {
                tamper(summary.rollouts, &mut header, buf);
            }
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

/// Fault injection for the learner's tests of worker processes: with this
/// variable naming a file that does not exist, the first worker process of
/// the run to send its second rollout creates the file and sends that rollout
/// with an arm joint angle of 40 rad (a value no environment makes); every
/// other rollout is untouched.
pub const FAULT_ONCE: &str = "RFSR_FAULT_ONCE";

fn corrupt_once(sent: u64, _: &mut RolloutHeader, buf: &mut [f32]) {
    let Some(marker) = std::env::var_os(FAULT_ONCE) else {
        return;
    };
    if sent == 1 && std::fs::File::create_new(marker).is_ok() {
        buf[4] = 40.0;
    }
}

/// Worker mode of a process (`sim-worker --run ID --worker K ...`): reads the
/// config, runs [`run_worker`] over `ipc::Service` and reports on stderr.
pub fn run_process(args: &WorkerArgs) -> Result<WorkerSummary, WorkerError> {
    let opts = WorkerOptions {
        run: args.run.clone(),
        worker: args.worker,
        workers: args.workers,
        config: RunConfig::from_file(&args.config)?,
        state_dir: args.state_dir.clone(),
        start: args.start,
        acked: args.acked,
        tamper: std::env::var_os(FAULT_ONCE).map(|_| corrupt_once as Tamper),
    };
    let summary = run_worker::<crate::transport::ipc::Service>(&opts, &AtomicBool::new(false))?;
    eprintln!(
        "sim worker {}: {} rollouts published ({} not delivered)",
        args.worker, summary.rollouts, summary.undelivered
    );
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        args: WorkerArgs,
    }

    fn round_trip(a: &WorkerArgs) -> WorkerArgs {
        let mut words = vec![OsString::from("worker")];
        words.extend(a.to_args());
        Cli::try_parse_from(words).unwrap().args
    }

    /// args -> command line -> parsed args is the identity, with and without
    /// the optional flags, for each kind of start.
    #[test]
    fn worker_args_round_trip() {
        let full = WorkerArgs {
            run: "1a2b-3c-0".into(),
            worker: 3,
            workers: 4,
            config: PathBuf::from("/runs/a b/config.toml"),
            state_dir: Some(PathBuf::from("/runs/a b/workers")),
            start: Start::AfterVersion(17),
            acked: Some(42),
        };
        assert_eq!(round_trip(&full), full);
        for start in [Start::Fresh, Start::Latest, Start::AfterVersion(0)] {
            let bare = WorkerArgs {
                state_dir: None,
                acked: None,
                start,
                ..full.clone()
            };
            assert_eq!(round_trip(&bare), bare);
        }
        assert!("after:x".parse::<Start>().is_err());
    }

    /// A restart told the learner's `acked` continues from the snapshot of that
    /// rollout: the latest one when the learner holds it, the previous one when
    /// the worker died between writing the latest and sending (so the lost
    /// rollout is collected again from its own start), a fresh start when that
    /// was the first rollout.
    #[test]
    fn restart_picks_the_snapshot_of_the_acked_rollout() {
        let dir = std::env::temp_dir().join(format!("rfsr-snap-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let config = RunConfig::paper();
        let producer = RolloutProducer::new(&config, 0, 0..1).unwrap();
        let snap = |sequence: u64| {
            let mut p = producer.snapshot();
            p.sequence = sequence;
            p.policy_version = sequence - 1;
            WorkerSnapshot {
                published: 1,
                producer: p,
            }
        };
        let seq_of = |acked| {
            find_snapshot(&dir, 0, Start::Latest, acked)
                .unwrap()
                .map(|s| s.producer.sequence)
        };
        write_snapshot(&dir, &snap(1)).unwrap();
        assert_eq!(seq_of(Some(1)), Some(1));
        assert_eq!(seq_of(Some(0)), None, "the first rollout died unsent");
        write_snapshot(&dir, &snap(2)).unwrap();
        write_snapshot(&dir, &snap(3)).unwrap();
        assert_eq!(seq_of(Some(3)), Some(3));
        assert_eq!(seq_of(Some(2)), Some(2), "rollout 3 died unsent");
        assert_eq!(seq_of(None), Some(3));
        // Nothing of the state before: the latest, its rollout replaced.
        assert_eq!(seq_of(Some(1)), Some(3));
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// The split covers every environment once, in order; a worker count that
    /// does not divide the environments is an error naming both.
    #[test]
    fn env_range_splits_evenly() {
        let parts: Vec<_> = (0..4).map(|k| env_range(8, 4, k).unwrap()).collect();
        assert_eq!(parts, vec![0..2, 2..4, 4..6, 6..8]);
        assert_eq!(env_range(8, 1, 0).unwrap(), 0..8);
        let e = env_range(8, 3, 0).unwrap_err().to_string();
        assert!(
            e.contains("ppo.envs = 8") && e.contains("3 workers") && e.contains("1, 2, 4, 8"),
            "{e}"
        );
        assert!(env_range(8, 2, 2).is_err());
    }
}
