//! `learner compare`: training runs side by side (the paper's §5.2 reward
//! comparison). Reads each run folder's `metrics.jsonl` and `config.toml`, groups
//! the runs by label (given, or the reward kind of the run's config), and writes
//! one figure each of mean episode length, mean episode return and success rate
//! against environment steps: a line per run, coloured by group. Returns a row
//! per run with the milestones a user asks for: env steps and wall-clock to the
//! first success and to a stable > 90 % success rate.

use crate::metrics::{read_history, UpdateRecord};
use anyhow::Context;
use rfsr_common::config::RunConfig;
use std::path::{Path, PathBuf};

/// One run to compare: its folder and, optionally, a label (its group).
#[derive(Clone, Debug)]
pub struct RunSpec {
    /// Group name; None: the reward kind of the run's config.
    pub label: Option<String>,
    /// Run folder written by `learner train`.
    pub dir: PathBuf,
}

impl RunSpec {
    /// Parses `LABEL=DIR` or `DIR`.
    pub fn parse(arg: &str) -> RunSpec {
        match arg.split_once('=') {
            Some((label, dir)) => RunSpec {
                label: Some(label.to_string()),
                dir: PathBuf::from(dir),
            },
            None => RunSpec {
                label: None,
                dir: PathBuf::from(arg),
            },
        }
    }
}

/// Milestones of one run.
#[derive(Clone, Debug, serde::Serialize)]
pub struct RunRow {
    /// Group label.
    pub label: String,
    /// Run folder.
    pub dir: PathBuf,
    /// The run's seed (from its config).
    pub seed: u64,
    /// Env steps and wall-clock [s] at the first update whose 100-episode window
    /// holds a success (None: never).
    pub first_success: Option<(u64, f64)>,
    /// Env steps and wall-clock [s] from which the window's success rate stays
    /// above 0.9 to the end of the run (None: it does not end above 0.9).
    pub stable_90: Option<(u64, f64)>,
    /// Env steps trained.
    pub env_steps: u64,
    /// Last window's success rate, mean length [steps] and mean return.
    pub final_success: f64,
    /// See `final_success`.
    pub final_length: f64,
    /// See `final_success`.
    pub final_return: f64,
}

/// One comparison figure: its file, title, y-axis label and the value it
/// plots per update.
type Figure = (
    &'static str,
    &'static str,
    &'static str,
    fn(&UpdateRecord) -> f64,
);

/// The milestones of `history`.
pub fn milestones(label: &str, dir: &Path, seed: u64, history: &[UpdateRecord]) -> RunRow {
    let at = |r: &UpdateRecord| (r.env_steps, r.wall_s);
    let first_success = history.iter().find(|r| r.success_rate > 0.0).map(at);
    let tail_start = history
        .iter()
        .rposition(|r| r.success_rate.is_nan() || r.success_rate <= 0.9)
        .map_or(0, |k| k + 1);
    let stable_90 = history.get(tail_start).map(at);
    let last = history.last();
    RunRow {
        label: label.to_string(),
        dir: dir.to_path_buf(),
        seed,
        first_success,
        stable_90,
        env_steps: last.map_or(0, |r| r.env_steps),
        final_success: last.map_or(f64::NAN, |r| r.success_rate),
        final_length: last.map_or(f64::NAN, |r| r.mean_length),
        final_return: last.map_or(f64::NAN, |r| r.mean_return),
    }
}

