//! Fused Adam on burn's flex backend.
//!
//! [`FusedAdam`] is burn's Adam (`burn-optim` `adam.rs`: moments, bias
//! correction, the same f32 operations in the same order) as one pass over each
//! parameter tensor instead of about twelve tensor operations, each allocating
//! its output. It is a burn [`Optimizer`] whose state is burn's own
//! [`AdamState`], so checkpoints (burnpack records) and exact `--resume` work
//! unchanged, and a run can switch between the two (`ppo.fused_adam`). Tensors
//! that are not contiguous f32 flex tensors take burn's path.

use burn::backend::flex::FlexTensor;
use burn::backend::Flex;
use burn::optim::{Adam, AdamConfig, AdamState, AdaptiveMomentumState, LearningRate, Optimizer};
use burn::prelude::*;

/// Adam (β₁ = 0.9, β₂ = 0.999, no weight decay, no AMSGrad: burn's defaults,
/// which rfsr uses) fused into one loop per parameter tensor.
#[derive(Clone)]
pub struct FusedAdam {
    beta_1: f32,
    beta_2: f32,
    epsilon: f32,
    /// burn's Adam with the same settings, for tensors the fused loop does not
    /// take.
    reference: Adam,
}

impl std::fmt::Debug for FusedAdam {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FusedAdam")
            .field("beta_1", &self.beta_1)
            .field("beta_2", &self.beta_2)
            .field("epsilon", &self.epsilon)
            .finish()
    }
}

impl FusedAdam {
    /// The optimizer burn's `AdamConfig::new().with_epsilon(epsilon)` builds.
    pub fn new(epsilon: f32) -> FusedAdam {
        FusedAdam {
            beta_1: 0.9,
            beta_2: 0.999,
            epsilon,
            reference: AdamConfig::new().with_epsilon(epsilon).build(),
        }
    }
}

/// Whether a flex tensor is f32 laid out contiguously from offset 0 (the fused
/// loop's input).
pub(super) fn contiguous_f32(t: &FlexTensor) -> bool {
    t.as_slice::<f32>().is_some() && t.layout().contiguous_offsets().is_some_and(|(s, _)| s == 0)
}

/// The flex primitive of `t`, or `t` back where it lives on another backend.
/// Converts a clone first and drops the original after, so that the primitive
/// stays uniquely owned (updated in place) when the caller held the only copy.
// The Err side (another backend) never occurs with rfsr's flex-only build; it
// hands the tensor back unboxed rather than allocate on every step.
#[allow(clippy::result_large_err)]
fn flex<const D: usize>(t: Tensor<D>) -> Result<FlexTensor, Tensor<D>> {
    match t.clone().try_into_primitive::<Flex>() {
        Ok(f) => Ok(f),
        Err(_) => Err(t),
    }
}

fn tensor<const D: usize>(t: FlexTensor) -> Tensor<D> {
    Tensor::from_primitive::<Flex>(t)
}

impl Optimizer for FusedAdam {
    type State<const D: usize> = AdamState<D>;

