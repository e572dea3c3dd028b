//! The learner's rollout storage: validation of each received rollout, one
//! copy of each accepted sample into a slot, and the assembly of an update's
//! batch (normalized observations, values, GAE) in one canonical order.
//!
//! Canonical order: the rollouts of an update sorted by (worker, sequence),
//! then each rollout's environments in order, then time. Worker k steps the
//! run's environments `k * K .. (k + 1) * K`, so in synchronous PPO (one rollout
//! per worker) this is the run's environment index, then time: the same batch,
//! row for row, whatever the worker count. Values are computed over the whole
//! batch in one pass, the normalizer learns the whole batch at once, and the
//! finished episodes enter the window ordered by (step, environment), so
//! nothing downstream depends on how the environments were split.

use crate::batch::Batch;
use rfsr_common::env::ObsBounds;
use rfsr_common::rl::{gae, GaeInput, RunningNormalizer};
use rfsr_common::rollout::{Episode, RolloutHeader, RolloutLayout, EPISODE_FIELDS};
use rfsr_common::transport::Route;
use std::borrow::Cow;

/// What the pipeline did with the rollouts it saw.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Counters {
    /// Rollouts that passed validation.
    pub accepted: u64,
    /// Rollouts trained on.
    pub trained: u64,
    /// Dropped: wrong dimensions, non-finite values, bad flags, future version.
    pub invalid: u64,
    /// Dropped: collected with a policy older than the allowed lag.
    pub stale: u64,
    /// Dropped: a sequence number already seen (a re-collected rollout).
    pub duplicate: u64,
    /// Workers restarted after dying.
    pub restarts: u64,
    /// Remote workers lost (their liveliness vanished) during training.
    #[serde(default)]
    pub remote_lost: u64,
    /// Largest policy lag seen in a trained rollout.
    pub max_lag: u64,
}

impl Counters {
    /// Rollouts dropped for any reason.
    pub fn dropped(&self) -> u64 {
        self.invalid + self.stale + self.duplicate
    }
}

/// Why a received rollout is not trained on.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Rejection {
    /// Wrong shape, non-finite values, bad flags, an unknown worker, a
    /// version from the future, an observation no env of the run makes:
    /// which, in words.
    Invalid(Cow<'static, str>),
    /// Older than the allowed policy lag.
    Stale,
    /// A sequence number already accepted.
    Duplicate,
}

/// What a rollout must be to be trained on: the run's layout, its worker
/// slots (local ones on the local service, remote ones on the remote one),
/// the allowed lag and what its environments can observe.
#[derive(Clone, Debug)]
pub struct Rules {
    /// The rollouts' layout.
    pub layout: RolloutLayout,
    /// Workers of the run, local and remote.
    pub workers: usize,
    /// The first remote worker's slot (`workers` without remote workers).
    pub first_remote: usize,
    /// Largest policy lag trained on [versions].
    pub max_lag: u64,
    /// What the config's environments can put in an observation (none: only
    /// finiteness is checked).
    pub bounds: Option<ObsBounds>,
}

impl Rules {
    /// Rules for `workers` local workers of `layout` (no remote ones, no
    /// observation bounds), lag 0.
    pub fn local(layout: RolloutLayout, workers: usize) -> Rules {
        Rules {
            layout,
            workers,
            first_remote: workers,
            max_lag: 0,
            bounds: None,
        }
    }
}

