//! `learner`: parses the command line (docs/DESIGN.md §7) and calls into the library.

use anyhow::Context;
use clap::{Parser, Subcommand};
use learner::runner::TrainOptions;
use learner::supervisor::Launch;
use rfsr_common::config::RunConfig;
use rfsr_common::worker::WorkerArgs;
use std::path::PathBuf;

/// rfsr learner: trains the PPO controller of the rotation-floating space robot.
#[derive(Parser)]
#[command(version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Train a policy (PPO) on a run config with sim workers (processes, or
    /// threads with --single-process).
    Train(TrainArgs),
    /// Worker mode, as `sim-worker --run ID --worker K` (used when no sim-worker
    /// executable lies next to the learner).
    #[command(hide = true)]
    Worker(WorkerArgs),
    /// Time the learner (PPO samples per second) and batched actor inference.
    Bench(BenchArgs),
    /// Compare training runs (e.g. rewards x seeds): one figure each of mean episode
    /// length, mean return and success rate; prints a Markdown table of milestones.
    Compare(CompareArgs),
    /// Write a checkpoint's policy without its training state (what
    /// assets/policies/ ships): `learner eval` loads it, `--resume` cannot.
    Export(ExportArgs),
    /// Evaluate a checkpoint (deterministic mean actions) or the baseline controller.
    Eval(EvalArgs),
    /// Evaluate a checkpoint and/or the baseline while config keys step over
    /// values (e.g. target.spin_rate over 0,0.5,1,2,3,5): a table and a figure.
    Sweep(SweepArgs),
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Worker(args) => {
            // Ctrl-C reaches the whole process group; the learner decides when
            // the workers stop (it publishes stop), so a worker ignores it.
            let _ = ctrlc::set_handler(|| {});
            rfsr_common::worker::run_process(&args)?;
            Ok(())
        }
        Command::Bench(a) => bench(a),
        Command::Train(a) => train(a),
        Command::Export(a) => export(a),
        Command::Compare(a) => compare(a),
        Command::Eval(a) => eval(a),
        Command::Sweep(a) => sweep(a),
    }
}

/// `learner bench`: the learner alone, or end to end with `--end-to-end`.
fn bench(a: BenchArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        a.seconds > 0.0,
        "unable to bench since --seconds must be > 0"
    );
    anyhow::ensure!(
        (1..=4096).contains(&a.minibatch),
        "unable to bench since --minibatch must be in 1..=4096"
    );
    anyhow::ensure!(
        (1..=2).contains(&a.threads),
        "unable to bench since --threads must be 1 or 2"
    );
    if let Some(steps) = a.end_to_end {
        return bench_end_to_end(&a, steps);
    }
    if a.validation {
        let (us, bytes) = learner::bench::validation(a.seconds)?;
        eprintln!(
            "bench: validating one rollout (paper config, 512 steps x 4 environments, {:.2} MB) takes {us:.1} µs",
            bytes as f64 / 1e6
        );
        println!(
            "{}",
            serde_json::json!({ "validation_us_per_rollout": us, "rollout_bytes": bytes })
        );
        return Ok(());
    }
    let (samples, inference) = learner::bench::run(&learner::bench::BenchOptions {
        seconds: a.seconds,
        minibatch: a.minibatch,
        fused_adam: !a.burn_adam,
        fused_update: !a.burn_update,
        threads: a.threads,
    });
    eprintln!(
        "bench: {samples:.0} PPO samples/s ({} forward + backward{}, {} Adam, minibatch {}, both networks); \
         actor inference {inference:.1} µs per batch of 8",
        if a.burn_update { "burn's" } else { "fused" },
        if a.burn_update { String::new() } else { format!(" on {} thread(s)", a.threads) },
        if a.burn_adam { "burn's" } else { "fused" },
        a.minibatch
    );
    println!(
        "{}",
        serde_json::json!({ "learner_samples_per_s": samples, "inference_us_per_batch": inference })
    );
    Ok(())
}

