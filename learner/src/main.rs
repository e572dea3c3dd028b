//! `learner`: PPO training, evaluation and worker supervision for rfsr.
//!
//! The command line is the SPEC §7 contract; the PPO learner itself arrives with
//! the PPO issue. Until then `learner train` says where the project stands and
//! which commands already work, so the README's main command runs on a fresh clone.

use clap::{Parser, Subcommand};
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
    /// Train a policy (PPO) on a run config.
    Train {
        /// Run config (TOML), e.g. configs/paper.toml.
        #[arg(long)]
        config: PathBuf,
    },
}

fn main() -> std::process::ExitCode {
    let Cli {
        command: Command::Train { config },
    } = Cli::parse();
    if !config.is_file() {
        eprintln!(
            "error: unable to train since the config file {} does not exist",
            config.display()
        );
        return std::process::ExitCode::FAILURE;
    }
    eprintln!(
        "learner: the simulator is ready (try `cargo run --release -p sim-worker -- bench`); \
         the environment, PPO training on {} and the shared-memory pipeline are the next \
         issues of the roadmap (README.md, 'Status').",
        config.display()
    );
    std::process::ExitCode::SUCCESS
}
