//! Validation of received rollouts: each kind of bad rollout is rejected
//! with its reason (the loop counts the reasons).
use super::*;

fn layout() -> RolloutLayout {
    RolloutLayout {
        envs: 2,
        steps: 3,
        obs_dim: 4,
        act_dim: 9,
    }
}

fn header() -> RolloutHeader {
    RolloutHeader {
        worker: 1,
        envs: 2,
        steps: 3,
        obs_dim: 4,
        act_dim: 9,
        episodes: 0,
        policy_version: 5,
        sequence: 8,
    }
}

fn verdict(h: &RolloutHeader, data: &[f32], max_lag: u64) -> String {
    let rules = Rules {
        max_lag,
        ..Rules::local(layout(), 2)
    };
    match check_rollout(h, data, Route::Local, &rules, 5, &[0, 7]) {
        Ok(()) => "ok".into(),
        Err(Rejection::Invalid(why)) => why.into_owned(),
        Err(Rejection::Stale) => "stale".into(),
        Err(Rejection::Duplicate) => "duplicate".into(),
    }
}

proptest::proptest! {
    // Rollouts from a worker that is not ours: any header, any length,
    // any bits (NaNs, infinities, subnormals), either service, against
    // the paper config's real bounds: a verdict, never a panic; one that
    // passes has the run's shape and finite, bounded observations.
    #[test]
    fn any_rollout_gets_a_verdict_and_no_panic(
        worker in 0u32..6,
        envs in 1u32..4,
        steps in 1u32..4,
        obs_dim in 18u32..22,
        act_dim in 8u32..10,
        episodes in 0u32..20,
        policy_version in 0u64..8,
        sequence in 0u64..12,
        remote in proptest::bool::ANY,
        extra in 0usize..3,
        bits in proptest::collection::vec(proptest::num::u32::ANY, 0..64),
        noise in 0usize..4,
    ) {
        let config = rfsr_common::config::RunConfig::from_file(
            concat!(env!("CARGO_MANIFEST_DIR"), "/../configs/paper.toml"),
        )
        .unwrap();
        let layout = RolloutLayout { envs: 2, steps: 3, obs_dim: 20, act_dim: 9 };
        let rules = Rules {
            first_remote: 2,
            max_lag: 1,
            bounds: Some(ObsBounds::of(&config).unwrap()),
            ..Rules::local(layout, 3)
        };
        let h = RolloutHeader {
            worker, envs, steps, obs_dim, act_dim, episodes, policy_version, sequence,
        };
        let len = (envs * steps) as usize * (2 * obs_dim as usize + act_dim as usize + 4 + EPISODE_FIELDS)
            + envs as usize * obs_dim as usize + extra;
        // Mostly plausible values (zeros and a unit quaternion per row),
        // then `bits` written over a few places.
        let mut data = vec![0.0f32; len];
        let rows = (envs * steps) as usize;
        let d = obs_dim as usize;
        let bootstrap = rows * (2 * d + act_dim as usize + 4);
        for start in (0..rows).map(|r| r * d).chain((0..envs as usize).map(|k| bootstrap + k * d)) {
            for w in [3, 16] {
                if let Some(x) = data.get_mut(start + w) {
                    *x = 1.0;
                }
            }
        }
        for (k, b) in bits.iter().enumerate() {
            if k % 4 < noise || noise == 3 {
                let at = (*b as usize).wrapping_mul(2654435761) % len.max(1);
                if let Some(x) = data.get_mut(at) {
                    *x = f32::from_bits(*b);
                }
            }
        }
        let route = if remote { Route::Remote } else { Route::Local };
        let verdict = check_rollout(&h, &data, route, &rules, 6, &[3, 0, 5]);
        if verdict.is_ok() {
            proptest::prop_assert_eq!(data.len(), layout.len());
            proptest::prop_assert!(data.iter().all(|x| x.is_finite()));
        }
    }
}

