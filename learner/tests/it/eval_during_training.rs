//! Evaluation during training (`ppo.eval_every`): logged on the updates it is
//! due (and only those), the best policy kept as `best.json`, and `learner
//! eval`'s code path on `best.json` with the run's config, the evaluation seed
//! and episode count reproduces the logged figures bit for bit. A run whose
//! seed is one of the evaluation seeds is refused. Evaluation measures the
//! task without the training's base-limit termination.

use learner::checkpoint::Checkpoint;
use learner::eval::{evaluate, starts, Controller};
use learner::metrics::read_history;
use learner::runner::{best_eval, evaluation, train, TrainOptions};
use rfsr_common::config::RunConfig;

use crate::support;

/// Trains the small config from randomized starts (several different
/// evaluation episodes) with `eval` applied, for `updates` updates, in a fresh
/// temporary run folder.
fn run(
    tag: &str,
    updates: usize,
    eval: impl FnOnce(&mut RunConfig),
) -> (support::TempDir, learner::runner::Outcome) {
    let dir = support::TempDir::new(tag);
    let mut c = support::small_config(100, 64, 4, 13);
    c.reset.joint_noise = 0.2;
    eval(&mut c);
    c.validate().unwrap();
    let options = TrainOptions {
        run_dir: Some(dir.to_path_buf()),
        ..TrainOptions::single((updates * 64 * 4) as u64)
    };
    let out = train(&c, &options).unwrap();
    (dir, out)
}

#[test]
fn best_json_reproduces_the_logged_evaluation() {
    let updates = 5;
    let (dir, _) = run("eval", updates, |c| {
        c.ppo.eval_every = 2;
        c.ppo.eval_episodes = 3;
    });
    let history = read_history(&dir, updates).unwrap();
    let evaluated: Vec<usize> = history
        .iter()
        .filter(|r| r.eval.ran())
        .map(|r| r.update)
        .collect();
    // Every 2nd update and the last.
    assert_eq!(evaluated, vec![2, 4, 5]);
    let (update, best) = best_eval(&history).unwrap();
    let ck = Checkpoint::load(&dir.join("best.json")).unwrap();
    assert_eq!(ck.updates, update, "best.json is the best update's policy");
    // What `learner eval --checkpoint best.json --config <run>/config.toml
    // --seed <eval_seed> --episodes 3 --randomize` runs.
    let run_config = RunConfig::from_file(dir.join("config.toml")).unwrap();
    let (starts, episodes) = evaluation(&run_config);
    assert_eq!(episodes, 3);
    let policy = Controller::from_checkpoint(&dir.join("best.json")).unwrap();
    let s = evaluate(&starts, &policy, episodes, run_config.ppo.eval_seed, None).unwrap();
    let bits = |x: f64| if x.is_nan() { u64::MAX } else { x.to_bits() };
    assert_eq!(bits(s.success_rate), bits(best.success_rate));
    assert_eq!(bits(s.mean_steps_to_goal), bits(best.mean_steps));
    assert_eq!(bits(s.max_base_angle), bits(best.max_base_angle));
    assert!(best.max_base_angle > 0.0);
}

/// `ppo.eval_patience`: the run ends at the evaluation that makes `patience`
/// in a row without a new best, or runs its budget when there is none.
#[test]
fn training_stops_on_a_plateau_when_asked() {
    let budget = 12;
    let (dir, out) = run("plateau", budget, |c| {
        c.ppo.eval_every = 1;
        c.ppo.eval_episodes = 2;
        c.ppo.eval_patience = 2;
    });
    let history = read_history(&dir, out.updates).unwrap();
    // Where the rule says the run must end: the first update at which it fires.
    let expected = (1..=budget)
        .find(|&u| learner::runner::plateau(&history[..u.min(history.len())], 2).is_some())
        .unwrap_or(budget);
    assert_eq!(out.updates, expected.min(budget));
    if out.updates < budget {
        let (best, since) = learner::runner::plateau(&history, 2).unwrap();
        assert_eq!(since, 2);
        assert_eq!(best + 2, out.updates);
    }
    // The checkpoint holds the last update.
    assert_eq!(
        Checkpoint::load(&dir.join("checkpoint.json"))
            .unwrap()
            .updates,
        out.updates
    );
}

