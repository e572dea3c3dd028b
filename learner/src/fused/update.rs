//! One PPO minibatch through the fused kernels, on one or two threads.
//!
//! The minibatch is always cut into [`SHARDS`] fixed halves (rows `0..⌈r/2⌉`
//! and the rest); each half runs actor and critic forward and backward
//! (`super::loss`) into its own gradient buffers, and the halves' gradients are
//! added in that order. Whether the halves run on one thread or on two
//! (`ppo.learner_threads`), the arithmetic is the same, so the thread count
//! changes speed, never results (tested bit for bit).
//!
//! The networks' parameters are read in place from burn's flex tensors
//! ([`Params::of`]); the summed gradients go back as burn's `GradientsParams`
//! ([`Params::gradients`]) for burn's `Optimizer` (the fused Adam).
//!
//! The second thread is a helper that lives as long as the learner: it spins
//! for a short while after each half it ran (the next minibatch comes within
//! ~0.1 ms during an update), then parks, so it costs nothing while the
//! workers collect. Both sides yield the core now and then while they wait, so
//! a loaded machine degrades gracefully. Measured and dropped: rayon's `join`
//! lost more to waking its sleeping threads per ~0.3 ms minibatch than the
//! second core gained; the critic's Adam step on the helper beside the actor's
//! was slower too (188 k against 226 k samples/s).

use super::loss::{self, ActorSums, Rows};
use super::mlp::Tape;
use crate::batch::Batch;
use burn::backend::flex::FlexTensor;
use burn::backend::Flex;
use burn::module::{Module, ModuleVisitor, Param, ParamId};
use burn::optim::GradientsParams;
use burn::prelude::*;
use std::sync::atomic::{AtomicU8, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

/// Fixed shards per minibatch.
pub const SHARDS: usize = 2;

/// A module's float parameters in visit order, as flex tensors (shared with
/// the module, not copied).
pub struct Params {
    entries: Vec<(ParamId, Vec<usize>, FlexTensor)>,
    /// The MLP's layer widths `[in, hidden..., out]`, from the 2-D shapes.
    widths: Vec<usize>,
}

impl std::fmt::Debug for Params {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_list()
            .entries(self.entries.iter().map(|(id, s, _)| (id, s)))
            .finish()
    }
}

struct Collect<'a>(&'a mut Vec<(ParamId, Vec<usize>, FlexTensor)>);

impl ModuleVisitor for Collect<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let t = param.val().inner();
        let shape = t.dims().to_vec();
        let t = match t.clone().try_into_primitive::<Flex>() {
            Ok(f) if super::adam::contiguous_f32(&f) => f,
            // A view, another dtype or backend: a contiguous f32 copy.
            _ => FlexTensor::from_data(t.into_data().convert::<f32>()),
        };
        self.0.push((param.id, shape, t));
    }
}

impl Params {
    /// The parameters of `module`.
    pub fn of<M: Module>(module: &M) -> Params {
        let mut entries = Vec::new();
        module.visit(&mut Collect(&mut entries));
        let mut widths = Vec::new();
        for (_, shape, _) in &entries {
            if let [n_in, n_out] = shape[..] {
                if widths.is_empty() {
                    widths.push(n_in);
                }
                widths.push(n_out);
            }
        }
        Params { entries, widths }
    }

    /// The layer widths of the MLP these parameters make up (`[W1, b1, ...,
    /// WL, bL]`, then any 1-D extras such as the log-std): `[in, hidden...,
    /// out]`.
    pub fn widths(&self) -> &[usize] {
        &self.widths
    }

    /// Each parameter's values, visit order.
    pub fn slices(&self) -> Vec<&[f32]> {
        self.entries
            .iter()
            .map(|(_, _, t)| t.as_slice::<f32>().expect("contiguous f32"))
            .collect()
    }

    /// Total number of values.
    pub fn len(&self) -> usize {
        self.entries
            .iter()
            .map(|(_, s, _)| s.iter().product::<usize>())
            .sum()
    }

    /// Whether there are no parameters.
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// The flat gradient `flat` (visit order) as burn gradients keyed by these
    /// parameters' ids.
    pub fn gradients(&self, flat: &[f32]) -> GradientsParams {
        let mut grads = GradientsParams::new();
        let mut at = 0;
        for (id, shape, _) in &self.entries {
            let n: usize = shape.iter().product();
            let data = TensorData::new(flat[at..at + n].to_vec(), shape.clone());
            at += n;
            let t = FlexTensor::from_data(data);
            match shape.len() {
                1 => grads.register::<1>(*id, Tensor::from_primitive::<Flex>(t)),
                2 => grads.register::<2>(*id, Tensor::from_primitive::<Flex>(t)),
                d => panic!("a {d}-D parameter in an MLP"),
            }
        }
        grads
    }
}

