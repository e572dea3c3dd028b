//! `learner`: parses the command line (SPEC §7) and calls into the library.

use anyhow::Context;
use clap::{Parser, Subcommand};
use rfsr_common::env::EnvConfig;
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
    /// Train a policy (PPO) on a run config, in this process.
    Train {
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
        /// Single-process mode (the only mode until the multi-process pipeline lands).
        #[arg(long)]
        single_process: bool,
    },
    /// Time the learner (PPO samples per second) and batched actor inference.
    Bench {
        /// Wall-clock budget [s].
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
    },
    /// Evaluate a checkpoint (deterministic mean actions) or the baseline controller.
    Eval {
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
    },
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Bench { seconds } => {
            anyhow::ensure!(seconds > 0.0, "unable to bench since --seconds must be > 0");
            let (samples, inference) = learner::bench::run(seconds);
            eprintln!(
                "bench: {samples:.0} PPO samples/s (forward + backward + Adam, minibatch 64, both networks); \
                 actor inference {inference:.1} µs per batch of 8"
            );
            println!(
                "{}",
                serde_json::json!({ "learner_samples_per_s": samples, "inference_us_per_batch": inference })
            );
            Ok(())
        }
        Command::Train {
            config,
            steps,
            run_dir,
            seed,
            single_process: _,
        } => train(config, steps, run_dir, seed),
        Command::Eval {
            checkpoint,
            controller,
            config,
            episodes,
            seed,
            randomize,
            out,
        } => {
            let mut cfg = EnvConfig::from_file(&config)?;
            if randomize && !cfg.randomized() {
                cfg.reset.joint_noise = 0.2;
                cfg.reset.base_attitude_noise = 0.1;
            } else if !randomize {
                cfg.reset.joint_noise = 0.0;
                cfg.reset.base_attitude_noise = 0.0;
                cfg.reset.target_position_noise = 0.0;
                cfg.reset.target_orientation_noise = 0.0;
            }
            let who = match (checkpoint, controller.as_deref()) {
                (Some(path), _) => learner::eval::Controller::from_checkpoint(&path)?,
                (None, Some("baseline")) => learner::eval::Controller::Baseline,
                (None, other) => {
                    anyhow::bail!("unknown --controller {other:?} (expected \"baseline\")")
                }
            };
            let summary = learner::eval::evaluate(&cfg, &who, episodes, seed, out.as_deref())?;
            println!("{}", serde_json::to_string(&summary)?);
            Ok(())
        }
    }
}

fn train(
    config: PathBuf,
    steps: Option<u64>,
    run_dir: Option<PathBuf>,
    seed: Option<u64>,
) -> anyhow::Result<()> {
    let mut cfg = EnvConfig::from_file(&config)?;
    if let Some(s) = seed {
        cfg.ppo.seed = s;
    }
    let run_dir = run_dir.unwrap_or_else(|| {
        let stamp = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs());
        PathBuf::from(format!("runs/{stamp}"))
    });
    let total = steps.unwrap_or(cfg.ppo.total_steps);
    learner::train::stop_on_signal()?;
    let out =
        learner::train::train(&cfg, total, Some(&run_dir), true).context("training failed")?;
    let last = out
        .history
        .iter()
        .rev()
        .find(|r| r.success_rate.is_finite());
    println!(
        "{}",
        serde_json::json!({
            "env_steps": out.env_steps,
            "updates": out.updates,
            "wall_s": out.wall_s,
            "env_steps_per_s": out.env_steps as f64 / out.wall_s,
            "episodes": out.episodes,
            "success_rate": last.map_or(0.0, |r| r.success_rate),
            "checkpoint": out.checkpoint.as_ref().map(|p| p.display().to_string()),
        })
    );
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
