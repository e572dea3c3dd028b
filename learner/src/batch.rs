//! The update's training samples: what the storage assembles from the
//! rollouts and the algorithm trains on. A leaf that both import (the
//! storage fills it, [`crate::ppo`] and [`crate::fused`] read it), so that
//! neither imports the other for it.

/// Training samples, row-major: the update's batch (`N` rows: every
/// environment's steps of the rollouts trained on, in the canonical order),
/// and each minibatch gathered from it.
#[derive(Clone, Debug, Default)]
pub struct Batch {
    /// Normalized observations, `[N, obs_dim]`.
    pub obs: Vec<f32>,
    /// Actions as sampled (before clipping to [-1, 1]), `[N, act_dim]`.
    pub actions: Vec<f32>,
    /// Log-probabilities under the collecting policy, `[N]`.
    pub log_probs: Vec<f32>,
    /// GAE advantages, `[N]`.
    pub advantages: Vec<f32>,
    /// Value targets, `[N]`.
    pub returns: Vec<f32>,
}
