//! `sim-worker bench-ipc`: publish -> receive time of one rollout (512 steps x
//! 1, 8 and 64 envs of the paper's 20-D observation) between two processes, over
//! the pipeline's own ports ([`WorkerPort::publish`] in a child process,
//! [`LearnerPort::receive`] here). The child stamps the wall clock into the
//! sample right before `send`; this process reads the clock when the sample is
//! in its hands. Ping-pong (the next rollout is requested with a weights
//! message), so every sample travels alone; medians are reported, two ways:
//! the data path (this process polls `receive` — the bench only; training never
//! spins) and event-driven (this process sleeps on the rollout listener, so the
//! time includes the operating system waking it).
//!
//! `--link`: the same across iceoryx2's zenoh link on 127.0.0.1, as a remote
//! worker's rollouts travel: the child publishes in an iceoryx2 domain of its
//! own with a link that connects to this process's (which listens), and it
//! also times each weights message (the paper actor's size) from publish here
//! to its hands there (one clock: both processes run on this machine).

use anyhow::Context;
use rfsr_common::link::{open_session, session_config, LinkThread, Side};
use rfsr_common::rl::RunningNormalizer;
use rfsr_common::rollout::{RolloutHeader, RolloutLayout};
use rfsr_common::transport::{self, ipc, local, LearnerPort, Route, Sizing, WorkerPort};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// Environment counts measured.
const ENVS: [usize; 3] = [1, 8, 64];

fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

fn layout(envs: usize) -> RolloutLayout {
    RolloutLayout {
        envs,
        steps: 512,
        obs_dim: 20,
        act_dim: 9,
    }
}

/// The paper actor's parameter count (the weights message of `--link`).
fn actor_len() -> usize {
    rfsr_common::policy::NetworkSpec::of(&rfsr_common::config::RunConfig::paper()).actor_params()
}

/// Measures every size; prints a table on stderr and the JSON line on stdout.
/// `link`: across the zenoh link at this endpoint instead of shared memory.
pub fn run(seconds: f64, link: Option<&str>) -> anyhow::Result<()> {
    anyhow::ensure!(seconds > 0.0, "--seconds must be > 0");
    let exe = std::env::current_exe().context("unable to locate sim-worker")?;
    let (mut bytes, mut medians, mut woken_medians) = (Vec::new(), Vec::new(), Vec::new());
    let mut weights_medians = Vec::new();
    let actor = vec![0.25f32; if link.is_some() { actor_len() } else { 0 }];
    for envs in ENVS {
        let l = layout(envs);
        let run = format!("bench-{:x}-{envs}", std::process::id());
        let port = LearnerPort::<ipc::Service>::create(
            &run,
            Sizing {
                workers: 1,
                rollouts_per_version: 1,
                rollout_len: l.len(),
                weights_len: transport::weights_len(actor.len(), 1),
                remote_workers: usize::from(link.is_some()),
            },
        )?;
        let _link = match link {
            Some(endpoint) => {
                let session =
                    open_session(session_config(None, endpoint, Side::Listen)?, endpoint)?;
                Some((
                    LinkThread::spawn::<ipc::Service>(&session, ipc_domain(), &run)?,
                    session,
                ))
            }
            None => None,
        };
        let child = Command::new(&exe)
            .args(["bench-ipc-publisher", &run, &envs.to_string()])
            .args(link.map(|e| format!("--connect={e}")))
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .context("unable to start the publishing process")?;
        let mut norm = RunningNormalizer::new(1, 10.0);
        let mut version = 0u64;
        let mut measure = |poll: bool| -> anyhow::Result<Vec<u64>> {
            let mut times = Vec::new();
            let start = Instant::now();
            while start.elapsed().as_secs_f64() < seconds / 2.0 || times.len() < 5 {
                if times.len() >= 20_000 {
                    break;
                }
                norm.count = now_ns() as f64;
                port.publish_weights(version, 0, &actor, &norm, false)?;
                version += 1;
                let mut n = 0;
                let deadline = Instant::now() + Duration::from_secs(10);
                let mut last_publish = Instant::now();
                let mut take = |_: &RolloutHeader, data: &[f32]| {
                    let t = now_ns();
                    let sent = u64::from(data[0].to_bits()) | (u64::from(data[1].to_bits()) << 32);
                    times.push(t.saturating_sub(sent));
                };
                while n == 0 {
                    anyhow::ensure!(Instant::now() < deadline, "no rollout from the publisher");
                    // Over the link the first weights may precede the child's
                    // subscription (zenoh keeps no history): send them again.
                    if link.is_some() && last_publish.elapsed() > Duration::from_secs(1) {
                        norm.count = now_ns() as f64;
                        port.publish_weights(version - 1, 0, &actor, &norm, false)?;
                        last_publish = Instant::now();
                    }
                    n += if poll {
                        port.try_receive(&mut take)?
                    } else {
                        port.receive(Duration::from_millis(500), &mut take)?
                            .rollouts
                    };
                }
            }
            times.sort_unstable();
            Ok(times)
        };
        let _warm_up = measure(false)?; // the child connects, pages are mapped
        let polled = measure(true)?;
        let woken = measure(false)?;
        port.publish_weights(version, 0, &actor, &norm, true)?;
        let out = child.wait_with_output()?;
        let median = |t: &[u64]| t[t.len() / 2];
        let mbps = |t: &[u64]| (l.len() * 4) as f64 / (median(t) as f64 / 1e9) / 1e6;
        // Shared memory moves no bytes (zero-copy): a rate only for the link.
        let rate = match link {
            Some(_) => format!(" = {:.0} MB/s", mbps(&polled)),
            None => String::new(),
        };
        eprintln!(
            "{envs:>3} envs x 512 steps: {:>9} bytes, publish -> receive median {:>9.1} µs{rate} (data path, {} samples), {:>9.1} µs (event-driven, with wake-up, {} samples)",
            l.len() * 4,
            median(&polled) as f64 / 1e3,
            polled.len(),
            median(&woken) as f64 / 1e3,
            woken.len(),
        );
        if link.is_some() {
            let mut w: Vec<u64> =
                serde_json::from_slice(&out.stdout).context("the publisher's weights timings")?;
            w.sort_unstable();
            anyhow::ensure!(!w.is_empty(), "the publisher timed no weights");
            eprintln!(
                "    weights ({} actor parameters, {} bytes): publish -> in the worker's hands median {:.1} µs ({} samples)",
                actor.len(),
                transport::weights_len(actor.len(), 1) * 8,
                median(&w) as f64 / 1e3,
                w.len()
            );
            weights_medians.push(median(&w));
        }
        bytes.push(l.len() * 4);
        medians.push(median(&polled));
        woken_medians.push(median(&woken));
    }
    let mut out = serde_json::json!({
        "envs": ENVS,
        "bytes": bytes,
        "publish_receive_ns": medians,
        "publish_wake_receive_ns": woken_medians,
    });
    if let Some(endpoint) = link {
        out["link"] = endpoint.into();
        out["weights_bytes"] = (transport::weights_len(actor.len(), 1) * 8).into();
        out["weights_publish_receive_ns"] = weights_medians.into();
    }
    println!("{out}");
    Ok(())
}

