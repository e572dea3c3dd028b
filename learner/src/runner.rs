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

use crate::batch::Batch;
use crate::checkpoint::RunState;
use crate::eval::Controller;
use crate::metrics::{progress_message, Clock, EvalRecord, MetricsWriter, UpdateRecord};
use crate::ppo::UpdateStats;
use crate::storage::{Assembled, Counters, RolloutStore, Rules};
#[cfg(feature = "remote")]
use crate::supervisor::build_commit;
use crate::supervisor::{new_run_id, write_run_info, Launch, Supervisor};
use anyhow::Context;
use burn::module::Module;
use rfsr_common::config::{RunConfig, TaskSection};
use rfsr_common::env::{obs_dim, ObsBounds};
#[cfg(feature = "remote")]
use rfsr_common::link::{build_id, Hub, HubEvent, Offer};
use rfsr_common::policy::flat_parameters;
use rfsr_common::rollout::RolloutLayout;
use rfsr_common::transport::{
    clean_stale_resources, ipc, local, weights_len, LearnerPort, Route, Service, Sizing,
};
use rfsr_common::worker::env_range;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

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
    /// Workers on other machines that join over the link, besides `launch`'s.
    pub remote: Option<RemoteWorkers>,
}

/// `--listen ENDPOINT --remote-workers M`: the run also takes `workers`
/// workers from other machines (`sim-worker join --connect ENDPOINT`); the
/// run's environments are split over the local and remote workers (the remote
/// ones take the last slots) and training starts when all are in.
#[derive(Clone, Debug, PartialEq)]
pub struct RemoteWorkers {
    /// The zenoh endpoint to listen at (e.g. `tcp/0.0.0.0:7447`).
    pub listen: String,
    /// How many remote workers.
    pub workers: usize,
    /// A zenoh config file to start from (TLS, say).
    pub zenoh_config: Option<PathBuf>,
    /// Listen on a non-loopback address without authentication (the user's
    /// explicit choice; refused otherwise).
    pub insecure: bool,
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
            remote: None,
        }
    }

    /// All workers of the run: local and remote.
    pub fn workers(&self) -> usize {
        self.launch.workers() + self.remote.as_ref().map_or(0, |r| r.workers)
    }
}

