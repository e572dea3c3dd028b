//! What a run records: one [`UpdateRecord`] per update, written to
//! `metrics.jsonl` and `metrics.csv` from the same serde type (the CSV's columns
//! are the JSON keys, in declaration order), the window of the last 100
//! finished episodes the means run over ([`EpisodeWindow`]), and the progress
//! line. Read back by `--resume`, `learner compare` and the plots.

use crate::ppo::UpdateStats;
use anyhow::Context;
use rfsr_common::fsio::Sink;
use rfsr_common::rollout::Episode;
use std::collections::VecDeque;
use std::io::Write;
use std::path::Path;

/// Episodes the reported means run over (stable-baselines3 also uses 100).
pub const WINDOW: usize = 100;

/// One line of the metrics files.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct UpdateRecord {
    /// Update index (1-based).
    pub update: usize,
    /// Environment steps so far (all environments).
    pub env_steps: u64,
    /// Episodes finished so far.
    pub episodes: u64,
    /// Mean return of the last (up to) 100 finished episodes (NaN, written as
    /// null, before the first).
    #[serde(deserialize_with = "nan_if_null")]
    pub mean_return: f64,
    /// Mean length of those episodes [steps].
    #[serde(deserialize_with = "nan_if_null")]
    pub mean_length: f64,
    /// Fraction of them that ended in success.
    #[serde(deserialize_with = "nan_if_null")]
    pub success_rate: f64,
    /// Fraction of them with a penetration at any step (NaN, written as
    /// null, where `contact.check` is off and in runs from before it was
    /// logged).
    #[serde(default = "nan", deserialize_with = "nan_if_null")]
    pub contact_rate: f64,
    /// Losses and diagnostics of the update.
    #[serde(flatten)]
    pub losses: UpdateStats,
    /// 1 - Var(returns - values) / Var(returns) over the batch.
    #[serde(deserialize_with = "nan_if_null")]
    pub explained_variance: f64,
    /// Largest policy lag [versions] among the update's rollouts.
    pub policy_lag: u64,
    /// Rollouts dropped so far (invalid, stale or duplicate).
    pub rollouts_dropped: u64,
    /// Environment steps per second so far (this session).
    pub steps_per_s: f64,
    /// PPO samples trained per second so far (this session): the learner's
    /// work rate, comparable across runs whatever the KL stop cut.
    #[serde(default)]
    pub samples_per_s: f64,
    /// Wall-clock seconds since the run started, summed over its sessions
    /// (`--resume` continues the count).
    #[serde(default)]
    pub wall_s: f64,
    /// The evaluation after this update (NaN, written as null, without one).
    #[serde(flatten)]
    pub eval: EvalRecord,
}

/// A deterministic evaluation during training (`ppo.eval_every`). A field
/// missing from a metrics line (a run from before it was logged) reads as NaN.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct EvalRecord {
    /// Fraction of the evaluation episodes that reached the goal.
    #[serde(rename = "eval/success_rate", deserialize_with = "nan_if_null")]
    pub success_rate: f64,
    /// Mean steps to the goal of the successful ones (NaN if none).
    #[serde(rename = "eval/mean_steps", deserialize_with = "nan_if_null")]
    pub mean_steps: f64,
    /// Largest base attitude error at any step of any episode [rad].
    #[serde(rename = "eval/max_base_angle", deserialize_with = "nan_if_null")]
    pub max_base_angle: f64,
    /// Fraction that reached the goal with the base attitude error never above
    /// `task.base_bound` at any step (NaN in runs from before it was logged).
    #[serde(rename = "eval/clean_success_rate", deserialize_with = "nan_if_null")]
    pub clean_success_rate: f64,
    /// The tolerance curriculum's stage it ran at (`task.success_stages`; 0
    /// without one; NaN in runs from before it was logged, read as 0).
    #[serde(rename = "eval/stage", deserialize_with = "nan_if_null")]
    pub stage: f64,
    /// Fraction of the evaluation episodes with a penetration at any step
    /// (NaN where `contact.check` is off).
    #[serde(rename = "eval/contact_rate", deserialize_with = "nan_if_null")]
    pub contact_rate: f64,
}

