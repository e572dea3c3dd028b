//! The behaviour-cloning warm start (`ppo.bc_episodes`; DAPG's first stage,
//! Rajeswaran et al. 2018): before a new run's first update, the model-based
//! baseline controller solves episodes from the run's own training starts, and
//! the networks start from it instead of from noise: the observation
//! normalizer learns the baseline's observations, the actor's mean is fitted to
//! its actions and the critic to its discounted returns (mean squared errors,
//! burn's autodiff and Adam). With `ppo.bc_rounds` > 1, DAgger rounds follow:
//! the clone drives, the baseline labels the states it reaches, and the fit
//! repeats on everything so far. PPO then improves on the result.
//!
//! The episodes come from environment seed `ppo.seed` on streams `2^32 + k`:
//! never a training environment's stream (those are the environment indices)
//! nor an evaluation start (seeds `ppo.eval_seed + k`, stream 0). Everything is
//! seeded, so a warm start is the same bit for bit on every run of the config.

use crate::checkpoint::RunState;
use anyhow::Context;
use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams};
use burn::prelude::*;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rfsr_common::config::RunConfig;
use rfsr_common::env::{BaselineController, Env};
use rfsr_common::policy::{flat_parameters, Actor, ActorCritic};
use rfsr_common::rl::RunningNormalizer;

/// The first environment stream of the warm start's episodes.
pub const STREAM_BASE: u64 = 1 << 32;

/// What a warm start did.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct WarmStart {
    /// Per round: (episodes, successful ones) — the baseline's own in round
    /// 0, the clone's (driving) in each DAgger round after it.
    pub rounds: Vec<(usize, usize)>,
    /// (observation, action, return) samples, all rounds.
    pub samples: usize,
    /// Mean squared action error of the actor's mean on all samples, before
    /// and after the last fit [action units²].
    pub action_mse: (f64, f64),
    /// Mean squared error of the critic on the returns, before and after.
    pub value_mse: (f64, f64),
}

/// Labelled episodes as flat rows: raw observations `[n, obs_dim]`, the
/// baseline's actions `[n, 9]`, discounted returns-to-go `[n]` of the
/// episode as driven (a truncated episode's tail is not bootstrapped).
#[derive(Default)]
struct Demonstrations {
    obs: Vec<f32>,
    actions: Vec<f32>,
    returns: Vec<f32>,
    successes: usize,
    episodes: usize,
    /// Steps of the longest episode.
    longest: u32,
}

/// Episodes `first..first + count` (streams `STREAM_BASE + k`), each action
/// labelled by the baseline; driven by the baseline itself, or by `student`
/// (the cloned actor's mean, on observations normalized by its normalizer),
/// whose episodes end after `cap` steps (a lost clone would otherwise fill
/// the samples with thousands of steps of one failure).
fn demonstrate(
    config: &RunConfig,
    first: usize,
    count: usize,
    student: Option<(&Actor, &RunningNormalizer)>,
    cap: u32,
    d: &mut Demonstrations,
) -> anyhow::Result<()> {
    let p = &config.ppo;
    let gamma = p.gamma as f32;
    for k in first..first + count {
        let mut env = Env::new(config, p.seed, STREAM_BASE + k as u64)
            .context("unable to build the warm start's environment")?;
        let mut teacher = BaselineController::new(&env);
        let mut obs = vec![0.0f32; env.obs_dim()];
        let mut rewards = Vec::new();
        loop {
            env.observe(&mut obs);
            let label = teacher.action(&mut env);
            let action: Vec<f32> = match student {
                None => label.clone(),
                Some((actor, norm)) => {
                    rfsr_common::policy::mean_action(actor, norm, &mut obs.clone())
                }
            };
            let info = env.step(&action)?;
            anyhow::ensure!(
                info.reward.is_finite() && label.iter().all(|a| a.is_finite()),
                "the warm start's episode {k} gave a non-finite reward ({}) or baseline action \
                 ({label:?}) at step {}",
                info.reward,
                env.steps()
            );
            d.obs.extend_from_slice(&obs);
            d.actions.extend_from_slice(&label);
            rewards.push(info.reward as f32);
            if info.terminated || info.truncated || env.steps() >= cap {
                d.successes += usize::from(info.success);
                break;
            }
        }
        d.longest = d.longest.max(env.steps());
        d.episodes += 1;
        let start = d.returns.len();
        d.returns.resize(start + rewards.len(), 0.0);
        let mut g = 0.0f32;
        for (i, r) in rewards.iter().enumerate().rev() {
            g = r + gamma * g;
            d.returns[start + i] = g;
        }
    }
    Ok(())
}

fn rows(data: &[f32], idx: &[usize], width: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(idx.len() * width);
    for &i in idx {
        out.extend_from_slice(&data[i * width..(i + 1) * width]);
    }
    out
}