/// `learner bench --end-to-end STEPS`: trains `--config` with its worker
/// processes, every epoch run (the KL stop off, so runs compare), in a
/// temporary run folder.
fn bench_end_to_end(a: &BenchArgs, steps: u64) -> anyhow::Result<()> {
    let mut cfg = RunConfig::from_file(&a.config)?;
    cfg.ppo.target_kl = f64::MAX;
    cfg.ppo.fused_adam = !a.burn_adam;
    cfg.ppo.fused_update = !a.burn_update;
    cfg.ppo.learner_threads = a.threads;
    // Worker processes keep their snapshots in a run folder: a temporary one,
    // removed after.
    let dir = std::env::temp_dir().join(format!("rfsr-bench-{}", std::process::id()));
    let opts = TrainOptions {
        total_steps: steps,
        run_dir: Some(dir.clone()),
        progress: true,
        launch: process_launch(a.workers.unwrap_or(cfg.ppo.workers), None)?,
        resume: false,
        init: None,
        remote: None,
    };
    learner::runner::stop_on_signal()?;
    let out = learner::runner::train(&cfg, &opts).context("the end-to-end bench failed");
    let _ = std::fs::remove_dir_all(&dir);
    let out = out?;
    let s = out.summary();
    eprintln!(
        "bench end to end ({}, {} env steps, every epoch): {:.0} env steps/s, {:.0} PPO samples trained/s",
        a.config.display(),
        out.session_steps,
        s["env_steps_per_s"].as_f64().unwrap_or(f64::NAN),
        s["samples_trained_per_s"].as_f64().unwrap_or(f64::NAN),
    );
    eprintln!("{}", out.pipeline_line());
    println!("{s}");
    Ok(())
}

/// `learner export`: the policy without its training state, as rfsr's JSON
/// or as an ONNX graph.
fn export(a: ExportArgs) -> anyhow::Result<()> {
    let c = learner::checkpoint::Checkpoint::load(&a.checkpoint)?.policy_only();
    match a.format {
        ExportFormat::Json => c.save(&a.out)?,
        ExportFormat::Onnx => {
            // The run folder's config.toml where no --config is named.
            let config_path = match &a.config {
                Some(p) => p.clone(),
                None => {
                    let beside = a.checkpoint.with_file_name("config.toml");
                    anyhow::ensure!(
                        beside.is_file(),
                        "unable to export {} as ONNX: no config.toml beside it; pass the \
                         config the policy was trained with as --config (a shipped \
                         policy's is configs/<name>.toml)",
                        a.checkpoint.display()
                    );
                    beside
                }
            };
            let config = RunConfig::from_file(&config_path)?;
            rfsr_common::onnx::write_policy(
                &c,
                &config,
                &config_path.display().to_string(),
                &a.out,
            )?;
        }
    }
    eprintln!(
        "wrote {} ({} updates, {} env steps)",
        a.out.display(),
        c.updates,
        c.env_steps
    );
    Ok(())
}

/// `learner compare`: figures and a milestone table of several runs.
fn compare(a: CompareArgs) -> anyhow::Result<()> {
    let specs: Vec<_> = a
        .runs
        .iter()
        .map(|r| learner::compare::RunSpec::parse(r))
        .collect();
    let rows = learner::compare::compare(&specs, &a.out)?;
    print!("{}", learner::compare::markdown(&rows));
    eprintln!(
        "figures: {}/compare_{{mean_length,mean_return,success_rate}}.png",
        a.out.display()
    );
    Ok(())
}

/// `learner eval`: a policy or the baseline on the config's starts.
fn eval(a: EvalArgs) -> anyhow::Result<()> {
    let mut cfg = learner::eval::starts(
        with_sets(RunConfig::from_file(&a.config)?, &a.set)?,
        a.randomize,
    );
    if let Some(k) = a.stage {
        let stages = cfg.task.stages();
        anyhow::ensure!(
            k < stages,
            "unable to evaluate at --stage {k}: the stages of {} are 0..={} \
             (task.success_stages, then its own thresholds)",
            a.config.display(),
            stages - 1
        );
        cfg.task = cfg.task.at_stage(k);
    }
    let mut who =
        learner::eval::Controller::named(a.checkpoint.as_deref(), a.controller.as_deref())?;
    if a.stochastic {
        who = who.sampled()?;
    }
    let summary = learner::eval::evaluate(&cfg, &who, a.episodes, a.seed, a.out.as_deref())?;
    println!("{}", serde_json::to_string(&summary)?);
    Ok(())
}

/// `config` with each `--set KEY=VALUE` applied in turn.
fn with_sets(mut config: RunConfig, sets: &[String]) -> anyhow::Result<RunConfig> {
    for s in sets {
        let (key, value) = s
            .split_once('=')
            .with_context(|| format!("--set {s}: expected KEY=VALUE"))?;
        config
            .set(key.trim(), value.trim())
            .with_context(|| format!("unable to apply --set {s}"))?;
    }
    Ok(config)
}

