//! The learner's fused ops on burn's flex backend: the PPO update
//! without burn's per-operation overhead, burn still the framework (its
//! modules hold the parameters, its `GradientsParams` carry the gradients, its
//! `Optimizer` trait steps them, its records save them).
//!
//! - [`mlp`]: the tanh MLP's forward (linear + bias + tanh per layer, the
//!   activations kept) and backward, on the parameters' own storage.
//! - [`loss`]: the PPO losses of a shard of a minibatch with their gradients
//!   by hand (one pass over the rows).
//! - [`update`]: a minibatch as two fixed shards on one or two threads, the
//!   gradients summed and handed to burn.
//! - [`simd`]: the vectorized element-wise passes (tanh), the instruction set
//!   chosen at run time.
//! - [`adam`]: burn's Adam as one pass per tensor, bit for bit.
//!
//! `ppo.fused_update = false` trains with burn's autodiff ops instead (and
//! `ppo.fused_adam = false` with burn's Adam), so the two can be compared
//! (the tests that compare them: `fused_against_burn`, beside [`crate::ppo`]).

pub mod adam;
pub mod loss;
pub mod mlp;
pub mod simd;
pub mod update;

pub use adam::FusedAdam;
