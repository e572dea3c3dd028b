//! Single-process PPO training: one batch of environments, rollouts of
//! `n_steps` per environment, GAE, the PPO update, metrics as JSON lines.
//!
//! Stages per update: collect (normalize → actor → sample → env step) →
//! values (critic over the whole rollout in one batch) → GAE → update →
//! normalizer update → metrics.

use crate::checkpoint::Checkpoint;
use crate::ppo::{Batch, Ppo, UpdateStats};
use anyhow::Context;
use burn::module::Module;
use burn::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rfsr_common::env::{EnvConfig, VecEnv, ACTION_DIM};
use rfsr_common::policy::{Actor, NetworkSpec};
use rfsr_common::rl::{gae, GaeInput, RunningNormalizer};
use std::io::Write;
use std::path::Path;
use std::time::Instant;

/// One line of the metrics file.
#[derive(Clone, Debug, serde::Serialize)]
pub struct UpdateRecord {
    /// Update index (1-based).
    pub update: usize,
    /// Environment steps so far (all environments).
    pub env_steps: u64,
    /// Episodes finished so far.
    pub episodes: u64,
    /// Mean return of the episodes finished in this rollout (NaN if none).
    pub mean_return: f64,
    /// Mean length of those episodes [steps].
    pub mean_length: f64,
    /// Fraction of them that ended in success.
    pub success_rate: f64,
    /// Losses and diagnostics of the update.
    #[serde(flatten)]
    pub losses: LossRecord,
    /// Environment steps per second so far.
    pub steps_per_s: f64,
}

/// The update's diagnostics under cleanrl's names.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct LossRecord {
    /// Clipped surrogate loss.
    #[serde(rename = "losses/policy_loss")]
    pub policy_loss: f32,
    /// Value loss.
    #[serde(rename = "losses/value_loss")]
    pub value_loss: f32,
    /// Policy entropy.
    #[serde(rename = "losses/entropy")]
    pub entropy: f32,
    /// Approximate KL of the last minibatch.
    #[serde(rename = "losses/approx_kl")]
    pub approx_kl: f32,
    /// Fraction of clipped ratios.
    #[serde(rename = "losses/clipfrac")]
    pub clip_fraction: f32,
    /// Epochs run before the KL stop.
    pub epochs: usize,
    /// Minibatches skipped (non-finite).
    pub skipped: usize,
}

impl From<UpdateStats> for LossRecord {
    fn from(s: UpdateStats) -> Self {
        LossRecord {
            policy_loss: s.policy_loss,
            value_loss: s.value_loss,
            entropy: s.entropy,
            approx_kl: s.approx_kl,
            clip_fraction: s.clip_fraction,
            epochs: s.epochs,
            skipped: s.skipped,
        }
    }
}

/// The result of a training run.
#[derive(Clone, Debug)]
pub struct Outcome {
    /// Environment steps taken.
    pub env_steps: u64,
    /// Updates done.
    pub updates: usize,
    /// Wall-clock seconds.
    pub wall_s: f64,
    /// Episodes finished.
    pub episodes: u64,
    /// Per-update records.
    pub history: Vec<UpdateRecord>,
    /// The last checkpoint written (with a run folder).
    pub checkpoint: Option<std::path::PathBuf>,
}

/// A standard normal sample (Box-Muller).
fn normal(rng: &mut impl Rng) -> f32 {
    let u1: f64 = rng.random_range(f64::EPSILON..1.0);
    let u2: f64 = rng.random();
    ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32
}

/// Gaussian log-density, summed (the same formula as `Actor::log_prob`).
fn log_prob(action: &[f32], mean: &[f32], log_std: &[f32]) -> f32 {
    let ln_2pi = (std::f64::consts::TAU).ln() as f32;
    action
        .iter()
        .zip(mean)
        .zip(log_std)
        .map(|((a, m), s)| {
            let z = (a - m) / s.exp();
            -0.5 * z * z - s - 0.5 * ln_2pi
        })
        .sum()
}

/// Actor means for `rows` normalized observations (inference, no autodiff).
fn actor_means(actor: &Actor, obs: &[f32], rows: usize, obs_dim: usize) -> Vec<f32> {
    let t = Tensor::<2>::from_data(
        TensorData::new(obs.to_vec(), [rows, obs_dim]),
        &Device::flex(),
    );
    actor
        .mean(t)
        .into_data()
        .try_to_vec::<f32>()
        .expect("f32 means")
}