/// Writes `compare_mean_length.png`, `compare_mean_return.png` and
/// `compare_success_rate.png` into `out` and returns a row per run.
pub fn compare(runs: &[RunSpec], out: &Path) -> anyhow::Result<Vec<RunRow>> {
    anyhow::ensure!(!runs.is_empty(), "nothing to compare: give run folders");
    std::fs::create_dir_all(out).with_context(|| format!("unable to create {}", out.display()))?;
    let mut rows = Vec::new();
    let mut histories = Vec::new();
    for run in runs {
        let cfg = RunConfig::from_file(run.dir.join("config.toml"))
            .with_context(|| format!("{}: not a run folder", run.dir.display()))?;
        let history = read_history(&run.dir, usize::MAX)?;
        anyhow::ensure!(!history.is_empty(), "{}: no metrics yet", run.dir.display());
        let label = run
            .label
            .clone()
            .unwrap_or_else(|| format!("{:?}", cfg.reward.kind).to_lowercase());
        rows.push(milestones(&label, &run.dir, cfg.ppo.seed, &history));
        histories.push(history);
    }
    let mut groups: Vec<&str> = Vec::new();
    for r in &rows {
        if !groups.contains(&r.label.as_str()) {
            groups.push(&r.label);
        }
    }
    let colour = |label: &str| groups.iter().position(|g| *g == label).unwrap_or(0);
    let figures: [Figure; 3] = [
        (
            "compare_mean_length.png",
            "Mean episode length (last 100)",
            "steps",
            |r| r.mean_length,
        ),
        (
            "compare_mean_return.png",
            "Mean episode return (last 100)",
            "return",
            |r| r.mean_return,
        ),
        (
            "compare_success_rate.png",
            "Success rate (last 100)",
            "success",
            |r| r.success_rate,
        ),
    ];
    for (file, title, y, f) in figures {
        let series: Vec<crate::plot::Series> = rows
            .iter()
            .zip(&histories)
            .map(|(row, h)| crate::plot::Series {
                name: format!("{} seed {}", row.label, row.seed),
                colour: colour(&row.label),
                points: h.iter().map(|r| (r.env_steps as f64, f(r))).collect(),
            })
            .collect();
        crate::plot::grouped_line_plot(&out.join(file), title, "env steps", y, &series)?;
    }
    Ok(rows)
}

/// The rows as a Markdown table.
pub fn markdown(rows: &[RunRow]) -> String {
    let cell =
        |m: Option<(u64, f64)>| m.map_or("never".to_string(), |(s, w)| format!("{s} ({w:.0} s)"));
    let mut s = String::from(
        "| run | seed | first success: env steps (wall) | stable > 90 %: env steps (wall) | env steps | final success | final mean length | final mean return |\n|---|---|---|---|---|---|---|---|\n",
    );
    for r in rows {
        s += &format!(
            "| {} | {} | {} | {} | {} | {:.2} | {:.0} | {:.1} |\n",
            r.label,
            r.seed,
            cell(r.first_success),
            cell(r.stable_90),
            r.env_steps,
            r.final_success,
            r.final_length,
            r.final_return
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(update: usize, success: f64) -> UpdateRecord {
        let json = serde_json::json!({
            "update": update, "env_steps": update as u64 * 100, "episodes": 1,
            "mean_return": -1.0, "mean_length": 10.0,
            "success_rate": if success.is_nan() { serde_json::Value::Null } else { success.into() },
            "losses/policy_loss": 0.0, "losses/value_loss": 0.0, "losses/entropy": 0.0,
            "losses/approx_kl": 0.0, "losses/clipfrac": 0.0, "epochs": 1, "skipped": 0,
            "explained_variance": 0.0, "policy_lag": 0, "rollouts_dropped": 0,
            "steps_per_s": 1.0, "wall_s": update as f64 * 2.0,
        });
        serde_json::from_value(json).expect("a record")
    }

    /// One record per success rate, updates 1, 2, ...
    fn history(rates: &[f64]) -> Vec<UpdateRecord> {
        rates
            .iter()
            .enumerate()
            .map(|(k, &s)| record(k + 1, s))
            .collect()
    }

    #[test]
    fn milestones_find_first_success_and_the_stable_tail() {
        let h = history(&[f64::NAN, 0.0, 0.2, 0.95, 0.5, 0.91, 0.97, 1.0]);
        let m = milestones("x", Path::new("."), 0, &h);
        assert_eq!(m.first_success, Some((300, 6.0)));
        // 0.95 at update 4 is not stable (0.5 follows); from update 6 on it is.
        assert_eq!(m.stable_90, Some((600, 12.0)));
        assert_eq!(m.final_success, 1.0);
        let failing = history(&[0.0, 0.95, 0.3]);
        let m = milestones("x", Path::new("."), 0, &failing);
        assert_eq!(m.first_success, Some((200, 4.0)));
        assert_eq!(m.stable_90, None);
    }
}
