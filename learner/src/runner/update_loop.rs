//! The loop itself: [`Runner`], one method per stage (gather → learn →
//! record → evaluate → checkpoint → publish), until the budget is spent or a
//! stop is asked for.

use super::control::{
    best_eval, curriculum_stage, evaluation, plateau, say, stage_after, stopping, NonFiniteGuard,
};
use super::options::{Outcome, Timing, TrainOptions};
use super::remote::Remote;
use crate::batch::Batch;
use crate::checkpoint::RunState;
use crate::eval::Controller;
use crate::metrics::{progress_message, Clock, EvalRecord, MetricsWriter, UpdateRecord};
use crate::ppo::UpdateStats;
use crate::storage::{Assembled, RolloutStore};
use crate::supervisor::{write_run_info, Supervisor};
use anyhow::Context;
use burn::module::Module;
use rfsr_common::config::RunConfig;
use rfsr_common::policy::flat_parameters;
use rfsr_common::transport::{LearnerPort, Route, Service};
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// How long the learner sleeps on the rollout event before checking its workers.
const WAKE: Duration = Duration::from_millis(200);

/// Invalid rollouts a run describes in its log (the rest are counted).
const REJECTIONS_SAID: u64 = 10;

/// The loop's machinery: the port to the workers, the workers, the rollout
/// store and the outputs.
pub(super) struct Runner<'a, S: Service> {
    pub(super) config: &'a RunConfig,
    pub(super) opts: &'a TrainOptions,
    pub(super) run: String,
    pub(super) port: &'a LearnerPort<S>,
    pub(super) supervisor: Supervisor,
    pub(super) store: RolloutStore,
    pub(super) batch: Batch,
    pub(super) metrics: Option<MetricsWriter>,
    pub(super) bar: indicatif::ProgressBar,
    pub(super) timing: Timing,
    pub(super) guard: NonFiniteGuard,
    /// The last checkpoint written (a resumed run: the one it resumed from).
    pub(super) checkpoint: Option<LastCheckpoint>,
    /// The remote workers' end of the link, if the run takes any.
    pub(super) remote: &'a Remote,
    /// When weights were last published.
    pub(super) published: std::cell::Cell<Instant>,
}

/// A checkpoint the run wrote: the update it holds and its file.
#[derive(Clone, Debug)]
pub(super) struct LastCheckpoint {
    /// Updates done at the checkpoint.
    pub(super) update: usize,
    /// Its file (`checkpoint.json` in the run folder).
    pub(super) path: PathBuf,
}

