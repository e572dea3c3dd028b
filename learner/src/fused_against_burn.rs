//! The fused ops against burn's reference ops and against central finite
//! differences.
//!
//! Tolerances: f32 fused vs burn (f32) — every entry within 1e-5 of the
//! reference tensor's largest magnitude (`max|a - b| <= 1e-5 max|b|`, per
//! tensor): the two differ only in rounding (summation order in the matrix
//! products, our tanh vs burn's exp form, ≤ 2.5e-7 absolute). f64 fused vs
//! central differences (step 1e-6): within 1e-5 relative to
//! `max(|g|, 1e-3 max|g|)` per entry. Shapes: minibatches of 1 and sizes that
//! are not multiples of the vector width (8), next to the paper's.

use crate::fused::loss::{self, Rows};
use crate::fused::mlp::{backward, forward, offsets, Tape};
use crate::fused::update::Params;
use burn::optim::GradientsParams;
use burn::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rfsr_common::policy::{flat_parameters, load_flat_parameters, ActorCritic, NetworkSpec};

fn uniform(rng: &mut ChaCha8Rng, n: usize, scale: f32) -> Vec<f32> {
    (0..n).map(|_| rng.random_range(-scale..scale)).collect()
}

/// `max|a - b| <= tol · max|b|` (and `b` not all zero).
fn assert_close(a: &[f32], b: &[f32], tol: f32, what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: lengths");
    let scale = b.iter().fold(0.0f32, |m, x| m.max(x.abs()));
    let worst = a
        .iter()
        .zip(b)
        .fold(0.0f32, |m, (x, y)| m.max((x - y).abs()));
    assert!(scale > 0.0, "{what}: reference is all zero");
    assert!(
        worst <= tol * scale,
        "{what}: max |diff| {worst} > {tol} x {scale}"
    );
}

use crate::ppo::tests::flat_grads;

fn spec(obs: usize, hidden: &[usize], act: usize) -> NetworkSpec {
    NetworkSpec {
        obs_dim: obs,
        act_dim: act,
        hidden: hidden.to_vec(),
        log_std_init: -0.4,
    }
}

/// Shapes: (obs, hidden, act, rows).
const SHAPES: [(usize, &[usize], usize, usize); 5] = [
    (20, &[128, 64, 64], 9, 64),
    (20, &[128, 64, 64], 9, 1),
    (5, &[7, 3], 3, 13),
    (3, &[13], 2, 2),
    (11, &[9, 17, 6], 5, 31),
];

/// Random networks (burn's initializer, weights perturbed so that the
/// output layer is not near zero) on the autodiff device.
fn networks(s: &NetworkSpec, seed: u64) -> ActorCritic {
    let device = Device::flex().autodiff();
    let m = ActorCritic::seeded(s, &device, seed);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let bump = |flat: Vec<f32>, rng: &mut ChaCha8Rng| -> Vec<f32> {
        flat.into_iter()
            .map(|x| x + rng.random_range(-0.2..0.2))
            .collect()
    };
    let (a, c) = (
        bump(flat_parameters(&m.actor), &mut rng),
        bump(flat_parameters(&m.critic), &mut rng),
    );
    ActorCritic {
        actor: load_flat_parameters(m.actor, &a),
        critic: load_flat_parameters(m.critic, &c),
    }
}

