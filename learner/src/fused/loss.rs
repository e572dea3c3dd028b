//! The PPO losses of one shard of a minibatch, forward and backward in one
//! go (docs/DESIGN.md §5; the same losses as the burn path in `crate::ppo`):
//!
//! - actor: Gaussian log-density of the taken actions, ratio to the
//!   collecting policy, clipped surrogate `-mean(min(ρ A, clip(ρ) A))`; its
//!   gradient by hand through the density into the mean (the MLP's output)
//!   and the log-std. The entropy term is state-independent: the caller adds
//!   it once per minibatch ([`entropy`]).
//! - critic: `vf_coef · mean((v - R)²)`.
//!
//! Means are over the whole minibatch (`total` rows), so the shards' gradients
//! add up to the minibatch's. The sums come back in f64 for the diagnostics.

use super::mlp::{backward, forward, Real, Tape};

/// The largest action dimension the actor's loss takes (rfsr: 9).
pub const MAX_ACTIONS: usize = 32;

/// ln(2π).
const LN_2PI: f64 = 1.837_877_066_409_345_5;

/// One shard's rows of a minibatch (row-major, the batch's layout).
#[derive(Clone, Copy, Debug)]
pub struct Rows<'a, T> {
    /// Normalized observations, `[rows, obs_dim]`.
    pub obs: &'a [T],
    /// Actions as sampled, `[rows, act_dim]`.
    pub actions: &'a [T],
    /// Log-probabilities under the collecting policy, `[rows]`.
    pub old_log_probs: &'a [T],
    /// Advantages, normalized over the whole minibatch, `[rows]`.
    pub advantages: &'a [T],
    /// Value targets, `[rows]`.
    pub returns: &'a [T],
}

impl<T> Rows<'_, T> {
    /// Rows in the shard.
    pub fn len(&self) -> usize {
        self.old_log_probs.len()
    }

    /// Whether the shard is empty (a minibatch of one has an empty second shard).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// The actor's sums over a shard.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ActorSums {
    /// Σ -min(ρ A, clip(ρ) A).
    pub surrogate: f64,
    /// Σ (ρ - 1) - ln ρ (the approximate KL's numerator).
    pub kl: f64,
    /// Rows with |ρ - 1| > clip.
    pub clipped: usize,
}

