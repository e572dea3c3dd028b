//! `learner eval`: runs a trained policy (deterministic: the Gaussian's mean) or
//! the model-based baseline for N episodes on the same starts, writes one CSV
//! trajectory per episode and returns the summary.

use crate::checkpoint::Checkpoint;
use anyhow::Context;
use burn::prelude::*;
use rfsr_common::env::{BaselineController, BaselineGains, Env, EnvConfig, ACTION_DIM};
use rfsr_common::policy::Actor;
use rfsr_common::rl::RunningNormalizer;
use std::io::Write;
use std::path::Path;

/// Who acts.
pub enum Controller {
    /// A trained policy and its normalizer.
    Policy(Actor, RunningNormalizer),
    /// The model-based baseline.
    Baseline,
}

impl Controller {
    /// A policy from a checkpoint file.
    pub fn from_checkpoint(path: &Path) -> anyhow::Result<Controller> {
        let c = Checkpoint::load(path)?;
        Ok(Controller::Policy(c.actor(), c.normalizer()))
    }
}

/// The summary line of `learner eval`.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Summary {
    /// Episodes run.
    pub episodes: usize,
    /// Fraction that reached the goal.
    pub success_rate: f64,
    /// Mean steps of the successful episodes (NaN if none).
    pub mean_steps_to_goal: f64,
    /// Largest base attitude error over all episodes [rad].
    pub max_base_angle: f64,
    /// Mean final position error [m].
    pub mean_final_position_error: f64,
}

const HEADER: &str = "step,e_p,e_ee,e_b,ee_x,ee_y,ee_z,target_x,target_y,target_z,base_x,base_y,base_z,\
base_qx,base_qy,base_qz,base_qw,a0,a1,a2,a3,a4,a5,a6,a7,a8,tau0,tau1,tau2,tau3,tau4,tau5,tau6,tau7,tau8";

/// Runs `episodes` episodes with seeds `seed, seed+1, ...` (same starts for any
/// controller); with `out`, writes `episode_<k>.csv` there.
pub fn evaluate(
    config: &EnvConfig,
    controller: &Controller,
    episodes: usize,
    seed: u64,
    out: Option<&Path>,
) -> anyhow::Result<Summary> {
    if let Some(dir) = out {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("unable to create {}", dir.display()))?;
    }
    let (mut successes, mut steps_sum, mut max_base, mut final_pos) = (0usize, 0f64, 0f64, 0f64);
    for ep in 0..episodes {
        let mut env =
            Env::new(config, seed + ep as u64, 0).context("unable to build the environment")?;
        let mut baseline = BaselineController::new(&env, BaselineGains::default());
        let mut obs = vec![0.0f32; env.obs_dim()];
        let mut csv = match out {
            Some(dir) => Some(std::io::BufWriter::new(std::fs::File::create(
                dir.join(format!("episode_{ep}.csv")),
            )?)),
            None => None,
        };
        if let Some(w) = csv.as_mut() {
            writeln!(w, "{HEADER}")?;
        }
        loop {
            let action: [f32; ACTION_DIM] = match controller {
                Controller::Baseline => baseline.action(&mut env),
                Controller::Policy(actor, norm) => {
                    env.observe(&mut obs);
                    norm.normalize(&mut obs);
                    let t = Tensor::<2>::from_data(
                        TensorData::new(obs.clone(), [1, obs.len()]),
                        &Device::flex(),
                    );
                    let mean = actor.mean(t).into_data().try_to_vec::<f32>().expect("f32");
                    std::array::from_fn(|j| mean[j].clamp(-1.0, 1.0))
                }
            };
            let info = env.step(&action)?;
            max_base = max_base.max(info.errors.base);
            if let Some(w) = csv.as_mut() {
                let tool = env.tool_pose().trans;
                let (target, _) = env.target();
                let q = &env.state().q;
                let e = info.errors;
                let mut row = vec![
                    env.steps() as f64,
                    e.position,
                    e.orientation,
                    e.base,
                    tool.x,
                    tool.y,
                    tool.z,
                    target.x,
                    target.y,
                    target.z,
                ];
                row.extend_from_slice(&q.as_slice()[..7]);
                row.extend(action.iter().map(|&a| f64::from(a)));
                row.extend_from_slice(&info.torques);
                let line: Vec<String> = row.iter().map(|x| format!("{x}")).collect();
                writeln!(w, "{}", line.join(","))?;
            }
            if info.terminated || info.truncated {
                if info.terminated {
                    successes += 1;
                    steps_sum += f64::from(env.steps());
                }
                final_pos += info.errors.position;
                break;
            }
        }
    }
    let n = episodes.max(1) as f64;
    Ok(Summary {
        episodes,
        success_rate: successes as f64 / n,
        mean_steps_to_goal: if successes > 0 {
            steps_sum / successes as f64
        } else {
            f64::NAN
        },
        max_base_angle: max_base,
        mean_final_position_error: final_pos / n,
    })
}
