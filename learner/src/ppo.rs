//! The PPO update (docs/DESIGN.md §5): clipped surrogate, value loss, entropy bonus,
//! per-minibatch advantage normalization, *global* gradient-norm clipping (burn's
//! own clipping is per tensor), approximate-KL early stop as SB3 (a minibatch
//! whose KL before its step is over 1.5 x `target_kl` ends the update
//! unapplied), Adam at the rate of [`crate::schedule::LearningRate`], an
//! optional floor on the log-std. Non-finite losses or gradients skip the
//! minibatch instead of being applied.
//!
//! Two implementations of the same losses: the fused kernels (`ppo.fused_update`,
//! [`crate::fused`]: forward and backward by hand, each minibatch in two fixed
//! halves on one or two threads) and burn's autodiff operations; both end in
//! burn `GradientsParams` and burn's `Optimizer`.
//!
//! Actor and critic share no parameters, so the gradient of the PPO loss splits
//! exactly: the actor's part (surrogate and entropy) and the critic's part
//! (value loss), each network with its own Adam (Adam is per parameter: the same
//! as one optimizer over both); the global norm combines both before either
//! step. Measured on the burn path: running actor and critic on two threads was
//! faster in the opt-level-1 build (+15-20 %) but 25-30 % slower in the release
//! build (thread hand-off per 1 ms minibatch, burn's autodiff graph behind one
//! lock), so there they run one after the other.

use crate::batch::Batch;
use crate::fused::loss;
use crate::fused::mlp::{forward, Tape};
use crate::fused::update::{FusedStep, Params};
use crate::schedule::LearningRate;
use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use rand::seq::SliceRandom;
use rand::Rng;
use rfsr_common::config::PpoSection;
use rfsr_common::policy::{load_flat_parameters, renumber_parameters, ActorCritic, NetworkSpec};
use std::path::Path;

/// What one update did, under cleanrl's names (the metrics record carries it
/// as it is).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct UpdateStats {
    /// Clipped surrogate loss, mean over the applied minibatches.
    #[serde(rename = "losses/policy_loss")]
    pub policy_loss: f32,
    /// Value loss, mean over the applied minibatches.
    #[serde(rename = "losses/value_loss")]
    pub value_loss: f32,
    /// Policy entropy [nats], mean over the applied minibatches.
    #[serde(rename = "losses/entropy")]
    pub entropy: f32,
    /// Approximate KL of the last minibatch.
    #[serde(rename = "losses/approx_kl")]
    pub approx_kl: f32,
    /// Fraction of clipped ratios, mean over the applied minibatches.
    #[serde(rename = "losses/clipfrac")]
    pub clip_fraction: f32,
    /// Epochs completed before the KL stop.
    pub epochs: usize,
    /// Minibatches applied (finite loss and gradients).
    #[serde(default)]
    pub applied: usize,
    /// Minibatches skipped for non-finite values.
    pub skipped: usize,
    /// Samples trained on (rows of the applied minibatches, all epochs): the
    /// update's work, which the KL stop cuts short.
    #[serde(default, rename = "samples_trained")]
    pub samples: usize,
    /// The learning rate after the update (`ppo.lr_schedule`).
    #[serde(default)]
    pub learning_rate: f64,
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

/// The learner's networks and optimizers.
pub struct Ppo {
    /// Actor and critic on the autodiff device.
    pub model: ActorCritic,
    actor_optim: ModuleOptimizer,
    critic_optim: ModuleOptimizer,
    device: Device,
    config: PpoSection,
    spec: NetworkSpec,
    /// The fused kernels' scratch (`ppo.fused_update`), else burn's autodiff.
    fused: Option<FusedStep>,
    /// Reused minibatch buffers (shared with the fused step's helper thread
    /// while a minibatch runs).
    minibatch: std::sync::Arc<Batch>,
    /// A one-unit network that holds `model`'s place while Adam steps it.
    stand_in: ActorCritic,
    /// The learning rate and its schedule (`ppo.lr_schedule`).
    lr: LearningRate,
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

/// The actor's half of one minibatch.
struct ActorStep {
    grads: GradientsParams,
    norm_sq: f64,
    policy_loss: f32,
    entropy: f32,
    kl: f32,
    clipped: f32,
    finite: bool,
}

/// The diagnostics of the applied minibatches, summed (f64) for their means.
#[derive(Default)]
struct LossSums {
    policy_loss: f64,
    value_loss: f64,
    entropy: f64,
    clipped: f64,
    minibatches: usize,
}

impl LossSums {
    /// An applied minibatch's figures.
    fn add(&mut self, policy_loss: f32, value_loss: f32, entropy: f32, clipped: f32) {
        self.policy_loss += f64::from(policy_loss);
        self.value_loss += f64::from(value_loss);
        self.entropy += f64::from(entropy);
        self.clipped += f64::from(clipped);
        self.minibatches += 1;
    }