/// Where the learner's time went [s].
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct Timing {
    /// Waiting for rollouts (the workers simulate and infer meanwhile).
    pub wait_s: f64,
    /// Validating and copying received samples.
    pub receive_s: f64,
    /// Batch assembly: normalization, values, GAE.
    pub prepare_s: f64,
    /// The PPO update.
    pub learn_s: f64,
    /// Publishing weights, metrics, checkpoints.
    pub other_s: f64,
    /// Evaluations during training (`ppo.eval_every`).
    pub eval_s: f64,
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
    /// PPO samples trained in this session (rows of the applied minibatches).
    pub session_samples: u64,
    /// Updates of this session.
    pub session_updates: usize,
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

impl Outcome {
    /// The one JSON line `learner train` prints at the end.
    pub fn summary(&self) -> serde_json::Value {
        let last = self
            .history
            .iter()
            .rev()
            .find(|r| r.success_rate.is_finite());
        let c = &self.counters;
        serde_json::json!({
            "env_steps": self.env_steps,
            "updates": self.updates,
            "wall_s": self.wall_s,
            "env_steps_per_s": self.session_steps as f64 / self.wall_s,
            "samples_trained": self.session_samples,
            "samples_trained_per_s": self.session_samples as f64 / self.wall_s,
            "samples_per_update": self.session_samples as f64 / (self.session_updates.max(1)) as f64,
            "episodes": self.episodes,
            "success_rate": last.map_or(0.0, |r| r.success_rate),
            "checkpoint": self.checkpoint.as_ref().map(|p| p.display().to_string()),
            "rollouts_accepted": c.accepted,
            "rollouts_trained": c.trained,
            "rollouts_dropped": c.dropped(),
            "worker_restarts": c.restarts,
            "remote_workers_lost": c.remote_lost,
            "max_policy_lag": c.max_lag,
            "timing": self.timing,
            "run": self.run,
        })
    }

    /// One human line on the pipeline and the time split.
    pub fn pipeline_line(&self) -> String {
        let (c, t) = (&self.counters, &self.timing);
        format!(
            "pipeline: {} rollouts accepted, {} trained, dropped {} invalid / {} stale / {} duplicate, {} worker restarts, {} remote workers lost, max policy lag {}; time: wait {:.1} s, receive {:.2} s, prepare {:.1} s, learn {:.1} s, eval {:.1} s, other {:.1} s",
            c.accepted, c.trained, c.invalid, c.stale, c.duplicate, c.restarts, c.remote_lost, c.max_lag,
            t.wait_s, t.receive_s, t.prepare_s, t.learn_s, t.eval_s, t.other_s,
        )
    }
}

/// How long the learner sleeps on the rollout event before checking its workers.
const WAKE: Duration = Duration::from_millis(200);

/// With remote workers: how long rollouts may be missing before the current
/// weights go out again.
#[cfg(feature = "remote")]
const REPUBLISH: Duration = Duration::from_secs(1);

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

/// Stops a run whose updates apply nothing: three updates in a row in which
/// every minibatch had a non-finite loss or gradient.
#[derive(Clone, Copy, Debug, Default)]
pub struct NonFiniteGuard {
    in_a_row: usize,
}

impl NonFiniteGuard {
    /// Updates in a row with no applied minibatch that stop the run.
    pub const LIMIT: usize = 3;

    /// Notes an update; an error on the [`Self::LIMIT`]th in a row.
    pub fn check(&mut self, update: usize, stats: &UpdateStats) -> anyhow::Result<()> {
        if stats.applied > 0 {
            self.in_a_row = 0;
            return Ok(());
        }
        self.in_a_row += 1;
        anyhow::ensure!(
            self.in_a_row < Self::LIMIT,
            "stopping at update {update}: {} updates in a row applied no minibatch (all {} had non-finite losses or gradients)",
            self.in_a_row,
            stats.skipped
        );
        Ok(())
    }
}

/// Trains PPO on `config` until `opts.total_steps` environment steps; stops early
/// (with a checkpoint) on Ctrl-C once [`stop_on_signal`] was called.
pub fn train(config: &RunConfig, opts: &TrainOptions) -> anyhow::Result<Outcome> {
    // An unauthenticated listener is refused before anything is made.
    #[cfg(feature = "remote")]
    if let Some(r) = &opts.remote {
        use rfsr_common::link::{check_listen, session_config, Side};
        let session = session_config(r.zenoh_config.as_deref(), &r.listen, Side::Listen)?;
        check_listen(&r.listen, &session, r.insecure)?;
    }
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

/// The run's state: fresh, fine-tuned from `--init`, or resumed.
fn start_state(
    config: &RunConfig,
    opts: &TrainOptions,
    workers: usize,
) -> anyhow::Result<RunState> {
    if opts.resume {
        anyhow::ensure!(
            opts.init.is_none(),
            "--init starts a new run; it cannot be combined with --resume"
        );
        let dir = opts
            .run_dir
            .as_deref()
            .context("--resume needs --run-dir (the run to continue)")?;
        return RunState::resume(dir, config, workers);
    }
    let mut state = RunState::fresh(config, workers);
    if let Some(path) = &opts.init {
        state.fine_tune_from(path)?;
    } else if config.ppo.bc_episodes > 0 {
        let t = std::time::Instant::now();
        let w = crate::teacher::warm_start(config, &mut state)?;
        eprintln!(
            "warm start from the baseline: (episodes, successful) per round {:?} \
             (the baseline's, then the clone's), {} samples; last fit: action MSE \
             {:.4} -> {:.4}, value MSE {:.1} -> {:.1} ({:.1} s)",
            w.rounds,
            w.samples,
            w.action_mse.0,
            w.action_mse.1,
            w.value_mse.0,
            w.value_mse.1,
            t.elapsed().as_secs_f64()
        );
    }
    Ok(state)
}

fn train_over<S: Service>(config: &RunConfig, opts: &TrainOptions) -> anyhow::Result<Outcome> {
    let p = &config.ppo;
    let workers = opts.workers();
    anyhow::ensure!(workers >= 1, "at least one worker is needed");
    #[cfg(not(feature = "remote"))]
    anyhow::ensure!(
        opts.remote.is_none(),
        "this learner was built without workers on other machines: build it with \
         `cargo build --release -p learner --features remote` (docs/REMOTE.md)"
    );
    check_eval_seeds(config)?;
    let layout = rollout_layout(config, workers)?;
    // The config as the run folder keeps it (URDF path absolute, as read back).
    let mut config = config.clone();
    if let Ok(full) = std::fs::canonicalize(&config.physics.urdf) {
        config.physics.urdf = full;
    }
    let run_dir = opts.run_dir.as_deref();
    if let Some(dir) = run_dir {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("unable to create the run folder {}", dir.display()))?;
    }
    let mut state = start_state(&config, opts, workers)?;
    let metrics = match run_dir {
        Some(dir) => Some(write_run_config(dir, &config, &state)?),
        None => None,
    };
    let run = new_run_id();
    let sizing = Sizing {
        workers,
        rollouts_per_version: p.max_policy_lag + 1,
        rollout_len: layout.len(),
        weights_len: weights_len(state.ppo.model.actor.num_params(), layout.obs_dim),
        remote_workers: opts.remote.as_ref().map_or(0, |r| r.workers),
    };
    let port = LearnerPort::<S>::create(&run, sizing)?;
    let supervisor = Supervisor::launch(
        &opts.launch,
        workers,
        &run,
        &config,
        run_dir,
        state.worker_start(),
    )?;
    if let Some(dir) = run_dir {
        write_run_info(dir, &run, &supervisor.pids())?;
    }
    #[cfg(feature = "remote")]
    let hub = match &opts.remote {
        Some(r) => Some(remote_hub::<S>(
            r,
            &run,
            &config,
            opts.launch.workers(),
            &state,
        )?),
        None => None,
    };
    let mut runner = Runner {
        config: &config,
        opts,
        run,
        port: &port,
        supervisor,
        store: RolloutStore::new(Rules {
            layout,
            workers,
            first_remote: opts.launch.workers(),
            max_lag: p.max_policy_lag as u64,
            bounds: Some(ObsBounds::of(&config)?),
        }),
        batch: Batch::default(),
        metrics,
        bar: progress_bar(opts, state.env_steps),
        timing: Timing::default(),
        guard: NonFiniteGuard::default(),
        // A resumed run's checkpoint holds the update it resumed from.
        checkpoint: opts
            .run_dir
            .as_deref()
            .filter(|_| opts.resume)
            .map(|d| (state.update, d.join("checkpoint.json"))),
        #[cfg(feature = "remote")]
        hub: hub.as_ref(),
        published: std::cell::Cell::new(Instant::now()),
    };
    let result = runner
        .wait_for_remote_workers(&state)
        .and_then(|()| runner.run(&mut state));
    runner.stop_workers(&state);
    #[cfg(feature = "remote")]
    if let Some(hub) = hub {
        // The remote workers got the stop over the link; they leave at once.
        if let Err(e) = hub.close(Duration::from_secs(5)) {
            eprintln!("warning: closing the link: {e}");
        }
    }
    result
}

/// The evaluation during training must not start where training does.
fn check_eval_seeds(config: &RunConfig) -> anyhow::Result<()> {
    let p = &config.ppo;
    if p.eval_every > 0 {
        let (_, episodes) = evaluation(config);
        let eval = p.eval_seed..p.eval_seed.saturating_add(episodes as u64);
        anyhow::ensure!(
            !eval.contains(&p.seed),
            "ppo.seed = {} is one of the evaluation seeds (ppo.eval_seed = {} .. + {episodes}): \
             the evaluation would start where training does; choose another ppo.eval_seed",
            p.seed,
            p.eval_seed
        );
    }
    Ok(())
}

/// The rollout of each of `workers` workers (the run's environments split
/// evenly).
fn rollout_layout(config: &RunConfig, workers: usize) -> anyhow::Result<RolloutLayout> {
    Ok(RolloutLayout {
        envs: env_range(config.ppo.envs, workers, 0)?.len(),
        steps: config.ppo.n_steps,
        obs_dim: obs_dim(config),
        act_dim: config.action_dim(),
    })
}

/// The run folder's `config.toml` (durably) and its metrics files, which
/// continue the state's history.
fn write_run_config(
    dir: &Path,
    config: &RunConfig,
    state: &RunState,
) -> anyhow::Result<MetricsWriter> {
    let text = toml::to_string(config).context("unable to serialize the config")?;
    rfsr_common::fsio::write_atomic(&dir.join("config.toml"), text.as_bytes())?;
    MetricsWriter::create(dir, &state.history, config.ppo.tensorboard)
}

#[cfg(feature = "remote")]
/// Listens for the run's remote workers: the link mirrors the run's services
/// (created above) and the join queryable hands out the config, the robot
/// description and the slots after the `local` local workers.
fn remote_hub<S: Service>(
    r: &RemoteWorkers,
    run: &str,
    config: &RunConfig,
    local: usize,
    state: &RunState,
) -> anyhow::Result<Hub> {
    let urdf =
        rfsr_common::fsio::read_bounded(&config.physics.urdf, rfsr_common::fsio::Limit::Urdf)
            .with_context(|| {
                format!(
                    "unable to read the robot description {} for the remote workers",
                    config.physics.urdf.display()
                )
            })?;
    let offer = Offer {
        run: run.into(),
        build: build_id(build_commit()),
        config: toml::to_string(config).context("unable to serialize the config")?,
        urdf,
        first_slot: local as u32,
        count: r.workers as u32,
        workers: (local + r.workers) as u32,
    };
    let hub = Hub::listen::<S>(
        &r.listen,
        r.zenoh_config.as_deref(),
        r.insecure,
        iceoryx2::config::Config::global_config(),
        offer,
    )
    .with_context(|| format!("unable to listen for remote workers at {}", r.listen))?;
    hub.note_acked(&state.last_sequence);
    Ok(hub)
}

fn progress_bar(opts: &TrainOptions, at: u64) -> indicatif::ProgressBar {
    if !opts.progress {
        return indicatif::ProgressBar::hidden();
    }
    let bar = indicatif::ProgressBar::new(opts.total_steps);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{bar:30} {human_pos}/{human_len} env steps, ETA {eta} | {msg}",
        )
        .expect("valid template"),
    );
    bar.set_position(at);
    bar.reset_eta();
    bar
}