/// The rows `r` of a minibatch (observation width `od`, action width `ad`).
fn rows_of(mb: &Batch, r: std::ops::Range<usize>, od: usize, ad: usize) -> Rows<'_, f32> {
    Rows {
        obs: &mb.obs[r.start * od..r.end * od],
        actions: &mb.actions[r.start * ad..r.end * ad],
        old_log_probs: &mb.log_probs[r.clone()],
        advantages: &mb.advantages[r.clone()],
        returns: &mb.returns[r],
    }
}

/// One half's scratch and results.
#[derive(Clone, Debug, Default)]
struct Shard {
    actor_tape: Tape<f32>,
    critic_tape: Tape<f32>,
    actor_grads: Vec<f32>,
    critic_grads: Vec<f32>,
    actor: ActorSums,
    value_sq: f64,
}

/// What one half needs: both networks' parameters, the minibatch, which half.
struct Job {
    actor: Arc<Params>,
    critic: Arc<Params>,
    minibatch: Arc<Batch>,
    shard: usize,
    clip: f64,
    vf_coef: f64,
}

impl Job {
    /// Forward and backward of both networks on this job's half into `s`.
    fn run(&self, s: &mut Shard) {
        let (asizes, csizes) = (self.actor.widths(), self.critic.widths());
        let (od, ad) = (asizes[0], *asizes.last().expect("layers"));
        let (ap, cp) = (self.actor.slices(), self.critic.slices());
        let total = self.minibatch.log_probs.len();
        let rows = rows_of(&self.minibatch, shard_range(total, self.shard), od, ad);
        s.actor_grads.resize(self.actor.len(), 0.0);
        s.critic_grads.resize(self.critic.len(), 0.0);
        s.actor = loss::actor(
            asizes,
            &ap,
            rows,
            total,
            self.clip,
            &mut s.actor_tape,
            &mut s.actor_grads,
        );
        s.value_sq = loss::critic(
            csizes,
            &cp,
            rows,
            total,
            self.vf_coef,
            &mut s.critic_tape,
            &mut s.critic_grads,
        );
    }
}

/// The row range of shard `k` of a minibatch of `rows`.
fn shard_range(rows: usize, k: usize) -> std::ops::Range<usize> {
    let first = rows.div_ceil(SHARDS);
    let start = (k * first).min(rows);
    start..((k + 1) * first).min(rows)
}

const IDLE: u8 = 0;
const READY: u8 = 1;
const DONE: u8 = 2;
const QUIT: u8 = 3;

/// How long the helper spins for the next job before it parks.
const SPIN: Duration = Duration::from_micros(500);

/// What the main thread and the helper share.
struct Shared {
    state: AtomicU8,
    job: Mutex<Option<Job>>,
    shard: Mutex<Shard>,
}

/// The second thread: runs the second half of each minibatch.
struct Helper {
    shared: Arc<Shared>,
    thread: Option<std::thread::JoinHandle<()>>,
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

impl Helper {
    fn start() -> std::io::Result<Helper> {
        let shared = Arc::new(Shared {
            state: AtomicU8::new(IDLE),
            job: Mutex::new(None),
            shard: Mutex::new(Shard::default()),
        });
        let theirs = Arc::clone(&shared);
        let thread = std::thread::Builder::new()
            .name("rfsr-learner-helper".into())
            .spawn(move || Helper::serve(&theirs))?;
        Ok(Helper {
            shared,
            thread: Some(thread),
        })
    }

    /// The helper's loop: wait (spin, then park), run, report.
    fn serve(shared: &Shared) {
        loop {
            let since = Instant::now();
            let mut spins = 0u32;
            loop {
                match shared.state.load(Ordering::Acquire) {
                    READY => break,
                    QUIT => return,
                    _ => {}
                }
                spins += 1;
                if spins % 64 != 0 {
                    std::hint::spin_loop();
                } else if since.elapsed() < SPIN {
                    // Let a thread that shares this core run (a loaded machine).
                    std::thread::yield_now();
                } else {
                    std::thread::park_timeout(Duration::from_millis(5));
                }
            }
            let job = lock(&shared.job).take();
            if let Some(job) = job {
                job.run(&mut lock(&shared.shard));
            }
            // The job's parameter references are gone before the learner's
            // Adam step (which updates in place only what it holds alone).
            shared.state.store(DONE, Ordering::Release);
        }
    }