/// `learner sweep`: the controllers on the same starts at every value.
fn sweep(a: SweepArgs) -> anyhow::Result<()> {
    let cfg = learner::eval::starts(with_sets(RunConfig::from_file(&a.config)?, &a.set)?, true);
    let mut controllers = Vec::new();
    if let Some(path) = &a.checkpoint {
        controllers.push((
            "policy".to_string(),
            learner::eval::Controller::from_checkpoint(path)?,
        ));
    }
    if a.baseline || a.checkpoint.is_none() {
        controllers.push(("baseline".to_string(), learner::eval::Controller::Baseline));
    }
    let keys: Vec<String> = a.key.split(',').map(|k| k.trim().to_string()).collect();
    let values: Vec<String> = a.values.split(',').map(|v| v.trim().to_string()).collect();
    let label = a.label.clone().unwrap_or_else(|| keys.join(" + "));
    let rows = learner::sweep::sweep(
        &cfg,
        &controllers,
        &keys,
        &values,
        a.episodes,
        a.seed,
        &a.out,
        &label,
    )?;
    print!(
        "{}",
        std::fs::read_to_string(a.out.join("sweep.md")).unwrap_or_default()
    );
    eprintln!(
        "{} points: {}/sweep.{{csv,md,png}}",
        rows.len(),
        a.out.display()
    );
    Ok(())
}

/// `learner sweep`'s arguments.
#[derive(clap::Args)]
struct SweepArgs {
    /// Run config.
    #[arg(long)]
    config: PathBuf,
    /// A policy to sweep (checkpoint or shipped policy file).
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// Also sweep the model-based baseline (always, without --checkpoint).
    #[arg(long)]
    baseline: bool,
    /// The dotted key(s) to step, comma-separated: every one takes each value
    /// (e.g. robot.base_mass,robot.link_mass).
    #[arg(long)]
    key: String,
    /// The values, comma-separated, as TOML (e.g. 0,0.5,1,2,3,5).
    #[arg(long)]
    values: String,
    /// Fixed overrides applied first, KEY=VALUE (repeatable), e.g.
    /// --set target.draw=max.
    #[arg(long)]
    set: Vec<String>,
    /// Episodes per point (the same starts at every point).
    #[arg(long, default_value_t = 1000)]
    episodes: usize,
    /// Seed of the first episode (episode k uses seed + k).
    #[arg(long, default_value_t = 5_000_000)]
    seed: u64,
    /// Folder for sweep.csv, sweep.md and sweep.png.
    #[arg(long)]
    out: PathBuf,
    /// The x axis label (default: the keys).
    #[arg(long)]
    label: Option<String>,
}

/// `learner bench`'s arguments.
#[derive(clap::Args)]
struct BenchArgs {
    /// Wall-clock budget [s].
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
    /// Minibatch size [samples] (SB3's default 64; configs/robust.toml uses 512).
    #[arg(long, default_value_t = 64)]
    minibatch: usize,
    /// burn's own Adam instead of the fused one (`ppo.fused_adam = false`).
    #[arg(long)]
    burn_adam: bool,
    /// burn's autodiff instead of the fused forward and backward
    /// (`ppo.fused_update = false`).
    #[arg(long)]
    burn_update: bool,
    /// Threads of the fused update (`ppo.learner_threads`: 1 or 2).
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// Instead: the time the learner takes to validate one arriving rollout
    /// of the paper config (every field, the observations against their
    /// bounds).
    #[arg(long, conflicts_with = "end_to_end")]
    validation: bool,
    /// End to end instead: train --config for this many env steps with
    /// its workers (processes, as `learner train`), every epoch run (the
    /// KL stop off, so runs compare), a temporary run folder; prints env steps/s,
    /// samples trained/s and the time split.
    #[arg(long, value_name = "STEPS")]
    end_to_end: Option<u64>,
    /// The config of --end-to-end.
    #[arg(long, default_value = "configs/paper.toml")]
    config: PathBuf,
    /// Sim worker processes of --end-to-end (default: the config's ppo.workers).
    #[arg(long)]
    workers: Option<usize>,
}

