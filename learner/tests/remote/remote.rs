//! Workers on other machines, across a real boundary on one machine:
//! the remote worker runs in an iceoryx2 domain of its own (its own prefix, so
//! it sees none of the learner's services) and reaches the learner only through
//! iceoryx2's link over zenoh on TCP 127.0.0.1.
//!
//! - 1 local + 1 remote worker train bit for bit like 2 local workers.
//! - A worker of another build, or one asking for another run, is refused with
//!   a message saying why; a worker with no learner gives up after --timeout.
//! - With mutual TLS (certificates made at test time) or a shared secret
//!   (zenoh's user-password authentication), only workers holding the run's
//!   credentials get an answer; the others give up and the run is unaffected.
//! - A learner whose workers miss `--join-timeout` gives up, saying so, at the
//!   start and when a lost worker's slot stays empty.
//! - `sim-worker join` killed with -9 mid-run: the learner counts it lost, a
//!   worker joining in its place continues the slot, the run finishes, the
//!   worker exits 0 at the end and no iceoryx2 resource of the run is left.

use learner::checkpoint::Checkpoint;
use learner::runner::{train, RemoteWorkers, TrainOptions};
use learner::supervisor::{build_commit, Launch};
use rfsr_common::link::{build_id, join, JoinOptions, LinkError};
use rfsr_common::rollout::RolloutHeader;
use rfsr_common::transport::{resources_of_run, Variant};
use rfsr_common::worker::Tamper;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use crate::support;
use crate::support::{fingerprint, sim_worker};

pub(super) fn config() -> rfsr_common::config::RunConfig {
    let mut c = support::small_config(40, 32, 4, 23);
    c.ppo.minibatch = 32;
    c
}

/// A TCP endpoint on 127.0.0.1 that nothing listens on right now.
pub(super) fn free_endpoint() -> String {
    let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    format!("tcp/127.0.0.1:{}", l.local_addr().unwrap().port())
}

pub(super) fn join_options(endpoint: &str, tag: &str) -> JoinOptions {
    JoinOptions {
        connect: endpoint.into(),
        timeout: Duration::from_secs(60),
        run: None,
        zenoh_config: None,
        build: build_id(build_commit()),
        domain: Some(format!("rfsr_test_{}_{tag}_", std::process::id())),
        tamper: None,
    }
}

pub(super) fn temp(name: &str) -> support::TempDir {
    support::TempDir::new(&format!("remote-{name}"))
}

/// One remote worker joining at `listen` (zenoh config `zenoh_config`),
/// the learner waiting at most `join_timeout` for it.
fn one_remote(
    listen: impl Into<String>,
    zenoh_config: Option<PathBuf>,
    join_timeout: Duration,
) -> RemoteWorkers {
    RemoteWorkers {
        listen: listen.into(),
        workers: 1,
        zenoh_config,
        insecure: false,
        join_timeout: Some(join_timeout),
    }
}

/// `c` trained into `dir` by 1 local worker thread and 1 remote worker
/// joining at `listen` (zenoh config `zenoh_config`), for `steps` env steps.
pub(super) fn train_with_remote(
    c: &rfsr_common::config::RunConfig,
    dir: PathBuf,
    listen: impl Into<String>,
    zenoh_config: Option<PathBuf>,
    steps: u64,
) -> anyhow::Result<learner::runner::Outcome> {
    train(
        c,
        &TrainOptions {
            run_dir: Some(dir),
            launch: Launch::Threads(1),
            remote: Some(one_remote(
                listen,
                zenoh_config,
                Duration::from_secs(support::REMOTE_JOIN_TIMEOUT_S),
            )),
            ..TrainOptions::single(steps)
        },
    )
}

/// The reference: `c` trained into `dir` by 2 local worker threads.
pub(super) fn train_locally(
    c: &rfsr_common::config::RunConfig,
    dir: PathBuf,
    steps: u64,
) -> learner::runner::Outcome {
    train(
        c,
        &TrainOptions {
            run_dir: Some(dir),
            launch: Launch::Threads(2),
            ..TrainOptions::single(steps)
        },
    )
    .unwrap()
}

