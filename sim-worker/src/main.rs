//! `sim-worker`: parses the command line and calls into [`sim_worker`] (the
//! library half of this crate). See docs/DESIGN.md §7 for the contract.

use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;

/// rfsr simulation worker: rollout production for the learner (worker mode,
/// normally started by `learner train`), dynamics oracle, replay, benchmarks.
#[derive(Parser)]
#[command(version, about, args_conflicts_with_subcommands = true)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    /// Worker mode (started by `learner train`).
    #[command(flatten)]
    worker: Option<rfsr_common::worker::WorkerArgs>,
}

#[derive(Subcommand)]
enum Command {
    /// Join a run on another machine (`learner train --listen ENDPOINT
    /// --remote-workers M` there): config, robot and weights come over
    /// iceoryx2's zenoh link; exits 0 when the run ends.
    Join {
        /// The learner's zenoh endpoint, e.g. tcp/10.0.0.5:7447.
        #[arg(long, value_name = "ENDPOINT")]
        connect: String,
        /// Give up if no learner answers within this many seconds.
        #[arg(long, default_value_t = 300.0)]
        timeout: f64,
        /// Only join this run id (printed by the learner); any run otherwise.
        #[arg(long)]
        run: Option<String>,
        /// A zenoh config file (JSON5) to start from, e.g. with TLS certificates
        /// or the run's user and password (docs/REMOTE.md, "Security").
        #[arg(long, value_name = "PATH")]
        zenoh_config: Option<PathBuf>,
    },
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
    /// Publish -> receive time of one rollout (512 steps x 1, 8, 64 envs) between
    /// two processes over iceoryx2; last line is JSON.
    BenchIpc {
        /// Wall-clock budget per size [s].
        #[arg(long, default_value_t = 2.0)]
        seconds: f64,
        /// Across iceoryx2's zenoh link at this endpoint (e.g.
        /// tcp/127.0.0.1:7448), the publisher in a domain of its own, instead
        /// of shared memory; also times the weights message.
        #[arg(long, value_name = "ENDPOINT")]
        link: Option<String>,
    },
    /// The publishing half of bench-ipc (started by it).
    #[command(hide = true)]
    BenchIpcPublisher {
        /// Run id of the bench.
        run: String,
        /// Environments per rollout.
        envs: usize,
        /// Over the link: the bench's endpoint.
        #[arg(long)]
        connect: Option<String>,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        None => match &cli.worker {
            Some(args) => {
                // Ctrl-C reaches the whole process group; the learner decides
                // when the workers stop (it publishes stop), so ignore it.
                let _ = ctrlc::set_handler(|| {});
                rfsr_common::worker::run_process(args)
                    .map(|_| ())
                    .map_err(anyhow::Error::new)
            }
            None => Err(anyhow::anyhow!(
                "nothing to do: give a subcommand (see --help) or --run ID --worker K"
            )),
        },
        Some(Command::Join {
            connect,
            timeout,
            run,
            zenoh_config,
        }) => sim_worker::join::run(connect, timeout, run, zenoh_config),
        Some(Command::BenchIpc { seconds, link }) => {
            sim_worker::bench_ipc::run(seconds, link.as_deref())
        }
        Some(Command::BenchIpcPublisher { run, envs, connect }) => {
            sim_worker::bench_ipc::publisher(&run, envs, connect.as_deref())
        }
        Some(Command::Dynamics { urdf, mass_matrix }) => sim_worker::dynamics::run(
            urdf.as_deref(),
            mass_matrix,
            std::io::stdin().lock(),
            std::io::stdout().lock(),
        ),
        Some(Command::Replay {
            config,
            actions,
            seed,
        }) => sim_worker::replay::run(&config, &actions, seed, std::io::stdout().lock()),
        Some(Command::Bench { seconds, urdf }) => sim_worker::bench::run(urdf.as_deref(), seconds),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", format!("{e:#}").replace('\n', " "));
            ExitCode::FAILURE
        }
    }
}
