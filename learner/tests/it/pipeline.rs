//! The multi-process pipeline as users run it: `learner train --workers 2`
//! starts two `sim-worker` processes over iceoryx2 shared memory. A clean run:
//! rollouts of both workers arrive, weight versions advance, the summary line
//! is printed and nothing of the run is left in iceoryx2. A crash run: one
//! worker is killed with -9 mid-run; it is restarted, the budget is finished,
//! every accepted rollout is trained on, and — since the restarted worker
//! continues from its snapshot — the final parameters equal the clean run's
//! bit for bit (no rollout lost or used twice). The run draws everything an
//! environment can draw (`configs/uncertain.toml`: target motion, robot,
//! noise, delay).

use learner::checkpoint::Checkpoint;
use rfsr_common::transport::{resources_of_run, Variant};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const UPDATES: u64 = 40;
const STEPS_PER_UPDATE: u64 = 2 * 64 * 4;

use crate::support;
use crate::support::sim_worker as worker_bin;

/// Every draw of the environments' streams on (a moving target, a drawn
/// robot, noise, delay: `configs/uncertain.toml`) and the client held
/// (`configs/mission.toml`, the envelope opened), so the restarted worker's
/// snapshot must carry all of them.
fn small_config(dir: &Path) -> PathBuf {
    let c = support::small_mission_config(100, 64, 8, 5);
    std::fs::create_dir_all(dir).unwrap();
    let path = dir.join("small.toml");
    std::fs::write(&path, c.to_toml().unwrap()).unwrap();
    path
}

fn start(config: &Path, run_dir: &Path) -> std::process::Child {
    Command::new(env!("CARGO_BIN_EXE_learner"))
        .args(["train", "--workers", "2", "--steps"])
        .arg((UPDATES * STEPS_PER_UPDATE).to_string())
        .arg("--config")
        .arg(config)
        .arg("--run-dir")
        .arg(run_dir)
        .arg("--worker-bin")
        .arg(worker_bin())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("learner starts")
}

fn finish(mut child: std::process::Child) -> serde_json::Value {
    // A hung pipeline fails the test instead of hanging CI.
    let t0 = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if t0.elapsed() > Duration::from_secs(180) {
            let _ = child.kill();
            let out = child.wait_with_output().unwrap();
            let stderr = String::from_utf8_lossy(&out.stderr);
            let tail: String = stderr
                .chars()
                .rev()
                .take(4000)
                .collect::<Vec<_>>()
                .into_iter()
                .rev()
                .collect();
            panic!("the learner did not finish within 180 s; its stderr ends:\n{tail}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "learner failed: {stderr}");
    let stdout = String::from_utf8(out.stdout).unwrap();
    serde_json::from_str(stdout.lines().last().expect("a summary line")).expect("JSON")
}

fn params(run_dir: &Path) -> (Vec<u32>, Vec<u32>) {
    let c = Checkpoint::load(&run_dir.join("checkpoint.json")).unwrap();
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect();
    (bits(&c.actor), bits(&c.critic))
}

#[test]
fn two_worker_processes_train_and_survive_a_kill() {
    let base = support::TempDir::new("pipeline");
    let config = small_config(&base);

    // Clean run.
    let clean = base.join("clean");
    let s = finish(start(&config, &clean));
    assert_eq!(s["updates"], UPDATES);
    assert_eq!(s["env_steps"], UPDATES * STEPS_PER_UPDATE);
    assert_eq!(s["rollouts_accepted"], 2 * UPDATES);
    assert_eq!(s["rollouts_trained"], 2 * UPDATES);
    assert_eq!(s["worker_restarts"], 0);
    let ckpt = Checkpoint::load(&clean.join("checkpoint.json")).unwrap();
    let seq = &ckpt.train.as_ref().unwrap().last_sequence;
    assert_eq!(
        seq,
        &vec![UPDATES, UPDATES],
        "every update has a rollout of each worker"
    );
    for k in 0..2 {
        let snap: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(clean.join(format!("workers/worker-{k}.json"))).unwrap(),
        )
        .unwrap();
        assert_eq!(
            snap["producer"]["policy_version"],
            UPDATES - 1,
            "weights advanced"
        );
    }
    let run = s["run"].as_str().unwrap();
    assert_eq!(resources_of_run(run, Variant::Ipc), Vec::<String>::new());

    // Crash run: kill worker 1 once the first updates are in.
    let crash = base.join("crash");
    let child = start(&config, &crash);
    let t0 = Instant::now();
    let metrics = crash.join("metrics.jsonl");
    while std::fs::read_to_string(&metrics).map_or(0, |m| m.lines().count()) < 3 {
        assert!(t0.elapsed() < Duration::from_secs(120), "no progress");
        std::thread::sleep(Duration::from_millis(20));
    }
    let info: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(crash.join("run.json")).unwrap()).unwrap();
    let pid = info["worker_pids"][1].as_u64().unwrap();
    let killed = Command::new("kill")
        .args(["-9", &pid.to_string()])
        .status()
        .unwrap();
    assert!(killed.success());
    let s = finish(child);
    assert_eq!(s["env_steps"], UPDATES * STEPS_PER_UPDATE);
    assert!(s["worker_restarts"].as_u64().unwrap() >= 1, "{s}");
    assert_eq!(s["rollouts_trained"], s["rollouts_accepted"]);
    assert_eq!(
        params(&crash),
        params(&clean),
        "same parameters as without the crash"
    );
    let run = s["run"].as_str().unwrap();
    assert_eq!(resources_of_run(run, Variant::Ipc), Vec::<String>::new());
}