impl<S: Service> Runner<'_, S> {
    /// Blocks until every remote worker joined (or a stop is asked for);
    /// local workers that die meanwhile are restarted as ever.
    pub(super) fn wait_for_remote_workers(&mut self, state: &RunState) -> anyhow::Result<()> {
        let (supervisor, port) = (&mut self.supervisor, self.port);
        self.remote.wait_for_workers(&self.bar, stopping, || {
            supervisor.check(port, &state.last_sequence).map(|_| ())
        })
    }

    /// gather → assemble batch → update → record → checkpoint → publish, until
    /// the budget is spent or a stop is asked for.
    pub(super) fn run(&mut self, state: &mut RunState) -> anyhow::Result<Outcome> {
        let clock = Clock::start(state.env_steps, &state.history);
        self.publish(state, false)?;
        while state.env_steps < self.opts.total_steps && !stopping() {
            if !self.gather(state)? {
                break; // asked to stop
            }
            let (assembled, stats) = self.learn(state);
            let t = Instant::now();
            let mut record = state.finish_update(&assembled, stats, &clock);
            let last = state.env_steps >= self.opts.total_steps || stopping();
            let every = self.config.ppo.eval_every;
            let mut eval_s = 0.0;
            if every > 0 && (state.update % every == 0 || last) {
                let t = Instant::now();
                record.eval = self.evaluate(state)?;
                eval_s = t.elapsed().as_secs_f64();
            }
            self.record(state, record)?;
            self.guard.check(state.update, &stats)?;
            let plateau = plateau(&state.history, self.config.ppo.eval_patience);
            if let Some((best, n)) = plateau {
                say(
                    &self.bar,
                    format!("stopping early: {n} evaluations in a row did not beat update {best}'s (ppo.eval_patience)"),
                );
            }
            let last = last || plateau.is_some();
            if last || state.update % self.config.ppo.checkpoint_every == 0 {
                self.save(state)?;
            }
            if !last {
                self.publish(state, false)?;
            }
            self.timing.eval_s += eval_s;
            self.timing.other_s += t.elapsed().as_secs_f64() - eval_s;
            if last {
                break;
            }
        }
        // Stopped while gathering: the checkpoint holds the last finished update.
        if stopping() && self.checkpoint.as_ref().map(|c| c.update) != Some(state.update) {
            self.save(state)?;
        }
        self.bar.finish();
        Ok(Outcome {
            env_steps: state.env_steps,
            updates: state.update,
            wall_s: clock.session_s(),
            session_steps: state.env_steps - clock.steps,
            session_samples: crate::checkpoint::session_samples(&state.history, &clock),
            session_updates: state
                .history
                .iter()
                .filter(|r| r.env_steps > clock.steps)
                .count(),
            episodes: state.episodes,
            history: state.history.clone(),
            counters: state.counters,
            checkpoint: self.checkpoint.as_ref().map(|c| c.path.clone()),
            timing: self.timing,
            run: self.run.clone(),
        })
    }

    /// Assembles the batch of the gathered rollouts (values, GAE), runs the
    /// PPO update on it, then lets the normalizer learn the batch.
    fn learn(&mut self, state: &mut RunState) -> (Assembled, UpdateStats) {
        let p = &self.config.ppo;
        let t = Instant::now();
        let assembled = self.store.assemble(
            &|obs| state.ppo.values(obs),
            &state.norm,
            state.update as u64,
            p.gamma as f32,
            p.gae_lambda as f32,
            &mut self.batch,
        );
        self.timing.prepare_s += t.elapsed().as_secs_f64();
        let t = Instant::now();
        state.ppo.lr_mut().before_update(state.env_steps);
        let stats = state.ppo.update(&self.batch, &mut state.rng);
        self.store.release(&mut state.norm);
        self.timing.learn_s += t.elapsed().as_secs_f64();
        (assembled, stats)
    }

    /// Waits until an update's rollouts are in (validated, copied into the
    /// store), looking after the workers meanwhile. False when asked to stop.
    fn gather(&mut self, state: &mut RunState) -> anyhow::Result<bool> {
        let version = state.update as u64;
        self.store.expire(version, &mut state.counters);
        let settled = (state.last_sequence.clone(), state.counters.accepted);
        let t0 = Instant::now();
        let mut receive_s = 0.0;
        let mut rejected = Vec::new();
        while !self.store.ready() && !stopping() {
            let store = &mut self.store;
            let bar = &self.bar;
            let wake = self.port.receive(WAKE, |route, h, data| {
                let t = Instant::now();
                let verdict = store.accept(
                    route,
                    h,
                    data,
                    version,
                    &mut state.last_sequence,
                    &mut state.counters,
                );
                // The first ones in words (a misbehaving worker would
                // flood the log); every one is counted in the metrics.
                if let Some(why) = verdict {
                    let n = state.counters.invalid;
                    if n <= REJECTIONS_SAID {
                        let more = if n == REJECTIONS_SAID {
                            " (further ones only counted)"
                        } else {
                            ""
                        };
                        say(
                            bar,
                            format!(
                                "rejected a rollout from worker slot {}: {why}{more}",
                                h.worker
                            ),
                        );
                    }
                    rejected.push((route, h.worker, why));
                }
                receive_s += t.elapsed().as_secs_f64();
            })?;
            for (route, slot, why) in rejected.drain(..) {
                self.replace_worker(route, slot, &why)?;
            }
            let republish = self.remote.after_receive(
                state,
                &self.bar,
                self.store.ready(),
                self.published.get().elapsed(),
            )?;
            if republish {
                self.publish(state, false)?;
            }
            if wake.rollouts == 0 || wake.dead_worker {
                let restarted = self.supervisor.check(self.port, &state.last_sequence)?;
                if restarted > 0 {
                    state.counters.restarts += restarted;
                    if let Some(dir) = self.opts.run_dir.as_deref() {
                        write_run_info(dir, &self.run, &self.supervisor.pids())?;
                    }
                }
            }
        }
        self.timing.wait_s += t0.elapsed().as_secs_f64() - receive_s;
        self.timing.receive_s += receive_s;
        if !self.store.ready() {
            // Asked to stop mid-gather: this update's rollouts will not be
            // trained, so the checkpoint must not count them as received;
            // the resumed workers send them again from their snapshots and
            // would be refused as duplicates.
            (state.last_sequence, state.counters.accepted) = settled;
        }
        Ok(self.store.ready())
    }

    /// Replaces the worker that sent a rollout that failed validation (a
    /// worker that has sent its rollout of this version waits for the next
    /// one, so a synchronous run would wait for it forever): a local worker
    /// process is killed and restarted from its snapshot (restarts are
    /// limited, so one that keeps failing ends the run with an error),
    /// a remote worker is dropped and its slot waits for another. A rollout
    /// on the remote service whose slot is no remote worker's cannot be
    /// traced to its sender: every remote worker is dropped.
    fn replace_worker(&mut self, route: Route, slot: u32, why: &str) -> anyhow::Result<()> {
        let local = self.opts.launch.workers();
        match route {
            Route::Local if (slot as usize) < local => {
                self.supervisor.replace(slot as usize, why)?;
            }
            // Only the run's own processes publish there.
            Route::Local => {}
            Route::Remote => {
                let own = (slot as usize) >= local && (slot as usize) < self.store.workers();
                self.remote.drop_worker(own.then_some(slot), why);
            }
        }
        Ok(())
    }

    /// Tells the workers to stop whatever happened (the remote ones until
    /// they leave), then waits for them.
    pub(super) fn stop_workers(&mut self, state: &RunState) {
        let _ = self.publish(state, true);
        self.remote.see_workers_out(&self.bar, || {
            let _ = self.publish(state, true);
        });
        self.supervisor.shutdown();
    }

    /// Publishes the current policy (version = updates done) and the
    /// curriculum stage to act at, or stop.
    fn publish(&self, state: &RunState, stop: bool) -> anyhow::Result<()> {
        let actor = flat_parameters(&state.ppo.model.actor.valid());
        let stage = curriculum_stage(&state.history, &self.config.task) as u32;
        self.port
            .publish_weights(state.update as u64, stage, &actor, &state.norm, stop)?;
        self.published.set(Instant::now());
        Ok(())
    }

    /// Appends the record to the history, the metrics files and the progress
    /// bar; warns about skipped minibatches.
    fn record(&mut self, state: &mut RunState, record: UpdateRecord) -> anyhow::Result<()> {
        if let Some(m) = self.metrics.as_mut() {
            m.write(&record)?;
        }
        self.bar
            .set_position(state.env_steps.min(self.opts.total_steps));
        self.bar.set_message(progress_message(&record));
        if record.losses.skipped > 0 {
            say(
                &self.bar,
                format!(
                    "warning: update {}: {} minibatches skipped (non-finite loss or gradients)",
                    record.update, record.losses.skipped
                ),
            );
        }
        state.history.push(record);
        Ok(())
    }

    /// The deterministic evaluation of the current policy (`ppo.eval_every`);
    /// a new best is written to `best.json` in the run folder. Runs before
    /// this update's record joins the history.
    fn evaluate(&mut self, state: &RunState) -> anyhow::Result<EvalRecord> {
        let (mut config, episodes) = evaluation(self.config);
        let task = &self.config.task;
        let stage = curriculum_stage(&state.history, task);
        config.task = config.task.at_stage(stage);
        let policy = Controller::Policy(state.ppo.model.actor.valid(), state.norm.clone());
        let seed = self.config.ppo.eval_seed;
        let s = crate::eval::evaluate(&config, &policy, episodes, seed, None)
            .context("the evaluation during training failed")?;
        let e = EvalRecord {
            success_rate: s.success_rate,
            mean_steps: s.mean_steps_to_goal,
            max_base_angle: s.max_base_angle,
            clean_success_rate: s.clean_success_rate,
            stage: stage as f64,
            contact_rate: s
                .contact
                .as_ref()
                .map_or(f64::NAN, |c| c.episodes as f64 / s.episodes.max(1) as f64),
        };
        let best = best_eval(&state.history);
        if e.beats(&best.map_or_else(EvalRecord::default, |(_, b)| b)) {
            if let Some(dir) = self.opts.run_dir.as_deref() {
                state.policy().save(&dir.join("best.json"))?;
            }
            let at = if task.stages() > 1 {
                format!(" at curriculum stage {stage}")
            } else {
                String::new()
            };
            say(&self.bar, format!(
                "eval at update {}{at}: success {:.2} ({:.2} with the base held), mean steps {:.0}, max base angle {:.3} rad: best so far{}",
                state.update,
                e.success_rate,
                e.clean_success_rate,
                e.mean_steps,
                e.max_base_angle,
                if self.opts.run_dir.is_some() { " (best.json)" } else { "" }
            ));
        }
        let next = stage_after(&e, task);
        if next > stage {
            let [p, o, b] = task.success_thresholds(next);
            say(&self.bar, format!(
                "curriculum: success {:.2} at stage {stage}; the workers now succeed within {p} m, {o} rad (tool), {b} rad (base): stage {next} of {}",
                e.success_rate,
                task.stages() - 1
            ));
        }
        Ok(e)
    }

    /// Checkpoints into the run folder (if any) and redraws the curves.
    fn save(&mut self, state: &RunState) -> anyhow::Result<()> {
        let Some(dir) = self.opts.run_dir.as_deref() else {
            return Ok(());
        };
        let path = state.save(dir).with_context(|| match &self.checkpoint {
            Some(LastCheckpoint { update, path }) => format!(
                "unable to checkpoint update {}; {} still holds update {update} \
                 (`--resume` continues from it once the disk has room)",
                state.update,
                path.display()
            ),
            None => format!("unable to checkpoint update {}", state.update),
        })?;
        self.checkpoint = Some(LastCheckpoint {
            update: state.update,
            path,
        });
        // Plots are a convenience: a failure is reported, training goes on.
        if let Err(e) = crate::plot::training_curves(dir, &state.history) {
            say(
                &self.bar,
                format!("warning: no training-curve plots: {e:#}"),
            );
        }
        Ok(())
    }
}