/// The loop's machinery: the port to the workers, the workers, the rollout
/// store and the outputs.
struct Runner<'a, S: Service> {
    config: &'a RunConfig,
    opts: &'a TrainOptions,
    run: String,
    port: &'a LearnerPort<S>,
    supervisor: Supervisor,
    store: RolloutStore,
    batch: Batch,
    metrics: Option<MetricsWriter>,
    bar: indicatif::ProgressBar,
    timing: Timing,
    guard: NonFiniteGuard,
    checkpoint: Option<(usize, PathBuf)>,
    /// The remote workers' end of the link, if the run takes any.
    #[cfg(feature = "remote")]
    hub: Option<&'a Hub>,
    /// When weights were last published.
    published: std::cell::Cell<Instant>,
}

impl<S: Service> Runner<'_, S> {
    /// gather → assemble batch → update → record → checkpoint → publish, until
    /// the budget is spent or a stop is asked for.
    fn run(&mut self, state: &mut RunState) -> anyhow::Result<Outcome> {
        let clock = Clock::start(state.env_steps, &state.history);
        self.publish(state, false)?;
        while state.env_steps < self.opts.total_steps && !stopping() {
            if !self.gather(state)? {
                break; // asked to stop
            }
            let (assembled, stats) = self.learn(state);
            let t = Instant::now();
            let mut record = state.finish_update(&assembled, stats, &clock);
            let last = state.env_steps >= self.opts.total_steps || stopping();
            let every = self.config.ppo.eval_every;
            let mut eval_s = 0.0;
            if every > 0 && (state.update % every == 0 || last) {
                let t = Instant::now();
                record.eval = self.evaluate(state)?;
                eval_s = t.elapsed().as_secs_f64();
            }
            self.record(state, record)?;
            self.guard.check(state.update, &stats)?;
            let plateau = plateau(&state.history, self.config.ppo.eval_patience);
            if let Some((best, n)) = plateau {
                say(
                    &self.bar,
                    format!("stopping early: {n} evaluations in a row did not beat update {best}'s (ppo.eval_patience)"),
                );
            }
            let last = last || plateau.is_some();
            if last || state.update % self.config.ppo.checkpoint_every == 0 {
                self.save(state)?;
            }
            if !last {
                self.publish(state, false)?;
            }
            self.timing.eval_s += eval_s;
            self.timing.other_s += t.elapsed().as_secs_f64() - eval_s;
            if last {
                break;
            }
        }
        // Stopped while gathering: the checkpoint holds the last finished update.
        if stopping() && self.checkpoint.as_ref().map(|c| c.0) != Some(state.update) {
            self.save(state)?;
        }
        self.bar.finish();
        Ok(Outcome {
            env_steps: state.env_steps,
            updates: state.update,
            wall_s: clock.session_s(),
            session_steps: state.env_steps - clock.steps,
            session_samples: crate::checkpoint::session_samples(&state.history, &clock),
            session_updates: state
                .history
                .iter()
                .filter(|r| r.env_steps > clock.steps)
                .count(),
            episodes: state.episodes,
            history: state.history.clone(),
            counters: state.counters,
            checkpoint: self.checkpoint.as_ref().map(|c| c.1.clone()),
            timing: self.timing,
            run: self.run.clone(),
        })
    }

    /// Assembles the batch of the gathered rollouts (values, GAE), runs the
    /// PPO update on it, then lets the normalizer learn the batch.
    fn learn(&mut self, state: &mut RunState) -> (Assembled, UpdateStats) {
        let p = &self.config.ppo;
        let t = Instant::now();
        let assembled = self.store.assemble(
            &|obs| state.ppo.values(obs),
            &state.norm,
            state.update as u64,
            p.gamma as f32,
            p.gae_lambda as f32,
            &mut self.batch,
        );
        self.timing.prepare_s += t.elapsed().as_secs_f64();
        let t = Instant::now();
        state.ppo.lr_mut().before_update(state.env_steps);
        let stats = state.ppo.update(&self.batch, &mut state.rng);
        self.store.release(&mut state.norm);
        self.timing.learn_s += t.elapsed().as_secs_f64();
        (assembled, stats)
    }

    /// Waits until an update's rollouts are in (validated, copied into the
    /// store), looking after the workers meanwhile. False when asked to stop.
    fn gather(&mut self, state: &mut RunState) -> anyhow::Result<bool> {
        let version = state.update as u64;
        self.store.expire(version, &mut state.counters);
        let settled = (state.last_sequence.clone(), state.counters.accepted);
        let t0 = Instant::now();
        let mut receive_s = 0.0;
        let mut rejected = Vec::new();
        while !self.store.ready() && !stopping() {
            let store = &mut self.store;
            let bar = &self.bar;
            let wake = self.port.receive(WAKE, |route, h, data| {
                let t = Instant::now();
                let verdict = store.accept(
                    route,
                    h,
                    data,
                    version,
                    &mut state.last_sequence,
                    &mut state.counters,
                );
                // The first ones in words (a misbehaving worker would
                // flood the log); every one is counted in the metrics.
                if let Some(why) = verdict {
                    let n = state.counters.invalid;
                    if n <= REJECTIONS_SAID {
                        let more = if n == REJECTIONS_SAID {
                            " (further ones only counted)"
                        } else {
                            ""
                        };
                        say(
                            bar,
                            format!(
                                "rejected a rollout from worker slot {}: {why}{more}",
                                h.worker
                            ),
                        );
                    }
                    rejected.push((route, h.worker, why));
                }
                receive_s += t.elapsed().as_secs_f64();
            })?;
            for (route, slot, why) in rejected.drain(..) {
                self.replace_worker(route, slot, &why)?;
            }
            #[cfg(feature = "remote")]
            if let Some(hub) = self.hub {
                hub.note_acked(&state.last_sequence);
                self.remote_events(hub, Some(&mut state.counters));
                // zenoh keeps no history: weights sent before a (re)joined
                // worker's link subscribed never reach it. While rollouts are
                // missing, the current weights go out again (same version:
                // workers that have them ignore them).
                if !self.store.ready() && self.published.get().elapsed() >= REPUBLISH {
                    self.publish(state, false)?;
                }
            }
            if wake.rollouts == 0 || wake.dead_worker {
                let restarted = self.supervisor.check(self.port, &state.last_sequence)?;
                if restarted > 0 {
                    state.counters.restarts += restarted;
                    if let Some(dir) = self.opts.run_dir.as_deref() {
                        write_run_info(dir, &self.run, &self.supervisor.pids())?;
                    }
                }
            }
        }
        self.timing.wait_s += t0.elapsed().as_secs_f64() - receive_s;
        self.timing.receive_s += receive_s;
        if !self.store.ready() {
            // Asked to stop mid-gather: this update's rollouts will not be
            // trained, so the checkpoint must not count them as received;
            // the resumed workers send them again from their snapshots and
            // would be refused as duplicates.
            (state.last_sequence, state.counters.accepted) = settled;
        }
        Ok(self.store.ready())
    }

    /// Replaces the worker that sent a rollout that failed validation (a
    /// worker that has sent its rollout of this version waits for the next
    /// one, so a synchronous run would wait for it forever): a local worker
    /// process is killed and restarted from its snapshot (restarts are
    /// limited, so one that keeps failing ends the run with an error),
    /// a remote worker is dropped and its slot waits for another. A rollout
    /// on the remote service whose slot is no remote worker's cannot be
    /// traced to its sender: every remote worker is dropped.
    fn replace_worker(&mut self, route: Route, slot: u32, why: &str) -> anyhow::Result<()> {
        let local = self.opts.launch.workers();
        match route {
            Route::Local if (slot as usize) < local => {
                self.supervisor.replace(slot as usize, why)?;
            }
            // Only the run's own processes publish there.
            Route::Local => {}
            Route::Remote =>
            {
                #[cfg(feature = "remote")]
                if let Some(hub) = self.hub {
                    let own = (slot as usize) >= local && (slot as usize) < self.store.workers();
                    hub.drop_worker(own.then_some(slot), why);
                }
            }
        }
        Ok(())
    }

    /// Without the `remote` feature there are none to wait for.
    #[cfg(not(feature = "remote"))]
    fn wait_for_remote_workers(&mut self, _: &RunState) -> anyhow::Result<()> {
        Ok(())
    }

    /// Blocks until every remote worker joined (or a stop is asked for),
    /// saying who joined.
    #[cfg(feature = "remote")]
    fn wait_for_remote_workers(&mut self, state: &RunState) -> anyhow::Result<()> {
        let Some(hub) = self.hub else {
            return Ok(());
        };
        say(
            &self.bar,
            format!(
                "waiting for {} remote worker(s) at {} (`sim-worker join --connect <this host's address>`)",
                hub.expected(),
                hub.endpoint()
            ),
        );
        while hub.joined() < hub.expected() && !stopping() {
            self.remote_events(hub, None);
            // Local workers that die meanwhile are restarted as ever.
            self.supervisor.check(self.port, &state.last_sequence)?;
            std::thread::sleep(Duration::from_millis(50));
        }
        self.remote_events(hub, None);
        Ok(())
    }

    /// Reports what happened to the remote workers; counts the lost ones.
    #[cfg(feature = "remote")]
    fn remote_events(&self, hub: &Hub, counters: Option<&mut crate::storage::Counters>) {
        let mut lost = 0;
        for e in hub.events() {
            let line = match e {
                HubEvent::Joined { slot, host } => {
                    format!("remote worker {slot} joined from {host}")
                }
                HubEvent::Lost { slot, host } => {
                    lost += 1;
                    format!(
                        "warning: remote worker {} ({host}) lost; waiting for a worker to join in its place",
                        slot
                    )
                }
                HubEvent::Refused { host, reason } => {
                    format!("refused a worker from {host}: {reason}")
                }
                HubEvent::Dropped { slot, host, reason } => {
                    lost += 1;
                    format!(
                        "warning: dropped remote worker {slot} ({host}): {reason}; waiting for a worker to join in its place"
                    )
                }
            };
            say(&self.bar, line);
        }
        if let Some(c) = counters {
            c.remote_lost += lost;
        }
    }

    /// Publishes the current policy (version = updates done) and the
    /// curriculum stage to act at, or stop.
    /// Tells the workers to stop whatever happened, then waits for them.
    fn stop_workers(&mut self, state: &RunState) {
        let _ = self.publish(state, true);
        self.supervisor.shutdown();
    }

    fn publish(&self, state: &RunState, stop: bool) -> anyhow::Result<()> {
        let actor = flat_parameters(&state.ppo.model.actor.valid());
        let stage = curriculum_stage(&state.history, &self.config.task) as u32;
        self.port
            .publish_weights(state.update as u64, stage, &actor, &state.norm, stop)?;
        self.published.set(Instant::now());
        Ok(())
    }

    /// Appends the record to the history, the metrics files and the progress
    /// bar; warns about skipped minibatches.
    fn record(&mut self, state: &mut RunState, record: UpdateRecord) -> anyhow::Result<()> {
        if let Some(m) = self.metrics.as_mut() {
            m.write(&record)?;
        }
        self.bar
            .set_position(state.env_steps.min(self.opts.total_steps));
        self.bar.set_message(progress_message(&record));
        if record.losses.skipped > 0 {
            say(
                &self.bar,
                format!(
                    "warning: update {}: {} minibatches skipped (non-finite loss or gradients)",
                    record.update, record.losses.skipped
                ),
            );
        }
        state.history.push(record);
        Ok(())
    }

    /// The deterministic evaluation of the current policy (`ppo.eval_every`);
    /// a new best is written to `best.json` in the run folder. Runs before
    /// this update's record joins the history.
    fn evaluate(&mut self, state: &RunState) -> anyhow::Result<EvalRecord> {
        let (mut config, episodes) = evaluation(self.config);
        let task = &self.config.task;
        let stage = curriculum_stage(&state.history, task);
        config.task = config.task.at_stage(stage);
        let policy = Controller::Policy(state.ppo.model.actor.valid(), state.norm.clone());
        let seed = self.config.ppo.eval_seed;
        let s = crate::eval::evaluate(&config, &policy, episodes, seed, None)
            .context("the evaluation during training failed")?;
        let e = EvalRecord {
            success_rate: s.success_rate,
            mean_steps: s.mean_steps_to_goal,
            max_base_angle: s.max_base_angle,
            clean_success_rate: s.clean_success_rate,
            stage: stage as f64,
        };
        let best = best_eval(&state.history);
        if e.beats(&best.map_or_else(EvalRecord::default, |(_, b)| b)) {
            if let Some(dir) = self.opts.run_dir.as_deref() {
                state.policy().save(&dir.join("best.json"))?;
            }
            let at = if task.stages() > 1 {
                format!(" at curriculum stage {stage}")
            } else {
                String::new()
            };
            say(&self.bar, format!(
                "eval at update {}{at}: success {:.2} ({:.2} with the base held), mean steps {:.0}, max base angle {:.3} rad: best so far{}",
                state.update,
                e.success_rate,
                e.clean_success_rate,
                e.mean_steps,
                e.max_base_angle,
                if self.opts.run_dir.is_some() { " (best.json)" } else { "" }
            ));
        }
        let next = stage_after(&e, task);
        if next > stage {
            let [p, o, b] = task.success_thresholds(next);
            say(&self.bar, format!(
                "curriculum: success {:.2} at stage {stage}; the workers now succeed within {p} m, {o} rad (tool), {b} rad (base): stage {next} of {}",
                e.success_rate,
                task.stages() - 1
            ));
        }
        Ok(e)
    }

    /// Checkpoints into the run folder (if any) and redraws the curves.
    fn save(&mut self, state: &RunState) -> anyhow::Result<()> {
        let Some(dir) = self.opts.run_dir.as_deref() else {
            return Ok(());
        };
        let path = state.save(dir).with_context(|| match &self.checkpoint {
            Some((update, path)) => format!(
                "unable to checkpoint update {}; {} still holds update {update} \
                 (`--resume` continues from it once the disk has room)",
                state.update,
                path.display()
            ),
            None => format!("unable to checkpoint update {}", state.update),
        })?;
        self.checkpoint = Some((state.update, path));
        // Plots are a convenience: a failure is reported, training goes on.
        if let Err(e) = crate::plot::training_curves(dir, &state.history) {
            say(
                &self.bar,
                format!("warning: no training-curve plots: {e:#}"),
            );
        }
        Ok(())
    }
}