/// Checks a rollout received on `route` against the run's `rules`, the
/// current version and the worker's last accepted sequence number. Every
/// field is checked: shape, worker slot (and that it came on its slot's
/// service), episode count, version, sequence, finite values, flags,
/// episode records (success 0 or 1, a length of at least one physics step),
/// and the observations (taken, final and bootstrap) against what the
/// config's environments can produce.
pub fn check_rollout(
    h: &RolloutHeader,
    data: &[f32],
    route: Route,
    rules: &Rules,
    version: u64,
    last_sequence: &[u64],
) -> Result<(), Rejection> {
    let invalid = |why: &'static str| Err(Rejection::Invalid(Cow::Borrowed(why)));
    let layout = &rules.layout;
    let shape = h.envs as usize == layout.envs
        && h.steps as usize == layout.steps
        && h.obs_dim as usize == layout.obs_dim
        && h.act_dim as usize == layout.act_dim
        && data.len() == layout.len();
    if !shape {
        return invalid("a shape that is not the run's");
    }
    let w = h.worker as usize;
    if w >= rules.workers {
        return invalid("a worker slot the run does not have");
    }
    if (route == Route::Remote) != (w >= rules.first_remote) {
        return invalid("a worker slot of the other service (local and remote slots are apart)");
    }
    if h.episodes as usize > layout.envs * layout.steps {
        return invalid("more episodes than steps");
    }
    if h.policy_version > version {
        return invalid("a policy version from the future");
    }
    if version - h.policy_version > rules.max_lag {
        return Err(Rejection::Stale);
    }
    if h.sequence <= last_sequence[w] {
        return Err(Rejection::Duplicate);
    }
    let r = layout.split(data);
    let flag = |x: &f32| *x == 0.0 || *x == 1.0;
    if !data.iter().all(|x| x.is_finite()) {
        return invalid("a value that is not finite");
    }
    if !r.terminated.iter().all(flag) || !r.truncated.iter().all(flag) {
        return invalid("an episode-end flag that is not 0 or 1");
    }
    let ends = r
        .terminated
        .iter()
        .zip(r.truncated)
        .filter(|(a, b)| **a == 1.0 || **b == 1.0)
        .count();
    if ends != h.episodes as usize {
        return invalid("episode records that do not match its episode ends");
    }
    let records = &r.episodes[..EPISODE_FIELDS * h.episodes as usize];
    if !records
        .chunks_exact(EPISODE_FIELDS)
        .all(Episode::valid_record)
    {
        return invalid(
            "an episode record whose length, success or contact is not one an episode has",
        );
    }
    if let Some(bounds) = &rules.bounds {
        let d = layout.obs_dim;
        let finals = r
            .truncated
            .iter()
            .enumerate()
            .filter(|(_, t)| **t == 1.0)
            .map(|(row, _)| &r.final_obs[row * d..(row + 1) * d]);
        for (what, rows) in [("", r.obs), (" (bootstrap)", r.bootstrap_obs)]
            .into_iter()
            .chain(finals.map(|rows| (" (final)", rows)))
        {
            if let Err(entry) = bounds.check(rows) {
                return Err(Rejection::Invalid(Cow::Owned(format!(
                    "an observation{what} no environment of the run makes ({entry})"
                ))));
            }
        }
    }
    Ok(())
}

/// Where a finished episode goes in the window: (the worker's round in the
/// batch, step, global environment index).
type EpisodeKey = (usize, usize, u64);

/// What the assembly of one update's batch found besides the batch.
#[derive(Clone, Debug, Default)]
pub struct Assembled {
    /// Rollouts in the batch.
    pub rollouts: usize,
    /// Environment steps in the batch (its rows).
    pub env_steps: u64,
    /// Largest policy lag among them [versions].
    pub lag: u64,
    /// Episodes that finished in them, ordered by (rollout round, step,
    /// environment).
    pub episodes: Vec<Episode>,
    /// 1 - Var(returns - values) / Var(returns) over the batch.
    pub explained_variance: f64,
}

/// Slots for the rollouts in flight, the rollouts accepted and not yet
/// trained, and the scratch of the batch assembly (reused every update).
#[derive(Debug)]
pub struct RolloutStore {
    rules: Rules,
    slots: Vec<f32>,
    free: Vec<usize>,
    /// Accepted, not yet trained: (slot, header), in arrival order.
    pending: Vec<(usize, RolloutHeader)>,
    /// Taken by the last assembly, freed by [`RolloutStore::release`].
    taken: Vec<(usize, RolloutHeader)>,
    raw_obs: Vec<f32>,
    rewards: Vec<f32>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
    final_rows: Vec<usize>,
    final_obs: Vec<f32>,
    final_values: Vec<f32>,
    bootstrap_obs: Vec<f32>,
}

impl RolloutStore {
    /// Room for every rollout the run's workers may have in flight under
    /// `rules` (asynchronous mode carries rollouts beyond the N of an update
    /// over to the next one).
    pub fn new(rules: Rules) -> RolloutStore {
        let (workers, max_lag) = (rules.workers, rules.max_lag as usize);
        let capacity = workers * (max_lag + 1) + workers;
        RolloutStore {
            slots: vec![0.0; capacity * rules.layout.len()],
            rules,
            free: (0..capacity).rev().collect(),
            pending: Vec::with_capacity(capacity),
            taken: Vec::with_capacity(capacity),
            raw_obs: Vec::new(),
            rewards: Vec::new(),
            terminated: Vec::new(),
            truncated: Vec::new(),
            final_rows: Vec::new(),
            final_obs: Vec::new(),
            final_values: Vec::new(),
            bootstrap_obs: Vec::new(),
        }
    }

    /// Workers of the run, local and remote.
    pub fn workers(&self) -> usize {
        self.rules.workers
    }

    /// Whether an update's rollouts are in: one per worker (synchronous) or
    /// any `workers` within the lag (asynchronous).
    pub fn ready(&self) -> bool {
        self.pending.len() >= self.rules.workers
    }

    /// Drops pending rollouts that aged past the lag at `version` (counted
    /// stale).
    pub fn expire(&mut self, version: u64, counters: &mut Counters) {
        let (max_lag, free) = (self.rules.max_lag, &mut self.free);
        self.pending.retain(|(slot, h)| {
            let fresh = version - h.policy_version <= max_lag;
            if !fresh {
                free.push(*slot);
                counters.stale += 1;
            }
            fresh
        });
    }

