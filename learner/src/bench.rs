//! `learner bench`: the learner's speed with the paper's networks
//! (128-64-64, both actor and critic): PPO training samples per second (forward,
//! backward and Adam over minibatches of a given size, 64 by default) and the latency of one batched actor
//! inference for a worker's environments; with `--validation`, the cost of
//! checking one arriving rollout ([`crate::storage::check_rollout`]).

use crate::batch::Batch;
use crate::ppo::Ppo;
use burn::module::Module;
use burn::prelude::*;
use rand::SeedableRng;
use rfsr_common::config::RunConfig;
use rfsr_common::env::obs_dim;
use rfsr_common::policy::NetworkSpec;
use std::time::Instant;

/// What `learner bench` measures with.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BenchOptions {
    /// Wall-clock budget [s].
    pub seconds: f64,
    /// Minibatch size [samples].
    pub minibatch: usize,
    /// `ppo.fused_adam`.
    pub fused_adam: bool,
    /// `ppo.fused_update`.
    pub fused_update: bool,
    /// `ppo.learner_threads`.
    pub threads: usize,
}

/// Runs both measurements for about `seconds` and returns
/// `(learner_samples_per_s, inference_us_per_batch)`.
pub fn run(o: &BenchOptions) -> (f64, f64) {
    let seconds = o.seconds;
    let mut run = RunConfig::paper();
    run.ppo.epochs = 1;
    run.ppo.target_kl = 1e9;
    run.ppo.minibatch = o.minibatch;
    run.ppo.fused_adam = o.fused_adam;
    run.ppo.fused_update = o.fused_update;
    run.ppo.learner_threads = o.threads;
    let config = run.ppo.clone();
    let spec = NetworkSpec::of(&run);
    let mut ppo = Ppo::new(spec, config.clone());
    let n = 4096;
    let (d, a) = (obs_dim(&run), run.action_dim());
    let mut x = 0.1f32;
    let mut next = || {
        x = (x * 7.31 + 0.17).fract();
        x * 2.0 - 1.0
    };
    let batch = Batch {
        obs: (0..n * d).map(|_| next()).collect(),
        actions: (0..n * a).map(|_| next()).collect(),
        log_probs: (0..n).map(|_| next() - 9.0).collect(),
        advantages: (0..n).map(|_| next()).collect(),
        returns: (0..n).map(|_| next()).collect(),
    };
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    ppo.update(&batch, &mut rng); // warm-up
    let start = Instant::now();
    let mut samples = 0usize;
    while start.elapsed().as_secs_f64() < seconds * 0.7 {
        ppo.update(&batch, &mut rng);
        samples += n;
    }
    let samples_per_s = samples as f64 / start.elapsed().as_secs_f64();
    let actor = ppo.model.actor.valid();
    let envs = config.envs;
    let obs: Vec<f32> = batch.obs[..envs * d].to_vec();
    let start = Instant::now();
    let mut calls = 0usize;
    while start.elapsed().as_secs_f64() < seconds * 0.3 {
        let t = Tensor::<2>::from_data(TensorData::new(obs.clone(), [envs, d]), &Device::flex());
        std::hint::black_box(actor.mean(t).into_data());
        calls += 1;
    }
    let inference_us = start.elapsed().as_secs_f64() * 1e6 / calls as f64;
    (samples_per_s, inference_us)
}

/// The time to validate one rollout of the paper config's worker (512 steps
/// x 4 environments, observations from a real environment stepped with
/// random commands), over about `seconds`: (microseconds per rollout, the
/// rollout's size in bytes).
pub fn validation(seconds: f64) -> anyhow::Result<(f64, usize)> {
    use crate::storage::{check_rollout, Rules};
    use rand::Rng;
    use rfsr_common::env::{Env, ObsBounds};
    use rfsr_common::rollout::{RolloutHeader, RolloutLayout};
    use rfsr_common::transport::Route;
    let config = RunConfig::paper();
    let layout = RolloutLayout {
        envs: config.ppo.envs / 2,
        steps: config.ppo.n_steps,
        obs_dim: obs_dim(&config),
        act_dim: config.action_dim(),
    };
    let mut data = vec![0.0f32; layout.len()];
    let mut env = Env::new(&config, 0, 0)?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let mut action = vec![0.0f32; env.action_dim()];
    let d = layout.obs_dim;
    let rows = layout.envs * layout.steps;
    {
        let r = layout.split_mut(&mut data);
        for row in 0..rows {
            action
                .iter_mut()
                .for_each(|a| *a = rng.random_range(-1.0..1.0));
            env.step(&action)?;
            env.observe(&mut r.obs[row * d..(row + 1) * d]);
        }
        for k in 0..layout.envs {
            env.observe(&mut r.bootstrap_obs[k * d..(k + 1) * d]);
        }
    }
    let rules = Rules {
        bounds: Some(ObsBounds::of(&config)?),
        ..Rules::local(layout, 2)
    };
    let h = RolloutHeader {
        worker: 0,
        envs: layout.envs as u32,
        steps: layout.steps as u32,
        obs_dim: d as u32,
        act_dim: layout.act_dim as u32,
        episodes: 0,
        policy_version: 0,
        sequence: 1,
    };
    check_rollout(&h, &data, Route::Local, &rules, 0, &[0, 0])
        .map_err(|e| anyhow::anyhow!("the bench's rollout failed validation: {e:?}"))?;
    let start = Instant::now();
    let mut n = 0usize;
    while start.elapsed().as_secs_f64() < seconds {
        std::hint::black_box(check_rollout(
            &h,
            std::hint::black_box(&data),
            Route::Local,
            &rules,
            0,
            &[0, 0],
        ))
        .expect("valid");
        n += 1;
    }
    Ok((
        start.elapsed().as_secs_f64() * 1e6 / n as f64,
        data.len() * 4,
    ))
}