impl Default for EvalRecord {
    /// No evaluation.
    fn default() -> EvalRecord {
        EvalRecord {
            success_rate: f64::NAN,
            mean_steps: f64::NAN,
            max_base_angle: f64::NAN,
            clean_success_rate: f64::NAN,
            stage: f64::NAN,
            contact_rate: f64::NAN,
        }
    }
}

impl EvalRecord {
    /// Whether an evaluation ran.
    pub fn ran(&self) -> bool {
        self.success_rate.is_finite()
    }

    /// The curriculum stage it ran at (0 where not logged).
    pub fn stage(&self) -> usize {
        if self.stage.is_finite() {
            self.stage as usize
        } else {
            0
        }
    }

    /// Whether this evaluation beats `other`: a later curriculum stage (its
    /// thresholds are tighter), then a higher clean success rate (the base
    /// held throughout), then a higher success rate, then fewer steps to the
    /// goal.
    pub fn beats(&self, other: &EvalRecord) -> bool {
        let or = |x: f64, missing: f64| if x.is_finite() { x } else { missing };
        let key = |e: &EvalRecord| {
            (
                e.stage() as f64,
                or(e.clean_success_rate, -1.0),
                e.success_rate,
                -or(e.mean_steps, f64::INFINITY),
            )
        };
        self.ran() && (!other.ran() || key(self) > key(other))
    }
}

/// When a session started: wall clock, env steps and the wall-clock seconds of
/// the run's earlier sessions (`--resume` continues the count).
#[derive(Clone, Copy, Debug)]
pub struct Clock {
    start: std::time::Instant,
    /// Env steps when the session started.
    pub steps: u64,
    /// Wall-clock seconds of the run's earlier sessions.
    pub before_s: f64,
}

impl Clock {
    /// Starts a session at `steps` env steps, after the sessions of `history`.
    pub fn start(steps: u64, history: &[UpdateRecord]) -> Clock {
        Clock {
            start: std::time::Instant::now(),
            steps,
            before_s: history.last().map_or(0.0, |r| r.wall_s),
        }
    }

    /// Seconds since the session started.
    pub fn session_s(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }
}

fn nan() -> f64 {
    f64::NAN
}

/// JSON has no NaN (serde_json writes null): reads null back as NaN.
fn nan_if_null<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(<Option<f64> as serde::Deserialize>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// The last (up to) [`WINDOW`] finished episodes, oldest first.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct EpisodeWindow {
    episodes: VecDeque<Episode>,
}

impl EpisodeWindow {
    /// A window holding `episodes` (the last [`WINDOW`] of them).
    pub fn from_episodes(episodes: impl IntoIterator<Item = Episode>) -> EpisodeWindow {
        let mut w = EpisodeWindow::default();
        episodes.into_iter().for_each(|e| w.push(e));
        w
    }

    /// Adds a finished episode, dropping the oldest beyond [`WINDOW`].
    pub fn push(&mut self, e: Episode) {
        if self.episodes.len() == WINDOW {
            self.episodes.pop_front();
        }
        self.episodes.push_back(e);
    }

    /// The episodes, oldest first.
    pub fn to_vec(&self) -> Vec<Episode> {
        self.episodes.iter().copied().collect()
    }

    /// How many it holds.
    pub fn len(&self) -> usize {
        self.episodes.len()
    }

    /// Whether no episode finished yet.
    pub fn is_empty(&self) -> bool {
        self.episodes.is_empty()
    }

    fn mean(&self, f: fn(&Episode) -> f64) -> f64 {
        if self.episodes.is_empty() {
            f64::NAN
        } else {
            self.episodes.iter().map(f).sum::<f64>() / self.episodes.len() as f64
        }
    }

    /// Mean return (NaN when empty).
    pub fn mean_return(&self) -> f64 {
        self.mean(|e| e.ret)
    }

    /// Mean length [steps] (NaN when empty).
    pub fn mean_length(&self) -> f64 {
        self.mean(|e| e.length)
    }

    /// Success rate (NaN when empty).
    pub fn success_rate(&self) -> f64 {
        self.mean(|e| e.success)
    }

