//! PPO training over the pipeline (SPEC §5, §6): the learner creates the run's
//! services, starts the sim workers (threads over `local::Service` in
//! single-process mode, `sim-worker` processes over `ipc::Service`), publishes
//! weights, gathers one rollout per worker (synchronous) or any N within the
//! allowed policy lag (asynchronous), validates each, trains and publishes the
//! next weights. Both modes run this one loop.
//!
//! Stages per update: gather (validate → one copy of the sample into the
//! learner's rollout store) → values (critic, one batch per rollout) → GAE →
//! PPO update → normalizer update → weights → metrics → checkpoint.
//!
//! Run folder: `config.toml`, `metrics.jsonl` and `metrics.csv`, `checkpoint.json`
//! (atomic) with `optimizer-<update>.bpk`, `workers/` (worker snapshots),
//! training-curve PNGs. `--resume` continues bit for bit where the checkpoint was.

use crate::checkpoint::{Checkpoint, TrainState};
use crate::ppo::{Batch, Ppo, UpdateStats};
use anyhow::Context;
use burn::module::Module;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rfsr_common::env::{obs_dim, EnvConfig, ACTION_DIM};
use rfsr_common::policy::{flat_parameters, NetworkSpec};
use rfsr_common::rl::{gae, GaeInput, RunningNormalizer};
use rfsr_common::rollout::{RolloutHeader, RolloutLayout};
use rfsr_common::transport::{
    clean_stale_resources, ipc, local, weights_len, LearnerPort, Service, Sizing,
};
use rfsr_common::worker::{run_worker, Start, WorkerError, WorkerOptions, WorkerSummary};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// One line of the metrics file.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct UpdateRecord {
    /// Update index (1-based).
    pub update: usize,
    /// Environment steps so far (all environments).
    pub env_steps: u64,
    /// Episodes finished so far.
    pub episodes: u64,
    /// Mean return of the last (up to) 100 finished episodes (NaN before the first).
    #[serde(deserialize_with = "nan_if_null")]
    pub mean_return: f64,
    /// Mean length of those episodes [steps].
    #[serde(deserialize_with = "nan_if_null")]
    pub mean_length: f64,
    /// Fraction of them that ended in success.
    #[serde(deserialize_with = "nan_if_null")]
    pub success_rate: f64,
    /// Losses and diagnostics of the update.
    #[serde(flatten)]
    pub losses: LossRecord,
    /// 1 - Var(returns - values) / Var(returns) over the batch.
    #[serde(deserialize_with = "nan_if_null")]
    pub explained_variance: f64,
    /// Largest policy lag [versions] among the update's rollouts.
    pub policy_lag: u64,
    /// Rollouts dropped so far (invalid, stale or duplicate).
    pub rollouts_dropped: u64,
    /// Environment steps per second so far (this session).
    pub steps_per_s: f64,
    /// Wall-clock seconds since the run started, summed over its sessions
    /// (`--resume` continues the count).
    #[serde(default)]
    pub wall_s: f64,
}

/// JSON has no NaN (serde_json writes null): reads null back as NaN.
fn nan_if_null<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(<Option<f64> as serde::Deserialize>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// The update's diagnostics under cleanrl's names.
#[derive(Clone, Copy, Debug, serde::Serialize, serde::Deserialize)]
pub struct LossRecord {
    /// Clipped surrogate loss.
    #[serde(rename = "losses/policy_loss")]
    pub policy_loss: f32,
    /// Value loss.
    #[serde(rename = "losses/value_loss")]
    pub value_loss: f32,
    /// Policy entropy.
    #[serde(rename = "losses/entropy")]
    pub entropy: f32,
    /// Approximate KL of the last minibatch.
    #[serde(rename = "losses/approx_kl")]
    pub approx_kl: f32,
    /// Fraction of clipped ratios.
    #[serde(rename = "losses/clipfrac")]
    pub clip_fraction: f32,
    /// Epochs run before the KL stop.
    pub epochs: usize,
    /// Minibatches skipped (non-finite).
    pub skipped: usize,
}

impl From<UpdateStats> for LossRecord {
    fn from(s: UpdateStats) -> Self {
        LossRecord {
            policy_loss: s.policy_loss,
            value_loss: s.value_loss,
            entropy: s.entropy,
            approx_kl: s.approx_kl,
            clip_fraction: s.clip_fraction,
            epochs: s.epochs,
            skipped: s.skipped,
        }
    }
}

/// What the pipeline did with the rollouts it saw.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Counters {
    /// Rollouts that passed validation.
    pub accepted: u64,
    /// Rollouts trained on.
    pub trained: u64,
    /// Dropped: wrong dimensions, non-finite values, bad flags, future version.
    pub invalid: u64,
    /// Dropped: collected with a policy older than the allowed lag.
    pub stale: u64,
    /// Dropped: a sequence number already seen (a re-collected rollout).
    pub duplicate: u64,
    /// Workers restarted after dying.
    pub restarts: u64,
    /// Largest policy lag seen in a trained rollout.
    pub max_lag: u64,
}

