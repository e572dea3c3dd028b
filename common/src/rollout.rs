//! The rollout as it travels from a producer (worker) to the learner: a small
//! `#[repr(C)]` header and one flat `f32` buffer with a fixed layout, written in
//! place by the producer while it steps its environments (the buffer can be a
//! loaned shared-memory slice: no intermediate copy), read in place by the learner.
//!
//! [`RolloutProducer`] owns a worker's environments, its copy of the policy and the
//! normalizer it was shipped with; [`RolloutProducer::collect`] fills one buffer.

use crate::config::RunConfig;
use crate::env::{EnvError, VecEnv, VecEnvSnapshot};
use crate::policy::{load_flat_parameters, Actor};
use crate::rl::RunningNormalizer;
use burn::prelude::*;
use iceoryx2::prelude::ZeroCopySend;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Fixed-size description of a rollout (travels in front of the buffer).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
pub struct RolloutHeader {
    /// Producing worker.
    pub worker: u32,
    /// Environments in the rollout (K).
    pub envs: u32,
    /// Steps per environment (T).
    pub steps: u32,
    /// Observation length.
    pub obs_dim: u32,
    /// Action length.
    pub act_dim: u32,
    /// Episodes that finished during the rollout.
    pub episodes: u32,
    /// Policy version the actions were sampled with.
    pub policy_version: u64,
    /// Per-worker sequence number.
    pub sequence: u64,
}

/// Entries per finished episode in a rollout: return, length [physics steps],
/// success (0/1), contact (0/1, -1 where not checked) ([`Episode::record`]).
pub const EPISODE_FIELDS: usize = 4;

/// A finished episode as a rollout carries it and the learner's window keeps
/// it. In a rollout it is the record `[return, length, success, contact]`
/// (float32, contact -1 where not checked); in a checkpoint the array
/// `[return, length, success]`, with `contact` (0/1) appended where checked.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(from = "EpisodeRow", into = "EpisodeRow")]
pub struct Episode {
    /// The undiscounted return.
    pub ret: f64,
    /// Length [physics steps].
    pub length: f64,
    /// 1 for a success, 0 otherwise.
    pub success: f64,
    /// Whether any step had a penetration (`None`: `contact.check` off).
    pub contact: Option<bool>,
}

impl Episode {
    /// The episode a rollout's record holds ([`EPISODE_FIELDS`] entries).
    pub fn from_record(record: &[f32]) -> Episode {
        Episode {
            ret: f64::from(record[0]),
            length: f64::from(record[1]),
            success: f64::from(record[2]),
            contact: (record[3] >= 0.0).then_some(record[3] > 0.5),
        }
    }

    /// The rollout record of an episode (float32).
    pub fn record(&self) -> [f32; EPISODE_FIELDS] {
        let contact = self.contact.map_or(-1.0, |c| f32::from(u8::from(c)));
        [
            self.ret as f32,
            self.length as f32,
            self.success as f32,
            contact,
        ]
    }

    /// Whether `record` is one an episode has: a whole length of at least
    /// one step, success 0 or 1, contact -1, 0 or 1.
    pub fn valid_record(record: &[f32]) -> bool {
        let e = Episode::from_record(record);
        e.length >= 1.0
            && e.length.fract() == 0.0
            && (e.success == 0.0 || e.success == 1.0)
            && [-1.0, 0.0, 1.0].contains(&record[3])
    }
}

/// An episode as a checkpoint writes it: three numbers, a fourth where
/// contact was checked (so that a run without the check writes what it
/// always has).
#[derive(serde::Serialize, serde::Deserialize)]
#[serde(untagged)]
enum EpisodeRow {
    Checked(f64, f64, f64, f64),
    Plain(f64, f64, f64),
}

impl From<EpisodeRow> for Episode {
    fn from(row: EpisodeRow) -> Episode {
        let (ret, length, success, contact) = match row {
            EpisodeRow::Checked(r, l, s, c) => (r, l, s, Some(c > 0.5)),
            EpisodeRow::Plain(r, l, s) => (r, l, s, None),
        };
        Episode {
            ret,
            length,
            success,
            contact,
        }
    }
}

impl From<Episode> for EpisodeRow {
    fn from(e: Episode) -> EpisodeRow {
        match e.contact {
            Some(c) => EpisodeRow::Checked(e.ret, e.length, e.success, f64::from(u8::from(c))),
            None => EpisodeRow::Plain(e.ret, e.length, e.success),
        }
    }
}

