//! The global gradient norm: the visitor's sum of squares equals the sum
//! over the flattened gradients (f64, relative 1e-6), and scaling by f
//! scales the norm by f. The KL stop applies no step past the limit; the
//! linear schedule's rates.
//!
//! Also the test-only views of [`Ppo`] the other tests use (its gradients
//! flat, one minibatch's gradients).
use super::*;
use crate::schedule::MIN_LR_FACTOR;
use rand::SeedableRng;
use rfsr_common::config::{LrSchedule, RunConfig};

/// One minibatch's gradients (flat, clipped, in visit order) and losses.
#[derive(Debug)]
pub(crate) struct MinibatchGradients {
    /// The actor's gradient.
    pub actor: Vec<f32>,
    /// The critic's gradient.
    pub critic: Vec<f32>,
    /// The clipped surrogate's loss.
    pub policy_loss: f32,
    /// The value loss.
    pub value_loss: f32,
    /// The policy's entropy (mean over the rows).
    pub entropy: f32,
    /// The approximate KL before the step.
    pub kl: f32,
    /// The fraction of rows whose ratio was clipped.
    pub clipped: f32,
}

/// A module's gradients in visit order, flat (tests).
pub(crate) fn flat_grads<M: Module>(module: &M, grads: &GradientsParams) -> Vec<f32> {
    struct Collect<'a>(&'a GradientsParams, Vec<f32>);
    impl ModuleVisitor for Collect<'_> {
        fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
            let g = self
                .0
                .get::<D>(p.id)
                .expect("a gradient for every parameter");
            self.1.extend(g.into_data().try_to_vec::<f32>().unwrap());
        }
    }
    let mut c = Collect(grads, Vec::new());
    module.visit(&mut c);
    c.1
}

impl Ppo {
    /// The whole of `batch` as one minibatch (fused or burn's path, as
    /// configured).
    pub(crate) fn minibatch_gradients(&mut self, batch: &Batch) -> MinibatchGradients {
        let chunk: Vec<usize> = (0..batch.log_probs.len()).collect();
        Ppo::gather(
            &self.spec,
            batch,
            &chunk,
            std::sync::Arc::make_mut(&mut self.minibatch),
        );
        let (a, c) = if self.fused.is_some() {
            self.fused_step()
        } else {
            self.burn_step()
        };
        MinibatchGradients {
            actor: flat_grads(&self.model.actor, &a.grads),
            critic: flat_grads(&self.model.critic, &c.grads),
            policy_loss: a.policy_loss,
            value_loss: c.value_loss,
            entropy: a.entropy,
            kl: a.kl,
            clipped: a.clipped,
        }
    }
}

fn tiny_batch(spec: &NetworkSpec, rows: usize, old_log_prob: f32) -> Batch {
    Batch {
        obs: (0..rows * spec.obs_dim)
            .map(|i| (i % 7) as f32 * 0.1)
            .collect(),
        actions: vec![0.0; rows * spec.act_dim],
        log_probs: vec![old_log_prob; rows],
        advantages: (0..rows).map(|i| i as f32 / 7.0 - 2.0).collect(),
        returns: vec![1.0; rows],
    }
}

/// A batch whose old log-probabilities are far from the policy's: the
/// first minibatch's KL is over the limit, so nothing is applied and the
/// networks stay as they were (SB3 checks before the step); with the
/// KL's own log-probabilities the update trains.
#[test]
fn kl_stop_applies_no_step_past_the_limit() {
    let mut c = RunConfig::paper();
    c.ppo.minibatch = 8;
    let spec = NetworkSpec::of(&c);
    let mut ppo = Ppo::new(spec.clone(), c.ppo.clone());
    let before = rfsr_common::policy::flat_parameters(&ppo.model.actor);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let far = ppo.update(&tiny_batch(&spec, 32, -30.0), &mut rng);
    assert_eq!((far.applied, far.epochs), (0, 0), "{far:?}");
    assert!(f64::from(far.approx_kl) > 1.5 * c.ppo.target_kl, "{far:?}");
    let after = rfsr_common::policy::flat_parameters(&ppo.model.actor);
    assert_eq!(before, after, "no step applied");
    // Log-probabilities of zero actions under the fresh policy (std 1).
    let near = -(spec.act_dim as f32) * 0.5 * (2.0 * std::f32::consts::PI).ln();
    let ok = ppo.update(&tiny_batch(&spec, 32, near), &mut rng);
    assert!(ok.applied > 0, "{ok:?}");
}