fn ipc_domain() -> &'static iceoryx2::config::Config {
    iceoryx2::config::Config::global_config()
}

/// The child's ports: shared memory with the bench, or (over the link) its
/// own domain with a link connecting to `connect`.
enum ChildPort {
    Ipc(WorkerPort<ipc::Service>),
    Link {
        port: WorkerPort<local::Service>,
        _link: LinkThread,
        _session: rfsr_common::link::Session,
    },
}

/// The child: publishes one rollout per weights message until told to stop;
/// over the link, prints the weights' publish -> receive times [ns] (JSON).
pub fn publisher(run: &str, envs: usize, connect: Option<&str>) -> anyhow::Result<()> {
    let l = layout(envs);
    let port = match connect {
        None => ChildPort::Ipc(WorkerPort::<ipc::Service>::open(run, 0, l.len())?),
        Some(endpoint) => {
            let session = open_session(
                session_config(None, endpoint, Side::Connect(Duration::from_secs(30)))?,
                endpoint,
            )?;
            let domain = transport::domain(&format!("rfsr_bench_{}_", std::process::id()))?;
            let port =
                WorkerPort::<local::Service>::open_in(&domain, Route::Remote, run, 0, l.len())?;
            let link = LinkThread::spawn::<local::Service>(&session, &domain, run)?;
            ChildPort::Link {
                port,
                _link: link,
                _session: session,
            }
        }
    };
    let mut weights_ns = Vec::new();
    let mut last_weights = Instant::now();
    let mut sequence = 0;
    let mut last_version = None;
    loop {
        let w = match &port {
            ChildPort::Ipc(p) => p.receive_weights(Duration::from_secs(5))?,
            ChildPort::Link { port, .. } => port.receive_weights(Duration::from_secs(5))?,
        };
        let Some(w) = w else {
            match &port {
                ChildPort::Ipc(p) => {
                    anyhow::ensure!(p.learner_alive(), "the bench's receiver is gone")
                }
                // No node to watch across the link: silence means it is gone.
                ChildPort::Link { .. } => anyhow::ensure!(
                    last_weights.elapsed() < Duration::from_secs(30),
                    "no weights from the bench for 30 s; it is gone"
                ),
            }
            continue;
        };
        last_weights = Instant::now();
        let received = now_ns();
        if w.stop {
            if connect.is_some() {
                println!("{}", serde_json::to_string(&weights_ns)?);
            }
            return Ok(());
        }
        if last_version == Some(w.version) {
            continue; // sent again (the first may precede the subscription)
        }
        last_version = Some(w.version);
        weights_ns.push(received.saturating_sub(w.normalizer.count as u64));
        sequence += 1;
        let fill = |buf: &mut [f32]| {
            // The payload is written in place (here: a marker per row); the
            // stamp goes last, right before send.
            buf.iter_mut().step_by(1024).for_each(|x| *x = 1.0);
            let t = now_ns();
            buf[0] = f32::from_bits(t as u32);
            buf[1] = f32::from_bits((t >> 32) as u32);
            Ok::<_, std::convert::Infallible>(RolloutHeader {
                worker: 0,
                envs: envs as u32,
                steps: 512,
                obs_dim: 20,
                act_dim: 9,
                episodes: 0,
                policy_version: w.version,
                sequence,
            })
        };
        let sent = match &port {
            ChildPort::Ipc(p) => p.publish(fill)?,
            ChildPort::Link { port, .. } => port.publish(fill)?,
        };
        if let Err(never) = sent {
            match never {}
        }
    }
}