    /// The means into `stats` (left at 0 when no minibatch was applied).
    fn means_into(&self, stats: &mut UpdateStats) {
        if self.minibatches > 0 {
            let k = self.minibatches as f64;
            stats.policy_loss = (self.policy_loss / k) as f32;
            stats.value_loss = (self.value_loss / k) as f32;
            stats.entropy = (self.entropy / k) as f32;
            stats.clip_fraction = (self.clipped / k) as f32;
        }
    }
}

/// The critic's half of one minibatch.
struct CriticStep {
    grads: GradientsParams,
    norm_sq: f64,
    value_loss: f32,
    finite: bool,
}

/// The factor that scales gradients of squared global norm `norm_sq` down to
/// `max` (none when within it).
fn clip_factor(norm_sq: f64, max: f64) -> Option<f32> {
    let norm = norm_sq.sqrt();
    (norm > max).then(|| (max / (norm + 1e-6)) as f32)
}

fn norm_sq<M: Module>(module: &M, grads: &GradientsParams) -> f64 {
    let mut n = GradNorm { grads, sum: 0.0 };
    module.visit(&mut n);
    n.sum
}

fn scale<M: Module>(module: &M, grads: &mut GradientsParams, factor: f32) {
    module.visit(&mut GradScale { grads, factor });
}

/// Adam with the config's epsilon: fused (`ppo.fused_adam`, one pass per
/// parameter tensor) or burn's own; both keep the same burn record.
fn adam(config: &PpoSection) -> ModuleOptimizer {
    let eps = config.adam_eps as f32;
    if config.fused_adam {
        ModuleOptimizer::from(crate::fused::FusedAdam::new(eps))
    } else {
        AdamConfig::new().with_epsilon(eps).init()
    }
}

fn optimizer_paths(dir: &Path, stem: &str) -> [std::path::PathBuf; 2] {
    [
        dir.join(format!("{stem}-actor.bpk")),
        dir.join(format!("{stem}-critic.bpk")),
    ]
}

impl Ppo {
    /// Fresh networks for `spec`, trained with `config`.
    pub fn new(spec: NetworkSpec, config: PpoSection) -> Ppo {
        let device = Device::flex().autodiff();
        // Built before the seeded model (which reseeds burn's generator), so
        // drawing its weights changes nothing.
        let tiny = NetworkSpec {
            obs_dim: 1,
            act_dim: 1,
            hidden: vec![1],
            log_std_init: 0.0,
        };
        let stand_in = ActorCritic::new(&tiny, &device);
        // Fixed parameter ids: the saved optimizer state fits a rebuilt model.
        let (model, _) = renumber_parameters(ActorCritic::seeded(&spec, &device, config.seed), 1);
        Ppo {
            model,
            actor_optim: adam(&config),
            critic_optim: adam(&config),
            device,
            fused: config
                .fused_update
                .then(|| FusedStep::new(config.learner_threads)),
            minibatch: std::sync::Arc::default(),
            stand_in,
            lr: LearningRate::new(&config),
            config,
            spec,
        }
    }

    /// The learning rate and its schedule's state.
    pub fn lr(&self) -> &LearningRate {
        &self.lr
    }

    /// The same, to move it (before an update) or restore it (on resume).
    pub fn lr_mut(&mut self) -> &mut LearningRate {
        &mut self.lr
    }

    /// Clamps the actor's log-std to `ppo.log_std_min` (a projection after the
    /// Adam step; Adam's moments are kept).
    fn floor_log_std(&mut self) {
        let min = self.config.log_std_min as f32;
        let (id, value, mapper) = self.model.actor.log_std.clone().consume();
        let grad = value.is_require_grad();
        let floored = value.clamp_min(min).detach().set_require_grad(grad);
        self.model.actor.log_std = Param::from_mapped_value(id, floored, mapper);
    }

