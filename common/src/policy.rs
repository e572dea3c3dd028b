//! The policy network, defined once (burn 0.22, CPU backend `flex`) and used both
//! by the learner for training and by workers for inference.
//!
//! Owns [`ActorCritic`]: separate actor and critic MLPs (hidden 128-64-64, tanh),
//! a Gaussian policy with a state-independent log-std, the log-probability and
//! entropy, and the flat `f32` form of the actor's parameters that travels from the
//! learner to the workers (visit order is deterministic).

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param, ParamId};
use burn::nn::{Initializer, Linear, LinearConfig};
use burn::prelude::*;

/// ln(2π).
const LN_2PI: f32 = 1.837_877_1;

/// tanh through the exponential: `1 - 2 / (exp(2x) + 1)` (exact in f32 up to
/// rounding, saturates cleanly to ±1). Measured: the backend's own tanh calls
/// the C library's scalar `tanhf` (via `expm1f`), which took 57 % of the PPO
/// update's time; this form runs on the backend's exp.
fn tanh<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    let e = (x * 2.0).exp();
    (e + 1.0).recip() * -2.0 + 1.0
}

/// A tanh MLP: `sizes[0]` inputs, hidden layers, `sizes.last()` linear outputs.
#[derive(Module, Debug)]
pub struct Mlp {
    layers: Vec<Linear>,
}

impl Mlp {
    /// Layers of the given sizes; the output layer starts `output_gain` times
    /// smaller than the default (small for the actor so early means stay near 0).
    pub fn new(sizes: &[usize], output_gain: f32, device: &Device) -> Mlp {
        let n = sizes.len() - 1;
        let layers = (0..n)
            .map(|i| {
                let config = LinearConfig::new(sizes[i], sizes[i + 1]);
                if i + 1 == n && output_gain != 1.0 {
                    // Uniform with the default (Kaiming) bound times the gain, weights
                    // and bias alike; parameters are created as leaves.
                    let bound = f64::from(output_gain) / (sizes[i] as f64).sqrt();
                    config
                        .with_initializer(Initializer::Uniform {
                            min: -bound,
                            max: bound,
                        })
                        .init(device)
                } else {
                    config.init(device)
                }
            })
            .collect();
        Mlp { layers }
    }

    /// # Shapes
    /// `x`: `[batch, in]` -> `[batch, out]`.
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let n = self.layers.len();
        let mut h = x;
        for (i, l) in self.layers.iter().enumerate() {
            h = l.forward(h);
            if i + 1 < n {
                h = tanh(h);
            }
        }
        h
    }
}

/// Gaussian policy: mean from an MLP, log-std a free parameter per action.
#[derive(Module, Debug)]
pub struct Actor {
    mlp: Mlp,
    /// Log standard deviation per action entry, `[act_dim]`.
    pub log_std: Param<Tensor<1>>,
}

/// One linear layer's parameters (see [`Actor::layers`]).
#[derive(Clone, Debug, PartialEq)]
pub struct LayerWeights {
    /// Input width.
    pub inputs: usize,
    /// Output width.
    pub outputs: usize,
    /// `[inputs, outputs]`, row-major.
    pub weight: Vec<f32>,
    /// `[outputs]`.
    pub bias: Vec<f32>,
}

/// State-value function.
#[derive(Module, Debug)]
pub struct Critic {
    mlp: Mlp,
}

/// Actor and critic (separate networks).
#[derive(Module, Debug)]
pub struct ActorCritic {
    /// The policy.
    pub actor: Actor,
    /// The value function.
    pub critic: Critic,
}

/// Network shape and initialization.
#[derive(Clone, Debug, PartialEq)]
pub struct NetworkSpec {
    /// Observation length.
    pub obs_dim: usize,
    /// Action length.
    pub act_dim: usize,
    /// Hidden layer widths (paper: 128, 64, 64).
    pub hidden: Vec<usize>,
    /// Initial log-std (SB3: 0).
    pub log_std_init: f32,
}

impl NetworkSpec {
    /// The networks a run of `config` trains: its observation, its actions,
    /// `ppo.hidden` and `ppo.log_std_init`.
    pub fn of(config: &crate::config::RunConfig) -> NetworkSpec {
        NetworkSpec {
            obs_dim: crate::env::obs_dim(config),
            act_dim: config.action_dim(),
            hidden: config.ppo.hidden.clone(),
            log_std_init: config.ppo.log_std_init as f32,
        }
    }

    /// The actor's parameter count (what a weights message carries).
    pub fn actor_params(&self) -> usize {
        Actor::new(self, &Device::flex()).num_params()
    }