#[test]
fn one_local_and_one_remote_worker_train_like_two_local() {
    let _network = support::network();
    let c = config();
    let steps = 3 * (c.ppo.n_steps * c.ppo.envs) as u64;
    let (a, b) = (temp("two-local"), temp("local-remote"));
    let local = train_locally(&c, a.to_path_buf(), steps);
    let endpoint = free_endpoint();
    let stop = AtomicBool::new(false);
    let opts = join_options(&endpoint, "same");
    let (remote, joined) = std::thread::scope(|s| {
        let worker = s.spawn(|| join(&opts, &stop, |_| {}));
        let remote = train_with_remote(&c, b.to_path_buf(), endpoint.clone(), None, steps);
        (remote, worker.join().expect("the worker thread"))
    });
    let remote = remote.unwrap();
    let joined = joined.expect("the remote worker ends when the run does");
    assert_eq!((joined.reply.slot, joined.reply.workers), (1, 2));
    assert_eq!(joined.summary.rollouts, remote.updates as u64);
    assert_eq!(remote.counters.accepted, 2 * remote.updates as u64);
    assert_eq!(remote.counters.dropped() + remote.counters.remote_lost, 0);
    let ckpt = |d: &Path| Checkpoint::load(&d.join("checkpoint.json")).unwrap();
    assert!(
        fingerprint(&remote, &ckpt(&b)) == fingerprint(&local, &ckpt(&a)),
        "1 local + 1 remote worker trained differently from 2 local ones"
    );
    for run in [&local.run, &remote.run] {
        assert_eq!(resources_of_run(run, Variant::Local), Vec::<String>::new());
    }
}

#[test]
fn other_builds_other_runs_and_no_learner_are_refused_clearly() {
    let _network = support::network();
    let c = config();
    let endpoint = free_endpoint();
    let stop = AtomicBool::new(false);
    // Nobody listens: the worker gives up after its timeout, saying where it looked.
    let mut lonely = join_options(&endpoint, "lonely");
    lonely.timeout = Duration::from_millis(1500);
    let t = Instant::now();
    let e = join(&lonely, &stop, |_| {}).unwrap_err();
    assert!(matches!(e, LinkError::NoLearner { .. }), "{e}");
    assert!(e.to_string().contains(&endpoint), "{e}");
    assert!(t.elapsed() < Duration::from_secs(30));
    let (refusals, trained) = std::thread::scope(|s| {
        let run = s.spawn(|| {
            train(
                &c,
                &TrainOptions {
                    launch: Launch::Threads(1),
                    remote: Some(one_remote(
                        endpoint.clone(),
                        None,
                        Duration::from_secs(support::REMOTE_JOIN_TIMEOUT_S),
                    )),
                    ..TrainOptions::single((c.ppo.n_steps * c.ppo.envs) as u64)
                },
            )
        });
        let mut other_build = join_options(&endpoint, "build");
        other_build.build = build_id(Some("0000000 another build"));
        let build = join(&other_build, &stop, |_| {}).unwrap_err().to_string();
        let mut other_run = join_options(&endpoint, "run");
        other_run.run = Some("some-other-run".into());
        let run_refused = join(&other_run, &stop, |_| {}).unwrap_err().to_string();
        // The run still waits for its worker: this one it takes.
        let ok = join(&join_options(&endpoint, "ok"), &stop, |_| {});
        assert!(ok.is_ok(), "{:?}", ok.err());
        ((build, run_refused), run.join().unwrap())
    });
    let (build, run) = refusals;
    assert!(
        build.contains("refused")
            && build.contains("another build")
            && build.contains("same build"),
        "{build}"
    );
    assert!(run.contains("some-other-run"), "{run}");
    trained.unwrap();
}

/// A child process killed if the test fails before it is waited for (a
/// learner waiting for remote workers would otherwise outlive the test).
struct Reaped(Option<std::process::Child>);

