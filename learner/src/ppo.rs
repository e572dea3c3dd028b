//! The PPO update (SPEC §5): clipped surrogate, value loss, entropy bonus,
//! per-minibatch advantage normalization, *global* gradient-norm clipping (burn's
//! own clipping is per tensor), approximate-KL early stop, Adam. Non-finite
//! losses or gradients skip the minibatch instead of being applied.

use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use rand::seq::SliceRandom;
use rand::Rng;
use rfsr_common::env::PpoSection;
use rfsr_common::policy::{load_flat_parameters, renumber_parameters, ActorCritic, NetworkSpec};
use std::path::Path;

/// One rollout flattened into training samples (`N` rows).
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

/// What one update did (cleanrl's names in the metrics).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct UpdateStats {
    /// `losses/policy_loss`.
    pub policy_loss: f32,
    /// `losses/value_loss`.
    pub value_loss: f32,
    /// `losses/entropy`.
    pub entropy: f32,
    /// `losses/approx_kl` of the last minibatch.
    pub approx_kl: f32,
    /// `losses/clipfrac`.
    pub clip_fraction: f32,
    /// Epochs completed before the KL stop.
    pub epochs: usize,
    /// Minibatches skipped for non-finite values.
    pub skipped: usize,
}

/// Sum of squares of every gradient of `module`'s float parameters.
struct GradNorm<'a> {
    grads: &'a GradientsParams,
    sum: f64,
}

impl ModuleVisitor for GradNorm<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = self.grads.get::<D>(param.id) {
            self.sum += f64::from(g.square().sum().into_scalar::<f32>());
        }
    }
}

/// Scales every gradient by `factor`.
struct GradScale<'a> {
    grads: &'a mut GradientsParams,
    factor: f32,
}

impl ModuleVisitor for GradScale<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = self.grads.remove::<D>(param.id) {
            self.grads.register::<D>(param.id, g * self.factor);
        }
    }
}

/// Global L2 norm of the gradients, then scaled so it is at most `max_norm`.
/// Returns the norm before clipping.
pub fn clip_global_grad_norm<M: Module>(
    module: &M,
    grads: &mut GradientsParams,
    max_norm: f64,
) -> f64 {
    let mut n = GradNorm { grads, sum: 0.0 };
    module.visit(&mut n);
    let norm = n.sum.sqrt();
    if norm > max_norm && norm.is_finite() {
        module.visit(&mut GradScale {
            grads,
            factor: (max_norm / (norm + 1e-6)) as f32,
        });
    }
    norm
}

/// The learner's networks and optimizer.
pub struct Ppo {
    /// Actor and critic on the autodiff device.
    pub model: ActorCritic,
    optim: ModuleOptimizer,
    device: Device,
    config: PpoSection,
    spec: NetworkSpec,
}

impl std::fmt::Debug for Ppo {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Ppo")
            .field("spec", &self.spec)
            .finish_non_exhaustive()
    }
}

fn tensor2(data: Vec<f32>, rows: usize, cols: usize, device: &Device) -> Tensor<2> {
    Tensor::from_data(TensorData::new(data, [rows, cols]), device)
}

fn tensor1(data: Vec<f32>, device: &Device) -> Tensor<1> {
    let n = data.len();
    Tensor::from_data(TensorData::new(data, [n]), device)
}

impl Ppo {
    /// Fresh networks for `spec`, trained with `config`.
    pub fn new(spec: NetworkSpec, config: PpoSection) -> Ppo {
        let device = Device::flex().autodiff();
        // Fixed parameter ids: the saved optimizer state fits a rebuilt model.
        let (model, _) = renumber_parameters(ActorCritic::seeded(&spec, &device, config.seed), 1);
        let optim = AdamConfig::new()
            .with_epsilon(config.adam_eps as f32)
            .init();
        Ppo {
            model,
            optim,
            device,
            config,
            spec,
        }
    }

    /// The network shape.
    pub fn spec(&self) -> &NetworkSpec {
        &self.spec
    }

    /// Writes Adam's state (burnpack) to `path`.
    pub fn save_optimizer(&self, path: &Path) -> anyhow::Result<()> {
        self.optim.save(path).map_err(|e| {
            anyhow::anyhow!(
                "unable to write the optimizer state {}: {e:?}",
                path.display()
            )
        })
    }

    /// Continues from saved parameters (visit order) and Adam state.
    pub fn restore(
        &mut self,
        actor: &[f32],
        critic: &[f32],
        optimizer: &Path,
    ) -> anyhow::Result<()> {
        let model = self.model.clone();
        self.model = ActorCritic {
            actor: load_flat_parameters(model.actor, actor),
            critic: load_flat_parameters(model.critic, critic),
        };
        let fresh = AdamConfig::new()
            .with_epsilon(self.config.adam_eps as f32)
            .init();
        self.optim = fresh.load(optimizer).map_err(|e| {
            anyhow::anyhow!(
                "unable to read the optimizer state {}: {e:?}",
                optimizer.display()
            )
        })?;
        Ok(())
    }

