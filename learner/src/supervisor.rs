//! Launching, watching, restarting and stopping the sim workers of a run:
//! threads of this process over `local::Service` (single-process mode) or
//! worker processes over `ipc::Service`, each started with the
//! [`WorkerArgs`] of `rfsr_common::worker` (the one definition of the worker
//! flags). Also writes the run folder's `run.json`: the run id (names the
//! iceoryx2 services), the worker pids, the commit the learner was built from
//! and the command line that started it.

use anyhow::Context;
use rfsr_common::config::RunConfig;
use rfsr_common::transport::{local, LearnerPort, Service};
use rfsr_common::worker::{
    run_worker, Start, WorkerArgs, WorkerError, WorkerOptions, WorkerSummary,
};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Restarts of one worker before the run gives up on it.
const MAX_RESTARTS: u32 = 5;

/// How the workers run.
#[derive(Clone, Debug, PartialEq)]
pub enum Launch {
    /// Threads of this process over `local::Service` (single-process mode).
    Threads(usize),
    /// Worker processes over `ipc::Service`.
    Processes {
        /// How many.
        workers: usize,
        /// The executable: `sim-worker`, or the learner itself (`learner worker`).
        bin: PathBuf,
        /// Arguments before the worker flags (`["worker"]` for the learner).
        prefix: Vec<String>,
    },
}

impl Launch {
    /// The worker count.
    pub fn workers(&self) -> usize {
        match self {
            Launch::Threads(n) => *n,
            Launch::Processes { workers, .. } => *workers,
        }
    }
}

/// A run id unique on this machine: process id, start time and a per-process
/// counter (runs started in the same microsecond by parallel tests).
pub fn new_run_id() -> String {
    static RUNS: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
    let k = RUNS.fetch_add(1, Ordering::Relaxed);
    let t = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_micros());
    format!("{:x}-{:x}-{k}", std::process::id(), t & 0xffff_ffff_ffff)
}

/// The commit this learner was built from (`build.rs`), if it was built in a
/// git checkout.
pub fn build_commit() -> Option<&'static str> {
    option_env!("RFSR_GIT_COMMIT").filter(|c| !c.is_empty())
}

/// What a worker of this run is started with, but its index, start and acked.
#[derive(Clone, Debug)]
struct WorkerCommand {
    /// `sim-worker`, or the learner itself.
    bin: PathBuf,
    /// Words before the flags (`["worker"]` for the learner).
    prefix: Vec<String>,
    run: String,
    workers: usize,
    /// The run folder (`config.toml`, `run.json`, `workers/`).
    run_dir: PathBuf,
}

impl WorkerCommand {
    fn args(&self, worker: usize, start: Start, acked: Option<u64>) -> WorkerArgs {
        WorkerArgs {
            run: self.run.clone(),
            worker: worker as u32,
            workers: self.workers as u32,
            config: self.run_dir.join("config.toml"),
            state_dir: Some(self.run_dir.join("workers")),
            start,
            acked,
        }
    }

    fn spawn(&self, worker: usize, start: Start, acked: Option<u64>) -> anyhow::Result<Child> {
        Command::new(&self.bin)
            .args(&self.prefix)
            .args(self.args(worker, start, acked).to_args())
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .with_context(|| {
                format!(
                    "unable to start the sim worker {} (build it with `cargo build -p sim-worker`, or pass --worker-bin)",
                    self.bin.display()
                )
            })
    }
}

/// The running workers of a run.
#[derive(Debug)]
pub struct Supervisor(Pool);

/// The workers, as threads or processes.
enum Pool {
    /// Worker threads.
    Threads {
        /// One per worker; taken when joined.
        handles: Vec<Option<std::thread::JoinHandle<Result<WorkerSummary, WorkerError>>>>,
        /// Set to stop them.
        stop: Arc<AtomicBool>,
    },
    /// Worker processes.
    Processes {
        /// One per worker.
        children: Vec<Child>,
        /// How to (re)start one.
        command: WorkerCommand,
        /// Restarts so far, per worker.
        restarts: Vec<u32>,
    },
}

impl std::fmt::Debug for Pool {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Pool::Threads { handles, .. } => write!(f, "{} worker threads", handles.len()),
            Pool::Processes { children, .. } => write!(f, "{} worker processes", children.len()),
        }
    }
}

impl Supervisor {
    /// Starts the workers of run `run` as `launch` says, all from `start`.
    /// Processes need the run folder (they read its `config.toml` and keep
    /// their snapshots in `workers/`); threads use it where given.
    pub fn launch(
        launch: &Launch,
        total: usize,
        run: &str,
        config: &RunConfig,
        run_dir: Option<&Path>,
        start: Start,
    ) -> anyhow::Result<Supervisor> {
        let workers = launch.workers();
        Ok(Supervisor(match launch {
            Launch::Threads(_) => {
                let stop = Arc::new(AtomicBool::new(false));
                let handles = (0..workers)
                    .map(|k| {
                        let o = WorkerOptions {
                            run: run.into(),
                            worker: k as u32,
                            workers: total as u32,
                            config: config.clone(),
                            state_dir: run_dir.map(|d| d.join("workers")),
                            start,
                            acked: None,
                            tamper: None,
                        };
                        let stop = stop.clone();
                        Some(std::thread::spawn(move || {
                            run_worker::<local::Service>(&o, &stop)
                        }))
                    })
                    .collect();
                Pool::Threads { handles, stop }
            }
            Launch::Processes { bin, prefix, .. } => {
                let command = WorkerCommand {
                    bin: bin.clone(),
                    prefix: prefix.clone(),
                    run: run.into(),
                    workers: total,
                    run_dir: run_dir
                        .context("multi-process training needs a run folder")?
                        .to_path_buf(),
                };
                let children = (0..workers)
                    .map(|k| command.spawn(k, start, None))
                    .collect::<anyhow::Result<Vec<_>>>()?;
                Pool::Processes {
                    children,
                    command,
                    restarts: vec![0; workers],
                }
            }
        }))
    }