    /// Validates a sample received on `route` and, if it passes, copies it
    /// into a slot (the one copy the learner makes) and records its sequence
    /// number. An invalid one is counted and its reason returned (the caller
    /// logs it with the worker's slot and replaces the worker).
    pub fn accept(
        &mut self,
        route: Route,
        h: &RolloutHeader,
        data: &[f32],
        version: u64,
        last_sequence: &mut [u64],
        counters: &mut Counters,
    ) -> Option<Cow<'static, str>> {
        let verdict = check_rollout(h, data, route, &self.rules, version, last_sequence);
        // Synchronous PPO takes one rollout per worker and update.
        let again =
            self.rules.max_lag == 0 && self.pending.iter().any(|(_, x)| x.worker == h.worker);
        match verdict {
            Err(Rejection::Invalid(why)) => {
                counters.invalid += 1;
                return Some(why);
            }
            Err(Rejection::Stale) => counters.stale += 1,
            Err(Rejection::Duplicate) => counters.duplicate += 1,
            Ok(()) if again => counters.duplicate += 1,
            Ok(()) => match self.free.pop() {
                Some(slot) => {
                    let len = self.rules.layout.len();
                    self.slots[slot * len..(slot + 1) * len].copy_from_slice(data);
                    last_sequence[h.worker as usize] = h.sequence;
                    counters.accepted += 1;
                    self.pending.push((slot, *h));
                }
                // More in flight than the lag allows: cannot happen with
                // well-behaved workers; never trained on.
                None => {
                    counters.invalid += 1;
                    return Some("more rollouts in flight than the policy lag allows".into());
                }
            },
        }
        None
    }

    /// Assembles every pending rollout into `batch` in the canonical order
    /// (module doc): observations normalized with `norm` (the statistics the
    /// workers acted with), the critic's `values` in one pass, GAE(γ, λ) per
    /// environment. The rollouts stay in their slots until [`Self::release`].
    pub fn assemble(
        &mut self,
        values: &dyn Fn(&[f32]) -> Vec<f32>,
        norm: &RunningNormalizer,
        version: u64,
        gamma: f32,
        lambda: f32,
        batch: &mut Batch,
    ) -> Assembled {
        self.take_pending();
        let rows = self.taken.len() * self.rules.layout.envs * self.rules.layout.steps;
        self.size_for(rows, batch);
        let mut out = Assembled {
            rollouts: self.taken.len(),
            env_steps: rows as u64,
            ..Assembled::default()
        };
        let mut keyed = Vec::new();
        for b in 0..self.taken.len() {
            let h = self.taken[b].1;
            out.lag = out.lag.max(version - h.policy_version);
            self.copy_rollout(b, batch);
            self.rollout_episodes(b, &mut keyed);
        }
        keyed.sort_by_key(|(key, _)| *key);
        out.episodes = keyed.into_iter().map(|(_, e)| e).collect();
        out.explained_variance = self.advantages(values, norm, gamma, lambda, batch);
        out
    }

    /// Moves the pending rollouts to `taken`, in (worker, sequence) order.
    fn take_pending(&mut self) {
        self.taken.clear();
        self.taken.append(&mut self.pending);
        self.taken.sort_by_key(|(_, h)| (h.worker, h.sequence));
    }

    /// Sizes the batch and the scratch for `rows` rows.
    fn size_for(&mut self, rows: usize, batch: &mut Batch) {
        let l = self.rules.layout;
        let (od, ad) = (l.obs_dim, l.act_dim);
        let envs = self.taken.len() * l.envs;
        batch.obs.resize(rows * od, 0.0);
        batch.actions.resize(rows * ad, 0.0);
        batch.log_probs.resize(rows, 0.0);
        batch.advantages.resize(rows, 0.0);
        batch.returns.resize(rows, 0.0);
        self.raw_obs.resize(rows * od, 0.0);
        self.rewards.resize(rows, 0.0);
        self.terminated.resize(rows, false);
        self.truncated.resize(rows, false);
        self.final_values.clear();
        self.final_values.resize(rows, 0.0);
        self.bootstrap_obs.resize(envs * od, 0.0);
        self.final_rows.clear();
        self.final_obs.clear();
    }

    /// Copies the `b`-th taken rollout from its time-major slot into the
    /// batch's environment-major rows (and the scratch GAE reads).
    fn copy_rollout(&mut self, b: usize, batch: &mut Batch) {
        let l = self.rules.layout;
        let (k, steps, od, ad) = (l.envs, l.steps, l.obs_dim, l.act_dim);
        let slot = self.taken[b].0;
        let data = &self.slots[slot * l.len()..(slot + 1) * l.len()];
        let r = l.split(data);
        for e in 0..k {
            let env = b * k + e;
            for t in 0..steps {
                let (row, i) = (env * steps + t, t * k + e);
                self.raw_obs[row * od..(row + 1) * od]
                    .copy_from_slice(&r.obs[i * od..(i + 1) * od]);
                batch.actions[row * ad..(row + 1) * ad]
                    .copy_from_slice(&r.actions[i * ad..(i + 1) * ad]);
                batch.log_probs[row] = r.log_probs[i];
                self.rewards[row] = r.rewards[i];
                self.terminated[row] = r.terminated[i] > 0.5;
                self.truncated[row] = r.truncated[i] > 0.5;
                if self.truncated[row] {
                    self.final_rows.push(row);
                    self.final_obs
                        .extend_from_slice(&r.final_obs[i * od..(i + 1) * od]);
                }
            }
            self.bootstrap_obs[env * od..(env + 1) * od]
                .copy_from_slice(&r.bootstrap_obs[e * od..(e + 1) * od]);
        }
    }

    /// The episodes the `b`-th taken rollout finished, each keyed by its
    /// place in the window: (the worker's round in this batch, step, global
    /// environment). The j-th episode of a rollout ended at its j-th done
    /// flag, in (step, environment) order.
    fn rollout_episodes(&self, b: usize, keyed: &mut Vec<(EpisodeKey, Episode)>) {
        let l = self.rules.layout;
        let (slot, h) = self.taken[b];
        let round = self.taken[..b]
            .iter()
            .filter(|(_, x)| x.worker == h.worker)
            .count();
        let r = l.split(&self.slots[slot * l.len()..(slot + 1) * l.len()]);
        let global = h.worker as usize * l.envs;
        let mut j = 0;
        for t in 0..l.steps {
            for e in 0..l.envs {
                let i = t * l.envs + e;
                if r.terminated[i] > 0.5 || r.truncated[i] > 0.5 {
                    let record = &r.episodes[EPISODE_FIELDS * j..EPISODE_FIELDS * (j + 1)];
                    let episode = Episode::from_record(record);
                    keyed.push(((round, t, (global + e) as u64), episode));
                    j += 1;
                }
            }
        }
    }

    /// Normalizes the batch's observations, evaluates the critic and writes
    /// the advantages and returns by GAE per environment; returns the
    /// explained variance.
    fn advantages(
        &mut self,
        values: &dyn Fn(&[f32]) -> Vec<f32>,
        norm: &RunningNormalizer,
        gamma: f32,
        lambda: f32,
        batch: &mut Batch,
    ) -> f64 {
        let steps = self.rules.layout.steps;
        let envs = self.taken.len() * self.rules.layout.envs;
        batch.obs.copy_from_slice(&self.raw_obs);
        norm.normalize(&mut batch.obs);
        norm.normalize(&mut self.bootstrap_obs);
        norm.normalize(&mut self.final_obs);
        let v = values(&batch.obs);
        let bootstrap = values(&self.bootstrap_obs);
        for (&row, fv) in self.final_rows.iter().zip(values(&self.final_obs)) {
            self.final_values[row] = fv;
        }
        for env in 0..envs {
            let span = env * steps..(env + 1) * steps;
            gae(
                &GaeInput {
                    rewards: &self.rewards[span.clone()],
                    values: &v[span.clone()],
                    terminated: &self.terminated[span.clone()],
                    truncated: &self.truncated[span.clone()],
                    final_values: &self.final_values[span.clone()],
                    bootstrap: &bootstrap[env..env + 1],
                    envs: 1,
                },
                gamma,
                lambda,
                &mut batch.advantages[span.clone()],
                &mut batch.returns[span],
            );
        }
        explained_variance(&v, &batch.returns)
    }

    /// After the update: the normalizer learns the raw observations of the
    /// batch (in its canonical order, in one merge) and the slots are freed.
    pub fn release(&mut self, norm: &mut RunningNormalizer) {
        norm.update(&self.raw_obs);
        for (slot, _) in self.taken.drain(..) {
            self.free.push(slot);
        }
    }
}

/// 1 - Var(returns - values) / Var(returns) (NaN when the returns are constant).
pub fn explained_variance(values: &[f32], returns: &[f32]) -> f64 {
    let n = returns.len() as f64;
    let var = |xs: &mut dyn Iterator<Item = f64>| {
        let v: Vec<f64> = xs.collect();
        let m = v.iter().sum::<f64>() / n;
        v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / n
    };
    let vr = var(&mut returns.iter().map(|&r| f64::from(r)));
    let vd = var(&mut returns.iter().zip(values).map(|(&r, &v)| f64::from(r - v)));
    if vr == 0.0 {
        f64::NAN
    } else {
        1.0 - vd / vr
    }
}

#[cfg(test)]
mod tests;