/// Where each field lives in the flat buffer; rows are time-major (`t * K + k`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RolloutLayout {
    /// K.
    pub envs: usize,
    /// T.
    pub steps: usize,
    /// Observation length.
    pub obs_dim: usize,
    /// Action length.
    pub act_dim: usize,
}

/// Mutable views of the fields of one rollout buffer.
#[derive(Debug)]
pub struct RolloutMut<'a> {
    /// Raw observations the actions were taken in, `[T*K, obs_dim]`.
    pub obs: &'a mut [f32],
    /// Sampled (unclipped) actions, `[T*K, act_dim]`.
    pub actions: &'a mut [f32],
    /// Their log-probabilities, `[T*K]`.
    pub log_probs: &'a mut [f32],
    /// Rewards, `[T*K]`.
    pub rewards: &'a mut [f32],
    /// 1.0 where the step terminated (success), `[T*K]`.
    pub terminated: &'a mut [f32],
    /// 1.0 where the step truncated (cap), `[T*K]`.
    pub truncated: &'a mut [f32],
    /// Raw final observation of truncated steps, `[T*K, obs_dim]`.
    pub final_obs: &'a mut [f32],
    /// Raw observation after the last step, `[K, obs_dim]`.
    pub bootstrap_obs: &'a mut [f32],
    /// Finished episodes: [`EPISODE_FIELDS`] entries each (return, length,
    /// success), at most T*K.
    pub episodes: &'a mut [f32],
}

/// Read-only views (same fields as [`RolloutMut`]).
#[derive(Debug)]
pub struct RolloutRef<'a> {
    /// See [`RolloutMut::obs`].
    pub obs: &'a [f32],
    /// See [`RolloutMut::actions`].
    pub actions: &'a [f32],
    /// See [`RolloutMut::log_probs`].
    pub log_probs: &'a [f32],
    /// See [`RolloutMut::rewards`].
    pub rewards: &'a [f32],
    /// See [`RolloutMut::terminated`].
    pub terminated: &'a [f32],
    /// See [`RolloutMut::truncated`].
    pub truncated: &'a [f32],
    /// See [`RolloutMut::final_obs`].
    pub final_obs: &'a [f32],
    /// See [`RolloutMut::bootstrap_obs`].
    pub bootstrap_obs: &'a [f32],
    /// See [`RolloutMut::episodes`].
    pub episodes: &'a [f32],
}

/// Cuts a buffer into the nine fields, in buffer order, with `split_at` or
/// `split_at_mut`.
macro_rules! split_fields {
    ($buf:expr, $s:expr, $split:ident, $view:ident) => {{
        let s = $s;
        let (obs, rest) = $buf.$split(s[0]);
        let (actions, rest) = rest.$split(s[1]);
        let (log_probs, rest) = rest.$split(s[2]);
        let (rewards, rest) = rest.$split(s[3]);
        let (terminated, rest) = rest.$split(s[4]);
        let (truncated, rest) = rest.$split(s[5]);
        let (final_obs, rest) = rest.$split(s[6]);
        let (bootstrap_obs, episodes) = rest.$split(s[7]);
        $view {
            obs,
            actions,
            log_probs,
            rewards,
            terminated,
            truncated,
            final_obs,
            bootstrap_obs,
            episodes,
        }
    }};
}

impl RolloutLayout {
    /// Field lengths in buffer order.
    fn sizes(&self) -> [usize; 9] {
        let n = self.envs * self.steps;
        [
            n * self.obs_dim,
            n * self.act_dim,
            n,
            n,
            n,
            n,
            n * self.obs_dim,
            self.envs * self.obs_dim,
            EPISODE_FIELDS * n,
        ]
    }

    /// Length of the flat buffer [f32 entries].
    pub fn len(&self) -> usize {
        self.sizes().iter().sum()
    }

    /// Whether the layout is empty.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Splits `buf` (length [`RolloutLayout::len`]) into its fields.
    pub fn split_mut<'a>(&self, buf: &'a mut [f32]) -> RolloutMut<'a> {
        assert_eq!(buf.len(), self.len(), "rollout buffer length");
        split_fields!(buf, self.sizes(), split_at_mut, RolloutMut)
    }

    /// Splits `buf` read-only.
    pub fn split<'a>(&self, buf: &'a [f32]) -> RolloutRef<'a> {
        assert_eq!(buf.len(), self.len(), "rollout buffer length");
        split_fields!(buf, self.sizes(), split_at, RolloutRef)
    }
}

/// A standard normal sample (Box-Muller): the workers' exploration noise.
pub fn normal(rng: &mut impl Rng) -> f32 {
    let u1: f64 = rng.random_range(f64::EPSILON..1.0);
    let u2: f64 = rng.random();
    ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32
}

