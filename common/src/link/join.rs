//! A worker's end: [`join`] asks the learner for a slot, watches the
//! learner's liveliness and its drop notice, and runs the worker loop in a
//! domain of its own with the link mirroring its services.

use super::error::{zerr, LinkError};
use super::keys;
use super::mirror::LinkThread;
use super::presence::Presence;
use super::protocol::{JoinReply, JoinRequest};
use super::session::{session_config, Side};
use crate::config::RunConfig;
use crate::transport;
use crate::worker::{
    prepare, serve, Learner, Start, Tamper, WorkerError, WorkerOptions, WorkerSummary,
};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::Wait;

/// How a remote worker joins.
#[derive(Clone, Debug)]
pub struct JoinOptions {
    /// The learner's endpoint (e.g. `tcp/10.0.0.5:7447`).
    pub connect: String,
    /// How long to keep trying to reach the learner.
    pub timeout: Duration,
    /// Only join this run.
    pub run: Option<String>,
    /// A zenoh config file to start from (TLS, say).
    pub zenoh_config: Option<PathBuf>,
    /// The worker's [`build_id`].
    pub build: String,
    /// The iceoryx2 prefix of the worker's own domain (unique per process
    /// when none is given).
    pub domain: Option<String>,
    /// Fault injection for tests: see [`WorkerOptions::tamper`].
    pub tamper: Option<Tamper>,
}

/// What a joined worker did.
#[derive(Clone, Debug)]
pub struct Joined {
    /// The learner's reply (run, slot, ...).
    pub reply: JoinReply,
    /// The worker loop's summary.
    pub summary: WorkerSummary,
}

/// Joins the run listening at `opts.connect` and works for it until the learner
/// says stop (Ok), `stop` is set (Ok), or the learner is lost (an error).
/// `on_joined` sees the learner's reply before the work starts.
pub fn join(
    opts: &JoinOptions,
    stop: &AtomicBool,
    on_joined: impl FnOnce(&JoinReply),
) -> Result<Joined, LinkError> {
    let mut on_joined = Some(on_joined);
    join_with(opts, stop, &mut |reply| {
        if let Some(f) = on_joined.take() {
            f(reply);
        }
    })
}

/// [`join`]'s body, not generic: compiled once, here, rather than in every
/// crate that calls `join` (with zenoh's and iceoryx2's generic code under it).
fn join_with(
    opts: &JoinOptions,
    stop: &AtomicBool,
    on_joined: &mut dyn FnMut(&JoinReply),
) -> Result<Joined, LinkError> {
    let endpoint = &opts.connect;
    let started = Instant::now();
    let config = session_config(
        opts.zenoh_config.as_deref(),
        endpoint,
        Side::Connect(opts.timeout),
    )?;
    let session = zenoh::open(config).wait().map_err(|_| no_learner(opts))?;
    let nonce = nonce();
    let _token = session
        .liveliness()
        .declare_token(keys::worker_token(nonce))
        .wait()
        .map_err(zerr("declare the worker's liveliness token"))?;
    let reply = request_slot(opts, &session, nonce, stop, started)?;
    let watch = Watch::start(&session, &reply, nonce)?;
    let work = Workdir::new()?;
    let (options, domain) = worker_options(opts, &reply, nonce, &work)?;
    on_joined(&reply);
    let mut prepared = prepare(&options)?;
    // The services exist in the worker's domain before the link mirrors them
    // (a mirror the link creates gets default sizes).
    let port = transport::WorkerPort::<transport::local::Service>::open_in(
        &domain,
        transport::Route::Remote,
        &options.run,
        options.worker,
        prepared.rollout_len(),
    )
    .map_err(WorkerError::from)?;
    let link = LinkThread::spawn::<transport::local::Service>(&session, &domain, &options.run)?;
    prepared.continue_after(reply.acked);
    let summary = serve(
        &options,
        prepared,
        &port,
        Learner::Flag(&watch.learner_alive),
        stop,
    );
    if let Some(reason) = watch.dropped.lock().expect("drop reason").take() {
        return Err(LinkError::Refused {
            endpoint: endpoint.clone(),
            reason: format!("dropped from slot {} ({reason})", reply.slot),
        });
    }
    let summary = summary?;
    // The link stops and the worker's services go before the session closes.
    drop(link);
    drop(port);
    // Give the link a moment to carry the last notifications, then close.
    let _ = session.close().wait();
    Ok(Joined { reply, summary })
}

/// No learner answered at `opts.connect` within `opts.timeout`.
fn no_learner(opts: &JoinOptions) -> LinkError {
    LinkError::NoLearner {
        endpoint: opts.connect.clone(),
        seconds: opts.timeout.as_secs_f64(),
    }
}

/// Asks for a slot until the learner answers (a reply, or a refusal: an
/// error), `opts.timeout` after `started` passes or `stop` is set.
fn request_slot(
    opts: &JoinOptions,
    session: &zenoh::Session,
    nonce: u64,
    stop: &AtomicBool,
    started: Instant,
) -> Result<JoinReply, LinkError> {
    let request = JoinRequest {
        build: opts.build.clone(),
        run: opts.run.clone(),
        nonce,
        host: host_name(),
    };
    loop {
        if stop.load(Ordering::SeqCst) {
            return Err(no_learner(opts));
        }
        let left = opts.timeout.saturating_sub(started.elapsed());
        if left.is_zero() {
            return Err(no_learner(opts));
        }
        if let Some(answer) = ask(session, &request, left.min(Duration::from_secs(2)))? {
            return answer.map_err(|reason| LinkError::Refused {
                endpoint: opts.connect.clone(),
                reason,
            });
        }
        std::thread::sleep(Duration::from_millis(200).min(left));
    }
}