    /// The network shape.
    pub fn spec(&self) -> &NetworkSpec {
        &self.spec
    }

    /// Writes Adam's state (burnpack, one file per network) as
    /// `<dir>/<stem>-actor.bpk` and `<dir>/<stem>-critic.bpk`.
    pub fn save_optimizer(&self, dir: &Path, stem: &str) -> anyhow::Result<()> {
        let [a, c] = optimizer_paths(dir, stem);
        for (optim, path) in [(&self.actor_optim, a), (&self.critic_optim, c)] {
            optim.save(&path).map_err(|e| {
                anyhow::anyhow!(
                    "unable to write the optimizer state {}: {e:?}",
                    path.display()
                )
            })?;
            // On disk before the checkpoint that names it.
            std::fs::File::open(&path)
                .and_then(|f| f.sync_all())
                .map_err(|e| anyhow::anyhow!("unable to flush {}: {e}", path.display()))?;
        }
        Ok(())
    }

    /// Continues from saved parameters (visit order) and Adam states.
    pub fn restore(
        &mut self,
        actor: &[f32],
        critic: &[f32],
        dir: &Path,
        stem: &str,
    ) -> anyhow::Result<()> {
        self.set_parameters(actor, critic);
        let [a, c] = optimizer_paths(dir, stem);
        let load = |path: &Path| {
            adam(&self.config).load(path).map_err(|e| {
                anyhow::anyhow!(
                    "unable to read the optimizer state {}: {e:?}",
                    path.display()
                )
            })
        };
        self.actor_optim = load(&a)?;
        self.critic_optim = load(&c)?;
        Ok(())
    }

    /// Replaces the networks' parameters (flat, in visit order); Adam's state is
    /// kept as it is (fresh for a new run: fine-tuning from a checkpoint).
    pub fn set_parameters(&mut self, actor: &[f32], critic: &[f32]) {
        let model = self.model.clone();
        self.model = ActorCritic {
            actor: load_flat_parameters(model.actor, actor),
            critic: load_flat_parameters(model.critic, critic),
        };
    }

    /// Critic values of normalized observations `[rows, obs_dim]` (no gradients).
    pub fn values(&self, obs: &[f32]) -> Vec<f32> {
        let rows = obs.len() / self.spec.obs_dim;
        if rows == 0 {
            return Vec::new();
        }
        if self.fused.is_some() {
            let critic = Params::of(&self.model.critic);
            let mut tape = Tape::default();
            forward(critic.widths(), &critic.slices(), obs, rows, &mut tape);
            return tape.output().to_vec();
        }
        let critic = self.model.critic.valid();
        let device = Device::flex();
        let v = critic.value(tensor2(obs.to_vec(), rows, self.spec.obs_dim, &device));
        v.into_data().try_to_vec::<f32>().expect("f32 values")
    }

    /// Gathers the rows `chunk` of `batch` into `mb` (its buffers reused),
    /// advantages normalized over the minibatch.
    fn gather(spec: &NetworkSpec, batch: &Batch, chunk: &[usize], mb: &mut Batch) {
        let (od, ad) = (spec.obs_dim, spec.act_dim);
        let rows = chunk.len();
        mb.obs.clear();
        mb.actions.clear();
        mb.log_probs.clear();
        mb.returns.clear();
        mb.advantages.clear();
        for &i in chunk {
            mb.obs.extend_from_slice(&batch.obs[i * od..(i + 1) * od]);
            mb.actions
                .extend_from_slice(&batch.actions[i * ad..(i + 1) * ad]);
            mb.log_probs.push(batch.log_probs[i]);
            mb.returns.push(batch.returns[i]);
            mb.advantages.push(batch.advantages[i]);
        }
        let adv = &mut mb.advantages;
        let mean = adv.iter().sum::<f32>() / rows as f32;
        let std = (adv.iter().map(|a| (a - mean) * (a - mean)).sum::<f32>() / rows as f32).sqrt();
        adv.iter_mut().for_each(|a| *a = (*a - mean) / (std + 1e-8));
    }

