//! A stop signal at any moment is a clean stop: `learner train` with worker
//! processes gets SIGTERM (to the learner alone) or SIGINT (to its whole
//! process group, as Ctrl-C in a terminal sends it) at moments spread over
//! its run (starting, waiting for rollouts, learning, evaluating,
//! checkpointing), and each time exits 0 with a checkpoint that `--resume`
//! continues to the same networks, bit for bit, as a run never stopped,
//! with every rollout accepted and trained once.

use crate::support;

use std::os::unix::process::CommandExt;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

const STEPS: &str = "1536"; // 6 updates of 4 envs x 64 steps

fn train(config: &Path, run: &Path, resume: bool) -> Command {
    train_with(config, run, resume, "2")
}

/// `learner train` with `workers` local worker processes.
fn train_with(config: &Path, run: &Path, resume: bool, workers: &str) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_learner"));
    c.args([
        "train",
        "--config",
        config.to_str().unwrap(),
        "--steps",
        STEPS,
    ])
    .args(["--workers", workers, "--run-dir", run.to_str().unwrap()])
    .current_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
    .stdout(Stdio::piped())
    .stderr(Stdio::piped());
    if resume {
        c.arg("--resume");
    }
    c
}

/// The actor's parameters (bits) and the rollouts accepted and trained.
fn finished(run: &Path) -> (Vec<u32>, u64, u64) {
    let text = std::fs::read_to_string(run.join("checkpoint.json")).unwrap();
    let c: serde_json::Value = serde_json::from_str(&text).unwrap();
    let bits = c["actor"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| (x.as_f64().unwrap() as f32).to_bits())
        .collect();
    let n = &c["train"]["counters"];
    (
        bits,
        n["accepted"].as_u64().unwrap(),
        n["trained"].as_u64().unwrap(),
    )
}

/// A moment in a run, read from its progress (not the clock, so that a
/// faster or slower machine stops at the same stage).
#[derive(Clone, Copy, Debug)]
enum Moment {
    /// The run folder exists: the learner is starting (its stop handler,
    /// set before anything else, is in place).
    Started,
    /// The run folder's `run.json` is written: the workers are starting.
    Launched,
    /// This many updates are in `metrics.jsonl`: the next is gathering,
    /// learning, evaluating or checkpointing.
    Updates(usize),
}

/// The moments the stop test signals at, over the 6 updates of its run.
const MOMENTS: [Moment; 10] = [
    Moment::Started,
    Moment::Launched,
    Moment::Updates(1),
    Moment::Updates(1),
    Moment::Updates(2),
    Moment::Updates(3),
    Moment::Updates(3),
    Moment::Updates(4),
    Moment::Updates(5),
    Moment::Updates(5),
];

/// Waits until `child`'s run in `run` reaches `moment` (or the child ends;
/// a watchdog fails the test after 5 minutes).
fn reach(child: &mut std::process::Child, run: &Path, moment: Moment) {
    let start = std::time::Instant::now();
    let reached = || match moment {
        Moment::Started => run.is_dir(),
        Moment::Launched => run.join("run.json").exists(),
        Moment::Updates(n) => {
            std::fs::read_to_string(run.join("metrics.jsonl")).is_ok_and(|t| t.lines().count() >= n)
        }
    };
    while !reached() && child.try_wait().unwrap().is_none() {
        assert!(
            start.elapsed() < Duration::from_secs(300),
            "the run never reached {moment:?}"
        );
        std::thread::sleep(Duration::from_millis(2));
    }
}

#[test]
fn a_stop_signal_at_any_moment_is_a_clean_stop() {
    let (dir, config) = support::small_config_file("signals", 1, 2);
    let straight = dir.join("straight");
    let out = train(&config, &straight, false).output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let want = finished(&straight);
    assert_eq!(want.1, want.2, "every accepted rollout trained once");
    let mut stopped_early = 0;
    for (k, moment) in MOMENTS.into_iter().enumerate() {
        let run = dir.join(format!("run{k}"));
        let group = k % 2 == 1;
        let mut cmd = train(&config, &run, false);
        cmd.process_group(0);
        let mut child = cmd.spawn().unwrap();
        reach(&mut child, &run, moment);
        let at = format!("{moment:?}");
        let (signal, target) = if group {
            ("-INT", format!("-{}", child.id()))
        } else {
            ("-TERM", child.id().to_string())
        };
        let _ = Command::new("kill").args([signal, "--", &target]).status();
        let out = child.wait_with_output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            out.status.success(),
            "{signal} at {at}: {:?}\n{err}",
            out.status
        );
        assert!(!err.contains("error"), "{signal} at {at}:\n{err}");
        let summary: serde_json::Value =
            serde_json::from_str(String::from_utf8_lossy(&out.stdout).lines().last().unwrap())
                .unwrap();
        if summary["updates"].as_u64().unwrap() < 6 {
            stopped_early += 1;
        }
        let out = train(&config, &run, true).output().unwrap();
        assert!(
            out.status.success(),
            "resume after {signal} at {at}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        // The same networks, and the rollouts of the two sessions add up:
        // each accepted once and trained once.
        assert_eq!(finished(&run), want, "{signal} at {at}, resumed");
    }
    // The moments reached into the run, not only past its end (those up
    // to the fourth update leave at least two to go).
    assert!(
        stopped_early >= 5,
        "{stopped_early} of 10 stopped before the end"
    );
}