/// What a joined worker watches: the learner's liveliness and its drop
/// notice (either ends the work).
struct Watch {
    /// False once the learner's token vanished or it dropped this worker.
    learner_alive: Arc<AtomicBool>,
    /// The learner's reason, where it dropped this worker.
    dropped: Arc<Mutex<Option<String>>>,
    _learner: zenoh::pubsub::Subscriber<()>,
    _dropped: zenoh::pubsub::Subscriber<()>,
}

impl Watch {
    fn start(session: &zenoh::Session, reply: &JoinReply, nonce: u64) -> Result<Watch, LinkError> {
        let learner_alive = Arc::new(AtomicBool::new(true));
        let learner = session
            .liveliness()
            .declare_subscriber(keys::learner_token(&reply.run))
            .callback({
                let (alive, presence) = (learner_alive.clone(), Presence::default());
                move |sample| {
                    let alive = alive.clone();
                    presence.sample(sample.kind(), move || alive.store(false, Ordering::SeqCst));
                }
            })
            .wait()
            .map_err(zerr("watch the learner's liveliness"))?;
        let dropped = Arc::new(Mutex::new(None::<String>));
        let dropped_sub = session
            .declare_subscriber(keys::drop_key(nonce))
            .callback({
                let (dropped, alive) = (dropped.clone(), learner_alive.clone());
                move |sample| {
                    let why = sample.payload().try_to_string().map(|s| s.into_owned());
                    *dropped.lock().expect("drop reason") =
                        Some(why.unwrap_or_else(|_| "no reason given".into()));
                    alive.store(false, Ordering::SeqCst);
                }
            })
            .wait()
            .map_err(zerr("listen for the learner dropping this worker"))?;
        Ok(Watch {
            learner_alive,
            dropped,
            _learner: learner,
            _dropped: dropped_sub,
        })
    }
}

/// The worker loop's options from the learner's reply (its config, with the
/// robot description written into `work`) and the worker's own iceoryx2
/// domain.
fn worker_options(
    opts: &JoinOptions,
    reply: &JoinReply,
    nonce: u64,
    work: &Workdir,
) -> Result<(WorkerOptions, iceoryx2::config::Config), LinkError> {
    let mut config = RunConfig::from_toml_str(&reply.config).map_err(|e| LinkError::Message {
        what: "run config",
        detail: e.to_string(),
    })?;
    config.physics.urdf = work.write("robot.urdf", &reply.urdf)?;
    let prefix = opts
        .domain
        .clone()
        .unwrap_or_else(|| format!("rfsr_join_{}_{nonce:x}_", std::process::id()));
    let domain = transport::domain(&prefix)?;
    let options = WorkerOptions {
        run: reply.run.clone(),
        worker: reply.slot,
        workers: reply.workers,
        config,
        state_dir: None,
        start: Start::Fresh,
        acked: Some(reply.acked),
        tamper: opts.tamper,
    };
    Ok((options, domain))
}

/// One join query: None when no learner answered in `timeout`.
fn ask(
    session: &zenoh::Session,
    request: &JoinRequest,
    timeout: Duration,
) -> Result<Option<Result<JoinReply, String>>, LinkError> {
    let replies = session
        .get(keys::JOIN)
        .payload(serde_json::to_string(request).expect("requests serialize"))
        .timeout(timeout)
        .wait()
        .map_err(zerr("send a join request"))?;
    if let Ok(reply) = replies.recv() {
        return Ok(Some(match reply.result() {
            Ok(sample) => {
                let text = sample
                    .payload()
                    .try_to_string()
                    .map_err(|e| LinkError::Message {
                        what: "join reply",
                        detail: e.to_string(),
                    })?;
                Ok(serde_json::from_str(&text).map_err(|e| LinkError::Message {
                    what: "join reply",
                    detail: e.to_string(),
                })?)
            }
            Err(e) => Err(e
                .payload()
                .try_to_string()
                .map_or_else(|_| "no reason given".into(), |s| s.into_owned())),
        }));
    }
    Ok(None)
}

/// A random-enough 64-bit nonce (time and process id).
fn nonce() -> u64 {
    let t = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64);
    static K: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let k = K.fetch_add(1, Ordering::Relaxed);
    (t ^ (u64::from(std::process::id()) << 40)).wrapping_add(k.wrapping_mul(0x9e37_79b9_7f4a_7c15))
}

/// This machine's host name (for the learner's messages).
fn host_name() -> String {
    std::fs::read_to_string("/etc/hostname")
        .ok()
        .map(|h| h.trim().to_string())
        .filter(|h| !h.is_empty())
        .unwrap_or_else(|| "unknown-host".into())
}

/// A private folder for what a joined worker got over the link (the robot
/// description), removed when dropped.
struct Workdir(PathBuf);

impl Workdir {
    fn new() -> Result<Workdir, LinkError> {
        let dir =
            std::env::temp_dir().join(format!("rfsr-join-{}-{:x}", std::process::id(), nonce()));
        std::fs::create_dir_all(&dir).map_err(|e| LinkError::File {
            path: dir.clone(),
            detail: e.to_string(),
        })?;
        Ok(Workdir(dir))
    }

    fn write(&self, name: &str, text: &str) -> Result<PathBuf, LinkError> {
        let path = self.0.join(name);
        std::fs::write(&path, text).map_err(|e| LinkError::File {
            path: path.clone(),
            detail: e.to_string(),
        })?;
        Ok(path)
    }
}

impl Drop for Workdir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}
