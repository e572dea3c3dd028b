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
        let text = crate::fsio::read_bounded(path, crate::fsio::Limit::Checkpoint)
            .with_context(|| format!("unable to read the checkpoint {}", path.display()))?;
        Self::from_json(&text, &path.display().to_string())
    }

    /// A checkpoint from the bytes a file holds: bytes that are not UTF-8
    /// text are an error naming `name`, the rest as [`Checkpoint::from_json`].
    pub fn from_bytes(bytes: &[u8], name: &str) -> anyhow::Result<Self> {
        let text = std::str::from_utf8(bytes)
            .with_context(|| format!("{name} is not an rfsr checkpoint (not UTF-8 text)"))?;
        Self::from_json(text, name)
    }

    /// A checkpoint from its JSON text; `name` (its file, say) names it in errors.
    pub fn from_json(text: &str, name: &str) -> anyhow::Result<Self> {
        let c: Self = serde_json::from_str(text)
            .with_context(|| format!("{name} is not an rfsr checkpoint"))?;
        // The shape's parameter count is computed, not built: a file that
        // claims a huge network must not make rfsr allocate one.
        let expected = c.spec().counted_actor_params();
        anyhow::ensure!(
            expected == Some(c.actor.len())
                && c.obs_mean.len() == c.obs_dim
                && c.obs_var.len() == c.obs_dim,
            "{name} is inconsistent: {} actor parameters for a {}-{:?}-{} network (expected {})",
            c.actor.len(),
            c.obs_dim,
            c.hidden,
            c.act_dim,
            expected.map_or("more than fit in memory".into(), |n| n.to_string())
        );
        anyhow::ensure!(
            c.actor.iter().all(|x| x.is_finite())
                && c.obs_mean.iter().all(|x| x.is_finite())
                && c.obs_var.iter().all(|v| v.is_finite() && *v >= 0.0)
                && c.obs_clip > 0.0,
            "{name} is not a usable policy: a parameter, normalizer mean or variance that is \
             not finite, a negative variance, or an observation clip <= 0"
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

#[cfg(test)]
mod tests {
    //! Outside bytes: a checkpoint file is checked before it is believed.
    use super::*;
    use proptest::prelude::*;

    fn small() -> String {
        let spec = NetworkSpec {
            obs_dim: 3,
            act_dim: 2,
            hidden: vec![4],
            log_std_init: 0.0,
        };
        let actor = Actor::new(&spec, &Device::flex());
        let c: Checkpoint = Checkpoint {
            obs_dim: 3,
            act_dim: 2,
            hidden: vec![4],
            actor: crate::policy::flat_parameters(&actor),
            critic: Vec::new(),
            obs_mean: vec![0.0; 3],
            obs_var: vec![1.0; 3],
            obs_count: 1.0,
            obs_clip: 10.0,
            updates: 1,
            env_steps: 8,
            train: None,
        };
        serde_json::to_string(&c).unwrap()
    }

    /// A path that never ends (`/dev/zero`) is refused at the checkpoint
    /// limit, named, instead of read until memory runs out.
    #[test]
    fn a_checkpoint_that_never_ends_is_refused() {
        let e = format!(
            "{:#}",
            Checkpoint::<NotRead>::load(Path::new("/dev/zero")).unwrap_err()
        );
        assert!(e.contains("/dev/zero") && e.contains("256 MiB"), "{e}");
    }

    #[test]
    fn a_claimed_shape_is_counted_before_it_is_built() {
        let text = small();
        assert!(<Checkpoint>::from_json(&text, "small").is_ok());
        // A file claiming a network of 10^18 weights: an error at once, no
        // allocation of that size (this test would run out of memory).
        let huge = text.replace("\"hidden\":[4]", "\"hidden\":[1000000000,1000000000]");
        let e = <Checkpoint>::from_json(&huge, "huge")
            .unwrap_err()
            .to_string();
        assert!(e.contains("huge is inconsistent"), "{e}");
        let overflow = text.replace("\"hidden\":[4]", "\"hidden\":[18446744073709551615,2]");
        assert!(<Checkpoint>::from_json(&overflow, "overflow").is_err());
        let negative = text.replace("\"obs_var\":[1.0,", "\"obs_var\":[-1.0,");
        let e = <Checkpoint>::from_json(&negative, "neg")
            .unwrap_err()
            .to_string();
        assert!(e.contains("negative variance"), "{e}");
    }

    proptest! {
        // 256 cases; more with PROPTEST_CASES.
        #![proptest_config(ProptestConfig {
            cases: std::env::var("PROPTEST_CASES").ok().and_then(|n| n.parse().ok()).unwrap_or(256),
            ..ProptestConfig::default()
        })]

        /// Bytes of a valid file replaced, deleted or inserted (JSON's
        /// characters, or any byte: half the cases are not UTF-8): a value
        /// or an error, never a panic; bytes that are not UTF-8 an error.
        #[test]
        fn mutated_checkpoints_never_panic(
            edits in prop::collection::vec((0.0..1.0f64, 0u8..3, prop_oneof![
                prop::sample::select(b"0123456789-+.e,:[]{}\"x ".to_vec()),
                any::<u8>(),
            ]), 1..6),
        ) {
            let mut bytes = small().into_bytes();
            for (at, op, b) in edits {
                let i = ((at * bytes.len() as f64) as usize).min(bytes.len() - 1);
                match op {
                    0 => bytes[i] = b,
                    1 if bytes.len() > 1 => { bytes.remove(i); }
                    _ => bytes.insert(i, b),
                }
            }
            let loaded = <Checkpoint>::from_bytes(&bytes, "mutated");
            if std::str::from_utf8(&bytes).is_err() {
                prop_assert!(loaded.unwrap_err().to_string().contains("not UTF-8"));
            }
        }
    }
}