    /// Both networks' losses and gradients (clipped) on the gathered
    /// minibatch through the fused kernels.
    fn fused_step(&mut self) -> (ActorStep, CriticStep) {
        let c = &self.config;
        let actor = std::sync::Arc::new(Params::of(&self.model.actor));
        let critic = std::sync::Arc::new(Params::of(&self.model.critic));
        let fused = self.fused.as_mut().expect("fused kernels");
        let mb = std::sync::Arc::clone(&self.minibatch);
        let sums = fused.run(actor.clone(), critic.clone(), mb, c.clip, c.vf_coef);
        let entropy = loss::entropy(actor.slices().last().expect("log-std"));
        // The entropy bonus -ent_coef · H: d/d log σ_j = -ent_coef, once per minibatch.
        let act_dim = self.spec.act_dim;
        let ag = fused.actor_grads();
        let n = ag.len();
        for g in &mut ag[n - act_dim..] {
            *g -= c.ent_coef as f32;
        }
        let sq = |g: &[f32]| g.iter().map(|&x| f64::from(x) * f64::from(x)).sum::<f64>();
        let a_norm = sq(ag);
        let c_norm = sq(fused.critic_grads());
        // The global clip on the flat gradients, before they become tensors.
        if let Some(factor) = clip_factor(a_norm + c_norm, c.max_grad_norm) {
            fused.actor_grads().iter_mut().for_each(|g| *g *= factor);
            fused.critic_grads().iter_mut().for_each(|g| *g *= factor);
        }
        let a_grads = actor.gradients(fused.actor_grads());
        let c_grads = critic.gradients(fused.critic_grads());
        let r = sums.rows as f64;
        let policy_loss = sums.actor.surrogate / r;
        let kl = sums.actor.kl / r;
        let value_loss = sums.value_sq / r;
        let actor_loss = policy_loss - c.ent_coef * entropy;
        (
            ActorStep {
                grads: a_grads,
                norm_sq: a_norm,
                policy_loss: policy_loss as f32,
                entropy: entropy as f32,
                kl: kl as f32,
                clipped: (sums.actor.clipped as f64 / r) as f32,
                finite: actor_loss.is_finite() && kl.is_finite() && a_norm.is_finite(),
            },
            CriticStep {
                grads: c_grads,
                norm_sq: c_norm,
                value_loss: value_loss as f32,
                finite: value_loss.is_finite() && c_norm.is_finite(),
            },
        )
    }

    /// Both networks' losses and gradients (clipped) on the gathered minibatch
    /// through burn's autodiff.
    fn burn_step(&self) -> (ActorStep, CriticStep) {
        let (mut a, mut c) = (
            self.actor_step(&self.minibatch),
            self.critic_step(&self.minibatch),
        );
        if let Some(factor) = clip_factor(a.norm_sq + c.norm_sq, self.config.max_grad_norm) {
            scale(&self.model.actor, &mut a.grads, factor);
            scale(&self.model.critic, &mut c.grads, factor);
        }
        (a, c)
    }

    /// Surrogate and entropy: loss, diagnostics and the actor's gradients.
    fn actor_step(&self, mb: &Batch) -> ActorStep {
        let (c, d) = (&self.config, &self.device);
        let (od, ad, rows) = (self.spec.obs_dim, self.spec.act_dim, mb.log_probs.len());
        let actor = &self.model.actor;
        let mean_t = actor.mean(tensor2(mb.obs.clone(), rows, od, d));
        let logp = actor.log_prob(mean_t, tensor2(mb.actions.clone(), rows, ad, d));
        let log_ratio = logp - tensor1(mb.log_probs.clone(), d);
        let ratio = log_ratio.clone().exp();
        let adv_t = tensor1(mb.advantages.clone(), d);
        let surrogate = (ratio.clone() * adv_t.clone())
            .min_pair(ratio.clone().clamp(1.0 - c.clip, 1.0 + c.clip) * adv_t);
        let policy_loss = -surrogate.mean();
        let entropy = actor.entropy();
        let loss = policy_loss.clone() - entropy.clone() * c.ent_coef;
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
        let grads = GradientsParams::from_grads(loss.backward(), actor);
        let norm_sq = norm_sq(actor, &grads);
        ActorStep {
            finite: loss_value.is_finite() && kl.is_finite() && norm_sq.is_finite(),
            grads,
            norm_sq,
            policy_loss: policy_loss.into_scalar::<f32>(),
            entropy: entropy.into_scalar::<f32>(),
            kl,
            clipped,
        }
    }