    /// The actor's parameter count computed from the shape alone, without
    /// building it (each layer's weights and bias, then the log-std); None
    /// where it overflows. What a file claiming a shape is checked against
    /// before anything of that size is allocated.
    pub fn counted_actor_params(&self) -> Option<usize> {
        let sizes: Vec<usize> = std::iter::once(self.obs_dim)
            .chain(self.hidden.iter().copied())
            .chain([self.act_dim])
            .collect();
        sizes.windows(2).try_fold(self.act_dim, |n, w| {
            n.checked_add(w[0].checked_mul(w[1])?.checked_add(w[1])?)
        })
    }
}

/// burn's flex backend draws initial weights from one process-wide generator;
/// seeding and initializing under this lock keeps an initialization from
/// interleaving with another thread's (worker threads, parallel tests).
static INIT: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Builds a module under [`INIT`] and initializes every parameter before the
/// lock is released: burn's initializers are lazy (a parameter draws its values
/// at its first use), so without this the draw would happen later, outside the
/// lock, from a generator another thread may have reseeded (found when two
/// training runs in one test binary diverged).
fn init_locked<T>(build: impl FnOnce() -> T, touch: fn(&T)) -> T {
    let _guard = INIT
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    let m = build();
    touch(&m);
    m
}

/// Forces the lazy initialization of every parameter of `m`.
fn touch<M: Module>(m: &M) {
    m.visit(&mut Touch);
}

/// Reads every float parameter once (forcing lazy initialization).
struct Touch;

impl ModuleVisitor for Touch {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let _ = param.val();
    }
}

impl Actor {
    /// A fresh actor (initial weights from burn's generator, unseeded).
    pub fn new(spec: &NetworkSpec, device: &Device) -> Actor {
        init_locked(|| Actor::build(spec, device), touch)
    }

    fn build(spec: &NetworkSpec, device: &Device) -> Actor {
        let sizes: Vec<usize> = std::iter::once(spec.obs_dim)
            .chain(spec.hidden.iter().copied())
            .chain([spec.act_dim])
            .collect();
        Actor {
            mlp: Mlp::new(&sizes, 0.01, device),
            log_std: Param::from_tensor(Tensor::from_data(
                TensorData::new(vec![spec.log_std_init; spec.act_dim], [spec.act_dim]),
                device,
            )),
        }
    }

    /// # Shapes
    /// `obs`: `[batch, obs_dim]` -> mean `[batch, act_dim]`.
    pub fn mean(&self, obs: Tensor<2>) -> Tensor<2> {
        self.mlp.forward(obs)
    }

    /// Log-density of `actions` under N(mean, exp(log_std)²), summed over entries.
    ///
    /// # Shapes
    /// `mean`, `actions`: `[batch, act_dim]` -> `[batch]`.
    pub fn log_prob(&self, mean: Tensor<2>, actions: Tensor<2>) -> Tensor<1> {
        let log_std = self.log_std.val().unsqueeze::<2>(); // [1, act_dim]
        let z = (actions - mean) / log_std.clone().exp();
        let per = z.square() * -0.5 - log_std - LN_2PI * 0.5;
        per.sum_dim(1).squeeze_dim::<1>(1)
    }

    /// The mean network's layers in order, each as its weight (`[inputs,
    /// outputs]`, row-major: `y = x W + b`) and bias (`[outputs]`): tanh
    /// between them, none after the last. What an exported graph holds.
    pub fn layers(&self) -> Vec<LayerWeights> {
        let values = |d: TensorData| d.try_to_vec::<f32>().expect("f32 parameters");
        self.mlp
            .layers
            .iter()
            .map(|l| {
                let w = l.weight.val();
                let [inputs, outputs] = w.dims();
                LayerWeights {
                    inputs,
                    outputs,
                    weight: values(w.into_data()),
                    bias: l
                        .bias
                        .as_ref()
                        .map_or_else(|| vec![0.0; outputs], |b| values(b.val().into_data())),
                }
            })
            .collect()
    }

    /// The log-std entries [ln(action units)], read out of the tensor.
    pub fn log_std_values(&self) -> Vec<f32> {
        self.log_std
            .val()
            .into_data()
            .try_to_vec::<f32>()
            .expect("f32 log-std")
    }

    /// Entropy of the (state-independent) Gaussian, `[1]`.
    pub fn entropy(&self) -> Tensor<1> {
        (self.log_std.val() + 0.5 + LN_2PI * 0.5).sum()
    }
}

