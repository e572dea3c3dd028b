//! Setting a run up: its state (fresh, fine-tuned or resumed), its folder,
//! the port to its workers, the workers themselves and the link to remote
//! ones; then the loop ([`super::update_loop`]) and the shutdown.

use super::control::{evaluation, NonFiniteGuard};
use super::options::{Outcome, Timing, TrainOptions};
use super::remote::Remote;
use super::update_loop::{LastCheckpoint, Runner};
use crate::batch::Batch;
use crate::checkpoint::RunState;
use crate::metrics::MetricsWriter;
use crate::storage::{RolloutStore, Rules};
use crate::supervisor::{new_run_id, write_run_info, Launch, Supervisor};
use anyhow::Context;
use burn::module::Module;
use rfsr_common::config::RunConfig;
use rfsr_common::env::{obs_dim, ObsBounds};
use rfsr_common::rollout::RolloutLayout;
use rfsr_common::transport::{
    clean_stale_resources, ipc, local, weights_len, LearnerPort, Service, Sizing,
};
use rfsr_common::worker::env_range;
use std::path::Path;
use std::time::Instant;

/// Trains PPO on `config` until `opts.total_steps` environment steps; stops early
/// (with a checkpoint) on Ctrl-C once [`stop_on_signal`] was called.
pub fn train(config: &RunConfig, opts: &TrainOptions) -> anyhow::Result<Outcome> {
    // Remote workers that cannot be had are refused before anything is made.
    Remote::check(opts)?;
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
    let remote = Remote::listen::<S>(opts, &run, &config, opts.launch.workers(), &state)?;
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
            .map(|d| LastCheckpoint {
                update: state.update,
                path: d.join("checkpoint.json"),
            }),
        remote: &remote,
        published: std::cell::Cell::new(Instant::now()),
    };
    let result = runner
        .wait_for_remote_workers(&state)
        .and_then(|()| runner.run(&mut state));
    runner.stop_workers(&state);
    remote.close();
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
    let text = config.to_toml().context("unable to serialize the config")?;
    rfsr_common::fsio::write_atomic(&dir.join("config.toml"), text.as_bytes())?;
    MetricsWriter::create(dir, &state.history, config.ppo.tensorboard)
}

/// The progress bar on stderr (hidden without `opts.progress`), at `at` env steps.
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
