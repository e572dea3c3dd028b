//! When a run stops, evaluates and moves on: the stop signal, the guard
//! against updates that apply nothing, the evaluation during training, the
//! tolerance curriculum's stage, the best evaluation and the plateau, and
//! the lines a run says to its user.

use crate::metrics::{EvalRecord, UpdateRecord};
use crate::ppo::UpdateStats;
use anyhow::Context;
use rfsr_common::config::{RunConfig, TaskSection};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

/// Set by Ctrl-C / SIGTERM (see [`stop_on_signal`]): training ends after the
/// current update with a checkpoint.
static STOP: AtomicBool = AtomicBool::new(false);

/// Installs the Ctrl-C / SIGTERM handler that asks [`train`] to stop cleanly.
pub fn stop_on_signal() -> anyhow::Result<()> {
    ctrlc::set_handler(|| STOP.store(true, Ordering::SeqCst))
        .context("unable to install the Ctrl-C handler")
}

pub(super) fn stopping() -> bool {
    STOP.load(Ordering::SeqCst)
}

/// Stops a run whose updates apply nothing: three updates in a row in which
/// every minibatch had a non-finite loss or gradient.
#[derive(Clone, Copy, Debug, Default)]
pub struct NonFiniteGuard {
    in_a_row: usize,
}

impl NonFiniteGuard {
    /// Updates in a row with no applied minibatch that stop the run.
    pub const LIMIT: usize = 3;

    /// Notes an update; an error on the [`Self::LIMIT`]th in a row.
    pub fn check(&mut self, update: usize, stats: &UpdateStats) -> anyhow::Result<()> {
        if stats.applied > 0 {
            self.in_a_row = 0;
            return Ok(());
        }
        self.in_a_row += 1;
        anyhow::ensure!(
            self.in_a_row < Self::LIMIT,
            "stopping at update {update}: {} updates in a row applied no minibatch (all {} had non-finite losses or gradients)",
            self.in_a_row,
            stats.skipped
        );
        Ok(())
    }
}

/// A line for the user: above the progress bar, or on stderr where the bar is
/// hidden (stderr not a terminal: a log file keeps the line).
pub(super) fn say(bar: &indicatif::ProgressBar, line: String) {
    if bar.is_hidden() {
        eprintln!("{line}");
    } else {
        bar.println(line);
    }
}

/// What an evaluation during training runs: the config's own starts
/// (randomized where it randomizes them) and its episode count, one episode on
/// a fixed start. `learner eval --config <run>/config.toml --seed <eval_seed>
/// --episodes N [--randomize] [--stage <eval/stage>] --checkpoint
/// <run>/best.json` runs the same.
pub fn evaluation(config: &RunConfig) -> (RunConfig, usize) {
    let randomized = config.randomized();
    let episodes = if randomized {
        config.ppo.eval_episodes
    } else {
        1
    };
    (crate::eval::starts(config.clone(), randomized), episodes)
}

/// The tolerance curriculum's stage (`task.success_stages`) the policy after
/// `history` acts at: the last evaluation's stage, or the next one where that
/// evaluation reached `task.stage_advance` (at most the final stage); 0 before
/// the first evaluation and without a curriculum. Derived from the history, so
/// `--resume` continues at the stage the run was at.
pub fn curriculum_stage(history: &[UpdateRecord], task: &TaskSection) -> usize {
    history
        .iter()
        .rev()
        .map(|r| r.eval)
        .find(EvalRecord::ran)
        .map_or(0, |e| stage_after(&e, task))
}

/// The stage after evaluation `e`: one further where it reached
/// `task.stage_advance`, at most the final one.
pub(super) fn stage_after(e: &EvalRecord, task: &TaskSection) -> usize {
    let advanced = usize::from(e.success_rate >= task.stage_advance);
    (e.stage() + advanced).min(task.stages() - 1)
}

/// The best evaluation in `history` (the earliest of equals) and its update.
pub fn best_eval(history: &[UpdateRecord]) -> Option<(usize, EvalRecord)> {
    history.iter().fold(None, |best, r| match best {
        Some((_, b)) if !r.eval.beats(&b) => best,
        _ if r.eval.ran() => Some((r.update, r.eval)),
        _ => best,
    })
}

/// `Some((best update, evaluations since))` once `patience` (> 0) evaluations
/// in a row after the best one did not beat it.
pub fn plateau(history: &[UpdateRecord], patience: usize) -> Option<(usize, usize)> {
    if patience == 0 {
        return None;
    }
    let (best, _) = best_eval(history)?;
    let since = history
        .iter()
        .filter(|r| r.update > best && r.eval.ran())
        .count();
    (since >= patience).then_some((best, since))
}

/// The run folder a run writes to when none is given: `runs/<unix time>`.
pub fn default_run_dir() -> PathBuf {
    let stamp = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    Path::new("runs").join(stamp.to_string())
}

#[cfg(test)]
mod tests {
    //! The non-finite guard: an update fed non-finite data applies no
    //! minibatch, and the third such update in a row stops the run; one good
    //! update in between resets the count.
    use super::*;
    use crate::batch::Batch;
    use crate::ppo::Ppo;
    use rand::SeedableRng;
    use rfsr_common::policy::NetworkSpec;

    #[test]
    fn non_finite_batches_stop_the_run_after_three_updates() {
        let mut c = RunConfig::paper();
        c.ppo.minibatch = 8;
        c.ppo.epochs = 2;
        let spec = NetworkSpec::of(&c);
        let mut ppo = Ppo::new(spec.clone(), c.ppo.clone());
        let rows = 32;
        let mut batch = Batch {
            obs: vec![0.1; rows * spec.obs_dim],
            actions: vec![0.0; rows * spec.act_dim],
            log_probs: vec![-8.0; rows],
            advantages: (0..rows).map(|i| i as f32 / 7.0 - 2.0).collect(),
            returns: vec![1.0; rows],
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let good = ppo.update(&batch, &mut rng);
        assert!(good.applied > 0 && good.skipped == 0, "{good:?}");
        batch.obs[5] = f32::NAN;
        batch.returns.iter_mut().for_each(|r| *r = f32::INFINITY);
        let bad = ppo.update(&batch, &mut rng);
        assert_eq!((bad.applied, bad.skipped), (0, 2 * rows / 8), "{bad:?}");
        let mut guard = NonFiniteGuard::default();
        guard.check(1, &bad).unwrap();
        guard.check(2, &bad).unwrap();
        guard.check(3, &good).unwrap(); // resets
        guard.check(4, &bad).unwrap();
        guard.check(5, &bad).unwrap();
        let e = guard.check(6, &bad).unwrap_err().to_string();
        assert!(e.contains("3 updates in a row applied no minibatch"), "{e}");
    }
}