/// The result of a training run.
#[derive(Clone, Debug)]
pub struct Outcome {
    /// Environment steps taken (including those before a resume).
    pub env_steps: u64,
    /// Updates done.
    pub updates: usize,
    /// Wall-clock seconds of this session.
    pub wall_s: f64,
    /// Environment steps of this session.
    pub session_steps: u64,
    /// Episodes finished.
    pub episodes: u64,
    /// Per-update records.
    pub history: Vec<UpdateRecord>,
    /// Pipeline counters.
    pub counters: Counters,
    /// The last checkpoint written (with a run folder).
    pub checkpoint: Option<PathBuf>,
    /// Time split of this session [s].
    pub timing: Timing,
    /// The run id (names the iceoryx2 services of this session).
    pub run: String,
}

/// Where the learner's time went [s].
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct Timing {
    /// Waiting for rollouts (the workers simulate and infer meanwhile).
    pub wait_s: f64,
    /// Validating and copying received samples.
    pub receive_s: f64,
    /// Values, GAE and batch assembly.
    pub prepare_s: f64,
    /// The PPO update.
    pub learn_s: f64,
    /// Publishing weights, metrics, checkpoints.
    pub other_s: f64,
}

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
    fn workers(&self) -> usize {
        match self {
            Launch::Threads(n) => *n,
            Launch::Processes { workers, .. } => *workers,
        }
    }
}

/// What to train.
#[derive(Clone, Debug)]
pub struct TrainOptions {
    /// Environment steps to reach (all environments; counted from the run's start).
    pub total_steps: u64,
    /// Run folder (required for processes and for `resume`).
    pub run_dir: Option<PathBuf>,
    /// Progress bar on stderr.
    pub progress: bool,
    /// Worker threads or processes.
    pub launch: Launch,
    /// Continue the run in `run_dir` from its checkpoint.
    pub resume: bool,
    /// Start a new run from this checkpoint's networks, observation normalizer
    /// and (where the checkpoint has its training state) Adam's state:
    /// fine-tuning, e.g. to tighter thresholds. Counters and metrics start fresh.
    pub init: Option<PathBuf>,
}

impl TrainOptions {
    /// Single-process mode with one worker thread, no run folder.
    pub fn single(total_steps: u64) -> TrainOptions {
        TrainOptions {
            total_steps,
            run_dir: None,
            progress: false,
            launch: Launch::Threads(1),
            resume: false,
            init: None,
        }
    }
}

/// Episodes the reported means run over (stable-baselines3 also uses 100).
const WINDOW: usize = 100;
/// How long the learner sleeps on the rollout event before checking its workers.
const WAKE: Duration = Duration::from_millis(200);
/// Restarts of one worker before the run gives up on it.
const MAX_RESTARTS: u32 = 5;

/// Set by Ctrl-C / SIGTERM (see [`stop_on_signal`]): training ends after the
/// current update with a checkpoint.
static STOP: AtomicBool = AtomicBool::new(false);

/// Installs the Ctrl-C / SIGTERM handler that asks [`train`] to stop cleanly.
pub fn stop_on_signal() -> anyhow::Result<()> {
    ctrlc::set_handler(|| STOP.store(true, Ordering::SeqCst))
        .context("unable to install the Ctrl-C handler")
}

fn stopping() -> bool {
    STOP.load(Ordering::SeqCst)
}

/// A run id unique on this machine: process id and start time.
fn new_run_id() -> String {
    // The counter keeps runs started in the same microsecond by one process
    // (parallel tests) apart.
    static RUNS: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
    let k = RUNS.fetch_add(1, Ordering::Relaxed);
    let t = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_micros());
    format!("{:x}-{:x}-{k}", std::process::id(), t & 0xffff_ffff_ffff)
}

/// The running workers.
enum Pool {
    Threads {
        handles: Vec<Option<std::thread::JoinHandle<Result<WorkerSummary, WorkerError>>>>,
        stop: Arc<AtomicBool>,
    },
    Processes {
        children: Vec<Child>,
        command: WorkerCommand,
        restarts: Vec<u32>,
    },
}

/// How to start a worker process of this run.
struct WorkerCommand {
    /// `sim-worker`, or the learner itself.
    bin: PathBuf,
    /// Words before the flags (`["worker"]` for the learner).
    prefix: Vec<String>,
    run: String,
    /// The run folder (`config.toml`, `run.json`, `workers/`).
    run_dir: PathBuf,
}

