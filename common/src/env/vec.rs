//! K environments stepped as one batch, structure of arrays: observations,
//! rewards and flags in flat buffers the learner (or a rollout message) reads
//! directly. Episodes end and reset automatically; the observation that ended an
//! episode is kept in `final_obs` for bootstrapping truncated episodes. Each
//! environment has its own ChaCha8 stream of one seed, keyed by its global index
//! in the run (a worker steps a contiguous range of the run's environments):
//! same seed and index, same trajectory, bit for bit, whoever steps it.
//! Stepping allocates nothing.

use super::contact::Contact;
use super::reward::Errors;
use super::task::{Env, EnvError, EnvSnapshot};
use crate::config::RunConfig;
use crate::Model;

/// A finished episode's statistics.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EpisodeStats {
    /// Which environment.
    pub env: usize,
    /// Sum of rewards.
    pub ret: f64,
    /// Steps.
    pub length: u32,
    /// Ended by success (terminated) rather than the step cap.
    pub success: bool,
    /// Whether any physics step of it had a penetration (`None` where
    /// `contact.check` is off).
    pub contact: Option<bool>,
}

/// What a [`VecEnv`] continues from: each environment's snapshot and the return
/// of its running episode.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct VecEnvSnapshot {
    /// One per environment.
    pub envs: Vec<EnvSnapshot>,
    /// Running episode returns.
    pub returns: Vec<f64>,
    /// Whether each running episode has touched anything (written only
    /// where one has: a run without contact checks snapshots as before).
    #[serde(default, skip_serializing_if = "none_touched")]
    pub touched: Vec<bool>,
}

fn none_touched(touched: &[bool]) -> bool {
    !touched.contains(&true)
}

/// The batch of environments.
#[derive(Debug)]
pub struct VecEnv {
    envs: Vec<Env>,
    obs_dim: usize,
    act_dim: usize,
    /// Joints of the robot (the torques' row length).
    joints: usize,
    /// Current observations, `[K, obs_dim]` row-major (after any auto-reset).
    pub obs: Vec<f32>,
    /// Observation that ended the episode, `[K, obs_dim]`; meaningful where
    /// `terminated[k] || truncated[k]` after the last step.
    pub final_obs: Vec<f32>,
    /// Rewards of the last step, `[K]`.
    pub rewards: Vec<f64>,
    /// Success on the last step, `[K]`.
    pub terminated: Vec<bool>,
    /// Step cap on the last step, `[K]`.
    pub truncated: Vec<bool>,
    /// Success on the last step (a goal state), `[K]`.
    pub success: Vec<bool>,
    /// Errors after the last step, `[K]` (before any auto-reset).
    pub errors: Vec<Errors>,
    /// Joint torques applied during the last physics step [N m], `[K, joints]`
    /// (every joint of the robot, model order: [`Env::torques`]).
    pub torques: Vec<f64>,
    /// How much the safety layer changed each last command (see
    /// [`StepInfo::shield`](super::StepInfo::shield)), `[K]`.
    pub shield: Vec<f64>,
    /// The last step's distances and penetration (`[contact]`;
    /// [`Contact::NONE`] when not checked), `[K]`.
    pub contact: Vec<Contact>,
    /// Episodes that ended on the last step.
    pub finished: Vec<EpisodeStats>,
    returns: Vec<f64>,
    /// Whether each running episode has touched anything yet.
    touched: Vec<bool>,
}

impl VecEnv {
    /// The environments `range` of a run of `config` (global indices),
    /// environment `g` on stream `g` of `seed`.
    pub fn new(
        config: &RunConfig,
        range: std::ops::Range<usize>,
        seed: u64,
    ) -> Result<VecEnv, EnvError> {
        let model = Model::from_urdf_file(&config.physics.urdf)?;
        let envs = range
            .map(|g| Env::with_model(config, model.clone(), seed, g as u64))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(VecEnv::from_envs(envs))
    }

    /// A batch of given environments (of one config), observed as they are.
    pub fn from_envs(envs: Vec<Env>) -> VecEnv {
        let k = envs.len();
        let d = envs.first().map_or(0, Env::obs_dim);
        let act_dim = envs.first().map_or(0, Env::action_dim);
        let joints = envs.first().map_or(0, |e| e.torques().len());
        let mut v = VecEnv {
            envs,
            obs_dim: d,
            act_dim,
            joints,
            obs: vec![0.0; k * d],
            final_obs: vec![0.0; k * d],
            rewards: vec![0.0; k],
            terminated: vec![false; k],
            truncated: vec![false; k],
            success: vec![false; k],
            errors: vec![Errors::default(); k],
            torques: vec![0.0; k * joints],
            shield: vec![0.0; k],
            contact: vec![Contact::NONE; k],
            finished: Vec::with_capacity(k),
            returns: vec![0.0; k],
            touched: vec![false; k],
        };
        v.observe_all();
        v
    }

