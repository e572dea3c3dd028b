//! What a run is asked to do ([`TrainOptions`]) and what came of it
//! ([`Outcome`], with the time split [`Timing`]).

use crate::metrics::UpdateRecord;
use crate::storage::Counters;
use crate::supervisor::Launch;
use std::path::PathBuf;

/// What to train.
#[derive(Clone, Debug)]
pub struct TrainOptions {
    /// Environment steps to reach (all environments; counted from the run's start).
    pub total_steps: u64,
    /// Run folder (required for processes and for `resume`).
    pub run_dir: Option<PathBuf>,
    /// Progress bar on stderr.
    pub progress: bool,
    /// Worker threads or processes.
    pub launch: Launch,
    /// Continue the run in `run_dir` from its checkpoint.
    pub resume: bool,
    /// Start a new run from this checkpoint's networks, observation normalizer
    /// and (where the checkpoint has its training state) Adam's state:
    /// fine-tuning, e.g. to tighter thresholds. Counters and metrics start fresh.
    pub init: Option<PathBuf>,
    /// Workers on other machines that join over the link, besides `launch`'s.
    pub remote: Option<RemoteWorkers>,
}

/// `--listen ENDPOINT --remote-workers M`: the run also takes `workers`
/// workers from other machines (`sim-worker join --connect ENDPOINT`); the
/// run's environments are split over the local and remote workers (the remote
/// ones take the last slots) and training starts when all are in.
#[derive(Clone, Debug, PartialEq)]
pub struct RemoteWorkers {
    /// The zenoh endpoint to listen at (e.g. `tcp/0.0.0.0:7447`).
    pub listen: String,
    /// How many remote workers.
    pub workers: usize,
    /// A zenoh config file to start from (TLS, say).
    pub zenoh_config: Option<PathBuf>,
    /// Listen on a non-loopback address without authentication (the user's
    /// explicit choice; refused otherwise).
    pub insecure: bool,
    /// Give up when not every remote worker joined within this long, at the
    /// start or after one was lost (`--join-timeout`); None waits until they
    /// do or a stop is asked for.
    pub join_timeout: Option<std::time::Duration>,
}

impl TrainOptions {
    /// Single-process mode with one worker thread, no run folder.
    pub fn single(total_steps: u64) -> TrainOptions {
        TrainOptions {
            total_steps,
            run_dir: None,
            progress: false,
            launch: Launch::Threads(1),
            resume: false,
            init: None,
            remote: None,
        }
    }

    /// All workers of the run: local and remote.
    pub fn workers(&self) -> usize {
        self.launch.workers() + self.remote.as_ref().map_or(0, |r| r.workers)
    }
}

/// Where the learner's time went [s].
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct Timing {
    /// Waiting for rollouts (the workers simulate and infer meanwhile).
    pub wait_s: f64,
    /// Validating and copying received samples.
    pub receive_s: f64,
    /// Batch assembly: normalization, values, GAE.
    pub prepare_s: f64,
    /// The PPO update.
    pub learn_s: f64,
    /// Publishing weights, metrics, checkpoints.
    pub other_s: f64,
    /// Evaluations during training (`ppo.eval_every`).
    pub eval_s: f64,
}

/// The result of a training run.
#[derive(Clone, Debug)]
pub struct Outcome {
    /// Environment steps taken (including those before a resume).
    pub env_steps: u64,
    /// Updates done.
    pub updates: usize,
    /// Wall-clock seconds of this session.
    pub wall_s: f64,
    /// Environment steps of this session.
    pub session_steps: u64,
    /// PPO samples trained in this session (rows of the applied minibatches).
    pub session_samples: u64,
    /// Updates of this session.
    pub session_updates: usize,
    /// Episodes finished.
    pub episodes: u64,
    /// Per-update records.
    pub history: Vec<UpdateRecord>,
    /// Pipeline counters.
    pub counters: Counters,
    /// The last checkpoint written (with a run folder).
    pub checkpoint: Option<PathBuf>,
    /// Time split of this session [s].
    pub timing: Timing,
    /// The run id (names the iceoryx2 services of this session).
    pub run: String,
}

impl Outcome {
    /// The one JSON line `learner train` prints at the end.
    pub fn summary(&self) -> serde_json::Value {
        let last = self
            .history
            .iter()
            .rev()
            .find(|r| r.success_rate.is_finite());
        let c = &self.counters;
        serde_json::json!({
            "env_steps": self.env_steps,
            "updates": self.updates,
            "wall_s": self.wall_s,
            "env_steps_per_s": self.session_steps as f64 / self.wall_s,
            "samples_trained": self.session_samples,
            "samples_trained_per_s": self.session_samples as f64 / self.wall_s,
            "samples_per_update": self.session_samples as f64 / (self.session_updates.max(1)) as f64,
            "episodes": self.episodes,
            "success_rate": last.map_or(0.0, |r| r.success_rate),
            "checkpoint": self.checkpoint.as_ref().map(|p| p.display().to_string()),
            "rollouts_accepted": c.accepted,
            "rollouts_trained": c.trained,
            "rollouts_dropped": c.dropped(),
            "worker_restarts": c.restarts,
            "remote_workers_lost": c.remote_lost,
            "max_policy_lag": c.max_lag,
            "timing": self.timing,
            "run": self.run,
        })
    }

    /// One human line on the pipeline and the time split.
    pub fn pipeline_line(&self) -> String {
        let (c, t) = (&self.counters, &self.timing);
        format!(
            "pipeline: {} rollouts accepted, {} trained, dropped {} invalid / {} stale / {} duplicate, {} worker restarts, {} remote workers lost, max policy lag {}; time: wait {:.1} s, receive {:.2} s, prepare {:.1} s, learn {:.1} s, eval {:.1} s, other {:.1} s",
            c.accepted, c.trained, c.invalid, c.stale, c.duplicate, c.restarts, c.remote_lost, c.max_lag,
            t.wait_s, t.receive_s, t.prepare_s, t.learn_s, t.eval_s, t.other_s,
        )
    }
}