    /// Fraction of the episodes checked for contact that had any (NaN when
    /// none was checked).
    pub fn contact_rate(&self) -> f64 {
        let checked = self.episodes.iter().filter_map(|e| e.contact);
        let (n, touched) = checked.fold((0usize, 0usize), |(n, t), c| (n + 1, t + usize::from(c)));
        if n == 0 {
            f64::NAN
        } else {
            touched as f64 / n as f64
        }
    }
}

/// The metrics files of a run folder, appended one record per update, and
/// its TensorBoard event file where the config keeps one (`ppo.tensorboard`).
#[derive(Debug)]
pub struct MetricsWriter {
    jsonl: Sink,
    csv: Sink,
    /// The folder, for errors.
    dir: std::path::PathBuf,
    /// Whether the CSV header is written.
    header: bool,
    events: Option<crate::tensorboard::EventWriter>,
}

impl MetricsWriter {
    /// Creates `metrics.jsonl` and `metrics.csv` in `dir` (and with
    /// `tensorboard` its event file), holding `history` (what a resumed run
    /// keeps). Each file is replaced whole: one that cannot be written keeps
    /// its old content.
    pub fn create(
        dir: &Path,
        history: &[UpdateRecord],
        tensorboard: bool,
    ) -> anyhow::Result<MetricsWriter> {
        let mut m = MetricsWriter {
            jsonl: Sink::default(),
            csv: Sink::default(),
            dir: dir.to_path_buf(),
            header: false,
            events: None,
        };
        if tensorboard {
            let before_s = history.last().map_or(0.0, |r| r.wall_s);
            m.events = Some(crate::tensorboard::EventWriter::create(dir, before_s)?);
        }
        for r in history {
            m.write(r)?;
        }
        m.jsonl.persist(&dir.join("metrics.jsonl"))?;
        m.csv.persist(&dir.join("metrics.csv"))?;
        if let Some(events) = &mut m.events {
            events.persist()?;
        }
        Ok(m)
    }

    /// Appends one record to both files (the CSV header before the first).
    pub fn write(&mut self, r: &UpdateRecord) -> anyhow::Result<()> {
        self.append(r)
            .with_context(|| format!("unable to append to the metrics in {}", self.dir.display()))
    }

    fn append(&mut self, r: &UpdateRecord) -> anyhow::Result<()> {
        let value = serde_json::to_value(r)?;
        writeln!(self.jsonl, "{value}").context("metrics.jsonl")?;
        let serde_json::Value::Object(fields) = value else {
            anyhow::bail!("a metrics record is a JSON object");
        };
        if let Some(events) = &mut self.events {
            events.write(r.env_steps, r.wall_s, &fields)?;
        }
        if !self.header {
            let names: Vec<String> = fields.keys().map(|k| csv_name(k)).collect();
            writeln!(self.csv, "{}", names.join(",")).context("metrics.csv")?;
            self.header = true;
        }
        let cells: Vec<String> = fields
            .values()
            .map(|v| match v {
                serde_json::Value::Null => "NaN".to_string(),
                v => v.to_string(),
            })
            .collect();
        writeln!(self.csv, "{}", cells.join(",")).context("metrics.csv")?;
        Ok(())
    }
}

/// A CSV column name: the JSON key without its `losses/` group, other groups
/// joined with `_` (`eval/success_rate` → `eval_success_rate`).
fn csv_name(key: &str) -> String {
    key.strip_prefix("losses/").unwrap_or(key).replace('/', "_")
}

/// The run's history up to update `updates` from its metrics.jsonl.
pub fn read_history(dir: &Path, updates: usize) -> anyhow::Result<Vec<UpdateRecord>> {
    let path = dir.join("metrics.jsonl");
    let text = rfsr_common::fsio::read_bounded(&path, rfsr_common::fsio::Limit::RunFile)
        .with_context(|| format!("unable to read {}", path.display()))?;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if out.len() == updates {
            // Lines past the checkpoint (a session that stopped before its
            // next checkpoint, a line torn by a full disk) are not the run's
            // history: the resumed run writes them again.
            break;
        }
        let r: UpdateRecord = serde_json::from_str(line)
            .with_context(|| format!("{} line {}: not a metrics record", path.display(), i + 1))?;
        if r.update <= updates {
            out.push(r);
        }
    }
    Ok(out)
}

