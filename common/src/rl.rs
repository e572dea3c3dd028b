//! Learning-side numerics that do not need a tensor library: generalized
//! advantage estimation that keeps *terminated* (no bootstrap) apart from
//! *truncated* (bootstrap from the value of the final observation), and the
//! running observation normalizer that ships with the policy weights.
//!
//! Rollouts are time-major: entry `t * envs + k` is step `t` of environment `k`.

/// Inputs of [`gae`] for a rollout of `steps` x `envs`, time-major.
#[derive(Clone, Copy, Debug)]
pub struct GaeInput<'a> {
    /// Rewards `r_t`, `[steps * envs]`.
    pub rewards: &'a [f32],
    /// Critic values `V(s_t)` of the observations the actions were taken in.
    pub values: &'a [f32],
    /// Step `t` ended its episode in a goal state: no future value.
    pub terminated: &'a [bool],
    /// Step `t` hit the step cap: the future is cut, but its value is not zero.
    pub truncated: &'a [bool],
    /// `V(final observation)` for truncated steps (other entries unused).
    pub final_values: &'a [f32],
    /// `V(s_T)`, the observation after the rollout's last step, `[envs]`.
    pub bootstrap: &'a [f32],
    /// Number of environments.
    pub envs: usize,
}

/// GAE(γ, λ): fills `advantages` and `returns` (`= advantages + values`), both
/// `[steps * envs]`. The TD target of a step is `r + γ V(next)`, with `V(next)`
/// zero after termination, the final observation's value after truncation, and
/// the next step's value otherwise; the λ-sum never crosses an episode end.
pub fn gae(
    input: &GaeInput<'_>,
    gamma: f32,
    lambda: f32,
    advantages: &mut [f32],
    returns: &mut [f32],
) {
    let n = input.rewards.len();
    let envs = input.envs;
    debug_assert_eq!(n % envs, 0);
    let steps = n / envs;
    for k in 0..envs {
        let mut next_adv = 0.0f32;
        for t in (0..steps).rev() {
            let i = t * envs + k;
            let next_value = if input.terminated[i] {
                0.0
            } else if input.truncated[i] {
                input.final_values[i]
            } else if t + 1 == steps {
                input.bootstrap[k]
            } else {
                input.values[i + envs]
            };
            let done = input.terminated[i] || input.truncated[i];
            let delta = input.rewards[i] + gamma * next_value - input.values[i];
            let carry = if done { 0.0 } else { gamma * lambda * next_adv };
            next_adv = delta + carry;
            advantages[i] = next_adv;
            returns[i] = next_adv + input.values[i];
        }
    }
}

/// Running mean and variance of observations (parallel Welford), per entry.
#[derive(Clone, Debug, PartialEq)]
pub struct RunningNormalizer {
    /// Mean per observation entry.
    pub mean: Vec<f64>,
    /// Variance per observation entry.
    pub var: Vec<f64>,
    /// Number of samples seen (starts at a tiny epsilon like SB3's).
    pub count: f64,
    /// Normalized values are clipped to ±`clip`.
    pub clip: f64,
}

impl RunningNormalizer {
    /// A normalizer for `dim` entries that starts as the identity.
    pub fn new(dim: usize, clip: f64) -> RunningNormalizer {
        RunningNormalizer {
            mean: vec![0.0; dim],
            var: vec![1.0; dim],
            count: 1e-4,
            clip,
        }
    }

    /// Merges a batch of rows (`[rows, dim]`, row-major).
    pub fn update(&mut self, batch: &[f32]) {
        let dim = self.mean.len();
        let rows = batch.len() / dim;
        if rows == 0 {
            return;
        }
        for j in 0..dim {
            let mut m = 0.0;
            for r in 0..rows {
                m += f64::from(batch[r * dim + j]);
            }
            m /= rows as f64;
            let mut v = 0.0;
            for r in 0..rows {
                let d = f64::from(batch[r * dim + j]) - m;
                v += d * d;
            }
            v /= rows as f64;
            let (na, nb) = (self.count, rows as f64);
            let total = na + nb;
            let delta = m - self.mean[j];
            self.mean[j] += delta * nb / total;
            self.var[j] = (self.var[j] * na + v * nb + delta * delta * na * nb / total) / total;
        }
        self.count += rows as f64;
    }

