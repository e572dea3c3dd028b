//! Single-process PPO training: a rollout producer (the same one a worker runs)
//! fills a rollout buffer in place; the learner reads it: rollouts of
//! `n_steps` per environment, GAE, the PPO update, metrics as JSON lines.
//!
//! Stages per update: collect (normalize → actor → sample → env step) →
//! values (critic over the whole rollout in one batch) → GAE → update →
//! normalizer update → metrics.

use crate::checkpoint::Checkpoint;
use crate::ppo::{Batch, Ppo, UpdateStats};
use anyhow::Context;
use burn::module::Module;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rfsr_common::env::{EnvConfig, ACTION_DIM};
use rfsr_common::policy::NetworkSpec;
use rfsr_common::rl::{gae, GaeInput, RunningNormalizer};
use rfsr_common::rollout::RolloutProducer;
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
    /// Mean return of the last (up to) 100 finished episodes (NaN before the first).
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

/// Episodes the reported means run over (stable-baselines3 also uses 100).
const WINDOW: usize = 100;

/// Set by Ctrl-C / SIGTERM (see [`stop_on_signal`]): training ends after the
/// current update with a checkpoint.
static STOP: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// Installs the Ctrl-C / SIGTERM handler that asks [`train`] to stop cleanly.
pub fn stop_on_signal() -> anyhow::Result<()> {
    ctrlc::set_handler(|| STOP.store(true, std::sync::atomic::Ordering::SeqCst))
        .context("unable to install the Ctrl-C handler")
}

/// Trains PPO on `config` for `total_steps` environment steps (all environments
/// together); stops early (with a checkpoint) on Ctrl-C once [`stop_on_signal`]
/// was called. With a run folder: the config used (`config.toml`), metrics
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
    let mut producer = RolloutProducer::new(config, 0, k, p.n_steps, p.seed)
        .context("unable to build the environments")?;
    let layout = producer.layout();
    let od = layout.obs_dim;
    let spec = NetworkSpec {
        obs_dim: od,
        act_dim: ACTION_DIM,
        hidden: p.hidden.clone(),
        log_std_init: p.log_std_init as f32,
    };
    let mut ppo = Ppo::new(spec, p.clone());
    let mut norm = RunningNormalizer::new(od, p.obs_clip);
    let mut rng = ChaCha8Rng::seed_from_u64(p.seed ^ 0x5851_f42d_4c95_7f2d);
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
    let n = layout.steps * k;
    // The rollout buffer (single-process: owned here; across processes: a loaned
    // shared-memory slice with the same layout).
    let mut buffer = vec![0.0f32; layout.len()];
    let start = Instant::now();
    let (mut env_steps, mut episodes) = (0u64, 0u64);
    let mut history = Vec::new();
    let mut update = 0;
    let mut bad_updates = 0;
    let mut checkpoint = None;
    let mut window = std::collections::VecDeque::with_capacity(WINDOW);
    let bar = if progress {
        let bar = indicatif::ProgressBar::new(total_steps);
        bar.set_style(
            indicatif::ProgressStyle::with_template(
                "{bar:30} {pos}/{len} env steps, {per_sec}, ETA {eta} | {msg}",
            )
            .expect("valid template"),
        );
        bar
    } else {
        indicatif::ProgressBar::hidden()
    };
    producer.set_policy(ppo.model.actor.valid(), norm.clone(), 0);
    while env_steps < total_steps && !STOP.load(std::sync::atomic::Ordering::SeqCst) {
        update += 1;
        let header = producer
            .collect(&mut buffer)
            .context("unable to step the environments")?;
        let r = layout.split(&buffer);
        let fin = u64::from(header.episodes);
        for e in r.episodes[..3 * header.episodes as usize].chunks(3) {
            if window.len() == WINDOW {
                window.pop_front();
            }
            window.push_back((f64::from(e[0]), f64::from(e[1]), f64::from(e[2])));
        }
        env_steps += n as u64;
        episodes += fin;
        // Values: the whole rollout, the truncated steps' final observations and
        // the bootstrap observation, each normalized and evaluated in one batch.
        let normalized = |x: &[f32]| {
            let mut v = x.to_vec();
            norm.normalize(&mut v);
            v
        };
        let obs_n = normalized(r.obs);
        let values = ppo.values(&obs_n);
        let final_values = ppo.values(&normalized(r.final_obs));
        let bootstrap = ppo.values(&normalized(r.bootstrap_obs));
        let terminated: Vec<bool> = r.terminated.iter().map(|&x| x > 0.5).collect();
        let truncated: Vec<bool> = r.truncated.iter().map(|&x| x > 0.5).collect();
        let (mut adv, mut ret) = (vec![0.0f32; n], vec![0.0f32; n]);
        gae(
            &GaeInput {
                rewards: r.rewards,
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
            obs: obs_n,
            actions: r.actions.to_vec(),
            log_probs: r.log_probs.to_vec(),
            advantages: adv,
            returns: ret,
        };
        let stats = ppo.update(&batch, &mut rng);
        norm.update(r.obs);
        producer.set_policy(ppo.model.actor.valid(), norm.clone(), update as u64);
        let w = window.len() as f64;
        let mean = |f: fn(&(f64, f64, f64)) -> f64| {
            if w > 0.0 {
                window.iter().map(f).sum::<f64>() / w
            } else {
                f64::NAN
            }
        };
        let record = UpdateRecord {
            update,
            env_steps,
            episodes,
            mean_return: mean(|e| e.0),
            mean_length: mean(|e| e.1),
            success_rate: mean(|e| e.2),
            losses: stats.into(),
            steps_per_s: env_steps as f64 / start.elapsed().as_secs_f64(),
        };
        if let Some(file) = metrics.as_mut() {
            writeln!(file, "{}", serde_json::to_string(&record)?)?;
        }
        bar.set_position(env_steps.min(total_steps));
        bar.set_message(format!(
            "update {update}, return {:.2}, success {:.2}, kl {:.4}",
            record.mean_return, record.success_rate, stats.approx_kl
        ));
        history.push(record);
        // Minibatches are skipped when non-finite (logged); a run where that
        // persists stops.
        if stats.skipped > 0 {
            bar.println(format!(
                "warning: update {update}: {} minibatches skipped (non-finite loss or gradients)",
                stats.skipped
            ));
        }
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
            let stopping = STOP.load(std::sync::atomic::Ordering::SeqCst);
            if env_steps >= total_steps || stopping || update % p.checkpoint_every == 0 {
                let path = dir.join("checkpoint.json");
                Checkpoint::capture(&ppo.model, ppo.spec(), &norm, update, env_steps)
                    .save(&path)?;
                checkpoint = Some(path);
                // Plots are a convenience: a failure is reported, training goes on.
                if let Err(e) = crate::plot::training_curves(dir, &history) {
                    eprintln!("warning: no training-curve plots: {e:#}");
                }
            }
        }
    }
    bar.finish();
    Ok(Outcome {
        env_steps,
        updates: update,
        wall_s: start.elapsed().as_secs_f64(),
        episodes,
        history,
        checkpoint,
    })
}
