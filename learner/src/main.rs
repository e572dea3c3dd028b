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
}

fn run(cli: Cli) -> anyhow::Result<()> {
    let Command::Train {
        config,
        steps,
        run_dir,
        seed,
        single_process: _,
    } = cli.command;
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
            "run_dir": run_dir.display().to_string(),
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