/// `learner eval`'s arguments.
#[derive(clap::Args)]
struct EvalArgs {
    /// Checkpoint written by `learner train`.
    #[arg(
        long,
        conflicts_with = "controller",
        required_unless_present = "controller"
    )]
    checkpoint: Option<PathBuf>,
    /// `baseline`: the model-based controller instead of a policy.
    #[arg(long)]
    controller: Option<String>,
    /// Run config (default configs/paper.toml).
    #[arg(long, default_value = "configs/paper.toml")]
    config: PathBuf,
    /// Episodes.
    #[arg(long, default_value_t = 1)]
    episodes: usize,
    /// Seed of the first episode (episode k uses seed + k).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Randomized starts: the config's [reset] ranges, or arm joints ±0.2 rad and
    /// base attitude up to 0.1 rad if it has none.
    #[arg(long)]
    randomize: bool,
    /// Folder for the per-episode CSV trajectories.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Succeed at this stage of the config's tolerance curriculum
    /// (`task.success_stages`; 0 the loosest, the last the config's own
    /// thresholds, the default): what the evaluation during training ran
    /// at when it logged `eval/stage` = this.
    #[arg(long)]
    stage: Option<usize>,
    /// Sample the policy's actions from its Gaussian, as in training
    /// (SB3's `deterministic=False`; reproducible for a seed), instead of
    /// taking its mean.
    #[arg(long, conflicts_with = "controller")]
    stochastic: bool,
    /// Overrides of the config, KEY=VALUE (repeatable), e.g. the policy
    /// without its safety layer: --set action.base_shield=inf.
    #[arg(long)]
    set: Vec<String>,
}

/// `learner compare`'s arguments.
#[derive(clap::Args)]
struct CompareArgs {
    /// Run folders, as DIR (grouped by the run's reward kind) or LABEL=DIR.
    #[arg(required = true)]
    runs: Vec<String>,
    /// Folder for the figures.
    #[arg(long)]
    out: PathBuf,
}

/// `learner export`'s arguments.
#[derive(clap::Args)]
struct ExportArgs {
    /// Checkpoint written by `learner train` (or a shipped policy).
    #[arg(long)]
    checkpoint: PathBuf,
    /// The policy file to write.
    #[arg(long)]
    out: PathBuf,
    /// What to write: rfsr's policy file (JSON, what `learner eval` and
    /// Python load) or an ONNX graph of the deterministic policy
    /// (docs/DEPLOY.md).
    #[arg(long, value_enum, default_value = "json")]
    format: ExportFormat,
    /// With --format onnx: the config the policy was trained with (its
    /// observation layout goes into the model's metadata). Default: the
    /// config.toml beside the checkpoint.
    #[arg(long)]
    config: Option<PathBuf>,
}

/// `learner export --format`.
#[derive(Clone, Copy, clap::ValueEnum)]
enum ExportFormat {
    /// rfsr's policy file.
    Json,
    /// ONNX (opset 17, float32).
    Onnx,
}

/// `learner train`'s arguments.
#[derive(clap::Args)]
struct TrainArgs {
    /// Run config (TOML), e.g. configs/paper.toml.
    #[arg(long)]
    config: PathBuf,
    /// Environment steps to train for (default: the config's ppo.total_steps).
    #[arg(long)]
    steps: Option<u64>,
    /// Run folder for the config used and the metrics (default runs/<time>).
    #[arg(long)]
    run_dir: Option<PathBuf>,
    /// Seed (default: the config's ppo.seed).
    #[arg(long)]
    seed: Option<u64>,
    /// Override one config key, e.g. --set ppo.lr=1e-4 (repeatable, applied
    /// in order after the file; the run folder's config.toml records the
    /// result).
    #[arg(long, value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// Sim worker processes (default: the config's ppo.workers).
    #[arg(long, conflicts_with = "single_process")]
    workers: Option<usize>,
    /// Single-process mode: the sim workers run as threads of this process
    /// (one, or --threads N) over iceoryx2's local service.
    #[arg(long)]
    single_process: bool,
    /// Worker threads in single-process mode.
    #[arg(long, default_value_t = 1, requires = "single_process")]
    threads: usize,
    /// Continue the run in --run-dir from its checkpoint, exactly.
    #[arg(long, requires = "run_dir")]
    resume: bool,
    /// Start from this checkpoint's networks, normalizer and Adam state
    /// (fine-tuning, e.g. the precision config from a trained policy); a new
    /// run otherwise.
    #[arg(long, conflicts_with = "resume")]
    init: Option<PathBuf>,
    /// The sim-worker executable (default: the one next to this executable,
    /// else this executable in worker mode).
    #[arg(long)]
    worker_bin: Option<PathBuf>,
    /// Also take workers from other machines at this zenoh endpoint (e.g.
    /// `tcp/0.0.0.0:7447`; they run `sim-worker join --connect tcp/<host>:7447`).
    #[arg(long, requires = "remote_workers", value_name = "ENDPOINT")]
    listen: Option<String>,
    /// How many workers join from other machines (with --listen); the run's
    /// ppo.envs are split over the local and the remote workers.
    #[arg(long, requires = "listen", value_name = "M")]
    remote_workers: Option<usize>,
    /// A zenoh config file (JSON5) to start the link's session from, e.g. with
    /// TLS certificates or a password dictionary (docs/REMOTE.md, "Security").
    #[arg(long, requires = "listen", value_name = "PATH")]
    zenoh_config: Option<PathBuf>,
    /// Listen on an address other hosts reach without authentication
    /// (without it, --listen on anything but a loopback address needs, in
    /// --zenoh-config, mutual TLS on a tls/ or quic/ endpoint or a password
    /// dictionary).
    #[arg(long, requires = "listen")]
    insecure: bool,
    /// Give up when the remote workers have not all joined within this many
    /// seconds, at the start or after one was lost (default: wait until they
    /// do, or Ctrl-C).
    #[arg(long, requires = "listen", value_name = "SECONDS")]
    join_timeout: Option<f64>,
}