impl Critic {
    /// A fresh critic (initial weights from burn's generator, unseeded).
    pub fn new(spec: &NetworkSpec, device: &Device) -> Critic {
        init_locked(|| Critic::build(spec, device), touch)
    }

    fn build(spec: &NetworkSpec, device: &Device) -> Critic {
        let sizes: Vec<usize> = std::iter::once(spec.obs_dim)
            .chain(spec.hidden.iter().copied())
            .chain([1])
            .collect();
        Critic {
            mlp: Mlp::new(&sizes, 1.0, device),
        }
    }

    /// # Shapes
    /// `obs`: `[batch, obs_dim]` -> `[batch]`.
    pub fn value(&self, obs: Tensor<2>) -> Tensor<1> {
        self.mlp.forward(obs).squeeze_dim::<1>(1)
    }
}

impl ActorCritic {
    /// Fresh networks on `device` (unseeded).
    pub fn new(spec: &NetworkSpec, device: &Device) -> ActorCritic {
        init_locked(|| ActorCritic::build(spec, device), ActorCritic::touch)
    }

    /// Fresh networks on `device`, the same for the same `seed`.
    pub fn seeded(spec: &NetworkSpec, device: &Device, seed: u64) -> ActorCritic {
        init_locked(
            || {
                device.seed(seed);
                ActorCritic::build(spec, device)
            },
            ActorCritic::touch,
        )
    }

    fn build(spec: &NetworkSpec, device: &Device) -> ActorCritic {
        ActorCritic {
            actor: Actor::build(spec, device),
            critic: Critic::build(spec, device),
        }
    }

    fn touch(&self) {
        touch(&self.actor);
        touch(&self.critic);
    }
}

struct Flatten<'a> {
    out: &'a mut Vec<f32>,
}

impl ModuleVisitor for Flatten<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let data = param.val().into_data();
        self.out
            .extend(data.try_to_vec::<f32>().expect("f32 parameters"));
    }
}

struct Unflatten<'a> {
    flat: &'a [f32],
    at: usize,
}

impl ModuleMapper for Unflatten<'_> {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let (id, value, mapper) = param.consume();
        let shape = value.shape();
        let n = shape.num_elements();
        let device = value.device();
        let data = TensorData::new(self.flat[self.at..self.at + n].to_vec(), shape);
        self.at += n;
        let fresh = Tensor::from_data(data, &device).set_require_grad(value.is_require_grad());
        Param::from_mapped_value(id, fresh, mapper)
    }
}

/// Gives parameters the ids `next, next + 1, ...` in visit order.
struct Renumber {
    next: u64,
}

impl ModuleMapper for Renumber {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let (_, value, mapper) = param.consume();
        self.next += 1;
        Param::from_mapped_value(ParamId::from(self.next - 1), value, mapper)
    }
}

/// `module` with parameter ids `first, first + 1, ...` in visit order, so that an
/// optimizer state saved by one process (keyed by id) fits the same network
/// rebuilt by another (`learner train --resume`). Returns the next free id.
pub fn renumber_parameters<M: Module>(module: M, first: u64) -> (M, u64) {
    let mut r = Renumber { next: first };
    let m = module.map(&mut r);
    (m, r.next)
}

/// All float parameters of `module` in visit order.
pub fn flat_parameters<M: Module>(module: &M) -> Vec<f32> {
    let mut out = Vec::new();
    module.visit(&mut Flatten { out: &mut out });
    out
}

/// `module` with its float parameters replaced, in visit order, from `flat`
/// (which must have exactly [`Module::num_params`] entries).
pub fn load_flat_parameters<M: Module>(module: M, flat: &[f32]) -> M {
    assert_eq!(flat.len(), module.num_params(), "flat parameter count");
    module.map(&mut Unflatten { flat, at: 0 })
}

/// A policy's deterministic action: the actor's mean on `obs` (raw; normalized
/// in place by `norm`), clamped to the action range [-1, 1]. What `learner
/// eval`, the warm start's clone and Python's `Policy` apply.
pub fn mean_action(
    actor: &Actor,
    norm: &crate::rl::RunningNormalizer,
    obs: &mut [f32],
) -> Vec<f32> {
    let mut mean = policy_mean(actor, norm, obs);
    mean.iter_mut().for_each(|m| *m = m.clamp(-1.0, 1.0));
    mean
}

/// The Gaussian's mean for `obs` (normalized in place), unclipped.
pub fn policy_mean(
    actor: &Actor,
    norm: &crate::rl::RunningNormalizer,
    obs: &mut [f32],
) -> Vec<f32> {
    norm.normalize(obs);
    let t = Tensor::<2>::from_data(
        TensorData::new(obs.to_vec(), [1, obs.len()]),
        &Device::flex(),
    );
    actor.mean(t).into_data().try_to_vec::<f32>().expect("f32")
}