/// A number for the progress line: rounded, `-` where not known yet (NaN).
fn known(x: f64, decimals: usize) -> String {
    if x.is_finite() {
        format!("{x:.decimals$}")
    } else {
        "-".into()
    }
}

/// The progress bar's message after an update.
pub fn progress_message(r: &UpdateRecord) -> String {
    format!(
        "{:.0} steps/s, {:.0} samples/s | update {}, return {}, success {}{}, kl {:.4}",
        r.steps_per_s,
        r.samples_per_s,
        r.update,
        known(r.mean_return, 1),
        known(r.success_rate, 2),
        if r.contact_rate.is_finite() {
            format!(", contact {:.2}", r.contact_rate)
        } else {
            String::new()
        },
        r.losses.approx_kl
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(update: usize, success: f64) -> UpdateRecord {
        UpdateRecord {
            update,
            env_steps: 4096 * update as u64,
            episodes: 0,
            mean_return: f64::NAN,
            mean_length: f64::NAN,
            success_rate: success,
            contact_rate: f64::NAN,
            losses: UpdateStats {
                approx_kl: 0.0123,
                applied: 3,
                ..UpdateStats::default()
            },
            explained_variance: 0.5,
            policy_lag: 0,
            rollouts_dropped: 0,
            steps_per_s: 6108.2897,
            samples_per_s: 61082.897,
            wall_s: 1.5,
            eval: EvalRecord::default(),
        }
    }

    /// JSON lines and CSV hold the same fields, NaN read back as NaN; the CSV
    /// header names every JSON key once.
    #[test]
    fn both_files_come_from_one_record() {
        let dir = std::env::temp_dir().join(format!("rfsr-metrics-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut m = MetricsWriter::create(&dir, &[record(1, f64::NAN)], false).unwrap();
        m.write(&record(2, 0.75)).unwrap();
        drop(m);
        let back = read_history(&dir, 10).unwrap();
        assert_eq!(back.len(), 2);
        assert!(back[0].success_rate.is_nan() && back[1].success_rate == 0.75);
        assert_eq!(back[1].losses.applied, 3);
        let csv = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(lines.len(), 3);
        let header: Vec<&str> = lines[0].split(',').collect();
        let json: serde_json::Value = serde_json::to_value(record(1, 0.0)).unwrap();
        assert_eq!(header.len(), json.as_object().unwrap().len());
        assert!(header.contains(&"approx_kl") && header.contains(&"applied"));
        assert_eq!(lines[2].split(',').count(), header.len());
        assert!(lines[1].contains("NaN"));
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// The progress line rounds the rate and shows "-" for what is not known.
    #[test]
    fn progress_message_rounds_and_marks_unknowns() {
        let m = progress_message(&record(3, f64::NAN));
        assert_eq!(
            m,
            "6108 steps/s, 61083 samples/s | update 3, return -, success -, kl 0.0123"
        );
    }

    /// The window keeps the last 100 episodes.
    /// Metrics lines of older runs lack some eval fields; nulls are NaN written.
    #[test]
    fn missing_or_null_eval_fields_read_as_nan() {
        let e: EvalRecord =
            serde_json::from_str(r#"{"eval/success_rate":0.5,"eval/mean_steps":null}"#).unwrap();
        assert_eq!(e.success_rate, 0.5);
        assert!(e.mean_steps.is_nan() && e.max_base_angle.is_nan());
        assert!(e.clean_success_rate.is_nan());
    }

    #[test]
    fn window_keeps_the_last_hundred() {
        let w = EpisodeWindow::from_episodes((0..150).map(|i| Episode {
            ret: f64::from(i),
            length: 1.0,
            success: 0.0,
            contact: (i >= 100).then_some(i % 4 == 0),
        }));
        assert_eq!(w.len(), WINDOW);
        assert_eq!(w.mean_return(), (50..150).sum::<i32>() as f64 / 100.0);
        assert!(EpisodeWindow::default().success_rate().is_nan());
        // Episodes 100..150 were checked, every fourth touching: 13 of 50.
        assert_eq!(w.contact_rate(), 13.0 / 50.0);
        assert!(EpisodeWindow::default().contact_rate().is_nan());
    }
}