impl WorkerCommand {
    fn spawn(&self, worker: usize, start: Start, acked: Option<u64>) -> anyhow::Result<Child> {
        let start = match start {
            Start::Fresh => "fresh".to_string(),
            Start::Latest => "latest".to_string(),
            Start::AfterVersion(v) => format!("after:{v}"),
        };
        let mut cmd = Command::new(&self.bin);
        cmd.args(&self.prefix);
        if let Some(a) = acked {
            cmd.arg("--acked").arg(a.to_string());
        }
        cmd.arg("--run")
            .arg(&self.run)
            .arg("--worker")
            .arg(worker.to_string())
            .arg("--config")
            .arg(self.run_dir.join("config.toml"))
            .arg("--state-dir")
            .arg(self.run_dir.join("workers"))
            .arg("--start")
            .arg(start)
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

    /// `run.json` in the run folder: the run id (names its iceoryx2 services)
    /// and the process ids of the workers, for tools and tests.
    fn write_run_info(&self, children: &[Child]) -> anyhow::Result<()> {
        let pids: Vec<u32> = children.iter().map(Child::id).collect();
        write_atomic(
            &self.run_dir.join("run.json"),
            &serde_json::json!({ "run": self.run, "worker_pids": pids }).to_string(),
        )
    }
}

impl Pool {
    /// Finds workers that died: threads fail the run; processes are restarted
    /// from their latest snapshot after iceoryx2 cleaned what they left.
    /// Returns how many were restarted.
    fn check<S: Service>(&mut self, port: &LearnerPort<S>, acked: &[u64]) -> anyhow::Result<u64> {
        match self {
            Pool::Threads { handles, .. } => {
                for (k, h) in handles.iter_mut().enumerate() {
                    if h.as_ref().is_some_and(|h| h.is_finished()) {
                        let result = h.take().expect("present").join();
                        match result {
                            Ok(Ok(_)) => anyhow::bail!("worker thread {k} stopped unasked"),
                            Ok(Err(e)) => anyhow::bail!("worker thread {k} failed: {e}"),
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
                if restarted > 0 {
                    command.write_run_info(children)?;
                }
                Ok(restarted)
            }
        }
    }

    /// Waits for the workers to exit (they were told to stop), killing any that
    /// do not within a few seconds.
    fn shutdown(&mut self) {
        let deadline = Instant::now() + Duration::from_secs(5);
        match self {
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
        if let Pool::Processes { children, .. } = self {
            for c in children.iter_mut() {
                let _ = c.kill();
                let _ = c.wait();
            }
        }
        if let Pool::Threads { stop, .. } = self {
            stop.store(true, Ordering::SeqCst);
        }
    }
}

/// Why a received rollout is not trained on.
enum Rejection {
    Invalid,
    Stale,
    Duplicate,
}

/// Checks a received rollout against the run's layout, the current version and
/// the worker's last sequence number.
fn check_rollout(
    h: &RolloutHeader,
    data: &[f32],
    layout: &RolloutLayout,
    workers: usize,
    version: u64,
    max_lag: u64,
    last_sequence: &[u64],
) -> Result<(), Rejection> {
    let fits = h.envs as usize == layout.envs
        && h.steps as usize == layout.steps
        && h.obs_dim as usize == layout.obs_dim
        && h.act_dim as usize == layout.act_dim
        && data.len() == layout.len()
        && (h.worker as usize) < workers
        && h.episodes as usize <= layout.envs * layout.steps
        && h.policy_version <= version;
    if !fits {
        return Err(Rejection::Invalid);
    }
    if version - h.policy_version > max_lag {
        return Err(Rejection::Stale);
    }
    if h.sequence <= last_sequence[h.worker as usize] {
        return Err(Rejection::Duplicate);
    }
    let r = layout.split(data);
    let flag = |x: &f32| *x == 0.0 || *x == 1.0;
    if !data.iter().all(|x| x.is_finite())
        || !r.terminated.iter().all(flag)
        || !r.truncated.iter().all(flag)
    {
        return Err(Rejection::Invalid);
    }
    Ok(())
}

/// Trains PPO on `config` until `opts.total_steps` environment steps; stops early
/// (with a checkpoint) on Ctrl-C once [`stop_on_signal`] was called.
pub fn train(config: &EnvConfig, opts: &TrainOptions) -> anyhow::Result<Outcome> {
    match opts.launch {
        Launch::Threads(_) => train_over::<local::Service>(config, opts),
        Launch::Processes { .. } => {
            let cleaned = clean_stale_resources::<ipc::Service>();
            if cleaned > 0 {
                eprintln!("cleaned the iceoryx2 resources of {cleaned} dead nodes of earlier runs");
            }
            train_over::<ipc::Service>(config, opts)
        }
    }
}

/// Writes `text` to `path` through a temporary file and a rename.
fn write_atomic(path: &Path, text: &str) -> anyhow::Result<()> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, text).with_context(|| format!("unable to write {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("unable to write {}", path.display()))
}

const CSV_HEADER: &str = "update,env_steps,episodes,mean_return,mean_length,success_rate,\
policy_loss,value_loss,entropy,approx_kl,clipfrac,epochs,skipped,explained_variance,\
policy_lag,rollouts_dropped,steps_per_s,wall_s";

fn csv_line(r: &UpdateRecord) -> String {
    let l = &r.losses;
    format!(
        "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
        r.update,
        r.env_steps,
        r.episodes,
        r.mean_return,
        r.mean_length,
        r.success_rate,
        l.policy_loss,
        l.value_loss,
        l.entropy,
        l.approx_kl,
        l.clip_fraction,
        l.epochs,
        l.skipped,
        r.explained_variance,
        r.policy_lag,
        r.rollouts_dropped,
        r.steps_per_s,
        r.wall_s
    )
}

/// Metrics files of a run folder.
struct Metrics {
    jsonl: std::fs::File,
    csv: std::fs::File,
}

impl Metrics {
    /// Creates them, holding `history` (what a resumed run keeps).
    fn create(dir: &Path, history: &[UpdateRecord]) -> anyhow::Result<Metrics> {
        let jsonl = std::fs::File::create(dir.join("metrics.jsonl"))?;
        let mut csv = std::fs::File::create(dir.join("metrics.csv"))?;
        writeln!(csv, "{CSV_HEADER}")?;
        let mut m = Metrics { jsonl, csv };
        for r in history {
            m.write(r)?;
        }
        Ok(m)
    }

    fn write(&mut self, r: &UpdateRecord) -> anyhow::Result<()> {
        writeln!(self.jsonl, "{}", serde_json::to_string(r)?)?;
        writeln!(self.csv, "{}", csv_line(r))?;
        Ok(())
    }
}

/// The run's history up to update `updates` from its metrics.jsonl.
pub fn read_history(dir: &Path, updates: usize) -> anyhow::Result<Vec<UpdateRecord>> {
    let path = dir.join("metrics.jsonl");
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("unable to read {}", path.display()))?;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let r: UpdateRecord = serde_json::from_str(line)
            .with_context(|| format!("{} line {}: not a metrics record", path.display(), i + 1))?;
        if r.update <= updates {
            out.push(r);
        }
    }
    Ok(out)
}

fn mean_window(
    window: &std::collections::VecDeque<(f64, f64, f64)>,
    f: fn(&(f64, f64, f64)) -> f64,
) -> f64 {
    if window.is_empty() {
        f64::NAN
    } else {
        window.iter().map(f).sum::<f64>() / window.len() as f64
    }
}

fn explained_variance(values: &[f32], returns: &[f32]) -> f64 {
    let n = returns.len() as f64;
    let var = |xs: &mut dyn Iterator<Item = f64>| {
        let v: Vec<f64> = xs.collect();
        let m = v.iter().sum::<f64>() / n;
        v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / n
    };
    let vr = var(&mut returns.iter().map(|&r| f64::from(r)));
    let vd = var(&mut returns.iter().zip(values).map(|(&r, &v)| f64::from(r - v)));
    if vr == 0.0 {
        f64::NAN
    } else {
        1.0 - vd / vr
    }
}

fn train_over<S: Service>(config: &EnvConfig, opts: &TrainOptions) -> anyhow::Result<Outcome> {
    let p = config.ppo.clone();
    let workers = opts.launch.workers();
    anyhow::ensure!(workers >= 1, "at least one worker is needed");
    let layout = RolloutLayout {
        envs: p.envs_per_worker,
        steps: p.n_steps,
        obs_dim: obs_dim(config),
        act_dim: ACTION_DIM,
    };
    let od = layout.obs_dim;
    let spec = NetworkSpec {
        obs_dim: od,
        act_dim: ACTION_DIM,
        hidden: p.hidden.clone(),
        log_std_init: p.log_std_init as f32,
    };
    let mut ppo = Ppo::new(spec, p.clone());
    let mut norm = RunningNormalizer::new(od, p.obs_clip);
    let mut rng = ChaCha8Rng::seed_from_u64(p.seed ^ 0x5851_f42d_4c95_7f2d);
    let mut window = std::collections::VecDeque::with_capacity(WINDOW);
    let (mut env_steps, mut episodes, mut update) = (0u64, 0u64, 0usize);
    let mut last_sequence = vec![0u64; workers];
    let mut counters = Counters::default();
    let mut history = Vec::new();
    let mut start_from = Start::Fresh;

    let run_dir = opts.run_dir.as_deref();
    if let Some(dir) = run_dir {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("unable to create the run folder {}", dir.display()))?;
    }
    // The config as the run folder keeps it (URDF path absolute, as read back).
    let mut used_config = config.clone();
    if let Ok(full) = std::fs::canonicalize(&used_config.physics.urdf) {
        used_config.physics.urdf = full;
    }
    let config_text = toml::to_string(&used_config).context("unable to serialize the config")?;
    if let Some(path) = &opts.init {
        anyhow::ensure!(
            !opts.resume,
            "--init starts a new run; it cannot be combined with --resume"
        );
        let ckpt = Checkpoint::load(path)?;
        anyhow::ensure!(
            ckpt.obs_dim == od && ckpt.act_dim == ACTION_DIM && ckpt.hidden == p.hidden,
            "unable to start from {}: its networks are {}-{:?}-{}, this config's {od}-{:?}-{ACTION_DIM}",
            path.display(),
            ckpt.obs_dim,
            ckpt.hidden,
            ckpt.act_dim,
            p.hidden
        );
        // Adam's moments come along where the checkpoint has them, so the
        // fine-tune continues the optimizer instead of restarting its
        // bias-corrected first steps (each about the learning rate per parameter).
        match &ckpt.train {
            Some(t) => {
                let dir = path.parent().unwrap_or(Path::new("."));
                ppo.restore(&ckpt.actor, &ckpt.critic, dir, &t.optimizer)?;
            }
            None => ppo.set_parameters(&ckpt.actor, &ckpt.critic),
        }
        norm = ckpt.normalizer();
    }
    if opts.resume {
        let dir = run_dir.context("--resume needs --run-dir (the run to continue)")?;
        let used = dir.join("config.toml");
        let old = EnvConfig::from_file(&used)?;
        let mut same = used_config.clone();
        same.ppo.total_steps = old.ppo.total_steps;
        // The worker count is checked against the checkpoint below (the config's
        // value is only the default of --workers).
        same.ppo.workers = old.ppo.workers;
        anyhow::ensure!(
            same == old,
            "unable to resume: the config differs from the run's {} (only ppo.total_steps and ppo.workers may change)",
            used.display()
        );
        let ckpt = Checkpoint::load(&dir.join("checkpoint.json"))?;
        let t = ckpt
            .train
            .clone()
            .context("unable to resume: the checkpoint holds no training state")?;
        anyhow::ensure!(
            t.last_sequence.len() == workers,
            "unable to resume: the run had {} workers, this one {workers}",
            t.last_sequence.len()
        );
        ppo.restore(&ckpt.actor, &ckpt.critic, dir, &t.optimizer)?;
        norm = ckpt.normalizer();
        rng = t.rng;
        window.extend(t.window);
        episodes = t.episodes;
        last_sequence = t.last_sequence;
        counters = t.counters;
        update = ckpt.updates;
        env_steps = ckpt.env_steps;
        history = read_history(dir, update)?;
        if update > 0 {
            start_from = Start::AfterVersion(update as u64 - 1);
        }
    }
    let mut metrics = match run_dir {
        Some(dir) => {
            write_atomic(&dir.join("config.toml"), &config_text)?;
            Some(Metrics::create(dir, &history)?)
        }
        None => None,
    };

    // The pipeline.
    let run = new_run_id();
    let actor_len = ppo.model.actor.num_params();
    let sizing = Sizing {
        workers,
        rollouts_per_version: p.max_policy_lag + 1,
        rollout_len: layout.len(),
        weights_len: weights_len(actor_len, od),
    };
    let port = LearnerPort::<S>::create(&run, sizing)?;
    let state_dir = run_dir.map(|d| d.join("workers"));
    let mut pool = match &opts.launch {
        Launch::Threads(n) => {
            let stop = Arc::new(AtomicBool::new(false));
            let handles = (0..*n)
                .map(|k| {
                    let o = WorkerOptions {
                        run: run.clone(),
                        worker: k as u32,
                        config: config.clone(),
                        state_dir: state_dir.clone(),
                        start: start_from,
                        acked: None,
                    };
                    let stop = stop.clone();
                    Some(std::thread::spawn(move || {
                        run_worker::<local::Service>(&o, &stop)
                    }))
                })
                .collect();
            Pool::Threads { handles, stop }
        }
        Launch::Processes {
            workers,
            bin,
            prefix,
        } => {
            let command = WorkerCommand {
                bin: bin.clone(),
                prefix: prefix.clone(),
                run: run.clone(),
                run_dir: run_dir
                    .context("multi-process training needs a run folder")?
                    .to_path_buf(),
            };
            let children = (0..*workers)
                .map(|k| command.spawn(k, start_from, None))
                .collect::<anyhow::Result<Vec<_>>>()?;
            command.write_run_info(&children)?;
            Pool::Processes {
                children,
                command,
                restarts: vec![0; *workers],
            }
        }
    };
    let result = learn_loop(
        &run,
        config,
        opts,
        &port,
        &mut pool,
        LoopState {
            ppo: &mut ppo,
            norm: &mut norm,
            rng: &mut rng,
            window: &mut window,
            env_steps: &mut env_steps,
            episodes: &mut episodes,
            update: &mut update,
            last_sequence: &mut last_sequence,
            counters: &mut counters,
            history: &mut history,
            metrics: metrics.as_mut(),
        },
        layout,
    );
    // Tell the workers to stop whatever happened, then wait for them.
    let _ = port.publish_weights(
        update as u64,
        &flat_parameters(&ppo.model.actor.valid()),
        &norm,
        true,
    );
    pool.shutdown();
    drop(port);
    result
}

/// The learner's mutable state, lent to the loop.
struct LoopState<'a> {
    ppo: &'a mut Ppo,
    norm: &'a mut RunningNormalizer,
    rng: &'a mut ChaCha8Rng,
    window: &'a mut std::collections::VecDeque<(f64, f64, f64)>,
    env_steps: &'a mut u64,
    episodes: &'a mut u64,
    update: &'a mut usize,
    last_sequence: &'a mut Vec<u64>,
    counters: &'a mut Counters,
    history: &'a mut Vec<UpdateRecord>,
    metrics: Option<&'a mut Metrics>,
}

#[allow(clippy::too_many_lines)]
fn learn_loop<S: Service>(
    run: &str,
    config: &EnvConfig,
    opts: &TrainOptions,
    port: &LearnerPort<S>,
    pool: &mut Pool,
    mut st: LoopState<'_>,
    layout: RolloutLayout,
) -> anyhow::Result<Outcome> {
    let p = &config.ppo;
    let workers = opts.launch.workers();
    let rows = layout.envs * layout.steps;
    let len = layout.len();
    let max_lag = p.max_policy_lag as u64;
    let start = Instant::now();
    let start_steps = *st.env_steps;
    let wall_before = st.history.last().map_or(0.0, |r| r.wall_s);
    let mut timing = Timing::default();
    let mut checkpoint = None;
    let mut saved_at = None;
    let mut bad_updates = 0;
    let bar = if opts.progress {
        let bar = indicatif::ProgressBar::new(opts.total_steps);
        bar.set_style(
            indicatif::ProgressStyle::with_template(
                "{bar:30} {pos}/{len} env steps, {per_sec}, ETA {eta} | {msg}",
            )
            .expect("valid template"),
        );
        bar.set_position(*st.env_steps);
        bar.reset_eta();
        bar
    } else {
        indicatif::ProgressBar::hidden()
    };
    // The learner's rollout store: room for every rollout the workers may have
    // in flight (asynchronous mode carries rollouts beyond the N of an update
    // over to the next one).
    let capacity = workers * (p.max_policy_lag + 1) + workers;
    let mut store = vec![0.0f32; capacity * len];
    let mut free: Vec<usize> = (0..capacity).rev().collect();
    // Accepted, not yet trained: (slot, header), in arrival order.
    let mut pending: Vec<(usize, RolloutHeader)> = Vec::with_capacity(capacity);
    // The training batch, reused: written in place from the rollout store.
    let mut batch = Batch::default();
    let mut values_all: Vec<f32> = Vec::with_capacity(capacity * rows);
    let mut terminated = vec![false; rows];
    let mut truncated = vec![false; rows];
    let actor_now = |ppo: &Ppo| flat_parameters(&ppo.model.actor.valid());
    port.publish_weights(*st.update as u64, &actor_now(st.ppo), st.norm, false)?;
    while *st.env_steps < opts.total_steps && !stopping() {
        // Gather: synchronous = one rollout of the current version per worker;
        // asynchronous = any `workers` rollouts within the lag.
        let version = *st.update as u64;
        // Carried-over rollouts may have aged past the lag.
        pending.retain(|(slot, h)| {
            let fresh = version - h.policy_version <= max_lag;
            if !fresh {
                free.push(*slot);
                st.counters.stale += 1;
            }
            fresh
        });
        let t0 = Instant::now();
        let mut receive_s = 0.0;
        while pending.len() < workers && !stopping() {
            let wake = port.receive(WAKE, |h, data| {
                let t = Instant::now();
                let sync_seen = max_lag == 0 && pending.iter().any(|(_, x)| x.worker == h.worker);
                match check_rollout(
                    h,
                    data,
                    &layout,
                    workers,
                    version,
                    max_lag,
                    st.last_sequence,
                ) {
                    Err(Rejection::Invalid) => st.counters.invalid += 1,
                    Err(Rejection::Stale) => st.counters.stale += 1,
                    Err(Rejection::Duplicate) => st.counters.duplicate += 1,
                    Ok(()) if sync_seen => st.counters.duplicate += 1,
                    Ok(()) => match free.pop() {
                        Some(slot) => {
                            store[slot * len..(slot + 1) * len].copy_from_slice(data);
                            st.last_sequence[h.worker as usize] = h.sequence;
                            st.counters.accepted += 1;
                            pending.push((slot, *h));
                        }
                        // More in flight than the lag allows: cannot happen
                        // with well-behaved workers; never trained on.
                        None => st.counters.invalid += 1,
                    },
                }
                receive_s += t.elapsed().as_secs_f64();
            })?;
            if wake.rollouts == 0 || wake.dead_worker {
                st.counters.restarts += pool.check(port, st.last_sequence)?;
            }
        }
        timing.wait_s += t0.elapsed().as_secs_f64() - receive_s;
        timing.receive_s += receive_s;
        if pending.len() < workers {
            break; // stopping
        }
        *st.update += 1;
        let update = *st.update;
        let t1 = Instant::now();
        // Every pending rollout (synchronous: exactly one per worker;
        // asynchronous: at least `workers`, all within the lag), in a
        // deterministic order whatever the arrival order.
        let mut order: Vec<(usize, RolloutHeader)> = pending.drain(..).collect();
        order.sort_by_key(|(_, h)| (h.worker, h.sequence));
        let taken = order.len();
        let used = taken * rows;
        batch.obs.resize(used * layout.obs_dim, 0.0);
        batch.advantages.resize(used, 0.0);
        batch.returns.resize(used, 0.0);
        batch.actions.clear();
        batch.log_probs.clear();
        values_all.clear();
        let mut lag = 0;
        for (b, &(slot, h)) in order.iter().enumerate() {
            lag = lag.max(version - h.policy_version);
            let r = layout.split(&store[slot * len..(slot + 1) * len]);
            for e in r.episodes[..3 * h.episodes as usize].chunks(3) {
                if st.window.len() == WINDOW {
                    st.window.pop_front();
                }
                st.window
                    .push_back((f64::from(e[0]), f64::from(e[1]), f64::from(e[2])));
            }
            *st.episodes += u64::from(h.episodes);
            // Values of the rollout, of the truncated steps' final observations
            // and of the bootstrap observation, each normalized, one batch each.
            let normalized = |x: &[f32]| {
                let mut v = x.to_vec();
                st.norm.normalize(&mut v);
                v
            };
            let on = &mut batch.obs[b * rows * layout.obs_dim..(b + 1) * rows * layout.obs_dim];
            on.copy_from_slice(r.obs);
            st.norm.normalize(on);
            let values = st.ppo.values(on);
            let final_values = st.ppo.values(&normalized(r.final_obs));
            let bootstrap = st.ppo.values(&normalized(r.bootstrap_obs));
            terminated
                .iter_mut()
                .zip(r.terminated)
                .for_each(|(t, &x)| *t = x > 0.5);
            truncated
                .iter_mut()
                .zip(r.truncated)
                .for_each(|(t, &x)| *t = x > 0.5);
            gae(
                &GaeInput {
                    rewards: r.rewards,
                    values: &values,
                    terminated: &terminated,
                    truncated: &truncated,
                    final_values: &final_values,
                    bootstrap: &bootstrap,
                    envs: layout.envs,
                },
                p.gamma as f32,
                p.gae_lambda as f32,
                &mut batch.advantages[b * rows..(b + 1) * rows],
                &mut batch.returns[b * rows..(b + 1) * rows],
            );
            values_all.extend_from_slice(&values);
            batch.actions.extend_from_slice(r.actions);
            batch.log_probs.extend_from_slice(r.log_probs);
        }
        let ev = explained_variance(&values_all, &batch.returns);
        timing.prepare_s += t1.elapsed().as_secs_f64();
        let t2 = Instant::now();
        let stats = st.ppo.update(&batch, st.rng);
        timing.learn_s += t2.elapsed().as_secs_f64();
        let t3 = Instant::now();
        for &(slot, _) in &order {
            st.norm
                .update(layout.split(&store[slot * len..(slot + 1) * len]).obs);
            free.push(slot);
        }
        st.counters.trained += taken as u64;
        st.counters.max_lag = st.counters.max_lag.max(lag);
        *st.env_steps += (taken * rows) as u64;
        let session = *st.env_steps - start_steps;
        let record = UpdateRecord {
            update,
            env_steps: *st.env_steps,
            episodes: *st.episodes,
            mean_return: mean_window(st.window, |e| e.0),
            mean_length: mean_window(st.window, |e| e.1),
            success_rate: mean_window(st.window, |e| e.2),
            losses: stats.into(),
            explained_variance: ev,
            policy_lag: lag,
            rollouts_dropped: st.counters.invalid + st.counters.stale + st.counters.duplicate,
            steps_per_s: session as f64 / start.elapsed().as_secs_f64(),
            wall_s: wall_before + start.elapsed().as_secs_f64(),
        };
        if let Some(m) = st.metrics.as_mut() {
            m.write(&record)?;
        }
        bar.set_position((*st.env_steps).min(opts.total_steps));
        bar.set_message(format!(
            "update {update}, return {:.2}, success {:.2}, kl {:.4}",
            record.mean_return, record.success_rate, stats.approx_kl
        ));
        st.history.push(record);
        // Minibatches are skipped when non-finite (logged); a run where that
        // persists stops.
        if stats.skipped > 0 {
            bar.println(format!(
                "warning: update {update}: {} minibatches skipped (non-finite loss or gradients)",
                stats.skipped
            ));
        }
        if stats.skipped > 0 && stats.epochs == 0 {
            bad_updates += 1;
            anyhow::ensure!(
                bad_updates < 3,
                "three updates in a row had non-finite losses or gradients; stopping"
            );
        } else {
            bad_updates = 0;
        }
        let last = *st.env_steps >= opts.total_steps || stopping();
        if let Some(dir) = opts.run_dir.as_deref() {
            if last || update % p.checkpoint_every == 0 {
                checkpoint = Some(save_checkpoint(dir, &st)?);
                saved_at = Some(update);
                // Plots are a convenience: a failure is reported, training goes on.
                if let Err(e) = crate::plot::training_curves(dir, st.history) {
                    eprintln!("warning: no training-curve plots: {e:#}");
                }
            }
        }
        if !last {
            port.publish_weights(update as u64, &actor_now(st.ppo), st.norm, false)?;
        }
        timing.other_s += t3.elapsed().as_secs_f64();
    }
    // Stopped while gathering: the checkpoint holds the last finished update.
    if let (Some(dir), true) = (opts.run_dir.as_deref(), stopping()) {
        if saved_at != Some(*st.update) {
            checkpoint = Some(save_checkpoint(dir, &st)?);
        }
    }
    bar.finish();
    Ok(Outcome {
        env_steps: *st.env_steps,
        updates: *st.update,
        wall_s: start.elapsed().as_secs_f64(),
        session_steps: *st.env_steps - start_steps,
        episodes: *st.episodes,
        history: st.history.clone(),
        counters: *st.counters,
        checkpoint,
        timing,
        run: run.into(),
    })
}

/// Writes the optimizer state, then the checkpoint that names it (atomically),
/// then removes older optimizer files.
fn save_checkpoint(dir: &Path, st: &LoopState<'_>) -> anyhow::Result<PathBuf> {
    let update = *st.update;
    let optimizer = format!("optimizer-{update}");
    st.ppo.save_optimizer(dir, &optimizer)?;
    let mut c = Checkpoint::capture(&st.ppo.model, st.ppo.spec(), st.norm, update, *st.env_steps);
    c.train = Some(TrainState {
        optimizer: optimizer.clone(),
        rng: st.rng.clone(),
        window: st.window.iter().copied().collect(),
        episodes: *st.episodes,
        last_sequence: st.last_sequence.clone(),
        counters: *st.counters,
    });
    let path = dir.join("checkpoint.json");
    c.save(&path)?;
    for entry in std::fs::read_dir(dir)?.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        let ours = name.starts_with(&format!("{optimizer}-"));
        if name.starts_with("optimizer-") && name.ends_with(".bpk") && !ours {
            let _ = std::fs::remove_file(entry.path());
        }
    }
    Ok(path)
}