/// Linear + tanh layers (the critic's MLP, any output gradient): outputs and
/// every parameter's gradient equal burn's `Linear`/`tanh` with autodiff.
#[test]
fn mlp_forward_and_backward_equal_burns_ops() {
    for (k, &(obs, hidden, _, rows)) in SHAPES.iter().enumerate() {
        let s = spec(obs, hidden, 1);
        let m = networks(&s, 10 + k as u64);
        let mut rng = ChaCha8Rng::seed_from_u64(k as u64);
        let x = uniform(&mut rng, rows * obs, 2.0);
        let g = uniform(&mut rng, rows, 1.0);
        // burn: out = critic(x) as [rows]; loss = Σ out · g.
        let device = Device::flex().autodiff();
        let xt = Tensor::<2>::from_data(TensorData::new(x.clone(), [rows, obs]), &device);
        let out = m.critic.value(xt);
        let want = out.clone().into_data().try_to_vec::<f32>().unwrap();
        let gt = Tensor::<1>::from_data(TensorData::new(g.clone(), [rows]), &device);
        let grads = GradientsParams::from_grads((out * gt).sum().backward(), &m.critic);
        let want_grads = flat_grads(&m.critic, &grads);
        // fused.
        let p = Params::of(&m.critic);
        let sizes = p.widths().to_vec();
        let mut tape = Tape::default();
        forward(&sizes, &p.slices(), &x, rows, &mut tape);
        assert_close(tape.output(), &want, 1e-5, &format!("shape {k}: output"));
        tape.delta = g.clone();
        let mut flat = vec![0.0; offsets(&sizes).1];
        backward(&sizes, &p.slices(), &x, &mut tape, &mut flat);
        let (offs, _) = offsets(&sizes);
        for (t, w) in offs.iter().enumerate() {
            let end = offs.get(t + 1).copied().unwrap_or(flat.len());
            assert_close(
                &flat[*w..end],
                &want_grads[*w..end],
                1e-5,
                &format!("shape {k}: gradient of parameter {t}"),
            );
        }
    }
}

/// The whole PPO minibatch (surrogate with clipping, entropy bonus, value
/// loss): the fused step's gradients and diagnostics equal burn's autodiff
/// path (`ppo.fused_update = false`) on the same networks and rows.
#[test]
fn ppo_minibatch_equals_burns_autodiff() {
    use crate::ppo::Ppo;
    for (k, &(obs, hidden, act, rows)) in SHAPES.iter().enumerate() {
        let s = spec(obs, hidden, act);
        let m = networks(&s, 20 + k as u64);
        let mut rng = ChaCha8Rng::seed_from_u64(100 + k as u64);
        let mut config = rfsr_common::config::RunConfig::default().ppo;
        config.ent_coef = 0.01;
        let batch = ppo_rows(&m, &s, rows, &mut rng);
        let mut out = Vec::new();
        for fused in [true, false] {
            config.fused_update = fused;
            config.learner_threads = 1;
            let mut ppo = Ppo::new(s.clone(), config.clone());
            ppo.set_parameters(&flat_parameters(&m.actor), &flat_parameters(&m.critic));
            out.push(ppo.minibatch_gradients(&batch));
        }
        let (f, b) = (&out[0], &out[1]);
        assert_close(
            &f.actor,
            &b.actor,
            1e-5,
            &format!("shape {k}: actor gradient"),
        );
        assert_close(
            &f.critic,
            &b.critic,
            1e-5,
            &format!("shape {k}: critic gradient"),
        );
        for (name, x, y) in [
            ("policy loss", f.policy_loss, b.policy_loss),
            ("value loss", f.value_loss, b.value_loss),
            ("entropy", f.entropy, b.entropy),
            ("kl", f.kl, b.kl),
        ] {
            assert!(
                (x - y).abs() <= 1e-5 * y.abs().max(1e-3),
                "shape {k}: {name} {x} vs {y}"
            );
        }
        assert_eq!(f.clipped, b.clipped, "shape {k}: clip fraction");
    }
}