/// Gaussian log-density summed over entries (the formula of `Actor::log_prob`).
pub fn gaussian_log_prob(action: &[f32], mean: &[f32], log_std: &[f32]) -> f32 {
    let ln_2pi = std::f64::consts::TAU.ln() as f32;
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

/// What a [`RolloutProducer`] continues from after a restart: its environments,
/// its sampling stream and its sequence counter.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ProducerSnapshot {
    /// Worker id.
    pub worker: u32,
    /// Policy version of the last rollout.
    pub policy_version: u64,
    /// Sequence number of the last rollout.
    pub sequence: u64,
    /// The action-sampling streams, one per environment.
    pub rngs: Vec<ChaCha8Rng>,
    /// The environments.
    pub envs: VecEnvSnapshot,
}

/// A worker's environments and its copy of the policy.
#[derive(Debug)]
pub struct RolloutProducer {
    envs: VecEnv,
    actor: Option<(Actor, Vec<f32>)>,
    normalizer: RunningNormalizer,
    version: u64,
    sequence: u64,
    worker: u32,
    steps: usize,
    /// One action-sampling stream per environment (keyed by its global index).
    rngs: Vec<ChaCha8Rng>,
    scratch: Vec<f32>,
    clipped: Vec<f32>,
}

impl RolloutProducer {
    /// Worker `worker`'s environments `envs` (global indices in the run) of
    /// `config`, rollouts of `config.ppo.n_steps` steps. Environment `g` resets
    /// from stream `g` of the run's seed and samples its actions from stream `g`
    /// of a second generator: what an environment does depends on the seed and
    /// its index only, not on which worker steps it.
    pub fn new(
        config: &RunConfig,
        worker: u32,
        envs: std::ops::Range<usize>,
    ) -> Result<Self, EnvError> {
        let seed = config.ppo.seed;
        let rngs = envs
            .clone()
            .map(|g| {
                let mut r = ChaCha8Rng::seed_from_u64(seed ^ 0x9e37_79b9_7f4a_7c15);
                r.set_stream(g as u64);
                r
            })
            .collect();
        let envs = VecEnv::new(config, envs, seed)?;
        let d = envs.obs_dim();
        let k = envs.len();
        let a = envs.action_dim();
        Ok(RolloutProducer {
            normalizer: RunningNormalizer::new(d, config.ppo.obs_clip),
            envs,
            actor: None,
            version: 0,
            sequence: 0,
            worker,
            steps: config.ppo.n_steps,
            rngs,
            scratch: vec![0.0; k * d],
            clipped: vec![0.0; k * a],
        })
    }

    /// The layout of this producer's rollouts.
    pub fn layout(&self) -> RolloutLayout {
        RolloutLayout {
            envs: self.envs.len(),
            steps: self.steps,
            obs_dim: self.envs.obs_dim(),
            act_dim: self.envs.action_dim(),
        }
    }

    /// Installs a new policy (actor and the normalizer it was trained with).
    pub fn set_policy(&mut self, actor: Actor, normalizer: RunningNormalizer, version: u64) {
        let log_std = actor.log_std_values();
        self.actor = Some((actor, log_std));
        self.normalizer = normalizer;
        self.version = version;
    }

    /// Installs flat actor parameters (a [`crate::transport::Weights`] message)
    /// into `template`'s shape.
    pub fn set_flat_policy(
        &mut self,
        template: Actor,
        actor: &[f32],
        normalizer: RunningNormalizer,
        version: u64,
    ) {
        self.set_policy(load_flat_parameters(template, actor), normalizer, version);
    }

    /// The environments succeed at curriculum stage `stage` from the next step
    /// on (`task.success_stages`; the stage travels with the weights).
    pub fn set_stage(&mut self, stage: usize) {
        self.envs.set_stage(stage);
    }

    /// The state the next rollout starts from.
    pub fn snapshot(&self) -> ProducerSnapshot {
        ProducerSnapshot {
            worker: self.worker,
            policy_version: self.version,
            sequence: self.sequence,
            rngs: self.rngs.clone(),
            envs: self.envs.snapshot(),
        }
    }

    /// Continues from `snap` (same config, worker and number of environments).
    pub fn restore(&mut self, snap: &ProducerSnapshot) -> Result<(), EnvError> {
        if snap.rngs.len() != self.rngs.len() {
            return Err(EnvError::SnapshotEnvs {
                got: snap.rngs.len(),
                expected: self.rngs.len(),
            });
        }
        self.envs.restore(&snap.envs)?;
        self.rngs.clone_from(&snap.rngs);
        self.sequence = snap.sequence;
        self.version = snap.policy_version;
        Ok(())
    }

