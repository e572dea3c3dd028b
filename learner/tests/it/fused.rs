//! The fused ops change speed, never results: the same config and seed train
//! bit for bit the same networks with the fused Adam and with burn's own
//! (`ppo.fused_adam = false`).

use learner::checkpoint::Checkpoint;
use learner::runner::{train, TrainOptions};

use crate::support;

#[test]
fn fused_and_burns_adam_train_the_same() {
    let base = support::TempDir::new("fused");
    let steps = 3 * 64 * 4;
    let mut bits = Vec::new();
    for fused in [true, false] {
        let mut c = support::small_config(100, 64, 4, 13);
        c.ppo.fused_adam = fused;
        let dir = base.join(format!("fused-{fused}"));
        train(
            &c,
            &TrainOptions {
                run_dir: Some(dir.clone()),
                ..TrainOptions::single(steps)
            },
        )
        .unwrap();
        let ck = Checkpoint::load(&dir.join("checkpoint.json")).unwrap();
        let b = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        bits.push((b(&ck.actor), b(&ck.critic)));
    }
    assert!(
        bits[0] == bits[1],
        "fused and burn's Adam trained differently"
    );
}