/// A batch of `rows` rows whose old log-probabilities put most ratios inside
/// the clip range and a few far outside it (both branches of the surrogate).
fn ppo_rows(
    m: &ActorCritic,
    s: &NetworkSpec,
    rows: usize,
    rng: &mut ChaCha8Rng,
) -> crate::batch::Batch {
    let device = Device::flex();
    let obs = uniform(rng, rows * s.obs_dim, 2.0);
    let actor = m.actor.valid();
    let mean = actor.mean(Tensor::<2>::from_data(
        TensorData::new(obs.clone(), [rows, s.obs_dim]),
        &device,
    ));
    let mean_v = mean.clone().into_data().try_to_vec::<f32>().unwrap();
    let actions: Vec<f32> = mean_v
        .iter()
        .map(|&x| x + rng.random_range(-0.8..0.8))
        .collect();
    let logp = actor.log_prob(
        mean,
        Tensor::<2>::from_data(TensorData::new(actions.clone(), [rows, s.act_dim]), &device),
    );
    let logp = logp.into_data().try_to_vec::<f32>().unwrap();
    let log_probs = logp
        .iter()
        .enumerate()
        .map(|(i, &l)| {
            if i % 5 == 3 {
                l + if i % 2 == 0 { 1.0 } else { -1.0 }
            } else {
                l + rng.random_range(-0.05..0.05)
            }
        })
        .collect();
    crate::batch::Batch {
        obs,
        actions,
        log_probs,
        advantages: uniform(rng, rows, 1.5),
        returns: uniform(rng, rows, 3.0),
    }
}

/// f64 instance of the fused losses: every parameter's gradient equals the
/// central difference of the loss.
#[test]
fn fused_losses_equal_finite_differences() {
    let sizes_actor = [4usize, 6, 5, 3];
    let sizes_critic = [4usize, 7, 1];
    let rows = 9;
    let total = rows + 2; // means over a larger minibatch: the shard's share
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut r =
        |n: usize, s: f64| -> Vec<f64> { (0..n).map(|_| rng.random_range(-s..s)).collect() };
    let (aoff, alen) = offsets(&sizes_actor);
    let (coff, clen) = offsets(&sizes_critic);
    let mut actor = r(alen + 3, 0.8);
    let critic = r(clen, 0.8);
    let obs = r(rows * 4, 1.5);
    let actions = r(rows * 3, 1.0);
    let adv = r(rows, 1.0);
    let ret = r(rows, 2.0);
    // Old log-probs: ratios in (0.9, 1.1) but two rows far outside the range.
    let split = |flat: &[f64], offs: &[usize], extra: usize| -> Vec<Vec<f64>> {
        let mut v: Vec<Vec<f64>> = (0..offs.len())
            .map(|t| flat[offs[t]..offs.get(t + 1).copied().unwrap_or(flat.len() - extra)].to_vec())
            .collect();
        if extra > 0 {
            v.push(flat[flat.len() - extra..].to_vec());
        }
        v
    };
    let logp_now = {
        let p = split(&actor, &aoff, 3);
        let ps: Vec<&[f64]> = p.iter().map(Vec::as_slice).collect();
        let mut tape = Tape::default();
        forward(&sizes_actor, &ps[..ps.len() - 1], &obs, rows, &mut tape);
        let mean = tape.output().to_vec();
        (0..rows)
            .map(|i| {
                (0..3)
                    .map(|j| {
                        let z = (actions[i * 3 + j] - mean[i * 3 + j]) / ps[ps.len() - 1][j].exp();
                        -0.5 * z * z - ps[ps.len() - 1][j] - 0.5 * (2.0 * std::f64::consts::PI).ln()
                    })
                    .sum::<f64>()
            })
            .collect::<Vec<f64>>()
    };
    let old: Vec<f64> = logp_now
        .iter()
        .enumerate()
        .map(|(i, l)| match i {
            2 => l + 1.0,
            5 => l - 1.0,
            _ => l + 0.04 * ((i as f64).sin()),
        })
        .collect();
    let rows_of = || Rows {
        obs: &obs,
        actions: &actions,
        old_log_probs: &old,
        advantages: &adv,
        returns: &ret,
    };
    let actor_loss = |flat: &[f64], grads: &mut [f64]| -> f64 {
        let p = split(flat, &aoff, 3);
        let ps: Vec<&[f64]> = p.iter().map(Vec::as_slice).collect();
        let mut tape = Tape::default();
        loss::actor(&sizes_actor, &ps, rows_of(), total, 0.2, &mut tape, grads).surrogate
            / total as f64
    };
    check_gradient("actor", &mut actor, actor_loss);
    let critic_loss = |flat: &[f64], grads: &mut [f64]| -> f64 {
        let p = split(flat, &coff, 0);
        let ps: Vec<&[f64]> = p.iter().map(Vec::as_slice).collect();
        let mut tape = Tape::default();
        0.5 * loss::critic(&sizes_critic, &ps, rows_of(), total, 0.5, &mut tape, grads)
            / total as f64
    };
    let mut critic = critic;
    check_gradient("critic", &mut critic, critic_loss);
}