/// `task.success_stages`: the run starts at the loosest thresholds, moves a
/// stage on after each evaluation that reaches `task.stage_advance`, and the
/// workers' episodes end by the stage's thresholds. At 1000x and 500x the
/// paper's (150 m and 75 m) every step succeeds, so every evaluation passes and
/// each training step ends an episode; at the thresholds themselves no episode
/// of this short cap succeeds, so episodes end only at the cap. `best.json` is
/// from the final stage although its success is lower.
#[test]
fn the_tolerance_curriculum_tightens_on_passed_evaluations() {
    let updates = 5;
    let (dir, out) = run("curriculum", updates, |c| {
        c.reset.joint_noise = 0.0;
        c.task.success_stages = vec![1000.0, 500.0];
        c.task.stage_advance = 0.9;
        c.ppo.eval_every = 1;
        c.ppo.eval_episodes = 2;
    });
    let history = read_history(&dir, updates).unwrap();
    let stages: Vec<usize> = history.iter().map(|r| r.eval.stage()).collect();
    assert_eq!(stages, vec![0, 1, 2, 2, 2]);
    assert_eq!(history[0].eval.success_rate, 1.0);
    assert_eq!(history[1].eval.success_rate, 1.0);
    assert_eq!(history[2].eval.success_rate, 0.0);
    // Episodes finished per update: 4 envs x 64 steps, each a 1-step success
    // at stages 0 and 1; at the final stage only the 100-step cap ends them.
    let episodes: Vec<u64> = std::iter::once(0)
        .chain(history.iter().map(|r| r.episodes))
        .collect::<Vec<_>>()
        .windows(2)
        .map(|w| w[1] - w[0])
        .collect();
    assert_eq!(&episodes[..2], &[256, 256]);
    assert!(episodes[2..].iter().all(|&n| n <= 8), "{episodes:?}");
    let (best, e) = best_eval(&history).unwrap();
    assert_eq!(e.stage(), 2);
    assert!(best >= 3);
    assert_eq!(out.updates, updates);
}

/// A curriculum without evaluations to move it is refused.
#[test]
fn a_curriculum_needs_evaluations() {
    let mut c = support::small_config(100, 64, 4, 13);
    c.task.success_stages = vec![4.0, 2.0];
    c.ppo.eval_every = 0;
    let text = c.validate().unwrap_err().to_string();
    assert!(text.contains("task.success_stages"), "{text}");
    c.ppo.eval_every = 1;
    c.task.success_stages = vec![2.0, 4.0];
    let text = c.validate().unwrap_err().to_string();
    assert!(text.contains("below the one before"), "{text}");
}

#[test]
fn a_training_seed_among_the_evaluation_seeds_is_refused() {
    let mut c = support::small_config(100, 64, 4, 13);
    c.ppo.seed = c.ppo.eval_seed;
    let err = train(&c, &TrainOptions::single(256)).unwrap_err();
    let text = format!("{err:#}");
    assert!(text.contains("ppo.eval_seed"), "{text}");
}

/// `task.base_limit` ends training episodes; evaluation runs without it, so
/// the baseline (which holds the base within ~0.002 rad from the paper's start, not 0.001)
/// still succeeds there, cleanly, while the raw config ends its episode.
#[test]
fn evaluation_runs_without_the_base_limit() {
    let mut c = RunConfig::paper();
    c.task.base_limit = 0.001;
    c.validate().unwrap();
    let raw = evaluate(&c, &Controller::Baseline, 1, 0, None).unwrap();
    assert_eq!(raw.success_rate, 0.0, "{raw:?}");
    let s = evaluate(&starts(c, false), &Controller::Baseline, 1, 0, None).unwrap();
    assert_eq!((s.success_rate, s.clean_success_rate), (1.0, 1.0), "{s:?}");
    assert!(s.max_base_angle > 0.001 && s.max_base_angle < 0.15, "{s:?}");
}

/// `learner eval --stochastic` (`Controller::Sampled`) samples the policy's
/// Gaussian from a stream of each episode's seed: the same seed gives the
/// same figures; with the log-std at -30 (noise below f32's resolution of the
/// mean) it is the deterministic policy exactly; at 0 it is not.
#[test]
fn sampled_evaluation_is_reproducible_and_reduces_to_the_mean() {
    use burn::module::Param;
    use burn::prelude::*;
    use rfsr_common::policy::{ActorCritic, NetworkSpec};
    use rfsr_common::rl::RunningNormalizer;
    let mut c = RunConfig::paper();
    c.task.max_steps = 60;
    c.validate().unwrap();
    let spec = NetworkSpec::of(&c);
    let device = Device::flex();
    let actor = ActorCritic::seeded(&spec, &device, 3).actor;
    let norm = RunningNormalizer::new(spec.obs_dim, c.ppo.obs_clip);
    let with_log_std = |value: f32| {
        let mut a = actor.clone();
        a.log_std = Param::from_tensor(Tensor::from_data(
            TensorData::new(vec![value; spec.act_dim], [spec.act_dim]),
            &device,
        ));
        a
    };
    let figures = |who: &Controller| {
        let s = evaluate(&starts(c.clone(), true), who, 2, 40, None).unwrap();
        serde_json::to_string(&s).unwrap()
    };
    let mean = figures(&Controller::Policy(actor.clone(), norm.clone()));
    let noisy = Controller::Policy(with_log_std(0.0), norm.clone())
        .sampled()
        .unwrap();
    assert_eq!(figures(&noisy), figures(&noisy), "same seed, same figures");
    assert_ne!(figures(&noisy), mean, "the noise changes the episodes");
    let quiet = Controller::Policy(with_log_std(-30.0), norm.clone())
        .sampled()
        .unwrap();
    assert_eq!(figures(&quiet), mean);
    assert!(Controller::Baseline.sampled().is_err());
}