/// Mean squared errors of `(actor mean, critic)` over all samples.
fn errors(
    model: &ActorCritic,
    obs: &[f32],
    actions: &[f32],
    returns: &[f32],
    obs_dim: usize,
) -> (f64, f64) {
    let device = Device::flex();
    let (actor, critic) = (model.actor.valid(), model.critic.valid());
    let n = returns.len();
    let act_dim = actions.len() / n.max(1);
    let (mut a_sum, mut v_sum) = (0.0f64, 0.0f64);
    for chunk in (0..n).collect::<Vec<_>>().chunks(4096) {
        let x = Tensor::<2>::from_data(
            TensorData::new(rows(obs, chunk, obs_dim), [chunk.len(), obs_dim]),
            &device,
        );
        let mean = actor
            .mean(x.clone())
            .into_data()
            .try_to_vec::<f32>()
            .expect("f32");
        let value = critic
            .value(x)
            .into_data()
            .try_to_vec::<f32>()
            .expect("f32");
        let want = rows(actions, chunk, act_dim);
        a_sum += mean
            .iter()
            .zip(&want)
            .map(|(a, b)| f64::from(a - b).powi(2))
            .sum::<f64>();
        v_sum += chunk
            .iter()
            .zip(&value)
            .map(|(&i, v)| f64::from(v - returns[i]).powi(2))
            .sum::<f64>();
    }
    (a_sum / (n * act_dim) as f64, v_sum / n as f64)
}

/// Runs the warm start on a fresh `state` (networks and normalizer).
pub fn warm_start(config: &RunConfig, state: &mut RunState) -> anyhow::Result<WarmStart> {
    let p = &config.ppo;
    let mut d = Demonstrations::default();
    demonstrate(config, 0, p.bc_episodes, None, u32::MAX, &mut d)?;
    // The clone's episodes may run twice the baseline's longest.
    let cap = d.longest.saturating_mul(2);
    anyhow::ensure!(
        !d.returns.is_empty(),
        "the warm start's baseline episodes gave no samples"
    );
    let mut rounds = vec![(d.episodes, d.successes)];
    state.norm.update(&d.obs);
    let device = Device::flex().autodiff();
    let mut model = state.ppo.model.clone();
    let mut fit = Fit {
        actor: AdamConfig::new().with_epsilon(p.adam_eps as f32).init(),
        critic: AdamConfig::new().with_epsilon(p.adam_eps as f32).init(),
        rng: rand_chacha::ChaCha8Rng::seed_from_u64(p.seed ^ 0x7e4c_4e12_bc0f_9a31),
    };
    let (mut action_mse, mut value_mse) = ((0.0, 0.0), (0.0, 0.0));
    for round in 0..p.bc_rounds {
        if round > 0 {
            let (done, won) = (d.episodes, d.successes);
            let actor = model.actor.valid();
            demonstrate(
                config,
                done,
                p.bc_episodes,
                Some((&actor, &state.norm)),
                cap,
                &mut d,
            )?;
            rounds.push((d.episodes - done, d.successes - won));
        }
        let mut obs = d.obs.clone();
        state.norm.normalize(&mut obs);
        let obs_dim = state.ppo.spec().obs_dim;
        let mse = |m: &ActorCritic| errors(m, &obs, &d.actions, &d.returns, obs_dim);
        let before = mse(&model);
        model = fit.epochs(config, model, &obs, &d, &device);
        let after = mse(&model);
        action_mse = (before.0, after.0);
        value_mse = (before.1, after.1);
    }
    state.ppo.set_parameters(
        &flat_parameters(&model.actor),
        &flat_parameters(&model.critic),
    );
    Ok(WarmStart {
        rounds,
        samples: d.returns.len(),
        action_mse,
        value_mse,
    })
}

/// The fit's optimizers and shuffling stream (kept across rounds).
struct Fit {
    actor: burn::optim::ModuleOptimizer,
    critic: burn::optim::ModuleOptimizer,
    rng: rand_chacha::ChaCha8Rng,
}

impl Fit {
    /// `ppo.bc_epochs` passes over all samples: the actor's mean to the
    /// labels, the critic to the returns.
    fn epochs(
        &mut self,
        config: &RunConfig,
        mut model: ActorCritic,
        obs: &[f32],
        d: &Demonstrations,
        device: &Device,
    ) -> ActorCritic {
        let p = &config.ppo;
        let obs_dim = obs.len() / d.returns.len();
        let act_dim = d.actions.len() / d.returns.len();
        let mut order: Vec<usize> = (0..d.returns.len()).collect();
        for _ in 0..p.bc_epochs {
            order.shuffle(&mut self.rng);
            for chunk in order.chunks(p.minibatch.max(1)) {
                let n = chunk.len();
                let x = Tensor::<2>::from_data(
                    TensorData::new(rows(obs, chunk, obs_dim), [n, obs_dim]),
                    device,
                );
                let want = Tensor::<2>::from_data(
                    TensorData::new(rows(&d.actions, chunk, act_dim), [n, act_dim]),
                    device,
                );
                let target = Tensor::<1>::from_data(
                    TensorData::new(rows(&d.returns, chunk, 1), [n]),
                    device,
                );
                let action_loss = (model.actor.mean(x.clone()) - want).square().mean();
                let grads = GradientsParams::from_grads(action_loss.backward(), &model.actor);
                model.actor = self.actor.step(p.bc_learning_rate, model.actor, grads);
                let value_loss = (model.critic.value(x) - target).square().mean();
                let grads = GradientsParams::from_grads(value_loss.backward(), &model.critic);
                model.critic = self.critic.step(p.bc_learning_rate, model.critic, grads);
            }
        }
        model
    }
}
