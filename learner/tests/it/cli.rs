//! `learner` as users run it: `train` writes its run folder (config, metrics,
//! checkpoint) and prints the summary JSON line; `eval` runs that checkpoint and
//! the baseline on the same starts and prints its summary; bad input is one
//! clear error line.

use crate::support;
use std::path::Path;
use std::process::Command;

fn learner(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_learner"))
        .args(args)
        .current_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
        .output()
        .expect("learner starts");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8(out.stdout).unwrap(),
        String::from_utf8(out.stderr).unwrap(),
    )
}

fn last_json(out: &str) -> serde_json::Value {
    serde_json::from_str(out.lines().last().expect("a line")).expect("JSON")
}

#[test]
fn train_then_eval_the_checkpoint_and_the_baseline() {
    let dir = support::TempDir::new("learner-cli");
    let run = dir.join("run");
    let (code, out, err) = learner(&[
        "train",
        "--config",
        "configs/paper.toml",
        "--single-process",
        "--steps",
        "4096",
        "--run-dir",
        run.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    check_run_folder(&last_json(&out), &run);
    let ckpt = run.join("checkpoint.json");
    check_eval(&ckpt, &dir.join("eval"));
    let (code, out, err) = learner(&["eval", "--controller", "baseline", "--episodes", "1"]);
    assert_eq!(code, 0, "{err}");
    let b = last_json(&out);
    assert_eq!(b["success_rate"], 1.0);
    assert!(b["max_base_angle"].as_f64().unwrap() < 0.15);

    check_export(&dir, &run);
    // Compare: the figures and a table row for the run.
    let cmp = dir.join("cmp");
    let (code, out, err) = learner(&[
        "compare",
        "--out",
        cmp.to_str().unwrap(),
        run.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("| scheduled | 0 | never |"), "{out}");
    for f in ["mean_length", "mean_return", "success_rate"] {
        assert!(cmp.join(format!("compare_{f}.png")).exists(), "{f}");
    }
}

/// What `learner train` printed (`s`) and wrote into `run`.
fn check_run_folder(s: &serde_json::Value, run: &Path) {
    assert_eq!(s["env_steps"], 4096);
    assert_eq!(s["updates"], 1);
    for f in [
        "config.toml",
        "metrics.jsonl",
        "checkpoint.json",
        "mean_return.png",
        "mean_length.png",
        "success_rate.png",
    ] {
        assert!(run.join(f).exists(), "{f}");
    }
    assert!(!run.join("checkpoint.json.tmp").exists());
    let metrics = std::fs::read_to_string(run.join("metrics.jsonl")).unwrap();
    let line: serde_json::Value = serde_json::from_str(metrics.lines().next().unwrap()).unwrap();
    assert!(line["losses/approx_kl"].as_f64().is_some());
}

/// `learner eval` of `ckpt` writing its trajectory and figures into `traj`.
fn check_eval(ckpt: &Path, traj: &Path) {
    let (code, out, err) = learner(&[
        "eval",
        "--checkpoint",
        ckpt.to_str().unwrap(),
        "--episodes",
        "1",
        "--out",
        traj.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let e = last_json(&out);
    assert_eq!(e["episodes"], 1);
    let csv = std::fs::read_to_string(traj.join("episode_0.csv")).unwrap();
    let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    let row: Vec<&str> = csv.lines().nth(1).unwrap().split(',').collect();
    assert_eq!(header.len(), row.len());
    let col = |name: &str| header.iter().position(|h| *h == name).expect(name);
    assert_eq!(col("q8"), col("q0") + 8, "joint angles in the trajectory");
    assert_eq!(header.last(), Some(&"u8"), "the applied command last");
    // Without the safety layer the motors get the action, clipped.
    for line in csv.lines().skip(1) {
        let v: Vec<f64> = line.split(',').map(|x| x.parse().unwrap()).collect();
        for k in 0..9 {
            let (a, u) = (v[col("a0") + k], v[col("u0") + k]);
            assert_eq!(a.clamp(-1.0, 1.0), u, "{line}");
        }
    }
    for f in [
        "fig4_ee_position",
        "fig5_ee_euler",
        "fig6_base_position",
        "fig7_base_orientation",
        "fig8_wheel_commands",
        "fig9_joint_commands",
        "fig10_tracking_error",
        "fig11_paths",
    ] {
        assert!(traj.join(format!("{f}.png")).exists(), "{f}");
    }
    // The staging figure (paper fig. 3) and the episode's GIF.
    assert!(!err.contains("no staging"), "{err}");
    let png = std::fs::read(traj.join("staging.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    let gif = std::fs::read(traj.join("episode.gif")).unwrap();
    assert_eq!(&gif[..6], b"GIF89a");
}

/// `learner export` of the run's checkpoint to a policy file and to ONNX,
/// the run's TensorBoard events, and a config the policy does not take.
fn check_export(dir: &Path, run: &Path) {
    let ckpt = run.join("checkpoint.json");
    // Export: the policy without its training state; eval loads it.
    let policy = dir.join("policy.json");
    let (code, _, err) = learner(&[
        "export",
        "--checkpoint",
        ckpt.to_str().unwrap(),
        "--out",
        policy.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let full: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&ckpt).unwrap()).unwrap();
    let small: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&policy).unwrap()).unwrap();
    assert!(full.get("train").is_some() && small.get("train").is_none());
    assert_eq!(full["actor"], small["actor"]);
    // ONNX: the run folder's config.toml by default; a bare policy file
    // needs --config; an unwritable path is named (the numbers are checked
    // in onnxruntime by python/tests/test_deploy.py).
    let onnx = dir.join("policy.onnx");
    let to_onnx = |checkpoint: &Path, out: &Path| {
        learner(&[
            "export",
            "--format",
            "onnx",
            "--checkpoint",
            checkpoint.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ])
    };
    let (code, _, err) = to_onnx(&ckpt, &onnx);
    assert_eq!(code, 0, "{err}");
    let params = small["actor"].as_array().unwrap().len() as u64;
    assert!(std::fs::metadata(&onnx).unwrap().len() > 4 * params);
    let (code, _, err) = to_onnx(&policy, &onnx);
    assert_ne!(code, 0);
    assert!(
        err.contains("no config.toml beside it") && err.contains("--config"),
        "{err}"
    );
    let (code, _, err) = to_onnx(&ckpt, Path::new("/no/such/folder/policy.onnx"));
    assert_ne!(code, 0);
    assert!(err.contains("/no/such/folder/policy.onnx"), "{err}");
    // TensorBoard: one event per update beside metrics.jsonl, plus the
    // file's version event.
    let events = learner::tensorboard::read(&run.join(learner::tensorboard::FILE_NAME)).unwrap();
    let lines = std::fs::read_to_string(run.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .count();
    assert_eq!(events.len(), lines + 1);
    // A config whose observation the policy does not take: one clear error.
    let (code, _, err) = learner(&[
        "eval",
        "--checkpoint",
        policy.to_str().unwrap(),
        "--config",
        "configs/robust.toml",
    ]);
    assert_ne!(code, 0);
    assert!(err.contains("takes 20 observations"), "{err}");
}

#[test]
fn bad_input_is_one_clear_error() {
    let (code, _, err) = learner(&["train", "--config", "/no/such.toml"]);
    assert_ne!(code, 0);
    assert!(
        err.contains("/no/such.toml") && err.trim().lines().count() == 1,
        "{err}"
    );
    let (code, _, err) = learner(&["eval", "--checkpoint", "/no/ckpt.json"]);
    assert_ne!(code, 0);
    assert!(err.contains("/no/ckpt.json"), "{err}");
    let (code, _, err) = learner(&["eval", "--controller", "magic"]);
    assert_ne!(code, 0);
    assert!(err.contains("magic"), "{err}");
    // Starts whose fixture cannot be drawn within reach (a fixture 1 m off
    // its spin axis, at the largest rate) are skipped and counted.
    let (code, out, err) = learner(&[
        "eval",
        "--controller",
        "baseline",
        "--config",
        "configs/tumbling.toml",
        "--set",
        "target.spin_radius=1.0",
        "--set",
        "target.draw=\"max\"",
        "--set",
        "task.max_steps=5000",
        "--randomize",
        "--episodes",
        "2",
    ]);
    assert_eq!(code, 0, "{err}");
    let s = last_json(&out);
    let skipped = s["unreachable_starts"].as_u64().unwrap();
    assert!(skipped >= 1, "{s}");
    assert_eq!(s["episodes"].as_u64().unwrap() + skipped, 2, "{s}");
}

/// `eval --stage K` succeeds at curriculum stage K's thresholds: the baseline
/// from the fixed start of configs/precision_wide.toml (stages 15x, 8x, 4x,
/// 2x, then 1 cm / 0.02 rad itself) reaches stage 0 (0.15 m, 0.3 rad) sooner
/// than the final stage, which is the default; a stage the config does not
/// have is one clear error naming the config and its stages.
#[test]
fn eval_at_a_curriculum_stage() {
    let eval = |extra: &[&str]| {
        let mut args = vec![
            "eval",
            "--controller",
            "baseline",
            "--config",
            "configs/precision_wide.toml",
        ];
        args.extend_from_slice(extra);
        learner(&args)
    };
    let run = |extra: &[&str]| {
        let (code, out, err) = eval(extra);
        assert_eq!(code, 0, "{err}");
        last_json(&out)
    };
    let loose = run(&["--stage", "0"]);
    let last = run(&["--stage", "4"]);
    assert_eq!(run(&[]), last, "the default is the config's own thresholds");
    assert_eq!(loose["success_rate"], 1.0);
    assert_eq!(last["success_rate"], 1.0);
    let steps = |v: &serde_json::Value| v["mean_steps_to_goal"].as_f64().unwrap();
    assert!(steps(&loose) < steps(&last), "{loose} {last}");
    let (code, _, err) = eval(&["--stage", "5"]);
    assert_ne!(code, 0);
    assert!(
        err.contains("--stage 5") && err.contains("precision_wide.toml") && err.contains("0..=4"),
        "{err}"
    );
}

/// `train --set KEY=VALUE` (repeatable) changes the run as the file would,
/// and the run folder's `config.toml` records the result; a key the config
/// does not have, or a value out of range, is one clear error naming it.
#[test]
fn train_takes_set_and_records_it() {
    let dir = crate::support::TempDir::new("learner-cli-set");
    let run = dir.join("run");
    let (code, out, err) = learner(&[
        "train",
        "--config",
        "configs/paper.toml",
        "--single-process",
        "--set",
        "ppo.envs=4",
        "--set",
        "ppo.n_steps=64",
        "--set",
        "ppo.minibatch=64",
        "--steps",
        "256",
        "--run-dir",
        run.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    // 4 envs x 64 steps: one update of 256 env steps.
    let s = last_json(&out);
    assert_eq!(
        (s["env_steps"].as_u64(), s["updates"].as_u64()),
        (Some(256), Some(1))
    );
    let recorded = rfsr_common::config::RunConfig::from_file(run.join("config.toml")).unwrap();
    assert_eq!((recorded.ppo.envs, recorded.ppo.n_steps), (4, 64));
    for (set, named) in [
        ("ppo.no_such_key=1", "no_such_key"),
        ("ppo.envs=0", "ppo.envs"),
        ("ppo.envs", "KEY=VALUE"),
    ] {
        let (code, _, err) = learner(&[
            "train",
            "--config",
            "configs/paper.toml",
            "--set",
            set,
            "--run-dir",
            dir.join("bad").to_str().unwrap(),
        ]);
        assert_ne!(code, 0, "{set}");
        assert!(
            err.contains(named) && err.trim().lines().count() == 1,
            "{set}: {err}"
        );
    }
}

/// `learner sweep` on the mission: a spin the wheels cannot absorb is a row
/// of its own, refused with the reason, not an error ending the sweep; the
/// other rows count the captures.
#[test]
fn sweep_counts_captures_and_refuses_what_the_wheels_cannot_store() {
    let dir = support::TempDir::new("sweep-mission");
    let config = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/mission.toml");
    let (code, out, err) = learner(&[
        "sweep",
        "--config",
        config.to_str().unwrap(),
        "--key",
        "target.spin_rate",
        "--values",
        "0,10",
        "--episodes",
        "1",
        "--set",
        "task.max_steps=120",
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("| full missions |"), "{out}");
    let csv = std::fs::read_to_string(dir.join("sweep.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines.len(), 3, "{csv}");
    assert!(
        lines[0].ends_with(",captures,missions,failures,refused"),
        "{csv}"
    );
    assert!(
        lines[1].starts_with("baseline,target.spin_rate,0,1,"),
        "{csv}"
    );
    assert!(
        lines[1].ends_with(','),
        "the point at rest is evaluated: {csv}"
    );
    assert!(
        lines[2].starts_with("baseline,target.spin_rate,10,,")
            && lines[2].contains("client.inertia"),
        "{csv}"
    );
    assert!(dir.join("sweep.png").is_file());
}

/// `learner eval --out` on the mission: the per-episode CSV carries the
/// capture's columns and the stack's figures are drawn.
#[test]
fn eval_writes_the_stack_columns_and_figures() {
    let dir = support::TempDir::new("eval-mission");
    let config = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/mission.toml");
    let (code, _, err) = learner(&[
        "eval",
        "--controller",
        "baseline",
        "--config",
        config.to_str().unwrap(),
        "--set",
        "task.max_steps=3600",
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let csv = std::fs::read_to_string(dir.join("episode_0.csv")).unwrap();
    let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    let held = header
        .iter()
        .position(|&c| c == "held")
        .expect("a held column");
    assert_eq!(
        &header[held..],
        &[
            "held",
            "stack_rate",
            "wheel_margin",
            "h_wheel0",
            "h_wheel1",
            "h_wheel2"
        ]
    );
    let column: Vec<f64> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(held).unwrap().parse().unwrap())
        .collect();
    assert!(column.iter().all(|&h| h == 0.0 || h == 1.0));
    assert!(column.contains(&1.0), "the baseline grasps within 15 s");
    for f in ["fig12_stack.png", "fig13_wheel_momentum.png", "episode.gif"] {
        assert!(dir.join(f).is_file(), "{f}");
    }
}