/// Invalid rollouts a run describes in its log (the rest are counted).
const REJECTIONS_SAID: u64 = 10;

/// A line for the user: above the progress bar, or on stderr where the bar is
/// hidden (stderr not a terminal: a log file keeps the line).
fn say(bar: &indicatif::ProgressBar, line: String) {
    if bar.is_hidden() {
        eprintln!("{line}");
    } else {
        bar.println(line);
    }
}

/// What an evaluation during training runs: the config's own starts
/// (randomized where it randomizes them) and its episode count, one episode on
/// a fixed start. `learner eval --config <run>/config.toml --seed <eval_seed>
/// --episodes N [--randomize] [--stage <eval/stage>] --checkpoint
/// <run>/best.json` runs the same.
pub fn evaluation(config: &RunConfig) -> (RunConfig, usize) {
    let randomized = config.randomized();
    let episodes = if randomized {
        config.ppo.eval_episodes
    } else {
        1
    };
    (crate::eval::starts(config.clone(), randomized), episodes)
}

/// The tolerance curriculum's stage (`task.success_stages`) the policy after
/// `history` acts at: the last evaluation's stage, or the next one where that
/// evaluation reached `task.stage_advance` (at most the final stage); 0 before
/// the first evaluation and without a curriculum. Derived from the history, so
/// `--resume` continues at the stage the run was at.
pub fn curriculum_stage(history: &[UpdateRecord], task: &TaskSection) -> usize {
    history
        .iter()
        .rev()
        .map(|r| r.eval)
        .find(EvalRecord::ran)
        .map_or(0, |e| stage_after(&e, task))
}

