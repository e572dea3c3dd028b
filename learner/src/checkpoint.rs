//! The run's state and its checkpoint.
//!
//! [`RunState`] owns everything a training run carries from one update to the
//! next (networks and Adam, normalizer, shuffling stream, episode window,
//! counters, history) and is the one place that saves and restores it:
//! [`RunState::save`] writes the optimizer files, then `checkpoint.json` that
//! names them (durably, through [`rfsr_common::fsio`]), so a crash never leaves a
//! half-written checkpoint; [`RunState::resume`] continues bit for bit;
//! [`RunState::fine_tune_from`] starts a new run from a trained policy.
//!
//! [`Checkpoint`] is the file ([`rfsr_common::checkpoint`]) with the
//! [`TrainState`] `--resume` needs.

use crate::metrics::{read_history, Clock, EpisodeWindow, UpdateRecord};
use crate::ppo::{Ppo, UpdateStats};
use crate::storage::{Assembled, Counters};
use anyhow::Context;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rfsr_common::config::RunConfig;
use rfsr_common::policy::{flat_parameters, ActorCritic, NetworkSpec};
use rfsr_common::rl::RunningNormalizer;
use rfsr_common::rollout::Episode;
use rfsr_common::worker::Start;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// A training run's checkpoint file: the policy and the [`TrainState`].
pub type Checkpoint = rfsr_common::checkpoint::Checkpoint<TrainState>;

/// The learner's side of an exact continuation.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct TrainState {
    /// Stem of Adam's state files (`<stem>-actor.bpk`, `<stem>-critic.bpk`,
    /// burnpack, same folder).
    pub optimizer: String,
    /// The minibatch-shuffling stream.
    pub rng: ChaCha8Rng,
    /// The last (up to) 100 finished episodes: (return, length, success).
    pub window: Vec<Episode>,
    /// Episodes finished so far.
    pub episodes: u64,
    /// Last accepted rollout sequence number per worker.
    pub last_sequence: Vec<u64>,
    /// Pipeline counters so far.
    pub counters: Counters,
    /// The learning rate (`ppo.lr_schedule = "adaptive_kl"` moves it; older
    /// checkpoints: the config's).
    #[serde(default)]
    pub learning_rate: Option<f64>,
    /// What `ppo.lr_schedule = "linear_kl"` has lowered the linear rate by
    /// (older checkpoints: none, 1).
    #[serde(default)]
    pub lr_factor: Option<f64>,
}

/// Everything a training run carries from one update to the next.
pub struct RunState {
    /// Networks and optimizers.
    pub ppo: Ppo,
    /// The observation normalizer the workers act with.
    pub norm: RunningNormalizer,
    /// The minibatch-shuffling stream.
    pub rng: ChaCha8Rng,
    /// The last finished episodes.
    pub window: EpisodeWindow,
    /// Environment steps so far (all environments, all sessions).
    pub env_steps: u64,
    /// Episodes finished so far.
    pub episodes: u64,
    /// Updates done (= the policy version the workers act with).
    pub update: usize,
    /// Last accepted rollout sequence number per worker.
    pub last_sequence: Vec<u64>,
    /// Pipeline counters.
    pub counters: Counters,
    /// One record per update so far.
    pub history: Vec<UpdateRecord>,
}

impl std::fmt::Debug for RunState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RunState")
            .field("update", &self.update)
            .field("env_steps", &self.env_steps)
            .finish_non_exhaustive()
    }
}

/// PPO samples trained in the session of `clock` by the updates in `history`.
pub fn session_samples(history: &[UpdateRecord], clock: &Clock) -> u64 {
    history
        .iter()
        .filter(|r| r.env_steps > clock.steps)
        .map(|r| r.losses.samples as u64)
        .sum()
}

impl RunState {
    /// A new run of `config` with `workers` workers: networks drawn from the
    /// seed, identity normalizer, nothing seen yet.
    pub fn fresh(config: &RunConfig, workers: usize) -> RunState {
        let spec = NetworkSpec::of(config);
        let p = &config.ppo;
        RunState {
            norm: RunningNormalizer::new(spec.obs_dim, p.obs_clip),
            ppo: Ppo::new(spec, p.clone()),
            rng: ChaCha8Rng::seed_from_u64(p.seed ^ 0x5851_f42d_4c95_7f2d),
            window: EpisodeWindow::default(),
            env_steps: 0,
            episodes: 0,
            update: 0,
            last_sequence: vec![0; workers],
            counters: Counters::default(),
            history: Vec::new(),
        }
    }

    /// Starts from the networks, normalizer and (where the checkpoint has its
    /// training state) Adam's state of the checkpoint at `path`: fine-tuning,
    /// e.g. to tighter thresholds. Counters and metrics stay fresh.
    pub fn fine_tune_from(&mut self, path: &Path) -> anyhow::Result<()> {
        let ckpt = Checkpoint::load(path)?;
        let spec = self.ppo.spec().clone();
        anyhow::ensure!(
            ckpt.obs_dim == spec.obs_dim
                && ckpt.act_dim == spec.act_dim
                && ckpt.hidden == spec.hidden,
            "unable to start from {}: its networks are {}-{:?}-{}, this config's {}-{:?}-{}",
            path.display(),
            ckpt.obs_dim,
            ckpt.hidden,
            ckpt.act_dim,
            spec.obs_dim,
            spec.hidden,
            spec.act_dim
        );
        // Adam's moments come along where the checkpoint has them, so the
        // fine-tune continues the optimizer instead of restarting its
        // bias-corrected first steps (each about the learning rate per parameter).
        match &ckpt.train {
            Some(t) => {
                let dir = path.parent().unwrap_or(Path::new("."));
                self.ppo
                    .restore(&ckpt.actor, &ckpt.critic, dir, &t.optimizer)?;
            }
            None => self.ppo.set_parameters(&ckpt.actor, &ckpt.critic),
        }
        self.norm = ckpt.normalizer();
        Ok(())
    }