#[test]
fn bad_values_are_rejected_with_their_reason() {
    let good = vec![0.0f32; layout().len()];
    assert_eq!(verdict(&header(), &good, 0), "ok");
    let mut nan = good.clone();
    nan[3] = f32::NAN;
    assert_eq!(verdict(&header(), &nan, 0), "a value that is not finite");
    let mut flag = good.clone();
    let r = layout();
    let at = r.len() - EPISODE_FIELDS * 6 - 2 * 4 - 6 * 4 - 6; // first truncated flag
    flag[at] = 0.5;
    assert_eq!(
        verdict(&header(), &flag, 0),
        "an episode-end flag that is not 0 or 1"
    );
    // A done flag without its episode record (and the record with it).
    flag[at] = 1.0;
    assert_eq!(
        verdict(&header(), &flag, 0),
        "episode records that do not match its episode ends"
    );
    let one = RolloutHeader {
        episodes: 1,
        ..header()
    };
    assert_eq!(
        verdict(&one, &flag, 0),
        "an episode record whose length, success or contact is not one an episode has",
        "a record of length 0"
    );
    let record = r.len() - EPISODE_FIELDS * 6; // the first episode record
    flag[record + 1] = 40.0;
    assert_eq!(verdict(&one, &flag, 0), "ok");
    flag[record + 2] = 0.5;
    assert_eq!(
        verdict(&one, &flag, 0),
        "an episode record whose length, success or contact is not one an episode has",
        "success 0.5"
    );
    flag[record + 2] = 1.0;
    assert_eq!(verdict(&one, &flag, 0), "ok");
    flag[record + 3] = 0.5;
    assert_eq!(
        verdict(&one, &flag, 0),
        "an episode record whose length, success or contact is not one an episode has",
        "contact 0.5"
    );
    flag[record + 3] = -1.0;
    assert_eq!(verdict(&one, &flag, 0), "ok", "contact not checked");
}

#[test]
fn rollouts_on_the_other_service_are_rejected() {
    let good = vec![0.0f32; layout().len()];
    // Remote slots only on the remote service, local ones only on the local one.
    let rules = Rules {
        first_remote: 1,
        ..Rules::local(layout(), 2)
    };
    let on = |route, worker| {
        let h = RolloutHeader { worker, ..header() };
        check_rollout(&h, &good, route, &rules, 5, &[0, 7])
    };
    assert_eq!(on(Route::Remote, 1), Ok(()));
    assert_eq!(on(Route::Local, 0), Ok(()));
    for (route, worker) in [(Route::Local, 1), (Route::Remote, 0)] {
        assert!(
            matches!(on(route, worker), Err(Rejection::Invalid(ref why)) if why.contains("other service")),
            "{route:?} {worker}"
        );
    }
}

#[test]
fn bad_headers_are_rejected_with_their_reason() {
    let good = vec![0.0f32; layout().len()];
    assert_eq!(
        verdict(&header(), &good[1..], 0),
        "a shape that is not the run's",
        "short slice"
    );
    let future = RolloutHeader {
        policy_version: 6,
        ..header()
    };
    assert_eq!(
        verdict(&future, &good, 0),
        "a policy version from the future"
    );
    let stale = RolloutHeader {
        policy_version: 4,
        ..header()
    };
    assert_eq!(verdict(&stale, &good, 0), "stale");
    assert_eq!(verdict(&stale, &good, 1), "ok", "within the allowed lag");
    let repeated = RolloutHeader {
        sequence: 7,
        ..header()
    };
    assert_eq!(verdict(&repeated, &good, 0), "duplicate");
    let stranger = RolloutHeader {
        worker: 2,
        ..header()
    };
    assert_eq!(
        verdict(&stranger, &good, 0),
        "a worker slot the run does not have"
    );
    let dims = RolloutHeader {
        obs_dim: 5,
        ..header()
    };
    assert_eq!(verdict(&dims, &good, 0), "a shape that is not the run's");
    let episodes = RolloutHeader {
        episodes: 7,
        ..header()
    };
    assert_eq!(verdict(&episodes, &good, 0), "more episodes than steps");
}