/// The stage after evaluation `e`: one further where it reached
/// `task.stage_advance`, at most the final one.
fn stage_after(e: &EvalRecord, task: &TaskSection) -> usize {
    let advanced = usize::from(e.success_rate >= task.stage_advance);
    (e.stage() + advanced).min(task.stages() - 1)
}

/// The best evaluation in `history` (the earliest of equals) and its update.
pub fn best_eval(history: &[UpdateRecord]) -> Option<(usize, EvalRecord)> {
    history.iter().fold(None, |best, r| match best {
        Some((_, b)) if !r.eval.beats(&b) => best,
        _ if r.eval.ran() => Some((r.update, r.eval)),
        _ => best,
    })
}

/// `Some((best update, evaluations since))` once `patience` (> 0) evaluations
/// in a row after the best one did not beat it.
pub fn plateau(history: &[UpdateRecord], patience: usize) -> Option<(usize, usize)> {
    if patience == 0 {
        return None;
    }
    let (best, _) = best_eval(history)?;
    let since = history
        .iter()
        .filter(|r| r.update > best && r.eval.ran())
        .count();
    (since >= patience).then_some((best, since))
}

/// The run folder a run writes to when none is given: `runs/<unix time>`.
pub fn default_run_dir() -> PathBuf {
    let stamp = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    Path::new("runs").join(stamp.to_string())
}