    /// Value loss and the critic's gradients.
    fn critic_step(&self, mb: &Batch) -> CriticStep {
        let (c, d) = (&self.config, &self.device);
        let critic = &self.model.critic;
        let rows = mb.log_probs.len();
        let value = critic.value(tensor2(mb.obs.clone(), rows, self.spec.obs_dim, d));
        let value_loss = (value - tensor1(mb.returns.clone(), d)).square().mean();
        let loss = value_loss.clone() * c.vf_coef;
        let loss_value = loss.clone().into_scalar::<f32>();
        let grads = GradientsParams::from_grads(loss.backward(), critic);
        let norm_sq = norm_sq(critic, &grads);
        CriticStep {
            finite: loss_value.is_finite() && norm_sq.is_finite(),
            grads,
            norm_sq,
            value_loss: value_loss.into_scalar::<f32>(),
        }
    }

    /// Runs the epochs over `batch` and returns what happened.
    pub fn update(&mut self, batch: &Batch, rng: &mut impl Rng) -> UpdateStats {
        let n = batch.log_probs.len();
        let mb = self.config.minibatch.min(n).max(1);
        let mut order: Vec<usize> = (0..n).collect();
        let mut stats = UpdateStats::default();
        let mut sums = LossSums::default();
        'epochs: for epoch in 0..self.config.epochs {
            order.shuffle(rng);
            let (mut epoch_kl, mut epoch_count) = (0.0f64, 0usize);
            for chunk in order.chunks(mb) {
                // The helper thread has let go of the last minibatch: unique.
                let m = std::sync::Arc::make_mut(&mut self.minibatch);
                Ppo::gather(&self.spec, batch, chunk, m);
                let (a, c) = if self.fused.is_some() {
                    self.fused_step()
                } else {
                    self.burn_step()
                };
                if !a.finite || !c.finite {
                    stats.skipped += 1;
                    continue;
                }
                let kl = f64::from(a.kl);
                if self.lr.stops(kl) {
                    stats.epochs = epoch;
                    stats.approx_kl = a.kl;
                    break 'epochs;
                }
                let lr = self.lr.rate();
                // Moved out (a stand-in holds the place), not cloned: Adam then
                // holds the only reference to each tensor and updates it in place.
                let stand_in = self.stand_in.clone();
                let ActorCritic { actor, critic } = std::mem::replace(&mut self.model, stand_in);
                let (actor, critic) = (
                    self.actor_optim.step(lr, actor, a.grads),
                    self.critic_optim.step(lr, critic, c.grads),
                );
                self.model = ActorCritic { actor, critic };
                if self.config.log_std_min > f64::NEG_INFINITY {
                    self.floor_log_std();
                }
                sums.add(a.policy_loss, c.value_loss, a.entropy, a.clipped);
                stats.applied += 1;
                stats.samples += chunk.len();
                stats.approx_kl = a.kl;
                epoch_kl += kl;
                epoch_count += 1;
            }
            stats.epochs = epoch + 1;
            self.lr
                .after_epoch((epoch_count > 0).then(|| epoch_kl / epoch_count as f64));
        }
        // Fewer epochs than asked for: the KL stop ended the update.
        self.lr.after_update(
            stats.epochs < self.config.epochs,
            f64::from(stats.approx_kl),
        );
        stats.learning_rate = self.lr.rate();
        if self.fused.is_some() {
            sweep_autodiff_graph(&self.device);
        }
        sums.means_into(&mut stats);
        stats
    }
}

/// burn's autodiff frees the graph entries of dropped tensors only while it
/// runs a `backward`; the fused path never runs one, so the parameter leaves
/// each Adam step makes piled up (the learner grew ~3 MB an update of 8192
/// samples, ~0.4 GB a million env steps). A backward on a one-element graph of
/// its own runs that sweep; the networks are not touched.
fn sweep_autodiff_graph(device: &Device) {
    let x = Tensor::<1>::zeros([1], device).require_grad();
    let _ = x.sum().backward();
}

#[cfg(test)]
pub(crate) mod tests;
