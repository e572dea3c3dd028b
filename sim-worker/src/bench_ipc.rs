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

use anyhow::Context;
use rfsr_common::rl::RunningNormalizer;
use rfsr_common::rollout::{RolloutHeader, RolloutLayout};
use rfsr_common::transport::{ipc, LearnerPort, Sizing, WorkerPort};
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

/// Measures every size; prints a table on stderr and the JSON line on stdout.
pub fn run(seconds: f64) -> anyhow::Result<()> {
    anyhow::ensure!(seconds > 0.0, "--seconds must be > 0");
    let exe = std::env::current_exe().context("unable to locate sim-worker")?;
    let (mut bytes, mut medians, mut woken_medians) = (Vec::new(), Vec::new(), Vec::new());
    for envs in ENVS {
        let l = layout(envs);
        let run = format!("bench-{:x}-{envs}", std::process::id());
        let port = LearnerPort::<ipc::Service>::create(
            &run,
            Sizing {
                workers: 1,
                rollouts_per_version: 1,
                rollout_len: l.len(),
                weights_len: 4,
                remote_workers: 0,
            },
        )?;
        let mut child = Command::new(&exe)
            .args(["bench-ipc-publisher", &run, &envs.to_string()])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .context("unable to start the publishing process")?;
        let norm = RunningNormalizer::new(1, 10.0);
        let mut version = 0u64;
        let mut measure = |poll: bool| -> anyhow::Result<Vec<u64>> {
            let mut times = Vec::new();
            let start = Instant::now();
            while start.elapsed().as_secs_f64() < seconds / 2.0 || times.len() < 5 {
                if times.len() >= 20_000 {
                    break;
                }
                port.publish_weights(version, &[], &norm, false)?;
                version += 1;
                let mut n = 0;
                let deadline = Instant::now() + Duration::from_secs(10);
                let mut take = |_: &RolloutHeader, data: &[f32]| {
                    let t = now_ns();
                    let sent = u64::from(data[0].to_bits()) | (u64::from(data[1].to_bits()) << 32);
                    times.push(t.saturating_sub(sent));
                };
                while n == 0 {
                    anyhow::ensure!(Instant::now() < deadline, "no rollout from the publisher");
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
        port.publish_weights(version, &[], &norm, true)?;
        let _ = child.wait();
        let median = |t: &[u64]| t[t.len() / 2];
        eprintln!(
            "{envs:>3} envs x 512 steps: {:>9} bytes, publish -> receive median {:>7.1} µs (data path, {} samples), {:>7.1} µs (event-driven, with wake-up, {} samples)",
            l.len() * 4,
            median(&polled) as f64 / 1e3,
            polled.len(),
            median(&woken) as f64 / 1e3,
            woken.len(),
        );
        bytes.push(l.len() * 4);
        medians.push(median(&polled));
        woken_medians.push(median(&woken));
    }
    println!(
        "{}",
        serde_json::json!({
            "envs": ENVS,
            "bytes": bytes,
            "publish_receive_ns": medians,
            "publish_wake_receive_ns": woken_medians,
        })
    );
    Ok(())
}

/// The child: publishes one rollout per weights message until told to stop.
pub fn publisher(run: &str, envs: usize) -> anyhow::Result<()> {
    let l = layout(envs);
    let port = WorkerPort::<ipc::Service>::open(run, 0, l.len())?;
    let mut sequence = 0;
    loop {
        let Some(w) = port.receive_weights(Duration::from_secs(5))? else {
            anyhow::ensure!(port.learner_alive(), "the bench's receiver is gone");
            continue;
        };
        if w.stop {
            return Ok(());
        }
        sequence += 1;
        let sent = port.publish(|buf: &mut [f32]| {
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
        })?;
        if let Err(never) = sent {
            match never {}
        }
    }
}