/// The `sim-worker` next to this executable; without one, this executable in
/// worker mode (`learner worker`, the same library code).
fn default_worker_bin() -> anyhow::Result<(PathBuf, Vec<String>)> {
    let me = std::env::current_exe().context("unable to locate the learner executable")?;
    let sim = me.with_file_name(format!("sim-worker{}", std::env::consts::EXE_SUFFIX));
    Ok(if sim.is_file() {
        (sim, Vec::new())
    } else {
        (me, vec!["worker".to_string()])
    })
}

/// `workers` sim worker processes of `worker_bin` (default: the one next to
/// this executable).
fn process_launch(workers: usize, worker_bin: Option<PathBuf>) -> anyhow::Result<Launch> {
    anyhow::ensure!(workers >= 1, "--workers must be >= 1");
    let (bin, prefix) = match worker_bin {
        Some(b) => (b, Vec::new()),
        None => default_worker_bin()?,
    };
    anyhow::ensure!(
        bin.is_file(),
        "no sim-worker executable at {} (build it with `cargo build --release -p sim-worker`, or use --single-process)",
        bin.display()
    );
    Ok(Launch::Processes {
        workers,
        bin,
        prefix,
    })
}

fn train(a: TrainArgs) -> anyhow::Result<()> {
    // First: a stop asked for at any moment from here on is a clean stop.
    learner::runner::stop_on_signal()?;
    let mut cfg = with_sets(RunConfig::from_file(&a.config)?, &a.set)?;
    if let Some(s) = a.seed {
        cfg.ppo.seed = s;
    }
    let launch = if a.single_process {
        anyhow::ensure!(a.threads >= 1, "--threads must be >= 1");
        Launch::Threads(a.threads)
    } else {
        process_launch(a.workers.unwrap_or(cfg.ppo.workers), a.worker_bin)?
    };
    let opts = TrainOptions {
        total_steps: a.steps.unwrap_or(cfg.ppo.total_steps),
        run_dir: Some(a.run_dir.unwrap_or_else(learner::runner::default_run_dir)),
        progress: true,
        launch,
        resume: a.resume,
        init: a.init,
        remote: match (a.listen, a.remote_workers) {
            (Some(listen), Some(workers)) => {
                anyhow::ensure!(workers >= 1, "--remote-workers must be >= 1");
                let join_timeout = a
                    .join_timeout
                    .map(|s| {
                        anyhow::ensure!(
                            s.is_finite() && s > 0.0,
                            "--join-timeout must be > 0 s, got {s}"
                        );
                        Ok(std::time::Duration::from_secs_f64(s))
                    })
                    .transpose()?;
                Some(learner::runner::RemoteWorkers {
                    listen,
                    workers,
                    zenoh_config: a.zenoh_config,
                    insecure: a.insecure,
                    join_timeout,
                })
            }
            _ => None,
        },
    };
    let out = learner::runner::train(&cfg, &opts).context("training failed")?;
    eprintln!("{}", out.pipeline_line());
    println!("{}", out.summary());
    Ok(())
}

fn main() -> std::process::ExitCode {
    match run(Cli::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", format!("{e:#}").replace('\n', " "));
            std::process::ExitCode::FAILURE
        }
    }
}