/// `loss(params, grads)` returns the loss and writes its gradient: each entry
/// equals the central difference (step 1e-6) within 1e-5 relative to
/// `max(|g|, 1e-3 max|g|)`.
fn check_gradient(what: &str, params: &mut [f64], loss: impl Fn(&[f64], &mut [f64]) -> f64) {
    let mut g = vec![0.0; params.len()];
    loss(params, &mut g);
    let mut scratch = vec![0.0; params.len()];
    let gmax = g.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    assert!(gmax > 0.0, "{what}: zero gradient");
    let h = 1e-6;
    for i in 0..params.len() {
        let x = params[i];
        params[i] = x + h;
        let up = loss(params, &mut scratch);
        params[i] = x - h;
        let down = loss(params, &mut scratch);
        params[i] = x;
        let fd = (up - down) / (2.0 * h);
        assert!(
            (fd - g[i]).abs() <= 1e-5 * g[i].abs().max(1e-3 * gmax),
            "{what} parameter {i}: {} vs fd {fd}",
            g[i]
        );
    }
}

/// Two threads train bit for bit like one: a whole update (10 epochs,
/// minibatches of 64 and a last one of 44) from the same start.
#[test]
fn two_threads_train_like_one() {
    use crate::ppo::Ppo;
    let s = spec(20, &[128, 64, 64], 9);
    let m = networks(&s, 3);
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let batch = ppo_rows(&m, &s, 300, &mut rng);
    let mut bits = Vec::new();
    for threads in [1, 2] {
        let mut config = rfsr_common::config::RunConfig::default().ppo;
        config.learner_threads = threads;
        config.target_kl = 1e9;
        let mut ppo = Ppo::new(s.clone(), config);
        ppo.set_parameters(&flat_parameters(&m.actor), &flat_parameters(&m.critic));
        let stats = ppo.update(&batch, &mut ChaCha8Rng::seed_from_u64(9));
        assert_eq!(stats.applied, 50);
        let b = |v: Vec<f32>| v.into_iter().map(f32::to_bits).collect::<Vec<_>>();
        bits.push((
            b(flat_parameters(&ppo.model.actor)),
            b(flat_parameters(&ppo.model.critic)),
            stats,
        ));
    }
    assert!(
        bits[0] == bits[1],
        "one and two threads trained differently"
    );
}

/// `ppo.log_std_min`: after an update every log-std entry is at or above the
/// floor, and the entries the floor caught equal it exactly (the spec starts
/// them at -0.4, below a floor of -0.3).
#[test]
fn log_std_floor_holds_after_an_update() {
    use crate::ppo::Ppo;
    let s = spec(20, &[16], 9);
    let m = networks(&s, 4);
    let batch = ppo_rows(&m, &s, 128, &mut ChaCha8Rng::seed_from_u64(6));
    let mut config = rfsr_common::config::RunConfig::default().ppo;
    config.log_std_min = -0.3;
    let mut ppo = Ppo::new(s.clone(), config);
    ppo.set_parameters(&flat_parameters(&m.actor), &flat_parameters(&m.critic));
    ppo.update(&batch, &mut ChaCha8Rng::seed_from_u64(1));
    let log_std = ppo.model.actor.log_std_values();
    assert!(log_std.iter().all(|&l| l >= -0.3), "{log_std:?}");
    assert!(
        log_std.iter().any(|&l| l == -0.3),
        "the floor caught none: {log_std:?}"
    );
}
