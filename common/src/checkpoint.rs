//! The checkpoint file: a policy as a worker, `learner eval` or Python needs it
//! (network shape, flat actor and critic parameters, observation normalizer,
//! progress) and, in a training run's checkpoint, the learner's state for an
//! exact `--resume` (the type parameter `T`; the learner's `TrainState`).
//!
//! A reader that only runs policies takes `Checkpoint` (`T` = [`NotRead`]): it
//! loads any checkpoint, a training run's included, and skips the training
//! state without parsing it into anything.

use crate::policy::{load_flat_parameters, Actor, NetworkSpec};
use crate::rl::RunningNormalizer;
use anyhow::Context;
use burn::module::Module;
use burn::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// What a checkpoint file holds.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(bound(serialize = "T: Serialize", deserialize = "T: Deserialize<'de>"))]
pub struct Checkpoint<T = NotRead> {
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
    /// Normalizer clip [std devs].
    pub obs_clip: f64,
    /// Updates done when written.
    pub updates: usize,
    /// Environment steps done when written.
    pub env_steps: u64,
    /// What `learner train --resume` needs besides the networks (absent in
    /// shipped policies).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub train: Option<T>,
}

/// A training state read past, not parsed: what a policy user's
/// [`Checkpoint`] holds in place of the learner's. It writes as `null`, so
/// such a checkpoint is for reading; save the learner's own type.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct NotRead;

impl Serialize for NotRead {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_unit()
    }
}

impl<'de> Deserialize<'de> for NotRead {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        serde::de::IgnoredAny::deserialize(d).map(|_| NotRead)
    }
}

impl<T: Serialize + serde::de::DeserializeOwned> Checkpoint<T> {
    /// Writes atomically and durably to `path`.
    pub fn save(&self, path: &Path) -> anyhow::Result<()> {
        let text = serde_json::to_string(self).context("unable to serialize the checkpoint")?;
        crate::fsio::write_atomic(path, text.as_bytes())?;
        Ok(())
    }

    /// Reads a checkpoint file.
    pub fn load(path: &Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("unable to read the checkpoint {}", path.display()))?;
        Self::from_json(&text, &path.display().to_string())
    }

    /// A checkpoint from its JSON text; `name` (its file, say) names it in errors.
    pub fn from_json(text: &str, name: &str) -> anyhow::Result<Self> {
        let c: Self = serde_json::from_str(text)
            .with_context(|| format!("{name} is not an rfsr checkpoint"))?;
        let expected = Actor::new(&c.spec(), &Device::flex()).num_params();
        anyhow::ensure!(
            c.actor.len() == expected && c.obs_mean.len() == c.obs_dim && c.obs_var.len() == c.obs_dim,
            "{name} is inconsistent: {} actor parameters for a {}-{:?}-{} network (expected {expected})",
            c.actor.len(),
            c.obs_dim,
            c.hidden,
            c.act_dim
        );
        Ok(c)
    }
}

impl<T> Checkpoint<T> {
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

    /// The policy without its training state (what `learner export` writes).
    pub fn policy_only(mut self) -> Self {
        self.train = None;
        self
    }
}