    fn observe_all(&mut self) {
        let d = self.obs_dim;
        for (i, env) in self.envs.iter().enumerate() {
            env.observe(&mut self.obs[i * d..(i + 1) * d]);
        }
    }

    /// Starts a new episode in every environment, after `reseed(i, env)` has
    /// had its say on each (e.g. [`Env::reseed`]); running returns restart.
    pub fn reset_all(&mut self, mut reseed: impl FnMut(usize, &mut Env)) {
        for (i, env) in self.envs.iter_mut().enumerate() {
            reseed(i, env);
            env.reset();
        }
        self.returns.fill(0.0);
        self.touched.fill(false);
        self.observe_all();
    }

    /// Number of environments.
    pub fn len(&self) -> usize {
        self.envs.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.envs.is_empty()
    }

    /// Observation length.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// Action length (per environment).
    pub fn action_dim(&self) -> usize {
        self.act_dim
    }

    /// The environments (read-only).
    pub fn envs(&self) -> &[Env] {
        &self.envs
    }

    /// Every environment succeeds at curriculum stage `stage`'s thresholds
    /// ([`Env::set_stage`]).
    pub fn set_stage(&mut self, stage: usize) {
        self.envs.iter_mut().for_each(|e| e.set_stage(stage));
    }

    /// What the next steps depend on.
    pub fn snapshot(&self) -> VecEnvSnapshot {
        VecEnvSnapshot {
            envs: self.envs.iter().map(Env::snapshot).collect(),
            returns: self.returns.clone(),
            touched: self.touched.clone(),
        }
    }

    /// Continues from `snap` (same config and number of environments).
    pub fn restore(&mut self, snap: &VecEnvSnapshot) -> Result<(), EnvError> {
        if snap.envs.len() != self.envs.len() || snap.returns.len() != self.envs.len() {
            return Err(EnvError::SnapshotEnvs {
                got: snap.envs.len(),
                expected: self.envs.len(),
            });
        }
        let d = self.obs_dim;
        for (i, (env, s)) in self.envs.iter_mut().zip(&snap.envs).enumerate() {
            env.restore(s)?;
            env.observe(&mut self.obs[i * d..(i + 1) * d]);
        }
        self.returns.copy_from_slice(&snap.returns);
        self.touched.fill(false);
        for (t, &s) in self.touched.iter_mut().zip(&snap.touched) {
            *t = s;
        }
        Ok(())
    }

    /// Steps every environment with its row of `actions` (`[K, action_dim]`,
    /// row-major).
    /// All actions are checked before any environment moves.
    pub fn step(&mut self, actions: &[f32]) -> Result<(), EnvError> {
        let a = self.act_dim;
        if actions.len() != self.envs.len() * a {
            return Err(EnvError::ActionLength {
                got: actions.len(),
                expected: self.envs.len() * a,
            });
        }
        if let Some((index, &value)) = actions.iter().enumerate().find(|(_, a)| !a.is_finite()) {
            return Err(EnvError::NonFiniteAction { index, value });
        }
        self.finished.clear();
        let (d, j) = (self.obs_dim, self.joints);
        for (i, env) in self.envs.iter_mut().enumerate() {
            let info = env.step(&actions[i * a..(i + 1) * a])?;
            self.rewards[i] = info.reward;
            self.terminated[i] = info.terminated;
            self.truncated[i] = info.truncated;
            self.success[i] = info.success;
            self.errors[i] = info.errors;
            self.shield[i] = info.shield;
            self.contact[i] = info.contact;
            self.torques[i * j..(i + 1) * j].copy_from_slice(env.torques());
            self.returns[i] += info.reward;
            self.touched[i] |= info.contact.touching();
            let row = i * d..(i + 1) * d;
            if info.terminated || info.truncated {
                env.observe(&mut self.final_obs[row.clone()]);
                self.finished.push(EpisodeStats {
                    env: i,
                    ret: self.returns[i],
                    length: env.steps(),
                    success: info.success,
                    contact: env.collision_set().is_some().then_some(self.touched[i]),
                });
                self.returns[i] = 0.0;
                self.touched[i] = false;
                env.reset();
            }
            env.observe(&mut self.obs[row]);
        }
        Ok(())
    }
}