    /// The process ids of the worker processes (none for threads).
    pub fn pids(&self) -> Vec<u32> {
        match &self.0 {
            Pool::Threads { .. } => Vec::new(),
            Pool::Processes { children, .. } => children.iter().map(Child::id).collect(),
        }
    }

    /// Finds workers that died: threads fail the run; processes are restarted
    /// from their latest snapshot after iceoryx2 cleaned what they left, told
    /// the last sequence number the learner accepted from them (`acked`).
    /// Returns how many were restarted.
    pub fn check<S: Service>(
        &mut self,
        port: &LearnerPort<S>,
        acked: &[u64],
    ) -> anyhow::Result<u64> {
        match &mut self.0 {
            Pool::Threads { handles, .. } => {
                for (k, h) in handles.iter_mut().enumerate() {
                    if h.as_ref().is_some_and(|h| h.is_finished()) {
                        let result = h.take().expect("present").join();
                        match result {
                            Ok(Ok(_)) => anyhow::bail!("worker thread {k} stopped unasked"),
                            Ok(Err(e)) => {
                                return Err(anyhow::Error::new(e)
                                    .context(format!("worker thread {k} failed")))
                            }
                            Err(_) => anyhow::bail!("worker thread {k} panicked"),
                        }
                    }
                }
                Ok(0)
            }
            Pool::Processes {
                children,
                command,
                restarts,
            } => {
                let mut restarted = 0;
                for (k, child) in children.iter_mut().enumerate() {
                    if let Some(status) = child.try_wait().context("unable to poll a worker")? {
                        restarts[k] += 1;
                        anyhow::ensure!(
                            restarts[k] <= MAX_RESTARTS,
                            "sim worker {k} died {} times (last: {status}); giving up",
                            restarts[k]
                        );
                        eprintln!("warning: sim worker {k} exited ({status}); restarting it");
                        port.clean_dead_nodes();
                        *child = command.spawn(k, Start::Latest, Some(acked[k]))?;
                        restarted += 1;
                    }
                }
                Ok(restarted)
            }
        }
    }

    /// Replaces worker `k`, which sent a rollout that failed validation
    /// (`why`): a process is killed, and [`Supervisor::check`] restarts it
    /// from its snapshot (counted among its restarts); a thread, which
    /// cannot be replaced, ends the run.
    pub fn replace(&mut self, k: usize, why: &str) -> anyhow::Result<()> {
        match &mut self.0 {
            Pool::Threads { .. } => {
                anyhow::bail!("worker thread {k} sent a rollout that failed validation: {why}")
            }
            Pool::Processes { children, .. } => {
                eprintln!(
                    "warning: sim worker {k} sent a rollout that failed validation; restarting it"
                );
                let child = &mut children[k];
                let _ = child.kill();
                let _ = child.wait();
                Ok(())
            }
        }
    }

    /// Waits for the workers to exit (they were told to stop), killing any that
    /// do not within a few seconds.
    pub fn shutdown(&mut self) {
        let deadline = Instant::now() + Duration::from_secs(5);
        match &mut self.0 {
            Pool::Threads { handles, stop } => {
                stop.store(true, Ordering::SeqCst);
                for h in handles.iter_mut().filter_map(Option::take) {
                    let _ = h.join();
                }
            }
            Pool::Processes { children, .. } => {
                for child in children.iter_mut() {
                    while Instant::now() < deadline {
                        match child.try_wait() {
                            Ok(Some(_)) | Err(_) => break,
                            Ok(None) => std::thread::sleep(Duration::from_millis(20)),
                        }
                    }
                    if !matches!(child.try_wait(), Ok(Some(_))) {
                        let _ = child.kill();
                        let _ = child.wait();
                    }
                }
                children.clear();
            }
        }
    }
}

impl Drop for Pool {
    fn drop(&mut self) {
        match self {
            Pool::Processes { children, .. } => {
                for c in children.iter_mut() {
                    let _ = c.kill();
                    let _ = c.wait();
                }
            }
            Pool::Threads { stop, .. } => stop.store(true, Ordering::SeqCst),
        }
    }
}

/// `run.json` in the run folder: the run id, the worker pids (for tools and
/// tests), the commit the learner was built from and the command line.
pub fn write_run_info(dir: &Path, run: &str, pids: &[u32]) -> anyhow::Result<()> {
    let command: Vec<String> = std::env::args().collect();
    let info = serde_json::json!({
        "run": run,
        "worker_pids": pids,
        "commit": build_commit(),
        "command": command,
    });
    rfsr_common::fsio::write_atomic(&dir.join("run.json"), info.to_string().as_bytes())?;
    Ok(())
}
