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
    let actor = vec![0.25f32; if link.is_some() { actor_len() } else { 0 }];
    let timings = ENVS
        .into_iter()
        .map(|envs| time_envs(&exe, envs, seconds, link, &actor))
        .collect::<anyhow::Result<Vec<Timing>>>()?;
    let mut out = serde_json::json!({
        "envs": ENVS,
        "bytes": timings.iter().map(|t| t.bytes).collect::<Vec<_>>(),
        "publish_receive_ns": timings.iter().map(|t| t.polled).collect::<Vec<_>>(),
        "publish_wake_receive_ns": timings.iter().map(|t| t.woken).collect::<Vec<_>>(),
    });
    if let Some(endpoint) = link {
        out["link"] = endpoint.into();
        out["weights_bytes"] = (transport::weights_len(actor.len(), 1) * 8).into();
        out["weights_publish_receive_ns"] = timings
            .iter()
            .filter_map(|t| t.weights)
            .collect::<Vec<_>>()
            .into();
    }
    println!("{out}");
    Ok(())
}

/// One rollout size's medians [ns].
struct Timing {
    /// The rollout's size [bytes].
    bytes: usize,
    /// Publish → receive, the receiver polling (the data path).
    polled: u64,
    /// Publish → receive, the receiver sleeping on the event (with wake-up).
    woken: u64,
    /// Weights publish → in the worker's hands (over the link only).
    weights: Option<u64>,
}

fn median(t: &[u64]) -> u64 {
    t[t.len() / 2]
}

/// Times rollouts of `envs` environments from a publishing child process
/// (over the link at `link`'s endpoint where given) and reports them on stderr.
fn time_envs(
    exe: &std::path::Path,
    envs: usize,
    seconds: f64,
    link: Option<&str>,
    actor: &[f32],
) -> anyhow::Result<Timing> {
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
            let session = open_session(session_config(None, endpoint, Side::Listen)?, endpoint)?;
            Some((
                LinkThread::spawn::<ipc::Service>(&session, ipc_domain(), &run)?,
                session,
            ))
        }
        None => None,
    };
    let child = Command::new(exe)
        .args(["bench-ipc-publisher", &run, &envs.to_string()])
        .args(link.map(|e| format!("--connect={e}")))
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .context("unable to start the publishing process")?;
    let mut pinger = Pinger {
        port: &port,
        norm: RunningNormalizer::new(1, 10.0),
        version: 0,
        actor,
        over_link: link.is_some(),
    };
    let _warm_up = pinger.measure(seconds, false)?; // the child connects, pages are mapped
    let polled = pinger.measure(seconds, true)?;
    let woken = pinger.measure(seconds, false)?;
    port.publish_weights(pinger.version, 0, actor, &pinger.norm, true)?;
    let out = child.wait_with_output()?;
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
    let weights = if link.is_some() {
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
        Some(median(&w))
    } else {
        None
    };
    Ok(Timing {
        bytes: l.len() * 4,
        polled: median(&polled),
        woken: median(&woken),
        weights,
    })
}

/// The learner's side of the round trips: weights out (the send time in the
/// normalizer's count), the publisher's rollout back (the time it was sent in
/// its first two entries).
struct Pinger<'a> {
    port: &'a LearnerPort<ipc::Service>,
    norm: RunningNormalizer,
    version: u64,
    actor: &'a [f32],
    over_link: bool,
}

impl Pinger<'_> {
    /// Publish → receive times [ns], sorted: for about `seconds / 2` (at
    /// least 5, at most 20 000), the receiver polling or sleeping on the event.
    fn measure(&mut self, seconds: f64, poll: bool) -> anyhow::Result<Vec<u64>> {
        let mut times = Vec::new();
        let start = Instant::now();
        while start.elapsed().as_secs_f64() < seconds / 2.0 || times.len() < 5 {
            if times.len() >= 20_000 {
                break;
            }
            self.norm.count = now_ns() as f64;
            self.port
                .publish_weights(self.version, 0, self.actor, &self.norm, false)?;
            self.version += 1;
            let mut n = 0;
            let deadline = Instant::now() + Duration::from_secs(10);
            let mut last_publish = Instant::now();
            let mut take = |_, _: &RolloutHeader, data: &[f32]| {
                let t = now_ns();
                let sent = u64::from(data[0].to_bits()) | (u64::from(data[1].to_bits()) << 32);
                times.push(t.saturating_sub(sent));
            };
            while n == 0 {
                anyhow::ensure!(Instant::now() < deadline, "no rollout from the publisher");
                // Over the link the first weights may precede the child's
                // subscription (zenoh keeps no history): send them again.
                if self.over_link && last_publish.elapsed() > Duration::from_secs(1) {
                    self.norm.count = now_ns() as f64;
                    self.port.publish_weights(
                        self.version - 1,
                        0,
                        self.actor,
                        &self.norm,
                        false,
                    )?;
                    last_publish = Instant::now();
                }
                n += if poll {
                    self.port.try_receive(&mut take)?
                } else {
                    self.port
                        .receive(Duration::from_millis(500), &mut take)?
                        .rollouts
                };
            }
        }
        times.sort_unstable();
        Ok(times)
    }
}

fn ipc_domain() -> &'static iceoryx2::config::Config {
    iceoryx2::config::Config::global_config()
}

/// The child's ports: shared memory with the bench, or (over the link) its
/// own domain with a link connecting to `connect`.
// One value per bench process, never moved in a loop: its size is no cost.
#[allow(clippy::large_enum_variant)]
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