#[cfg(test)]
mod tests {
    //! Validation of received rollouts: each kind of bad rollout is rejected
    //! with its reason (the loop counts the reasons).
    use super::*;

    fn layout() -> RolloutLayout {
        RolloutLayout {
            envs: 2,
            steps: 3,
            obs_dim: 4,
            act_dim: 9,
        }
    }

    fn header() -> RolloutHeader {
        RolloutHeader {
            worker: 1,
            envs: 2,
            steps: 3,
            obs_dim: 4,
            act_dim: 9,
            episodes: 0,
            policy_version: 5,
            sequence: 8,
        }
    }

    fn verdict(h: &RolloutHeader, data: &[f32], max_lag: u64) -> &'static str {
        match check_rollout(h, data, &layout(), 2, 5, max_lag, &[0, 7]) {
            Ok(()) => "ok",
            Err(Rejection::Invalid) => "invalid",
            Err(Rejection::Stale) => "stale",
            Err(Rejection::Duplicate) => "duplicate",
        }
    }

    #[test]
    fn bad_rollouts_are_rejected_with_their_reason() {
        let good = vec![0.0f32; layout().len()];
        assert_eq!(verdict(&header(), &good, 0), "ok");
        let mut nan = good.clone();
        nan[3] = f32::NAN;
        assert_eq!(verdict(&header(), &nan, 0), "invalid");
        let mut flag = good.clone();
        let r = layout();
        let at = r.len() - 3 * 6 - 2 * 4 - 6 * 4 - 6; // first truncated flag
        flag[at] = 0.5;
        assert_eq!(verdict(&header(), &flag, 0), "invalid");
        assert_eq!(verdict(&header(), &good[1..], 0), "invalid", "short slice");
        let future = RolloutHeader {
            policy_version: 6,
            ..header()
        };
        assert_eq!(verdict(&future, &good, 0), "invalid");
        let stale = RolloutHeader {
            policy_version: 4,
            ..header()
        };
        assert_eq!(verdict(&stale, &good, 0), "stale");
        assert_eq!(verdict(&stale, &good, 1), "ok", "within the allowed lag");
        let repeated = RolloutHeader {
            sequence: 7,
            ..header()
        };
        assert_eq!(verdict(&repeated, &good, 0), "duplicate");
        let stranger = RolloutHeader {
            worker: 2,
            ..header()
        };
        assert_eq!(verdict(&stranger, &good, 0), "invalid");
        let dims = RolloutHeader {
            obs_dim: 5,
            ..header()
        };
        assert_eq!(verdict(&dims, &good, 0), "invalid");
        let episodes = RolloutHeader {
            episodes: 7,
            ..header()
        };
        assert_eq!(verdict(&episodes, &good, 0), "invalid");
    }
}
