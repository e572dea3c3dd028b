//! Checkpoints: the policy as a worker or `learner eval` needs it (network shape,
//! flat actor and critic parameters, observation normalizer, progress counters),
//! written atomically (write to a temporary file in the same folder, then rename),
//! so a crash never leaves a half-written checkpoint behind.

use anyhow::Context;
use burn::prelude::*;
use rfsr_common::policy::{flat_parameters, load_flat_parameters, Actor, ActorCritic, NetworkSpec};
use rfsr_common::rl::RunningNormalizer;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// What a checkpoint file holds.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Checkpoint {
    /// Observation length.
    pub obs_dim: usize,
    /// Action length.
    pub act_dim: usize,
    /// Hidden layer widths.
    pub hidden: Vec<usize>,
    /// Actor parameters in visit order.
    pub actor: Vec<f32>,
    /// Critic parameters in visit order.
    pub critic: Vec<f32>,
    /// Normalizer mean per observation entry.
    pub obs_mean: Vec<f64>,
    /// Normalizer variance per observation entry.
    pub obs_var: Vec<f64>,
    /// Normalizer sample count.
    pub obs_count: f64,
    /// Normalizer clip.
    pub obs_clip: f64,
    /// Updates done when written.
    pub updates: usize,
    /// Environment steps done when written.
    pub env_steps: u64,
    /// What `learner train --resume` needs besides the networks (absent in
    /// shipped policies).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub train: Option<TrainState>,
}

/// The learner's side of an exact continuation.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct TrainState {
    /// Stem of Adam's state files (`<stem>-actor.bpk`, `<stem>-critic.bpk`,
    /// burnpack, same folder).
    pub optimizer: String,
    /// The minibatch-shuffling stream.
    pub rng: rand_chacha::ChaCha8Rng,
    /// The last (up to) 100 finished episodes: (return, length, success).
    pub window: Vec<(f64, f64, f64)>,
    /// Episodes finished so far.
    pub episodes: u64,
    /// Last accepted rollout sequence number per worker.
    pub last_sequence: Vec<u64>,
    /// Pipeline counters so far.
    pub counters: crate::train::Counters,
}

impl Checkpoint {
    /// Captures `model` and `norm`.
    pub fn capture(
        model: &ActorCritic,
        spec: &NetworkSpec,
        norm: &RunningNormalizer,
        updates: usize,
        env_steps: u64,
    ) -> Checkpoint {
        Checkpoint {
            obs_dim: spec.obs_dim,
            act_dim: spec.act_dim,
            hidden: spec.hidden.clone(),
            actor: flat_parameters(&model.actor),
            critic: flat_parameters(&model.critic),
            obs_mean: norm.mean.clone(),
            obs_var: norm.var.clone(),
            obs_count: norm.count,
            obs_clip: norm.clip,
            updates,
            env_steps,
            train: None,
        }
    }

    /// Writes atomically to `path`.
    pub fn save(&self, path: &Path) -> anyhow::Result<()> {
        let tmp = path.with_extension("json.tmp");
        let text = serde_json::to_string(self).context("unable to serialize the checkpoint")?;
        std::fs::write(&tmp, text).with_context(|| format!("unable to write {}", tmp.display()))?;
        std::fs::rename(&tmp, path)
            .with_context(|| format!("unable to move the checkpoint to {}", path.display()))?;
        Ok(())
    }

    /// Reads a checkpoint file.
    pub fn load(path: &Path) -> anyhow::Result<Checkpoint> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("unable to read the checkpoint {}", path.display()))?;
        let c: Checkpoint = serde_json::from_str(&text)
            .with_context(|| format!("{} is not an rfsr checkpoint", path.display()))?;
        let spec = c.spec();
        let expected = Actor::new(&spec, &Device::flex()).num_params();
        anyhow::ensure!(
            c.actor.len() == expected && c.obs_mean.len() == c.obs_dim && c.obs_var.len() == c.obs_dim,
            "{} is inconsistent: {} actor parameters for a {}-{:?}-{} network (expected {expected})",
            path.display(),
            c.actor.len(),
            c.obs_dim,
            c.hidden,
            c.act_dim
        );
        Ok(c)
    }

    /// The network shape.
    pub fn spec(&self) -> NetworkSpec {
        NetworkSpec {
            obs_dim: self.obs_dim,
            act_dim: self.act_dim,
            hidden: self.hidden.clone(),
            log_std_init: 0.0,
        }
    }

    /// The actor for inference (plain flex device).
    pub fn actor(&self) -> Actor {
        load_flat_parameters(Actor::new(&self.spec(), &Device::flex()), &self.actor)
    }

    /// The normalizer.
    pub fn normalizer(&self) -> RunningNormalizer {
        RunningNormalizer {
            mean: self.obs_mean.clone(),
            var: self.obs_var.clone(),
            count: self.obs_count,
            clip: self.obs_clip,
        }
    }
}

use burn::module::Module;
