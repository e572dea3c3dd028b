//! `sim-worker`: parses the command line and calls into [`sim_worker`] (the
//! library half of this crate). See SPEC §7 for the contract.

use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;

/// rfsr simulation worker: dynamics oracle, replay, benchmarks (rollout
/// production comes with the pipeline).
#[derive(Parser)]
#[command(version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Forward dynamics oracle: JSON lines {"q":[16],"v":[15],"tau":[15]} on stdin,
    /// {"a":[15]} (ABA) per line on stdout.
    Dynamics {
        /// Robot description (default: the repository's assets/rfsr.urdf).
        #[arg(long)]
        urdf: Option<PathBuf>,
        /// Also print the mass matrix "M" (CRBA) for each line.
        #[arg(long)]
        mass_matrix: bool,
    },
    /// Step one environment through a file of actions, one JSON line per step.
    Replay {
        /// Run config (TOML), e.g. configs/paper.toml.
        #[arg(long)]
        config: PathBuf,
        /// JSON lines {"action":[9]}, each entry in [-1, 1].
        #[arg(long)]
        actions: PathBuf,
        /// Seed of the episode's randomized start (if the config randomizes).
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
    /// Time ABA, CRBA, RNEA, the physics step and the environment step on one
    /// thread; last line is JSON.
    Bench {
        /// Wall-clock budget for all measurements [s].
        #[arg(long, default_value_t = 4.0)]
        seconds: f64,
        /// Robot description (default: the repository's assets/rfsr.urdf).
        #[arg(long)]
        urdf: Option<PathBuf>,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Dynamics { urdf, mass_matrix } => sim_worker::dynamics::run(
            urdf.as_deref(),
            mass_matrix,
            std::io::stdin().lock(),
            std::io::stdout().lock(),
        ),
        Command::Replay {
            config,
            actions,
            seed,
        } => sim_worker::replay::run(&config, &actions, seed, std::io::stdout().lock()),
        Command::Bench { seconds, urdf } => sim_worker::bench::run(urdf.as_deref(), seconds),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", format!("{e:#}").replace('\n', " "));
            ExitCode::FAILURE
        }
    }
}
