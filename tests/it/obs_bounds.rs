//! The learner's check of arriving observations ([`ObsBounds`]) against what
//! the environments make: every observation of every shipped config's
//! environment, stepped with random commands (several kept at the action
//! limits, so the robot moves as fast as it can) and noise and draws on
//! where the config has them, passes; an observation with one entry moved
//! out of what the robot can do fails, naming that entry.

use rand::Rng;
use rfsr_common::config::RunConfig;
use rfsr_common::env::{obs_names, Env, ObsBounds};
use rfsr_tests::rng;
use std::path::Path;

fn shipped() -> Vec<(String, RunConfig)> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs");
    let mut configs: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .filter_map(|e| {
            let p = e.unwrap().path();
            (p.extension()? == "toml").then(|| {
                let name = p.file_stem().unwrap().to_string_lossy().into_owned();
                (name, RunConfig::from_file(&p).unwrap())
            })
        })
        .collect();
    configs.sort_by(|a, b| a.0.cmp(&b.0));
    assert!(configs.len() >= 10, "{}", configs.len());
    configs
}

#[test]
fn every_observation_the_envs_make_passes() {
    let mut r = rng(11);
    for (name, config) in shipped() {
        let bounds = ObsBounds::of(&config).unwrap();
        let mut env = Env::new(&config, 3, 0).unwrap();
        assert_eq!(bounds.len(), env.obs_dim(), "{name}");
        let mut obs = vec![0.0f32; env.obs_dim()];
        let mut action = vec![0.0f32; env.action_dim()];
        let mut checked = 0;
        let mut closest = (0.0f32, String::new());
        for step in 0..3000 {
            // Stretches of full-scale commands, then random ones.
            let extreme = (step / 200) % 2 == 0;
            for a in action.iter_mut() {
                *a = if extreme {
                    if r.random::<bool>() {
                        1.0
                    } else {
                        -1.0
                    }
                } else {
                    r.random_range(-1.0..1.0)
                };
            }
            let info = env.step(&action).unwrap();
            env.observe(&mut obs);
            bounds
                .check(&obs)
                .unwrap_or_else(|e| panic!("{name}, step {step}: {e} out of bounds: {obs:?}"));
            let (f, entry) = bounds.closest(&obs);
            if f > closest.0 {
                closest = (f, entry.to_string());
            }
            checked += 1;
            if info.terminated || info.truncated {
                env.reset();
            }
        }
        assert_eq!(checked, 3000);
        eprintln!(
            "{name}: closest to its bound: {} at {:.2} of the way",
            closest.1, closest.0
        );
    }
}

#[test]
fn an_entry_out_of_reach_fails_naming_it() {
    for (name, config) in shipped() {
        let bounds = ObsBounds::of(&config).unwrap();
        let names = obs_names(&config);
        let env = Env::new(&config, 3, 0).unwrap();
        let mut good = vec![0.0f32; env.obs_dim()];
        env.observe(&mut good);
        bounds.check(&good).unwrap();
        for (k, entry) in names.iter().enumerate() {
            let mut bad = good.clone();
            bad[k] = 1.0e4;
            let quaternion_entry = ["qx", "qy", "qz", "qw"]
                .iter()
                .any(|q| entry.ends_with(&format!("_{q}")));
            let named = bounds.check(&bad).unwrap_err();
            if quaternion_entry {
                // A quaternion fails as a whole: named by its first entry.
                assert!(named.ends_with("qx"), "{name}: {entry} -> {named}");
            } else {
                assert_eq!(named, entry, "{name}");
            }
        }
        // A quaternion's sign: w < 0 is not the env's.
        let mut flipped = good.clone();
        flipped[..4].iter_mut().for_each(|x| *x = -*x);
        if good[3] > 0.0 {
            assert_eq!(bounds.check(&flipped).unwrap_err(), "base_qx", "{name}");
        }
        assert!(bounds.check(&good[1..]).is_err(), "{name}: a short row");
    }
}