    fn submit(&self, job: Job) {
        *lock(&self.shared.job) = Some(job);
        self.shared.state.store(READY, Ordering::Release);
        if let Some(t) = &self.thread {
            t.thread().unpark();
        }
    }

    fn wait(&self) -> std::sync::MutexGuard<'_, Shard> {
        let mut spins = 0u32;
        while self.shared.state.load(Ordering::Acquire) != DONE {
            spins += 1;
            if spins % 64 == 0 {
                // The helper may be waiting for this core (a loaded machine).
                std::thread::yield_now();
            } else {
                std::hint::spin_loop();
            }
        }
        self.shared.state.store(IDLE, Ordering::Relaxed);
        lock(&self.shared.shard)
    }
}

impl Drop for Helper {
    fn drop(&mut self) {
        self.shared.state.store(QUIT, Ordering::Release);
        if let Some(t) = self.thread.take() {
            t.thread().unpark();
            let _ = t.join();
        }
    }
}

/// The fused minibatch step: the halves' scratch and, on two threads, the
/// helper.
pub struct FusedStep {
    shards: [Shard; SHARDS],
    helper: Option<Helper>,
}

impl std::fmt::Debug for FusedStep {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FusedStep")
            .field("threads", &self.threads())
            .finish_non_exhaustive()
    }
}

/// What one minibatch gave: sums over its rows (f64) and, in
/// [`FusedStep::actor_grads`] / [`FusedStep::critic_grads`], the gradients.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Sums {
    /// The actor's sums.
    pub actor: ActorSums,
    /// Σ (v - R)².
    pub value_sq: f64,
    /// Rows.
    pub rows: usize,
}

impl FusedStep {
    /// The halves run on `threads` threads (1 or 2; more are not used). A
    /// second thread that cannot be started leaves one (with a warning).
    pub fn new(threads: usize) -> FusedStep {
        let helper = (threads > 1)
            .then(|| {
                Helper::start()
                    .map_err(|e| eprintln!("warning: the learner runs on one thread: {e}"))
                    .ok()
            })
            .flatten();
        FusedStep {
            shards: Default::default(),
            helper,
        }
    }

    /// Threads the halves run on.
    pub fn threads(&self) -> usize {
        if self.helper.is_some() {
            SHARDS
        } else {
            1
        }
    }

    /// Forward and backward of actor (`[W1, b1, ..., log_std]`) and critic over
    /// `minibatch` (advantages already normalized); the gradients are left in [`FusedStep::actor_grads`] and
    /// [`FusedStep::critic_grads`]. Every reference to the parameters taken
    /// here is dropped before it returns.
    pub fn run(
        &mut self,
        actor: Arc<Params>,
        critic: Arc<Params>,
        minibatch: Arc<Batch>,
        clip: f64,
        vf_coef: f64,
    ) -> Sums {
        let total = minibatch.log_probs.len();
        let job = |shard| Job {
            actor: Arc::clone(&actor),
            critic: Arc::clone(&critic),
            minibatch: Arc::clone(&minibatch),
            shard,
            clip,
            vf_coef,
        };
        let [s0, s1] = &mut self.shards;
        match &self.helper {
            Some(helper) if total > 1 => {
                helper.submit(job(1));
                job(0).run(s0);
                std::mem::swap(s1, &mut helper.wait());
            }
            _ => {
                job(0).run(s0);
                job(1).run(s1);
            }
        }
        for (a, b) in s0.actor_grads.iter_mut().zip(&s1.actor_grads) {
            *a += b;
        }
        for (a, b) in s0.critic_grads.iter_mut().zip(&s1.critic_grads) {
            *a += b;
        }
        Sums {
            actor: ActorSums {
                surrogate: s0.actor.surrogate + s1.actor.surrogate,
                kl: s0.actor.kl + s1.actor.kl,
                clipped: s0.actor.clipped + s1.actor.clipped,
            },
            value_sq: s0.value_sq + s1.value_sq,
            rows: total,
        }
    }

    /// The actor's gradient of the last [`FusedStep::run`] (flat, visit order).
    pub fn actor_grads(&mut self) -> &mut [f32] {
        &mut self.shards[0].actor_grads
    }

    /// The critic's gradient of the last [`FusedStep::run`].
    pub fn critic_grads(&mut self) -> &mut [f32] {
        &mut self.shards[0].critic_grads
    }
}