/// The same with a remote worker (`sim-worker join` over zenoh on
/// 127.0.0.1): SIGTERM to the learner at moments over its run is a clean
/// stop (exit 0, no error, the worker told to leave exits 0), and `--resume`
/// with a worker joining again finishes the run with every accepted rollout
/// trained once. (A resumed remote slot starts fresh environments, its
/// states stayed with the worker, so the networks are not compared.)
#[cfg(feature = "remote")]
#[test]
fn with_a_remote_worker_a_stop_signal_is_a_clean_stop() {
    let _network = support::network();
    let (dir, config) = support::small_config_file("signals-remote", 1, 2);
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    // One local worker process and the remote one.
    let learner = |run: &Path, resume: bool| {
        let mut c = train_with(&config, run, resume, "1");
        c.args(["--listen", &endpoint, "--remote-workers", "1"]);
        c.args([
            "--join-timeout",
            &support::REMOTE_JOIN_TIMEOUT_S.to_string(),
        ]);
        c
    };
    let worker = || {
        Command::new(support::sim_worker())
            .args(["join", "--connect", &endpoint, "--timeout", "30"])
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    };
    let mut left_when_told = 0;
    for (k, moment) in [Moment::Launched, Moment::Updates(2), Moment::Updates(4)]
        .into_iter()
        .enumerate()
    {
        let run = dir.join(format!("remote{k}"));
        let mut child = learner(&run, false).spawn().unwrap();
        let mut w = worker();
        reach(&mut child, &run, moment);
        let at = format!("{moment:?}");
        let _ = Command::new("kill")
            .args(["-TERM", &child.id().to_string()])
            .status();
        let out = child.wait_with_output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            out.status.success(),
            "SIGTERM at {at}: {:?}\n{err}",
            out.status
        );
        assert!(!err.contains("error"), "SIGTERM at {at}:\n{err}");
        // A joined worker is told to stop and exits 0; one still trying to
        // join (a stop while the learner waited for it) is stopped here.
        let deadline = std::time::Instant::now() + Duration::from_secs(10);
        let status = loop {
            if let Some(s) = w.try_wait().unwrap() {
                break Some(s);
            }
            if std::time::Instant::now() > deadline {
                break None;
            }
            std::thread::sleep(Duration::from_millis(50));
        };
        match status {
            Some(s) => {
                assert!(s.success(), "the remote worker at {at}: {s:?}");
                left_when_told += 1;
            }
            None => {
                let _ = w.kill();
                let _ = w.wait();
            }
        }
        let resumed = learner(&run, true).spawn().unwrap();
        let mut w = worker();
        let out = resumed.wait_with_output().unwrap();
        assert!(
            out.status.success(),
            "resume at {at}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(w.wait().unwrap().success());
        let (_, accepted, trained) = finished(&run);
        let c: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(run.join("checkpoint.json")).unwrap())
                .unwrap();
        assert_eq!(c["updates"].as_u64(), Some(6), "at {at}");
        assert_eq!((accepted, trained), (12, 12), "at {at}");
    }
    assert!(
        left_when_told >= 2,
        "{left_when_told} of 3 workers left when told"
    );
}

/// A worker process that sends a rollout no environment makes (an arm joint
/// at 40 rad, injected once through `RFSR_FAULT_ONCE`) is replaced: the
/// learner names the field and the worker's slot, restarts the process from
/// its snapshot, and the run finishes with the rollout counted invalid and
/// every accepted rollout trained once.
#[test]
fn a_worker_process_that_sends_a_bad_rollout_is_restarted() {
    let (dir, config) = support::small_config_file("tampered-process", 1, 2);
    let run = dir.join("run");
    let marker = dir.join("corrupted");
    let out = train(&config, &run, false)
        .env(rfsr_common::worker::FAULT_ONCE, &marker)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(marker.exists(), "no rollout was corrupted");
    assert!(
        err.contains("rejected a rollout from worker slot")
            && err.contains("no environment of the run makes (angle/shoulder_pan_joint)")
            && err.contains("sent a rollout that failed validation; restarting it"),
        "{err}"
    );
    let c: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("checkpoint.json")).unwrap())
            .unwrap();
    let n = &c["train"]["counters"];
    assert_eq!(
        (n["invalid"].as_u64(), n["restarts"].as_u64()),
        (Some(1), Some(1))
    );
    assert_eq!(n["accepted"], n["trained"]);
    assert_eq!(c["updates"].as_u64(), Some(6));
}