#[test]
fn linear_schedule_falls_with_the_steps_done() {
    let mut c = RunConfig::paper();
    c.ppo.lr_schedule = LrSchedule::Linear;
    c.ppo.total_steps = 1000;
    let mut ppo = Ppo::new(NetworkSpec::of(&c), c.ppo.clone());
    let lr0 = c.ppo.learning_rate;
    for (done, want) in [(0, lr0), (250, 0.75 * lr0), (1000, 0.0), (2000, 0.0)] {
        ppo.lr_mut().before_update(done);
        assert!((ppo.lr().rate() - want).abs() <= 1e-12 * lr0, "{done}");
    }
    c.ppo.lr_schedule = LrSchedule::Constant;
    let mut constant = Ppo::new(NetworkSpec::of(&c), c.ppo.clone());
    constant.lr_mut().before_update(500);
    assert_eq!(constant.lr().rate(), lr0);
    // linear_kl: the linear rate times the factor.
    c.ppo.lr_schedule = LrSchedule::LinearKl;
    let mut kl = Ppo::new(NetworkSpec::of(&c), c.ppo.clone());
    kl.lr_mut().before_update(250);
    assert!((kl.lr().rate() - 0.75 * lr0).abs() <= 1e-12 * lr0);
    kl.lr_mut().set_factor(0.25);
    kl.lr_mut().before_update(250);
    assert!((kl.lr().rate() - 0.1875 * lr0).abs() <= 1e-12 * lr0);
}

#[test]
fn linear_kl_factor_falls_at_the_stop_and_recovers_below_half_the_target() {
    let mut c = RunConfig::paper();
    c.ppo.lr_schedule = LrSchedule::LinearKl;
    c.ppo.target_kl = 0.075;
    let after = |factor: f64, stopped: bool, kl: f64| {
        let mut lr = LearningRate::new(&c.ppo);
        lr.set_factor(factor);
        lr.after_update(stopped, kl);
        lr.factor()
    };
    assert_eq!(after(1.0, true, 0.2), 1.0 / 1.5);
    assert_eq!(after(1.0, false, 0.01), 1.0, "never above 1");
    assert_eq!(after(0.4, false, 0.01), 0.4 * 1.5);
    assert_eq!(after(0.4, false, 0.05), 0.4, "between: kept");
    assert_eq!(after(MIN_LR_FACTOR, true, 0.2), MIN_LR_FACTOR);
    // Real updates: old log-probabilities far from the policy's end the
    // update at the stop and lower the factor; its own, with a small
    // rate, run every epoch far under the target and raise it back to 1.
    c.ppo.minibatch = 8;
    c.ppo.learning_rate = 1e-6;
    let spec = NetworkSpec::of(&c);
    let mut ppo = Ppo::new(spec.clone(), c.ppo.clone());
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let far = ppo.update(&tiny_batch(&spec, 32, -30.0), &mut rng);
    assert_eq!((far.applied, ppo.lr().factor()), (0, 1.0 / 1.5), "{far:?}");
    let near = -(spec.act_dim as f32) * 0.5 * (2.0 * std::f32::consts::PI).ln();
    ppo.lr_mut().before_update(0);
    let ok = ppo.update(&tiny_batch(&spec, 32, near), &mut rng);
    assert_eq!(
        (ok.epochs, ppo.lr().factor()),
        (c.ppo.epochs, 1.0),
        "{ok:?}"
    );
    assert!((ok.learning_rate - 1e-6 / 1.5).abs() < 1e-18, "{ok:?}");
}

#[test]
fn global_norm_and_scaling() {
    let spec = NetworkSpec {
        obs_dim: 3,
        act_dim: 2,
        hidden: vec![5],
        log_std_init: 0.0,
    };
    let device = Device::flex().autodiff();
    let model = ActorCritic::seeded(&spec, &device, 1);
    let obs = tensor2(vec![0.3, -1.0, 2.0, 0.5, 0.1, -0.7], 2, 3, &device);
    let loss = model.critic.value(obs).square().sum();
    let mut grads = GradientsParams::from_grads(loss.backward(), &model.critic);
    let by_visitor = norm_sq(&model.critic, &grads);
    struct Collect<'a>(&'a GradientsParams, f64);
    impl ModuleVisitor for Collect<'_> {
        fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
            if let Some(g) = self.0.get::<D>(p.id) {
                let v = g.into_data().try_to_vec::<f32>().unwrap();
                self.1 += v.iter().map(|&x| f64::from(x) * f64::from(x)).sum::<f64>();
            }
        }
    }
    let mut c = Collect(&grads, 0.0);
    model.critic.visit(&mut c);
    assert!(by_visitor > 0.0);
    assert!(
        (by_visitor - c.1).abs() <= 1e-6 * c.1,
        "{by_visitor} vs {}",
        c.1
    );
    scale(&model.critic, &mut grads, 0.25);
    let scaled = norm_sq(&model.critic, &grads).sqrt();
    assert!((scaled - 0.25 * by_visitor.sqrt()).abs() <= 1e-6 * scaled);
}
