//! `sim-worker replay`: steps one environment through a file of actions and prints
//! every step's outcome as a JSON line (docs/DESIGN.md §7), for comparing rfsr with other
//! simulators and for debugging policies action by action.

use anyhow::{bail, Context};
use rfsr_common::config::RunConfig;
use rfsr_common::env::Env;
use serde::Deserialize;
use std::io::{BufRead, Write};
use std::path::Path;

/// One line of the actions file.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ActionLine {
    action: Vec<f64>,
}

/// Replays `actions` (JSON lines `{"action":[9]}`) from the start of an episode of
/// `config` (seeded with `seed`), writing one JSON line per step to `output` until
/// the episode ends or the actions run out. A bad line stops with an error naming it.
pub fn run(config: &Path, actions: &Path, seed: u64, mut output: impl Write) -> anyhow::Result<()> {
    let config = RunConfig::from_file(config)?;
    let mut env = Env::new(&config, seed, 0).context("unable to build the environment")?;
    let file = std::fs::File::open(actions)
        .with_context(|| format!("unable to read the actions file {}", actions.display()))?;
    let mut obs = vec![0.0f32; env.obs_dim()];
    for (n, line) in std::io::BufReader::new(file).lines().enumerate() {
        let n = n + 1;
        let line =
            line.with_context(|| format!("unable to read {} line {n}", actions.display()))?;
        if line.trim().is_empty() {
            continue;
        }
        let at = || format!("{} line {n}", actions.display());
        let parsed: ActionLine =
            serde_json::from_str(&line).with_context(|| format!("{}: invalid JSON", at()))?;
        if parsed.action.len() != env.action_dim() {
            bail!(
                "{}: \"action\" has {} entries, expected {} (the robot's wheels and arm joints)",
                at(),
                parsed.action.len(),
                env.action_dim()
            );
        }
        let action: Vec<f32> = parsed.action.iter().map(|&x| x as f32).collect();
        let info = env.step(&action).with_context(at)?;
        env.observe(&mut obs);
        let s = env.state();
        let out = serde_json::json!({
            "obs": obs,
            "reward": info.reward,
            "terminated": info.terminated,
            "success": info.success,
            "truncated": info.truncated,
            "e_p": info.errors.position,
            "e_ee": info.errors.orientation,
            "e_b": info.errors.base,
            "tau": env.torques(),
            "q": s.q.as_slice(),
            "v": s.v.as_slice(),
        });
        writeln!(output, "{out}").context("unable to write to stdout")?;
        if info.terminated || info.truncated {
            break;
        }
    }
    Ok(())
}