#[cfg(test)]
mod tests {
    //! Closed forms and the weight round trip (tolerances 1e-5, f32 arithmetic).
    use super::*;

    fn spec() -> NetworkSpec {
        NetworkSpec {
            obs_dim: 5,
            act_dim: 3,
            hidden: vec![16, 8],
            log_std_init: -0.3,
        }
    }

    /// The exp-based tanh equals tanh to 1e-6 on [-20, 20] and saturates to ±1.
    #[test]
    fn the_counted_parameters_are_burns() {
        for (obs_dim, hidden, act_dim) in
            [(20, vec![128, 64, 64], 9), (3, vec![4], 2), (7, vec![], 1)]
        {
            let spec = NetworkSpec {
                obs_dim,
                act_dim,
                hidden,
                log_std_init: 0.0,
            };
            assert_eq!(
                spec.counted_actor_params(),
                Some(spec.actor_params()),
                "{spec:?}"
            );
        }
    }

    #[test]
    fn exp_tanh_equals_tanh() {
        let xs: Vec<f32> = (-400..=400)
            .map(|i| i as f32 * 0.05)
            .chain([-1e4, 1e4])
            .collect();
        let n = xs.len();
        let t = tanh(Tensor::<1>::from_data(
            TensorData::new(xs.clone(), [n]),
            &Device::flex(),
        ));
        for (x, y) in xs.iter().zip(t.into_data().try_to_vec::<f32>().unwrap()) {
            assert!(
                (f64::from(y) - f64::from(*x).tanh()).abs() < 1e-6,
                "tanh({x}) = {y}"
            );
        }
    }

    #[test]
    fn gaussian_log_prob_and_entropy_match_closed_forms() {
        let device = Device::flex();
        let actor = Actor::new(&spec(), &device);
        let mean = Tensor::<2>::from_data(
            TensorData::new(vec![0.1f32, -0.2, 0.3, 0.0, 0.5, -0.5], [2, 3]),
            &device,
        );
        let act = Tensor::<2>::from_data(
            TensorData::new(vec![0.4f32, 0.1, -0.2, 1.0, 0.0, 0.2], [2, 3]),
            &device,
        );
        let lp = actor
            .log_prob(mean, act)
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        let s = (-0.3f64).exp();
        let closed = |a: [f64; 3], m: [f64; 3]| -> f64 {
            (0..3)
                .map(|j| {
                    -0.5 * ((a[j] - m[j]) / s).powi(2)
                        - s.ln()
                        - 0.5 * (2.0 * std::f64::consts::PI).ln()
                })
                .sum()
        };
        assert!((f64::from(lp[0]) - closed([0.4, 0.1, -0.2], [0.1, -0.2, 0.3])).abs() < 1e-5);
        assert!((f64::from(lp[1]) - closed([1.0, 0.0, 0.2], [0.0, 0.5, -0.5])).abs() < 1e-5);
        let h = actor.entropy().into_scalar::<f32>();
        let closed_h = 3.0 * (0.5 + 0.5 * (2.0 * std::f64::consts::PI).ln() + s.ln());
        assert!((f64::from(h) - closed_h).abs() < 1e-5);
    }

    #[test]
    fn flat_weights_round_trip_gives_identical_actions() {
        let device = Device::flex();
        let learner = ActorCritic::new(&spec(), &device.clone().autodiff());
        let flat = flat_parameters(&learner.actor);
        assert_eq!(flat.len(), learner.actor.num_params());
        // Over bytes, as a message would carry them.
        let bytes: Vec<u8> = flat.iter().flat_map(|x| x.to_le_bytes()).collect();
        let back: Vec<f32> = bytes
            .chunks(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        let worker = load_flat_parameters(Actor::new(&spec(), &device), &back);
        assert_eq!(flat_parameters(&worker), flat);
        let obs = vec![0.3f32, -1.0, 0.7, 0.2, 0.0, 1.5, 0.1, -0.4, 0.9, -0.8];
        let a = learner.actor.valid().mean(Tensor::from_data(
            TensorData::new(obs.clone(), [2, 5]),
            &device,
        ));
        let b = worker.mean(Tensor::from_data(TensorData::new(obs, [2, 5]), &device));
        assert_eq!(
            a.into_data().try_to_vec::<f32>().unwrap(),
            b.into_data().try_to_vec::<f32>().unwrap()
        );
    }
}