    /// Critic values of normalized observations `[rows, obs_dim]` (no gradients).
    pub fn values(&self, obs: &[f32]) -> Vec<f32> {
        let rows = obs.len() / self.spec.obs_dim;
        if rows == 0 {
            return Vec::new();
        }
        let critic = self.model.critic.valid();
        let device = Device::flex();
        let v = critic.value(tensor2(obs.to_vec(), rows, self.spec.obs_dim, &device));
        v.into_data().try_to_vec::<f32>().expect("f32 values")
    }

    /// Runs the epochs over `batch` and returns what happened.
    pub fn update(&mut self, batch: &Batch, rng: &mut impl Rng) -> UpdateStats {
        let c = &self.config;
        let (od, ad) = (self.spec.obs_dim, self.spec.act_dim);
        let n = batch.log_probs.len();
        let mb = c.minibatch.min(n).max(1);
        let mut order: Vec<usize> = (0..n).collect();
        let mut stats = UpdateStats::default();
        let mut sums = [0.0f64; 4];
        let mut count = 0usize;
        'epochs: for epoch in 0..c.epochs {
            order.shuffle(rng);
            for chunk in order.chunks(mb) {
                let rows = chunk.len();
                let obs: Vec<f32> = chunk
                    .iter()
                    .flat_map(|&i| batch.obs[i * od..(i + 1) * od].iter().copied())
                    .collect();
                let act: Vec<f32> = chunk
                    .iter()
                    .flat_map(|&i| batch.actions[i * ad..(i + 1) * ad].iter().copied())
                    .collect();
                let old: Vec<f32> = chunk.iter().map(|&i| batch.log_probs[i]).collect();
                let ret: Vec<f32> = chunk.iter().map(|&i| batch.returns[i]).collect();
                let mut adv: Vec<f32> = chunk.iter().map(|&i| batch.advantages[i]).collect();
                let mean = adv.iter().sum::<f32>() / rows as f32;
                let std =
                    (adv.iter().map(|a| (a - mean) * (a - mean)).sum::<f32>() / rows as f32).sqrt();
                adv.iter_mut().for_each(|a| *a = (*a - mean) / (std + 1e-8));

                let d = &self.device;
                let obs_t = tensor2(obs, rows, od, d);
                let mean_t = self.model.actor.mean(obs_t.clone());
                let logp = self.model.actor.log_prob(mean_t, tensor2(act, rows, ad, d));
                let log_ratio = logp - tensor1(old, d);
                let ratio = log_ratio.clone().exp();
                let adv_t = tensor1(adv, d);
                let surrogate = (ratio.clone() * adv_t.clone())
                    .min_pair(ratio.clone().clamp(1.0 - c.clip, 1.0 + c.clip) * adv_t);
                let policy_loss = -surrogate.mean();
                let value = self.model.critic.value(obs_t);
                let value_loss = (value - tensor1(ret, d)).square().mean();
                let entropy = self.model.actor.entropy();
                let loss = policy_loss.clone() + value_loss.clone() * c.vf_coef
                    - entropy.clone() * c.ent_coef;

                // Diagnostics (no gradients needed).
                let r = ratio.into_data().try_to_vec::<f32>().expect("f32");
                let lr = log_ratio.into_data().try_to_vec::<f32>().expect("f32");
                let kl = r.iter().zip(&lr).map(|(r, l)| (r - 1.0) - l).sum::<f32>() / rows as f32;
                let clipped = r
                    .iter()
                    .filter(|r| (*r - 1.0).abs() > c.clip as f32)
                    .count() as f32
                    / rows as f32;
                let loss_value = loss.clone().into_scalar::<f32>();
                if !loss_value.is_finite() || !kl.is_finite() {
                    stats.skipped += 1;
                    continue;
                }
                let mut grads = GradientsParams::from_grads(loss.backward(), &self.model);
                let norm = clip_global_grad_norm(&self.model, &mut grads, c.max_grad_norm);
                if !norm.is_finite() {
                    stats.skipped += 1;
                    continue;
                }
                self.model = self.optim.step(c.learning_rate, self.model.clone(), grads);
                sums[0] += f64::from(policy_loss.into_scalar::<f32>());
                sums[1] += f64::from(value_loss.into_scalar::<f32>());
                sums[2] += f64::from(entropy.into_scalar::<f32>());
                sums[3] += f64::from(clipped);
                count += 1;
                stats.approx_kl = kl;
                if f64::from(kl) > 1.5 * c.target_kl {
                    stats.epochs = epoch;
                    break 'epochs;
                }
            }
            stats.epochs = epoch + 1;
        }
        if count > 0 {
            let k = count as f64;
            stats.policy_loss = (sums[0] / k) as f32;
            stats.value_loss = (sums[1] / k) as f32;
            stats.entropy = (sums[2] / k) as f32;
            stats.clip_fraction = (sums[3] / k) as f32;
        }
        stats
    }
}