    /// The run in `dir` where its checkpoint left it. `config` must be the
    /// run's own (`dir/config.toml`) up to `ppo.total_steps` and `ppo.workers`;
    /// the worker count must be the run's (each worker continues from its
    /// snapshots).
    pub fn resume(dir: &Path, config: &RunConfig, workers: usize) -> anyhow::Result<RunState> {
        let used = dir.join("config.toml");
        let old = RunConfig::from_file(&used)?;
        let mut same = config.clone();
        same.ppo.total_steps = old.ppo.total_steps;
        same.ppo.workers = old.ppo.workers;
        anyhow::ensure!(
            same == old,
            "unable to resume: the config differs from the run's {} (only ppo.total_steps and ppo.workers may change)",
            used.display()
        );
        let ckpt = Checkpoint::load(&dir.join("checkpoint.json"))?;
        let t = ckpt
            .train
            .clone()
            .context("unable to resume: the checkpoint holds no training state")?;
        anyhow::ensure!(
            t.last_sequence.len() == workers,
            "unable to resume: the run had {} workers, this one {workers} (the worker snapshots are per worker; resume with --workers {})",
            t.last_sequence.len(),
            t.last_sequence.len()
        );
        let mut s = RunState::fresh(config, workers);
        s.ppo
            .restore(&ckpt.actor, &ckpt.critic, dir, &t.optimizer)?;
        s.norm = ckpt.normalizer();
        if let Some(lr) = t.learning_rate {
            s.ppo.lr_mut().set_rate(lr);
        }
        if let Some(factor) = t.lr_factor {
            s.ppo.lr_mut().set_factor(factor);
        }
        s.rng = t.rng;
        s.window = EpisodeWindow::from_episodes(t.window);
        s.episodes = t.episodes;
        s.last_sequence = t.last_sequence;
        s.counters = t.counters;
        s.update = ckpt.updates;
        s.env_steps = ckpt.env_steps;
        s.history = read_history(dir, s.update)?;
        Ok(s)
    }

    /// Counts an update that trained on `assembled` with result `stats`, and
    /// returns its record.
    pub fn finish_update(
        &mut self,
        assembled: &Assembled,
        stats: UpdateStats,
        clock: &Clock,
    ) -> UpdateRecord {
        self.update += 1;
        self.env_steps += assembled.env_steps;
        self.episodes += assembled.episodes.len() as u64;
        assembled.episodes.iter().for_each(|&e| self.window.push(e));
        self.counters.trained += assembled.rollouts as u64;
        self.counters.max_lag = self.counters.max_lag.max(assembled.lag);
        let elapsed = clock.session_s();
        let samples = session_samples(&self.history, clock) + stats.samples as u64;
        UpdateRecord {
            update: self.update,
            env_steps: self.env_steps,
            episodes: self.episodes,
            mean_return: self.window.mean_return(),
            mean_length: self.window.mean_length(),
            success_rate: self.window.success_rate(),
            contact_rate: self.window.contact_rate(),
            losses: stats,
            explained_variance: assembled.explained_variance,
            policy_lag: assembled.lag,
            rollouts_dropped: self.counters.dropped(),
            steps_per_s: (self.env_steps - clock.steps) as f64 / elapsed,
            samples_per_s: samples as f64 / elapsed,
            eval: crate::metrics::EvalRecord::default(),
            wall_s: clock.before_s + elapsed,
        }
    }

    /// Where the workers start: fresh, or (resumed) from the snapshot each
    /// took after its rollout of the last trained version.
    pub fn worker_start(&self) -> Start {
        match self.update {
            0 => Start::Fresh,
            u => Start::AfterVersion(u as u64 - 1),
        }
    }

    /// The policy of this state as a checkpoint (without training state).
    pub fn policy(&self) -> Checkpoint {
        let model: &ActorCritic = &self.ppo.model;
        let spec = self.ppo.spec();
        Checkpoint {
            obs_dim: spec.obs_dim,
            act_dim: spec.act_dim,
            hidden: spec.hidden.clone(),
            actor: flat_parameters(&model.actor),
            critic: flat_parameters(&model.critic),
            obs_mean: self.norm.mean.clone(),
            obs_var: self.norm.var.clone(),
            obs_count: self.norm.count,
            obs_clip: self.norm.clip,
            updates: self.update,
            env_steps: self.env_steps,
            train: None,
        }
    }

    /// Writes Adam's state, then `dir/checkpoint.json` naming it, then removes
    /// older optimizer files. Returns the checkpoint's path.
    pub fn save(&self, dir: &Path) -> anyhow::Result<PathBuf> {
        let optimizer = format!("optimizer-{}", self.update);
        self.ppo.save_optimizer(dir, &optimizer)?;
        let mut c = self.policy();
        c.train = Some(TrainState {
            optimizer: optimizer.clone(),
            rng: self.rng.clone(),
            window: self.window.to_vec(),
            episodes: self.episodes,
            last_sequence: self.last_sequence.clone(),
            counters: self.counters,
            learning_rate: Some(self.ppo.lr().rate()),
            lr_factor: Some(self.ppo.lr().factor()),
        });
        let path = dir.join("checkpoint.json");
        c.save(&path)?;
        for entry in std::fs::read_dir(dir)?.flatten() {
            let name = entry.file_name().to_string_lossy().into_owned();
            let ours = name.starts_with(&format!("{optimizer}-"));
            if name.starts_with("optimizer-") && name.ends_with(".bpk") && !ours {
                let _ = std::fs::remove_file(entry.path());
            }
        }
        Ok(path)
    }
}