/// Trains PPO on `config` for `total_steps` environment steps (all environments
/// together). With a run folder: the config used (`config.toml`), metrics
/// (`metrics.jsonl`) and `checkpoint.json` every `ppo.checkpoint_every` updates and
/// at the end. `progress` prints a line per update to stderr.
pub fn train(
    config: &EnvConfig,
    total_steps: u64,
    run_dir: Option<&Path>,
    progress: bool,
) -> anyhow::Result<Outcome> {
    let p = config.ppo.clone();
    let k = p.envs_per_worker;
    let t_len = p.n_steps;
    let mut envs = VecEnv::new(config, k, p.seed).context("unable to build the environments")?;
    let od = envs.obs_dim();
    let spec = NetworkSpec {
        obs_dim: od,
        act_dim: ACTION_DIM,
        hidden: p.hidden.clone(),
        log_std_init: p.log_std_init as f32,
    };
    let mut ppo = Ppo::new(spec, p.clone());
    let mut norm = RunningNormalizer::new(od, p.obs_clip);
    let mut rng = ChaCha8Rng::seed_from_u64(p.seed ^ 0x9e37_79b9_7f4a_7c15);
    let mut metrics = match run_dir {
        Some(dir) => {
            std::fs::create_dir_all(dir)
                .with_context(|| format!("unable to create the run folder {}", dir.display()))?;
            std::fs::write(
                dir.join("config.toml"),
                toml::to_string(config).context("unable to serialize the config")?,
            )?;
            Some(std::fs::File::create(dir.join("metrics.jsonl"))?)
        }
        None => None,
    };
    let n = t_len * k;
    let mut raw_obs = vec![0.0f32; n * od];
    let mut obs_n = vec![0.0f32; n * od];
    let mut actions = vec![0.0f32; n * ACTION_DIM];
    let mut clipped = vec![0.0f32; k * ACTION_DIM];
    let mut logp = vec![0.0f32; n];
    let mut rewards = vec![0.0f32; n];
    let mut terminated = vec![false; n];
    let mut truncated = vec![false; n];
    let mut final_obs = vec![0.0f32; n * od];
    let start = Instant::now();
    let (mut env_steps, mut episodes) = (0u64, 0u64);
    let mut history = Vec::new();
    let mut update = 0;
    let mut bad_updates = 0;
    let mut checkpoint = None;
    while env_steps < total_steps {
        update += 1;
        let actor = ppo.model.actor.valid();
        let log_std = actor
            .log_std
            .val()
            .into_data()
            .try_to_vec::<f32>()
            .expect("f32");
        let (mut ret_sum, mut len_sum, mut succ, mut fin) = (0.0, 0.0, 0.0, 0u64);
        for t in 0..t_len {
            let rows = t * k * od..(t + 1) * k * od;
            raw_obs[rows.clone()].copy_from_slice(&envs.obs);
            obs_n[rows.clone()].copy_from_slice(&envs.obs);
            norm.normalize(&mut obs_n[rows.clone()]);
            let means = actor_means(&actor, &obs_n[rows], k, od);
            for e in 0..k {
                let i = t * k + e;
                let a = &mut actions[i * ACTION_DIM..(i + 1) * ACTION_DIM];
                for j in 0..ACTION_DIM {
                    a[j] = means[e * ACTION_DIM + j] + log_std[j].exp() * normal(&mut rng);
                    clipped[e * ACTION_DIM + j] = a[j].clamp(-1.0, 1.0);
                }
                logp[i] = log_prob(a, &means[e * ACTION_DIM..(e + 1) * ACTION_DIM], &log_std);
            }
            envs.step(&clipped)
                .context("unable to step the environments")?;
            for e in 0..k {
                let i = t * k + e;
                rewards[i] = envs.rewards[e];
                terminated[i] = envs.terminated[e];
                truncated[i] = envs.truncated[e];
                if truncated[i] {
                    final_obs[i * od..(i + 1) * od]
                        .copy_from_slice(&envs.final_obs[e * od..(e + 1) * od]);
                }
            }
            for ep in &envs.finished {
                ret_sum += ep.ret;
                len_sum += f64::from(ep.length);
                succ += if ep.success { 1.0 } else { 0.0 };
                fin += 1;
            }
        }
        env_steps += n as u64;
        episodes += fin;
        // Values: the whole rollout, the truncated episodes' final observations,
        // and the bootstrap observation, each in one batch.
        let values = ppo.values(&obs_n);
        norm.normalize(&mut final_obs);
        let final_values = ppo.values(&final_obs);
        let mut last = envs.obs.clone();
        norm.normalize(&mut last);
        let bootstrap = ppo.values(&last);
        let (mut adv, mut ret) = (vec![0.0f32; n], vec![0.0f32; n]);
        gae(
            &GaeInput {
                rewards: &rewards,
                values: &values,
                terminated: &terminated,
                truncated: &truncated,
                final_values: &final_values,
                bootstrap: &bootstrap,
                envs: k,
            },
            p.gamma as f32,
            p.gae_lambda as f32,
            &mut adv,
            &mut ret,
        );
        let batch = Batch {
            obs: obs_n.clone(),
            actions: actions.clone(),
            log_probs: logp.clone(),
            advantages: adv,
            returns: ret,
        };
        let stats = ppo.update(&batch, &mut rng);
        norm.update(&raw_obs);
        let f = fin.max(1) as f64;
        let record = UpdateRecord {
            update,
            env_steps,
            episodes,
            mean_return: if fin > 0 { ret_sum / f } else { f64::NAN },
            mean_length: if fin > 0 { len_sum / f } else { f64::NAN },
            success_rate: if fin > 0 { succ / f } else { f64::NAN },
            losses: stats.into(),
            steps_per_s: env_steps as f64 / start.elapsed().as_secs_f64(),
        };
        if let Some(file) = metrics.as_mut() {
            writeln!(file, "{}", serde_json::to_string(&record)?)?;
        }
        if progress {
            eprintln!(
                "update {update}: {env_steps} steps, {:.0} steps/s, return {:.2}, length {:.0}, success {:.2}, kl {:.4}",
                record.steps_per_s, record.mean_return, record.mean_length, record.success_rate, stats.approx_kl
            );
        }
        history.push(record);
        // Minibatches are skipped when non-finite; a run where that persists stops.
        if stats.skipped > 0 && stats.epochs == 0 {
            bad_updates += 1;
            anyhow::ensure!(
                bad_updates < 3,
                "three updates in a row had non-finite losses or gradients; stopping"
            );
        } else {
            bad_updates = 0;
        }
        if let Some(dir) = run_dir {
            if env_steps >= total_steps || update % p.checkpoint_every == 0 {
                let path = dir.join("checkpoint.json");
                Checkpoint::capture(&ppo.model, ppo.spec(), &norm, update, env_steps)
                    .save(&path)?;
                checkpoint = Some(path);
            }
        }
    }
    Ok(Outcome {
        env_steps,
        updates: update,
        wall_s: start.elapsed().as_secs_f64(),
        episodes,
        history,
        checkpoint,
    })
}