    /// Normalizes `x` in place: `clip((x - mean) / sqrt(var + 1e-8))`.
    pub fn normalize(&self, x: &mut [f32]) {
        let dim = self.mean.len();
        for (i, v) in x.iter_mut().enumerate() {
            let j = i % dim;
            let z = (f64::from(*v) - self.mean[j]) / (self.var[j] + 1e-8).sqrt();
            *v = z.clamp(-self.clip, self.clip) as f32;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Reference: for each step, sum (γλ)^l δ_{t+l} explicitly up to the end of
    /// its episode (or of the rollout), with δ built from the same rules.
    fn reference(input: &GaeInput<'_>, gamma: f32, lambda: f32) -> Vec<f32> {
        let envs = input.envs;
        let steps = input.rewards.len() / envs;
        let delta = |t: usize, k: usize| -> f32 {
            let i = t * envs + k;
            let next = if input.terminated[i] {
                0.0
            } else if input.truncated[i] {
                input.final_values[i]
            } else if t + 1 == steps {
                input.bootstrap[k]
            } else {
                input.values[i + envs]
            };
            input.rewards[i] + gamma * next - input.values[i]
        };
        let mut out = vec![0.0; input.rewards.len()];
        for k in 0..envs {
            for t in 0..steps {
                let mut sum = 0.0f64;
                let mut w = 1.0f64;
                for u in t..steps {
                    sum += w * f64::from(delta(u, k));
                    let i = u * envs + k;
                    if input.terminated[i] || input.truncated[i] {
                        break;
                    }
                    w *= f64::from(gamma * lambda);
                }
                out[t * envs + k] = sum as f32;
            }
        }
        out
    }

    #[test]
    fn gae_matches_the_plain_sum_with_mixed_episode_ends() {
        let (steps, envs) = (64, 3);
        let n = steps * envs;
        let mut x = 0.37f32;
        let mut next = || {
            x = (x * 9.13 + 0.71).fract();
            x
        };
        let rewards: Vec<f32> = (0..n).map(|_| next() * 2.0 - 1.0).collect();
        let values: Vec<f32> = (0..n).map(|_| next() * 4.0 - 2.0).collect();
        let final_values: Vec<f32> = (0..n).map(|_| next() * 4.0 - 2.0).collect();
        let terminated: Vec<bool> = (0..n).map(|i| i % 17 == 5).collect();
        let truncated: Vec<bool> = (0..n).map(|i| i % 23 == 11 && i % 17 != 5).collect();
        assert!(terminated.iter().any(|&t| t) && truncated.iter().any(|&t| t));
        let bootstrap = [0.5, -1.0, 2.0];
        let input = GaeInput {
            rewards: &rewards,
            values: &values,
            terminated: &terminated,
            truncated: &truncated,
            final_values: &final_values,
            bootstrap: &bootstrap,
            envs,
        };
        let (mut adv, mut ret) = (vec![0.0; n], vec![0.0; n]);
        gae(&input, 0.99, 0.95, &mut adv, &mut ret);
        let r = reference(&input, 0.99, 0.95);
        for i in 0..n {
            assert!(
                (adv[i] - r[i]).abs() < 1e-4 * (1.0 + r[i].abs()),
                "{i}: {} vs {}",
                adv[i],
                r[i]
            );
            assert!((ret[i] - (adv[i] + values[i])).abs() < 1e-6);
        }
        // Truncation bootstraps from the final value, termination does not.
        let t = truncated.iter().position(|&b| b).unwrap();
        assert!((adv[t] - (rewards[t] + 0.99 * final_values[t] - values[t])).abs() < 1e-5);
        let d = terminated.iter().position(|&b| b).unwrap();
        assert!((adv[d] - (rewards[d] - values[d])).abs() < 1e-6);
    }

    #[test]
    fn normalizer_matches_batch_statistics() {
        let dim = 3;
        let data: Vec<f32> = (0..300)
            .map(|i| ((i * 37) % 101) as f32 * 0.1 + (i % 3) as f32 * 5.0)
            .collect();
        let mut n = RunningNormalizer::new(dim, 10.0);
        for chunk in data.chunks(dim * 10) {
            n.update(chunk);
        }
        for j in 0..dim {
            let col: Vec<f64> = data
                .iter()
                .skip(j)
                .step_by(dim)
                .map(|&x| f64::from(x))
                .collect();
            let m = col.iter().sum::<f64>() / col.len() as f64;
            let v = col.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / col.len() as f64;
            assert!((n.mean[j] - m).abs() < 1e-5 * (1.0 + m.abs()), "mean {j}");
            assert!(
                (n.var[j] - v).abs() < 1e-4 * (1.0 + v),
                "var {j}: {} vs {v}",
                n.var[j]
            );
        }
        let mut x = vec![1e6f32, 0.0, -1e6];
        n.normalize(&mut x);
        assert_eq!(x[0], 10.0);
        assert_eq!(x[2], -10.0);
    }
}
