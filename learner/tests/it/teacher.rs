//! The behaviour-cloning warm start (`ppo.bc_episodes`): it fits the actor's
//! mean to the baseline's actions and the critic to its returns (both errors
//! fall well below where they started), the same bit for bit on every run, and
//! the cloned policy, acting deterministically from randomized starts of its
//! own seeds, succeeds where a fresh policy does not. A DAgger round adds the
//! clone's own states, labelled by the baseline.

use learner::checkpoint::RunState;
use learner::eval::{evaluate, Controller};
use learner::teacher::warm_start;
use rfsr_common::config::ObservationKind;
use rfsr_common::config::RunConfig;
use rfsr_common::policy::flat_parameters;

fn config() -> RunConfig {
    let mut c = RunConfig::paper();
    c.reset.joint_noise = 0.2;
    c.reset.base_attitude_noise = 0.05;
    c.observation.kind = ObservationKind::Extended;
    c.ppo.bc_episodes = 12;
    c.ppo.bc_epochs = 30;
    c.ppo.minibatch = 256;
    c.ppo.seed = 3;
    c.validate().unwrap();
    c
}

#[test]
fn warm_start_clones_the_baseline() {
    let c = config();
    let mut a = RunState::fresh(&c, 1);
    let fresh = Controller::Policy(a.ppo.model.actor.clone(), a.norm.clone());
    let w = warm_start(&c, &mut a).unwrap();
    eprintln!("{w:?}");
    assert_eq!(w.rounds, vec![(12, 12)], "the baseline solves these starts");
    assert!(w.action_mse.1 < 0.1 * w.action_mse.0, "{w:?}");
    assert!(w.value_mse.1 < 0.1 * w.value_mse.0, "{w:?}");
    let mut b = RunState::fresh(&c, 1);
    assert_eq!(warm_start(&c, &mut b).unwrap(), w);
    assert_eq!(
        flat_parameters(&a.ppo.model.actor),
        flat_parameters(&b.ppo.model.actor)
    );
    assert_eq!(a.norm, b.norm);
    // Deterministic actions from 5 starts of other seeds (never cloned).
    let cloned = Controller::Policy(a.ppo.model.actor.clone(), a.norm.clone());
    let s = evaluate(&c, &cloned, 5, 777, None).unwrap();
    let f = evaluate(&c, &fresh, 5, 777, None).unwrap();
    eprintln!("cloned {s:?}\nfresh {f:?}");
    assert!(s.success_rate >= 0.6, "{s:?}");
    assert_eq!(f.success_rate, 0.0, "{f:?}");
}

/// A DAgger round: the clone drives 4 more episodes, every state labelled by
/// the baseline, and the fit runs again on all samples.
#[test]
fn dagger_round_adds_the_clones_states() {
    let mut c = config();
    c.ppo.bc_episodes = 4;
    c.ppo.bc_epochs = 10;
    let mut one = RunState::fresh(&c, 1);
    let plain = warm_start(&c, &mut one).unwrap();
    c.ppo.bc_rounds = 2;
    let mut two = RunState::fresh(&c, 1);
    let w = warm_start(&c, &mut two).unwrap();
    eprintln!("{plain:?}\n{w:?}");
    assert_eq!(w.rounds.len(), 2);
    assert_eq!((w.rounds[0], w.rounds[1].0), (plain.rounds[0], 4));
    assert!(w.samples > plain.samples, "{w:?}");
    assert!(w.action_mse.1 < 0.1 * w.action_mse.0, "{w:?}");
}