/// The clipped surrogate over a shard: forward of the actor MLP (`sizes`,
/// `params = [W1, b1, ..., WL, bL, log_std]`), the per-row gradient, backward
/// into `grads` (flat, visit order, overwritten). `total`: the minibatch's rows.
pub fn actor<T: Real>(
    sizes: &[usize],
    params: &[&[T]],
    rows: Rows<'_, T>,
    total: usize,
    clip: f64,
    tape: &mut Tape<T>,
    grads: &mut [T],
) -> ActorSums {
    let n = rows.len();
    let act_dim = *sizes.last().expect("layers");
    assert!(
        act_dim <= MAX_ACTIONS,
        "{act_dim} actions: at most {MAX_ACTIONS}"
    );
    let (mlp, log_std) = params.split_at(params.len() - 1);
    let log_std = log_std[0];
    forward(sizes, mlp, rows.obs, n, tape);
    let (mlp_grads, log_std_grad) = grads.split_at_mut(grads.len() - act_dim);
    log_std_grad.fill(T::zero());
    let mut sums = ActorSums::default();
    let half_ln_2pi = T::of(0.5 * LN_2PI);
    let (lo, hi) = (T::of(1.0 - clip), T::of(1.0 + clip));
    let scale = T::of(-1.0 / total as f64);
    let mut delta = std::mem::take(&mut tape.delta);
    let mean = tape.output();
    delta.resize(n * act_dim, T::zero());
    // 1 / σ_j and Σ_j (log σ_j + ½ ln 2π), once per shard.
    let mut inv_std = [T::zero(); MAX_ACTIONS];
    let inv_std = &mut inv_std[..act_dim];
    let mut log_norm = T::zero();
    for (s, &l) in inv_std.iter_mut().zip(log_std) {
        *s = num_traits::Float::exp(-l);
        log_norm += l + half_ln_2pi;
    }
    for i in 0..n {
        let (mu, a) = (
            &mean[i * act_dim..(i + 1) * act_dim],
            &rows.actions[i * act_dim..(i + 1) * act_dim],
        );
        // log N(a; μ, σ²) summed over the action entries; z = (a - μ) / σ.
        let mut sq = T::zero();
        for j in 0..act_dim {
            let z = (a[j] - mu[j]) * inv_std[j];
            sq += z * z;
        }
        let logp = T::of(-0.5) * sq - log_norm;
        let log_ratio = logp - rows.old_log_probs[i];
        let ratio = num_traits::Float::exp(log_ratio);
        let adv = rows.advantages[i];
        let unclipped = ratio * adv;
        // NaN stays NaN (the non-finite guard must see it).
        #[allow(clippy::manual_clamp)]
        let clamped = if ratio < lo {
            lo
        } else if ratio > hi {
            hi
        } else {
            ratio
        };
        let clipped_term = clamped * adv;
        // d(-min(ρA, clip(ρ)A) / total)/dρ: through whichever branch is the
        // minimum; the clipped branch carries no gradient outside the range.
        let through = unclipped <= clipped_term || (ratio > lo && ratio < hi);
        let d_ratio = if through { scale * adv } else { T::zero() };
        let surrogate = if unclipped <= clipped_term {
            unclipped
        } else {
            clipped_term
        };
        sums.surrogate -= num_traits::ToPrimitive::to_f64(&surrogate).unwrap_or(f64::NAN);
        let r = num_traits::ToPrimitive::to_f64(&ratio).unwrap_or(f64::NAN);
        let lr = num_traits::ToPrimitive::to_f64(&log_ratio).unwrap_or(f64::NAN);
        sums.kl += (r - 1.0) - lr;
        sums.clipped += usize::from((r - 1.0).abs() > clip);
        // d log p / dμ_j = z_j / σ_j; d log p / d log σ_j = z_j² - 1.
        let d_logp = d_ratio * ratio;
        let row = &mut delta[i * act_dim..(i + 1) * act_dim];
        for j in 0..act_dim {
            let z = (a[j] - mu[j]) * inv_std[j];
            row[j] = d_logp * z * inv_std[j];
            log_std_grad[j] += d_logp * (z * z - T::one());
        }
    }
    tape.delta = delta;
    backward(sizes, mlp, rows.obs, tape, mlp_grads);
    sums
}

/// The policy's entropy (state-independent Gaussian), `Σ_j log σ_j + ½ + ½ ln 2π`.
pub fn entropy<T: Real>(log_std: &[T]) -> f64 {
    log_std
        .iter()
        .map(|&s| num_traits::ToPrimitive::to_f64(&s).unwrap_or(f64::NAN) + 0.5 + 0.5 * LN_2PI)
        .sum()
}

/// The value loss over a shard: forward of the critic MLP, backward of
/// `vf_coef · Σ (v - R)² / total` into `grads` (flat, overwritten). Returns
/// Σ (v - R)².
pub fn critic<T: Real>(
    sizes: &[usize],
    params: &[&[T]],
    rows: Rows<'_, T>,
    total: usize,
    vf_coef: f64,
    tape: &mut Tape<T>,
    grads: &mut [T],
) -> f64 {
    let n = rows.len();
    forward(sizes, params, rows.obs, n, tape);
    let mut delta = std::mem::take(&mut tape.delta);
    delta.resize(n, T::zero());
    let scale = T::of(2.0 * vf_coef / total as f64);
    let mut sum = 0.0;
    for ((d, &v), &ret) in delta.iter_mut().zip(tape.output()).zip(rows.returns) {
        let e = v - ret;
        *d = scale * e;
        let e = num_traits::ToPrimitive::to_f64(&e).unwrap_or(f64::NAN);
        sum += e * e;
    }
    tape.delta = delta;
    backward(sizes, params, rows.obs, tape, grads);
    sum
}