    fn step<const D: usize>(
        &self,
        lr: LearningRate,
        param: Tensor<D>,
        grad: Tensor<D>,
        state: Option<Self::State<D>>,
    ) -> (Tensor<D>, Option<Self::State<D>>) {
        let first = state.is_none();
        let shape = grad.shape();
        let (time, m, v) = match state {
            Some(AdamState {
                momentum:
                    AdaptiveMomentumState {
                        time,
                        moment_1,
                        moment_2,
                        max_moment_2: None,
                    },
            }) => (time + 1, flex(moment_1), flex(moment_2)),
            None => (
                1,
                Ok(FlexTensor::zeros(shape.clone(), burn::tensor::DType::F32)),
                Ok(FlexTensor::zeros(shape, burn::tensor::DType::F32)),
            ),
            // AMSGrad's state: burn's path (rfsr never builds it).
            Some(s) => return self.reference.step(lr, param, grad, Some(s)),
        };
        let (mut p, g, mut m, mut v) = match (flex(param), flex(grad), m, v) {
            (Ok(p), Ok(g), Ok(m), Ok(v)) if [&p, &g, &m, &v].into_iter().all(contiguous_f32) => {
                (p, g, m, v)
            }
            // Another backend or layout: burn's Adam on the same tensors.
            (p, g, m, v) => {
                let back = |x: Result<FlexTensor, Tensor<D>>| x.map_or_else(|t| t, tensor);
                let state = (!first).then(|| {
                    AdamState::new(AdaptiveMomentumState::new(time - 1, back(m), back(v)))
                });
                return self.reference.step(lr, back(p), back(g), state);
            }
        };
        let g = g.as_slice::<f32>().expect("contiguous f32");
        let n = g.len();
        let (b1, b2) = (self.beta_1, self.beta_2);
        let (f1, f2) = (1.0 - b1, 1.0 - b2);
        // burn's bias correction, in f32 as there.
        let t = time as i32;
        let bc2 = (1.0 - b2.powi(t)).sqrt();
        let combined = bc2 / (1.0 - b1.powi(t));
        let eps = self.epsilon * bc2;
        let lr = lr as f32;
        // Copy-on-write: in place where this step holds the only reference.
        let (pm, mm, vm) = (
            &mut p.storage_mut::<f32>()[..n],
            &mut m.storage_mut::<f32>()[..n],
            &mut v.storage_mut::<f32>()[..n],
        );
        for i in 0..n {
            let gi = g[i];
            let (mi, vi) = if first {
                (gi * f1, (gi * gi) * f2)
            } else {
                (mm[i] * b1 + gi * f1, vm[i] * b2 + (gi * gi) * f2)
            };
            mm[i] = mi;
            vm[i] = vi;
            pm[i] -= ((mi * combined) / (vi.sqrt() + eps)) * lr;
        }
        let momentum = AdaptiveMomentumState::new(time, tensor(m), tensor(v));
        (tensor(p), Some(AdamState::new(momentum)))
    }

    fn to_device<const D: usize>(mut state: Self::State<D>, device: &Device) -> Self::State<D> {
        state.momentum = state.momentum.to_device(device);
        state
    }
}

#[cfg(test)]
mod tests {
    //! The fused step equals burn's Adam bit for bit: parameters and both
    //! moments after 100 steps (first step without state included), on a
    //! 2-D and a 1-D tensor with gradients of mixed sign and scale.
    use super::*;

    fn data(n: usize, seed: f32) -> Vec<f32> {
        (0..n)
            .map(|i| (i as f32 * 0.731 + seed).sin() * 10f32.powi((i % 7) as i32 - 3))
            .collect()
    }

    fn run<O>(o: &O) -> Vec<Vec<u32>>
    where
        O: Optimizer<State<2> = AdamState<2>> + Optimizer<State<1> = AdamState<1>>,
    {
        let d = Device::flex();
        let mut out = Vec::new();
        let shape = [6, 5];
        let mut p = Tensor::<2>::from_data(TensorData::new(data(30, 0.1), shape), &d);
        let mut q = Tensor::<1>::from_data(TensorData::new(data(7, 0.4), [7]), &d);
        let (mut sp, mut sq) = (None, None);
        for k in 0..100 {
            let g = Tensor::<2>::from_data(TensorData::new(data(30, k as f32), shape), &d);
            let h = Tensor::<1>::from_data(TensorData::new(data(7, 2.0 + k as f32), [7]), &d);
            (p, sp) = o.step(3e-4, p, g, sp);
            (q, sq) = o.step(1e-2, q, h, sq);
        }
        let bits = |t: Vec<f32>| t.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        let v = |t: Tensor<2>| t.into_data().try_to_vec::<f32>().unwrap();
        let w = |t: Tensor<1>| t.into_data().try_to_vec::<f32>().unwrap();
        let sp = sp.unwrap().momentum;
        let sq = sq.unwrap().momentum;
        out.push(bits(v(p)));
        out.push(bits(v(sp.moment_1)));
        out.push(bits(v(sp.moment_2)));
        out.push(bits(w(q)));
        out.push(bits(w(sq.moment_1)));
        out.push(bits(w(sq.moment_2)));
        out.push(vec![sp.time as u32, sq.time as u32]);
        out
    }

    #[test]
    fn fused_adam_equals_burns_adam_bit_for_bit() {
        let burn = AdamConfig::new().with_epsilon(1e-5).build();
        let fused = FusedAdam::new(1e-5);
        assert_eq!(run(&fused), run(&burn));
    }
}