#[cfg(test)]
mod tests {
    //! The non-finite guard: an update fed non-finite data applies no
    //! minibatch, and the third such update in a row stops the run; one good
    //! update in between resets the count.
    use super::*;
    use crate::ppo::Ppo;
    use rand::SeedableRng;
    use rfsr_common::policy::NetworkSpec;

    #[test]
    fn non_finite_batches_stop_the_run_after_three_updates() {
        let mut c = RunConfig::paper();
        c.ppo.minibatch = 8;
        c.ppo.epochs = 2;
        let spec = NetworkSpec::of(&c);
        let mut ppo = Ppo::new(spec.clone(), c.ppo.clone());
        let rows = 32;
        let mut batch = Batch {
            obs: vec![0.1; rows * spec.obs_dim],
            actions: vec![0.0; rows * spec.act_dim],
            log_probs: vec![-8.0; rows],
            advantages: (0..rows).map(|i| i as f32 / 7.0 - 2.0).collect(),
            returns: vec![1.0; rows],
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let good = ppo.update(&batch, &mut rng);
        assert!(good.applied > 0 && good.skipped == 0, "{good:?}");
        batch.obs[5] = f32::NAN;
        batch.returns.iter_mut().for_each(|r| *r = f32::INFINITY);
        let bad = ppo.update(&batch, &mut rng);
        assert_eq!((bad.applied, bad.skipped), (0, 2 * rows / 8), "{bad:?}");
        let mut guard = NonFiniteGuard::default();
        guard.check(1, &bad).unwrap();
        guard.check(2, &bad).unwrap();
        guard.check(3, &good).unwrap(); // resets
        guard.check(4, &bad).unwrap();
        guard.check(5, &bad).unwrap();
        let e = guard.check(6, &bad).unwrap_err().to_string();
        assert!(e.contains("3 updates in a row applied no minibatch"), "{e}");
    }
}