    /// Numbers the next rollout `sequence + 1`: a worker that starts fresh in
    /// place of a lost one continues after what the learner accepted.
    pub fn continue_after(&mut self, sequence: u64) {
        self.sequence = self.sequence.max(sequence);
    }

    /// Steps the environments `steps` times with the current policy, writing the
    /// rollout in place into `buf` (length `layout().len()`). Returns its header.
    pub fn collect(&mut self, buf: &mut [f32]) -> Result<RolloutHeader, EnvError> {
        let layout = self.layout();
        let (k, d, ad) = (layout.envs, layout.obs_dim, layout.act_dim);
        let (actor, log_std) = self.actor.as_ref().expect("set_policy before collect");
        let out = layout.split_mut(buf);
        out.final_obs.fill(0.0);
        let mut episodes = 0usize;
        for t in 0..layout.steps {
            let rows = t * k * d..(t + 1) * k * d;
            out.obs[rows].copy_from_slice(&self.envs.obs);
            self.scratch.copy_from_slice(&self.envs.obs);
            self.normalizer.normalize(&mut self.scratch);
            let input = Tensor::<2>::from_data(
                TensorData::new(self.scratch.clone(), [k, d]),
                &Device::flex(),
            );
            let means = actor
                .mean(input)
                .into_data()
                .try_to_vec::<f32>()
                .expect("f32 means");
            for e in 0..k {
                let i = t * k + e;
                let a = &mut out.actions[i * ad..(i + 1) * ad];
                for j in 0..ad {
                    a[j] = means[e * ad + j] + log_std[j].exp() * normal(&mut self.rngs[e]);
                    self.clipped[e * ad + j] = a[j].clamp(-1.0, 1.0);
                }
                out.log_probs[i] = gaussian_log_prob(a, &means[e * ad..(e + 1) * ad], log_std);
            }
            self.envs.step(&self.clipped)?;
            for e in 0..k {
                let i = t * k + e;
                out.rewards[i] = self.envs.rewards[e] as f32;
                out.terminated[i] = f32::from(u8::from(self.envs.terminated[e]));
                out.truncated[i] = f32::from(u8::from(self.envs.truncated[e]));
                if self.envs.truncated[e] {
                    out.final_obs[i * d..(i + 1) * d]
                        .copy_from_slice(&self.envs.final_obs[e * d..(e + 1) * d]);
                }
            }
            for ep in &self.envs.finished {
                let record = Episode {
                    ret: ep.ret,
                    length: f64::from(ep.length),
                    success: f64::from(u8::from(ep.success)),
                    contact: ep.contact,
                }
                .record();
                out.episodes[EPISODE_FIELDS * episodes..EPISODE_FIELDS * (episodes + 1)]
                    .copy_from_slice(&record);
                episodes += 1;
            }
        }
        out.bootstrap_obs.copy_from_slice(&self.envs.obs);
        out.episodes[EPISODE_FIELDS * episodes..].fill(0.0);
        self.sequence += 1;
        Ok(RolloutHeader {
            worker: self.worker,
            envs: k as u32,
            steps: layout.steps as u32,
            obs_dim: d as u32,
            act_dim: ad as u32,
            episodes: episodes as u32,
            policy_version: self.version,
            sequence: self.sequence,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::NetworkSpec;

    /// An episode reads back from its rollout record and from a checkpoint's
    /// array as it was; a checkpoint writes three numbers where contact was
    /// not checked (what runs without the check always wrote), four where it
    /// was; records with another contact value are not valid.
    #[test]
    fn episode_records_round_trip() {
        for contact in [None, Some(false), Some(true)] {
            let e = Episode {
                ret: -12.5,
                length: 300.0,
                success: 1.0,
                contact,
            };
            assert_eq!(Episode::from_record(&e.record()), e);
            assert!(Episode::valid_record(&e.record()));
            let json = serde_json::to_string(&e).unwrap();
            let expected = match contact {
                None => "[-12.5,300.0,1.0]",
                Some(false) => "[-12.5,300.0,1.0,0.0]",
                Some(true) => "[-12.5,300.0,1.0,1.0]",
            };
            assert_eq!(json, expected);
            assert_eq!(serde_json::from_str::<Episode>(&json).unwrap(), e);
        }
        assert!(!Episode::valid_record(&[0.0, 10.0, 1.0, 0.5]));
        assert!(serde_json::from_str::<Episode>("[1.0,2.0]").is_err());
    }

    /// The sampling-time log-probability equals the network's (the PPO ratio starts
    /// at exactly 1 only if they agree), to 1e-5.
    #[test]
    fn sampling_log_prob_equals_the_networks() {
        let spec = NetworkSpec {
            obs_dim: 4,
            act_dim: 9,
            hidden: vec![8],
            log_std_init: -0.7,
        };
        let actor = Actor::new(&spec, &Device::flex());
        let mean: Vec<f32> = (0..18).map(|i| (i as f32 * 0.37).sin()).collect();
        let act: Vec<f32> = (0..18).map(|i| (i as f32 * 0.11).cos()).collect();
        let log_std = actor.log_std_values();
        let t = |v: &Vec<f32>| {
            Tensor::<2>::from_data(TensorData::new(v.clone(), [2, 9]), &Device::flex())
        };
        let net = actor
            .log_prob(t(&mean), t(&act))
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        for r in 0..2 {
            let here = gaussian_log_prob(
                &act[r * 9..(r + 1) * 9],
                &mean[r * 9..(r + 1) * 9],
                &log_std,
            );
            assert!((here - net[r]).abs() < 1e-5, "{here} vs {}", net[r]);
        }
    }

    /// The split of a run's environments over workers relies on this: the
    /// actor's output for one row does not depend on which other rows share its
    /// batch (8 rows at once = 4 + 4 = 2 x 2 = 8 x 1, bit for bit).
    #[test]
    fn inference_rows_do_not_depend_on_the_batch() {
        let c = RunConfig::paper();
        let spec = NetworkSpec::of(&c);
        let actor = Actor::new(&spec, &Device::flex());
        let d = spec.obs_dim;
        let obs: Vec<f32> = (0..8 * d)
            .map(|i| ((i * 37 % 101) as f32 / 50.0) - 1.0)
            .collect();
        let means = |rows: &[f32]| {
            let n = rows.len() / d;
            let t = Tensor::<2>::from_data(TensorData::new(rows.to_vec(), [n, d]), &Device::flex());
            actor.mean(t).into_data().try_to_vec::<f32>().unwrap()
        };
        let whole = means(&obs);
        for per in [1, 2, 4] {
            let parts: Vec<f32> = obs.chunks(per * d).flat_map(&means).collect();
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&parts), bits(&whole), "batches of {per}");
        }
    }

    /// A producer fills every field: 2 envs x 16 steps with a 10-step cap gives
    /// exactly one truncation per env, its final observation, and two episodes.
    #[test]
    fn producer_fills_the_layout_in_place() {
        let mut c = RunConfig::paper();
        c.task.max_steps = 10;
        c.ppo.n_steps = 16;
        c.ppo.seed = 5;
        let mut p = RolloutProducer::new(&c, 1, 2..4).unwrap();
        let layout = p.layout();
        assert_eq!(
            layout.len(),
            32 * 20 + 32 * 9 + 4 * 32 + 32 * 20 + 2 * 20 + 32 * EPISODE_FIELDS
        );
        let spec = NetworkSpec {
            obs_dim: 20,
            act_dim: 9,
            hidden: vec![8],
            log_std_init: 0.0,
        };
        p.set_policy(
            Actor::new(&spec, &Device::flex()),
            RunningNormalizer::new(20, 10.0),
            7,
        );
        let mut buf = vec![f32::NAN; layout.len()];
        let h = p.collect(&mut buf).unwrap();
        assert_eq!(
            (
                h.worker,
                h.envs,
                h.steps,
                h.episodes,
                h.policy_version,
                h.sequence
            ),
            (1, 2, 16, 2, 7, 1)
        );
        let r = layout.split(&buf);
        assert_eq!(r.truncated.iter().filter(|&&x| x == 1.0).count(), 2);
        assert!(r.terminated.iter().all(|&x| x == 0.0));
        for (i, &t) in r.truncated.iter().enumerate() {
            let row = &r.final_obs[i * 20..(i + 1) * 20];
            assert_eq!(
                t == 1.0,
                row.iter().any(|&x| x != 0.0),
                "final obs only where truncated"
            );
        }
        assert!(r
            .obs
            .iter()
            .chain(r.actions)
            .chain(r.log_probs)
            .chain(r.rewards)
            .all(|x| x.is_finite()));
        // Two truncated episodes of 10 steps, no success, contact not checked.
        assert!(r.episodes[..2 * EPISODE_FIELDS]
            .chunks(EPISODE_FIELDS)
            .all(|e| e[1] == 10.0 && e[2] == 0.0 && e[3] == -1.0));
    }
}