impl Reaped {
    fn get(&mut self) -> &mut std::process::Child {
        self.0.as_mut().expect("not yet waited for")
    }
}

impl Drop for Reaped {
    fn drop(&mut self) {
        if let Some(c) = self.0.as_mut() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// Waits until `f` holds (polling), or panics after `secs` naming `what`.
fn wait_for(secs: u64, what: &str, mut f: impl FnMut() -> bool) {
    let t = Instant::now();
    while !f() {
        assert!(t.elapsed() < Duration::from_secs(secs), "timed out: {what}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn a_remote_worker_killed_mid_run_is_counted_and_replaced() {
    let _network = support::network();
    let dir = temp("killed");
    std::fs::create_dir_all(&dir).unwrap();
    let mut c = config();
    c.ppo.checkpoint_every = 1000;
    let config_path = dir.join("config.toml");
    std::fs::write(&config_path, c.to_toml().unwrap()).unwrap();
    let endpoint = free_endpoint();
    let updates = 30;
    let learner = Command::new(env!("CARGO_BIN_EXE_learner"))
        .args(["train", "--workers", "1", "--config"])
        .arg(&config_path)
        .args([
            "--steps",
            &(updates * c.ppo.n_steps * c.ppo.envs).to_string(),
        ])
        .arg("--run-dir")
        .arg(dir.join("run"))
        .args(["--listen", &endpoint, "--remote-workers", "1"])
        .args([
            "--join-timeout",
            &support::REMOTE_JOIN_TIMEOUT_S.to_string(),
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut learner = Reaped(Some(learner));
    // The learner's stderr, line by line, into a shared log.
    let log = std::sync::Arc::new(std::sync::Mutex::new(String::new()));
    let reader = {
        let log = log.clone();
        let stderr = learner.get().stderr.take().unwrap();
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                let mut l = log.lock().unwrap();
                l.push_str(&line);
                l.push('\n');
            }
        })
    };
    let worker = || {
        Command::new(sim_worker())
            .args(["join", "--connect", &endpoint, "--timeout", "60"])
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    };
    let mut first = worker();
    let metrics = dir.join("run").join("metrics.jsonl");
    let lines = || {
        std::fs::read_to_string(&metrics)
            .map(|t| t.lines().count())
            .unwrap_or(0)
    };
    wait_for(120, "a few updates with the first remote worker", || {
        let done = lines() >= 3;
        let ended =
            learner.get().try_wait().unwrap().is_some() || first.try_wait().unwrap().is_some();
        assert!(
            done || !ended,
            "a process ended early; the learner said: {}",
            log.lock().unwrap()
        );
        done
    });
    first.kill().unwrap(); // SIGKILL
    let _ = first.wait();
    wait_for(60, "the learner noticing the lost worker", || {
        log.lock()
            .unwrap()
            .contains("lost; waiting for a worker to join")
    });
    let at_loss = lines();
    let second = worker();
    let out = second.wait_with_output().unwrap();
    let worker_err = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(out.status.success(), "the second worker: {worker_err}");
    assert!(
        worker_err.contains("joined run") && worker_err.contains("the run ended"),
        "{worker_err}"
    );
    let learner_out = learner.0.take().unwrap().wait_with_output().unwrap();
    reader.join().unwrap();
    let log = log.lock().unwrap().clone();
    assert!(learner_out.status.success(), "{log}");
    let stdout = String::from_utf8_lossy(&learner_out.stdout);
    let summary: serde_json::Value =
        serde_json::from_str(stdout.lines().last().expect("a summary line")).unwrap();
    assert_eq!(summary["remote_workers_lost"], 1, "{summary}");
    assert_eq!(summary["updates"], updates as u64, "{summary}");
    assert!(at_loss < updates, "the worker was lost mid-run");
    let run = summary["run"].as_str().unwrap();
    assert_eq!(resources_of_run(run, Variant::Ipc), Vec::<String>::new());
}

/// A TCP relay from a port of its own to `target`, whose connections
/// [`Relay::cut`] closes for good: the remote worker's link connection dies
/// while the worker process lives on. (A cut that lets zenoh connect again
/// within a second heals: the tokens come back, nothing is counted lost.)
struct Relay {
    port: u16,
    streams: std::sync::Arc<std::sync::Mutex<Vec<std::net::TcpStream>>>,
    closed: std::sync::Arc<AtomicBool>,
}

impl Relay {
    fn start(target: std::net::SocketAddr) -> Relay {
        let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let port = listener.local_addr().unwrap().port();
        let streams = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let closed = std::sync::Arc::new(AtomicBool::new(false));
        let (kept, refuse) = (streams.clone(), closed.clone());
        std::thread::spawn(move || {
            for inbound in listener.incoming().map_while(Result::ok) {
                if refuse.load(Ordering::SeqCst) {
                    let _ = inbound.shutdown(std::net::Shutdown::Both);
                    continue;
                }
                let Ok(outbound) = std::net::TcpStream::connect(target) else {
                    continue;
                };
                let pairs = [
                    (inbound.try_clone().unwrap(), outbound.try_clone().unwrap()),
                    (outbound.try_clone().unwrap(), inbound.try_clone().unwrap()),
                ];
                kept.lock().unwrap().extend([inbound, outbound]);
                for (mut from, mut to) in pairs {
                    std::thread::spawn(move || {
                        let _ = std::io::copy(&mut from, &mut to);
                        let _ = to.shutdown(std::net::Shutdown::Both);
                    });
                }
            }
        });
        Relay {
            port,
            streams,
            closed,
        }
    }

    /// Closes every relayed connection (both directions) and refuses new
    /// ones.
    fn cut(&self) {
        self.closed.store(true, Ordering::SeqCst);
        for s in self.streams.lock().unwrap().drain(..) {
            let _ = s.shutdown(std::net::Shutdown::Both);
        }
    }
}

#[test]
fn a_cut_link_connection_is_counted_and_the_slot_rejoined() {
    let _network = support::network();
    let c = config();
    let endpoint = free_endpoint();
    let addr: std::net::SocketAddr = endpoint.trim_start_matches("tcp/").parse().unwrap();
    let stop = AtomicBool::new(false);
    let updates = 100;
    let dir = temp("cut");
    let metrics = dir.join("metrics.jsonl");
    let lines = || {
        std::fs::read_to_string(&metrics)
            .map(|t| t.lines().count())
            .unwrap_or(0)
    };
    // The first worker reaches the learner through the relay only.
    let relay = Relay::start(addr);
    let relayed = join_options(&format!("tcp/127.0.0.1:{}", relay.port), "relayed");
    let outcome = std::thread::scope(|s| {
        let run = s.spawn(|| {
            train_with_remote(
                &c,
                dir.to_path_buf(),
                endpoint.clone(),
                None,
                (updates * c.ppo.n_steps * c.ppo.envs) as u64,
            )
        });
        let first = s.spawn(|| join(&relayed, &stop, |_| {}));
        wait_for(60, "a few updates with the relayed worker", || lines() >= 3);
        relay.cut();
        let at_cut = lines();
        assert!(at_cut < updates, "cut mid-run");
        // The cut worker sees the learner vanish and stops with an error.
        let e = first.join().unwrap().unwrap_err().to_string();
        assert!(e.contains("is gone"), "{e}");
        // Another worker takes the slot and the run ends normally.
        let second = join(&join_options(&endpoint, "second"), &stop, |_| {});
        let second = second.expect("the second worker ends with the run");
        (run.join().unwrap().unwrap(), second)
    });
    let (out, second) = outcome;
    assert_eq!(out.updates, updates);
    assert_eq!(out.counters.remote_lost, 1, "{:?}", out.counters);
    assert_eq!(second.reply.slot, 1);
    assert!(second.reply.acked >= 3, "the slot continues its sequence");
}

/// `learner train` on the paper config, one worker thread, 512 steps,
/// listening at `endpoint` for one remote worker, with `extra` arguments:
/// what it printed and how it ended.
fn train_listening(endpoint: &str, extra: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_learner"))
        .args([
            "train",
            "--config",
            "configs/paper.toml",
            "--single-process",
        ])
        .args([
            "--steps",
            "512",
            "--listen",
            endpoint,
            "--remote-workers",
            "1",
        ])
        .args(extra)
        .current_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
        .output()
        .unwrap()
}

/// `--listen` on an address other hosts reach is refused without
/// authentication (one error line saying how to set it up, before any
/// worker starts); `--insecure` is the user's explicit way past it.
#[test]
fn listening_off_this_host_needs_authentication() {
    let _network = support::network();
    let out = train_listening("tcp/0.0.0.0:7447", &[]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    let line = err.lines().last().unwrap();
    assert!(
        line.contains("refusing to listen at tcp/0.0.0.0:7447 without authentication")
            && line.contains("--insecure"),
        "{err}"
    );
}

/// `--join-timeout`: a learner whose remote workers do not all join in
/// time gives up with an error saying how many joined, where, and which flag
/// set the limit (without it the learner waits until they do or Ctrl-C).
#[test]
fn a_learner_gives_up_when_its_remote_workers_miss_the_join_timeout() {
    let _network = support::network();
    let (endpoint, dir) = (free_endpoint(), temp("join-timeout"));
    let run_dir = dir.display().to_string();
    let out = train_listening(&endpoint, &["--join-timeout", "0.5", "--run-dir", &run_dir]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(
        err.contains(&format!(
            "0 of 1 remote worker(s) joined at {endpoint} within 0.5 s"
        )) && err.contains("--join-timeout"),
        "{err}"
    );
}

/// A slot whose worker left mid-run waits for another worker for at most
/// `--join-timeout`; then the run ends with an error saying so (without the
/// bound it waits until Ctrl-C). The timeout (10 s) also bounds the first
/// join, which takes seconds on a loaded machine.
#[test]
fn a_learner_gives_up_when_a_lost_workers_slot_stays_empty() {
    let _network = support::network();
    let c = config();
    let endpoint = free_endpoint();
    let dir = temp("vacant");
    let metrics = dir.join("metrics.jsonl");
    let stop = AtomicBool::new(false);
    let updates = 1000;
    let (run, joined) = std::thread::scope(|s| {
        let run = s.spawn(|| {
            train(
                &c,
                &TrainOptions {
                    run_dir: Some(dir.to_path_buf()),
                    launch: Launch::Threads(1),
                    remote: Some(one_remote(endpoint.clone(), None, Duration::from_secs(10))),
                    ..TrainOptions::single((updates * c.ppo.n_steps * c.ppo.envs) as u64)
                },
            )
        });
        let worker = s.spawn(|| join(&join_options(&endpoint, "leaves"), &stop, |_| {}));
        // Longer than the worker's own join timeout (60 s): a worker that
        // cannot join ends, and its error is reported below.
        wait_for(90, "a few updates with the remote worker", || {
            let ended = run.is_finished() || worker.is_finished();
            ended || std::fs::read_to_string(&metrics).map_or(0, |t| t.lines().count()) >= 2
        });
        stop.store(true, Ordering::SeqCst);
        (run.join().unwrap(), worker.join().unwrap())
    });
    let e = match (run, joined) {
        (Err(e), Ok(_)) => format!("{e:#}"),
        (r, j) => panic!(
            "expected the run to give up and the worker to leave when asked: \
             the run {:?}, the worker {:?}",
            r.map(|o| o.updates),
            j.map(|j| j.summary.rollouts)
        ),
    };
    assert!(
        e.contains(&format!(
            "1 of 1 remote worker slot(s) at {endpoint} stayed empty for 10 s"
        )) && e.contains("--join-timeout"),
        "{e}"
    );
}

/// Where the fields of an outgoing rollout start (the layout's order).
fn field_start(h: &RolloutHeader, field: usize) -> usize {
    let n = (h.envs * h.steps) as usize;
    let (d, a) = (h.obs_dim as usize, h.act_dim as usize);
    [
        0,
        n * d,
        n * d + n * a,
        n * d + n * a + n,
        n * d + n * a + 2 * n,
    ][field]
}

/// A worker that corrupts one field of its second rollout, for each field
/// in turn: the learner rejects the rollout naming the field, drops the
/// worker (which is told and stops: `Refused`, not a re-join), and the next
/// worker takes the slot. A clean worker then finishes the run: every
/// rejection counted, every drop counted as a lost worker, the counters add
/// up and the networks are finite.
#[test]
fn a_worker_that_sends_a_bad_rollout_is_dropped_and_replaced() {
    let _network = support::network();
    let c = config();
    // Each bad worker's slot costs one update; the clean one does the rest.
    let cases: Vec<(&str, Tamper)> = vec![
        ("a shape that is not the run's", |n, h, _| {
            if n == 1 {
                h.obs_dim += 1
            }
        }),
        ("other service", |n, h, _| {
            if n == 1 {
                h.worker = 0
            }
        }),
        ("episode records that do not match", |n, h, _| {
            if n == 1 {
                h.episodes += 1
            }
        }),
        ("a policy version from the future", |n, h, _| {
            if n == 1 {
                h.policy_version += 1000
            }
        }),
        ("a value that is not finite", |n, h, buf| {
            if n == 1 {
                buf[field_start(h, 3) + 2] = f32::NAN // a reward
            }
        }),
        ("an episode-end flag that is not 0 or 1", |n, h, buf| {
            if n == 1 {
                buf[field_start(h, 4)] = 0.5
            }
        }),
        ("no environment of the run makes (angle/", |n, _, buf| {
            if n == 1 {
                buf[4] = 40.0 // the first arm joint's angle [rad]
            }
        }),
        ("no environment of the run makes (base_qx)", |n, _, buf| {
            if n == 1 {
                buf[..4].iter_mut().for_each(|x| *x *= 2.0)
            }
        }),
    ];
    let steps = (cases.len() + 4) as u64 * (c.ppo.n_steps * c.ppo.envs) as u64;
    let dir = temp("tampered");
    let endpoint = free_endpoint();
    let stop = AtomicBool::new(false);
    let mut refusals = Vec::new();
    let (outcome, clean) = std::thread::scope(|s| {
        let learner =
            s.spawn(|| train_with_remote(&c, dir.to_path_buf(), endpoint.clone(), None, steps));
        for (k, (_, tamper)) in cases.iter().enumerate() {
            let opts = JoinOptions {
                tamper: Some(*tamper),
                ..join_options(&endpoint, &format!("bad{k}"))
            };
            refusals.push(join(&opts, &stop, |_| {}));
        }
        let clean = join(&join_options(&endpoint, "clean"), &stop, |_| {});
        (learner.join().expect("the learner's thread"), clean)
    });
    for ((expected, _), refusal) in cases.iter().zip(&refusals) {
        match refusal {
            Err(LinkError::Refused { reason, .. }) => assert!(
                reason.starts_with("dropped from slot 1") && reason.contains(expected),
                "expected a drop for {expected:?}, got: {reason}"
            ),
            Err(e) => panic!("{expected}: expected a drop, got: {e}"),
            Ok(j) => panic!(
                "{expected}: the worker was not dropped ({} rollouts)",
                j.summary.rollouts
            ),
        }
    }
    let outcome = outcome.unwrap();
    clean.expect("the clean worker finishes the run");
    let n = cases.len() as u64;
    assert_eq!(outcome.counters.invalid, n);
    assert_eq!(outcome.counters.remote_lost, n);
    assert_eq!(outcome.counters.accepted, outcome.counters.trained);
    assert_eq!(outcome.counters.trained, 2 * outcome.updates as u64);
    let ckpt = Checkpoint::load(&dir.join("checkpoint.json")).unwrap();
    assert!(ckpt.actor.iter().all(|x| x.is_finite()));
}
