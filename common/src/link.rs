//! Workers on other machines (docs/DESIGN.md §6, §7): iceoryx2's own link over its zenoh
//! carrier mirrors a run's services between the learner's iceoryx2 domain and
//! each remote worker's, and a small control plane on the same zenoh session
//! hands a joining worker everything it needs.
//!
//! - **Data** (rollouts, weights and their events) crosses as iceoryx2 samples:
//!   a [`LinkThread`] in each process drives `iceoryx2_link::Link` (`discover`
//!   every 100 ms, `propagate` every millisecond), filtered to the run's
//!   services (`rfsr/<run>/...`) except the local workers' rollouts. zenoh
//!   carries the frames reliably with *blocking* congestion control on the
//!   link's keys (`iox2/**`): a multi-MB rollout is never dropped by zenoh's
//!   default *Drop* policy.
//! - **Control** uses zenoh itself: the learner answers queries on
//!   `rfsr/join` ([`Hub`]): a [`JoinRequest`] (the worker's build, optionally
//!   the run it insists on) gets a [`JoinReply`] (run id, worker slot, config
//!   text, robot description, the last rollout sequence the learner accepted
//!   from that slot) or a refusal. Presence is zenoh liveliness: the learner
//!   holds `rfsr/learner/<run>`, each joined worker `rfsr/worker/<nonce>`; a
//!   token that vanishes (its process died, or its connection did: at once on
//!   a closed socket, within zenoh's lease of 10 s otherwise) is a lost worker
//!   or a gone learner.
//!
//! A remote worker runs the same worker loop as a local one
//! ([`run_worker`](crate::worker::run_worker)) over `local::Service` in a
//! domain of its own: nothing of it is in shared memory, so a worker killed
//! with -9 leaves nothing behind on its machine.

use crate::config::RunConfig;
use crate::transport::{self, Service, TransportError};
use crate::worker::{
    prepare, serve, Learner, Start, Tamper, WorkerError, WorkerOptions, WorkerSummary,
};
use iceoryx2::config::Config;
use iceoryx2::prelude::*;
use iceoryx2_integrations_zenoh_link_carrier::ZenohCarrier;
use iceoryx2_link::Link;
use iceoryx2_link_tunnel::Tunnel;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::Wait;

/// zenoh's session (the link's and the control plane's).
pub use zenoh::Session;

/// How often a link looks for new or vanished services.
const DISCOVER_EVERY: Duration = Duration::from_millis(100);
/// How long a link sleeps between two propagations.
const PROPAGATE_EVERY: Duration = Duration::from_millis(1);
/// The key the learner answers join requests on.
const JOIN_KEY: &str = "rfsr/join";

/// A failure of the link or its control plane.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// zenoh refused a config value or an operation.
    #[error("zenoh: unable to {what}: {detail}")]
    Zenoh {
        /// What was attempted.
        what: String,
        /// zenoh's error.
        detail: String,
    },
    /// The iceoryx2 link failed.
    #[error("iceoryx2 link: unable to {what}: {detail}")]
    Link {
        /// What was attempted.
        what: String,
        /// The link's error.
        detail: String,
    },
    /// A listener reachable from other hosts without authentication.
    #[error(
        "refusing to listen at {endpoint} without authentication: whoever reaches it could join \
         the run, read its config and weights and feed it rollouts. Use a tls/ (or quic/) \
         endpoint with a --zenoh-config that turns on mutual TLS (transport.link.tls: \
         root_ca_certificate, listen_certificate, listen_private_key, enable_mtls: true), or \
         one with a shared secret (transport.auth.usrpwd.dictionary_file on the learner, \
         user and password on the workers; docs/REMOTE.md, \"Security\"), listen on a \
         loopback address, or pass --insecure on a network you trust"
    )]
    Unauthenticated {
        /// The endpoint asked for.
        endpoint: String,
    },
    /// No learner answered within the join timeout.
    #[error("no rfsr learner answered at {endpoint} within {seconds:.0} s (is `learner train --listen` running there, and the address reachable?)")]
    NoLearner {
        /// The endpoint tried.
        endpoint: String,
        /// The timeout [s].
        seconds: f64,
    },
    /// The learner refused this worker.
    #[error("the learner at {endpoint} refused this worker: {reason}")]
    Refused {
        /// The endpoint.
        endpoint: String,
        /// The learner's reason.
        reason: String,
    },
    /// A message of the control plane did not parse.
    #[error("unreadable {what} from the other side: {detail}")]
    Message {
        /// Which message.
        what: &'static str,
        /// The parse error.
        detail: String,
    },
    /// The transport failed.
    #[error(transparent)]
    Transport(#[from] TransportError),
    /// The worker failed.
    #[error(transparent)]
    Worker(#[from] WorkerError),
    /// A file (the zenoh config, the robot description) could not be used.
    #[error("unable to use {path}: {detail}")]
    File {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        detail: String,
    },
}

fn zerr<E: std::fmt::Display>(what: impl Into<String>) -> impl FnOnce(E) -> LinkError {
    let what = what.into();
    move |e| LinkError::Zenoh {
        what,
        detail: e.to_string(),
    }
}

/// Which side of the connection a session is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Side {
    /// The learner: listens at the endpoint.
    Listen,
    /// A worker: connects to the endpoint, retrying for up to this long.
    Connect(Duration),
}

/// The zenoh session config of one side: `base` (a user's zenoh config file,
/// e.g. with TLS certificates, or zenoh's defaults), then what rfsr needs:
/// peer mode, no multicast or gossip scouting (only the endpoint given), the
/// endpoint, blocking congestion control on the link's keys.
pub fn session_config(
    base: Option<&Path>,
    endpoint: &str,
    side: Side,
) -> Result<zenoh::Config, LinkError> {
    let mut config = match base {
        Some(path) => zenoh::Config::from_file(path).map_err(|e| LinkError::File {
            path: path.into(),
            detail: e.to_string(),
        })?,
        None => zenoh::Config::default(),
    };
    let endpoints = serde_json::to_string(&[endpoint]).expect("a string serializes");
    let mut set = |key: &str, value: &str| {
        config
            .insert_json5(key, value)
            .map_err(zerr(format!("set {key} = {value}")))
    };
    set("mode", "\"peer\"")?;
    set("scouting/multicast/enabled", "false")?;
    set("scouting/gossip/enabled", "false")?;
    set(
        "qos/publication",
        r#"[{"key_exprs": ["iox2/**"], "config": {"congestion_control": "block"}}]"#,
    )?;
    match side {
        Side::Listen => {
            set("listen/endpoints", &endpoints)?;
            set("listen/exit_on_failure", "true")?;
        }
        Side::Connect(timeout) => {
            set("listen/endpoints", "[]")?;
            set("connect/endpoints", &endpoints)?;
            set(
                "connect/timeout_ms",
                &timeout.as_millis().max(1).to_string(),
            )?;
            set("connect/exit_on_failure", "true")?;
        }
    }
    Ok(config)
}

/// Whether a listener at `endpoint` with session `config` may start:
/// loopback addresses always (nothing off this host reaches them); any other
/// address only with authentication, unless `insecure` (the user's explicit
/// choice). Authentication is either mutual TLS (a `tls/` or `quic/`
/// endpoint whose config sets `transport/link/tls/enable_mtls`) or zenoh's
/// user-password authentication (`transport/auth/usrpwd/dictionary_file`:
/// every peer must prove it knows a password of the dictionary before its
/// session opens, the join and the link's keys alike). Redis's protected
/// mode and Jupyter's token follow the same rule: a listener refuses
/// strangers by default.
pub fn check_listen(
    endpoint: &str,
    config: &zenoh::Config,
    insecure: bool,
) -> Result<(), LinkError> {
    let (protocol, address) = endpoint.split_once('/').unwrap_or(("", endpoint));
    // `host:port`, `[v6]:port`, possibly with `?`/`#` options after.
    let address = address.split(['?', '#']).next().unwrap_or_default();
    let host = address
        .rsplit_once(':')
        .map_or(address, |(h, _)| h)
        .trim_start_matches('[')
        .trim_end_matches(']');
    let loopback = host.eq_ignore_ascii_case("localhost")
        || host
            .parse::<std::net::IpAddr>()
            .is_ok_and(|ip| ip.is_loopback());
    let mtls = matches!(protocol, "tls" | "quic")
        && config
            .get_json("transport/link/tls/enable_mtls")
            .is_ok_and(|v| v.trim() == "true");
    let usrpwd = config
        .get_json("transport/auth/usrpwd/dictionary_file")
        .is_ok_and(|v| v.trim() != "null");
    if loopback || mtls || usrpwd || insecure {
        Ok(())
    } else {
        Err(LinkError::Unauthenticated {
            endpoint: endpoint.into(),
        })
    }
}

/// Opens a zenoh session on `config` (`endpoint` names it in errors).
pub fn open_session(config: zenoh::Config, endpoint: &str) -> Result<zenoh::Session, LinkError> {
    zenoh::open(config)
        .wait()
        .map_err(zerr(format!("open a session on {endpoint}")))
}

/// A thread driving an iceoryx2 link between `domain` and a zenoh session.
/// Stops (and removes its node) when dropped.
pub struct LinkThread {
    stop: Arc<AtomicBool>,
    handle: Option<std::thread::JoinHandle<Result<(), LinkError>>>,
}

impl std::fmt::Debug for LinkThread {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LinkThread").finish_non_exhaustive()
    }
}

impl LinkThread {
    /// Starts a link mirroring the services of `run` (but the local workers'
    /// rollouts) between `domain` and the peers of `session`.
    pub fn spawn<S: Service>(
        session: &zenoh::Session,
        domain: &Config,
        run: &str,
    ) -> Result<LinkThread, LinkError> {
        transport::check_run_id(run)?;
        let stop = Arc::new(AtomicBool::new(false));
        let (session, domain, run) = (session.clone(), domain.clone(), run.to_string());
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let handle = std::thread::Builder::new()
            .name(format!("rfsr-link-{run}"))
            .spawn({
                let stop = stop.clone();
                move || {
                    let link = make_link::<S>(&session, &domain, &run);
                    let mut link = match link {
                        Ok(l) => {
                            let _ = ready_tx.send(Ok(()));
                            l
                        }
                        Err(e) => {
                            let _ = ready_tx.send(Err(e));
                            return Ok(());
                        }
                    };
                    drive(&mut link, &stop)
                }
            })
            .map_err(|e| LinkError::Link {
                what: "start the link thread".into(),
                detail: e.to_string(),
            })?;
        ready_rx.recv().map_err(|e| LinkError::Link {
            what: "start the link".into(),
            detail: e.to_string(),
        })??;
        Ok(LinkThread {
            stop,
            handle: Some(handle),
        })
    }

    /// Stops the link and reports how it ended.
    pub fn stop(mut self) -> Result<(), LinkError> {
        self.finish()
    }

    fn finish(&mut self) -> Result<(), LinkError> {
        self.stop.store(true, Ordering::SeqCst);
        match self.handle.take().map(std::thread::JoinHandle::join) {
            Some(Ok(r)) => r,
            Some(Err(_)) => Err(LinkError::Link {
                what: "run".into(),
                detail: "the link thread panicked".into(),
            }),
            None => Ok(()),
        }
    }
}

impl Drop for LinkThread {
    fn drop(&mut self) {
        let _ = self.finish();
    }
}

type RfsrLink<S> = Link<S, Tunnel<ZenohCarrier>>;

fn make_link<S: Service>(
    session: &zenoh::Session,
    domain: &Config,
    run: &str,
) -> Result<RfsrLink<S>, LinkError> {
    let name = format!("rfsr-{run}-link");
    let node = NodeBuilder::new()
        .name(&NodeName::new(&name).map_err(|e| LinkError::Link {
            what: format!("name node {name}"),
            detail: format!("{e:?}"),
        })?)
        .config(domain)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<S>()
        .map_err(|e| LinkError::Link {
            what: format!("create node {name}"),
            detail: format!("{e:?}"),
        })?;
    let carrier = ZenohCarrier::open(session.clone()).map_err(|e| LinkError::Link {
        what: "open the zenoh carrier".into(),
        detail: e.to_string(),
    })?;
    let prefix = format!("rfsr/{run}/");
    let local_rollouts = format!("rfsr/{run}/rollouts");
    Ok(Link::new(node, Tunnel::new(carrier, domain))
        .with_filter(move |n| n.as_str().starts_with(&prefix) && n.as_str() != local_rollouts))
}

/// The link's loop: discovery every [`DISCOVER_EVERY`], propagation in between.
/// Failures are reported once each and retried: a prototype's hiccup must not
/// end a run (sequence numbers and timeouts catch what it loses).
fn drive<S: Service>(link: &mut RfsrLink<S>, stop: &AtomicBool) -> Result<(), LinkError> {
    let mut last_discovery = Instant::now() - DISCOVER_EVERY;
    let mut reported = (false, false);
    while !stop.load(Ordering::SeqCst) {
        if last_discovery.elapsed() >= DISCOVER_EVERY {
            last_discovery = Instant::now();
            if let Err(e) = link.discover() {
                if !std::mem::replace(&mut reported.0, true) {
                    eprintln!("warning: the iceoryx2 link's discovery failed ({e}); retrying");
                }
            }
        }
        if let Err(e) = link.propagate() {
            if !std::mem::replace(&mut reported.1, true) {
                eprintln!("warning: the iceoryx2 link failed to propagate ({e}); retrying");
            }
        }
        std::thread::sleep(PROPAGATE_EVERY);
    }
    Ok(())
}

/// The identity of an rfsr build: the package version and the commit it was
/// built from (both sides of a link must agree: the wire types are the build's).
pub fn build_id(commit: Option<&str>) -> String {
    format!(
        "rfsr {} ({})",
        env!("CARGO_PKG_VERSION"),
        commit.unwrap_or("no commit recorded")
    )
}

/// What a joining worker asks the learner (JSON on `rfsr/join`).
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct JoinRequest {
    /// [`build_id`] of the worker.
    pub build: String,
    /// The run the worker insists on (none: whichever run listens).
    pub run: Option<String>,
    /// The worker's liveliness token is `rfsr/worker/<nonce>`.
    pub nonce: u64,
    /// The worker's host name, for the learner's messages.
    pub host: String,
}

/// The learner's answer to a join.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct JoinReply {
    /// The run id (names the services).
    pub run: String,
    /// The worker's slot (its index among all the run's workers).
    pub slot: u32,
    /// All workers of the run, local and remote.
    pub workers: u32,
    /// The run's config as TOML (the run folder's `config.toml`).
    pub config: String,
    /// The robot description (URDF text).
    pub urdf: String,
    /// The last rollout sequence the learner accepted from this slot (a
    /// worker joining in place of a lost one continues after it).
    pub acked: u64,
}

/// What the learner offers joining workers.
#[derive(Clone, Debug)]
pub struct Offer {
    /// The run id.
    pub run: String,
    /// The learner's [`build_id`].
    pub build: String,
    /// The run's config (TOML text).
    pub config: String,
    /// The robot description (URDF text).
    pub urdf: String,
    /// The slots remote workers take: `first .. first + count`.
    pub first_slot: u32,
    /// How many remote workers the run takes.
    pub count: u32,
    /// All workers, local and remote.
    pub workers: u32,
}

/// One remote slot as the learner sees it.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
enum Slot {
    /// Nobody yet, or its worker was lost (`lost`).
    #[default]
    Vacant,
    /// Taken by the worker with this liveliness nonce, from this host.
    Taken {
        /// The worker's nonce.
        nonce: u64,
        /// Its host.
        host: String,
    },
}

/// Something that happened to the remote workers, for the learner's log.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum HubEvent {
    /// A worker took `slot`.
    Joined {
        /// The slot.
        slot: u32,
        /// The worker's host.
        host: String,
    },
    /// The worker in `slot` vanished (its liveliness token went).
    Lost {
        /// The slot.
        slot: u32,
        /// The worker's host.
        host: String,
    },
    /// The worker in `slot` was dropped: it sent a rollout that failed
    /// validation. Its slot waits for another worker; it is told, and its
    /// nonce is not taken again.
    Dropped {
        /// The slot.
        slot: u32,
        /// The worker's host.
        host: String,
        /// Why.
        reason: String,
    },
    /// A worker was refused.
    Refused {
        /// Its host.
        host: String,
        /// Why.
        reason: String,
    },
}

#[derive(Debug, Default)]
struct HubState {
    /// The first remote slot's index among all workers.
    first: u32,
    slots: Vec<Slot>,
    /// Last accepted sequence per remote slot.
    acked: Vec<u64>,
    /// Nonces whose liveliness vanished (a join that arrives after its
    /// worker's token went would hold a slot forever).
    gone: std::collections::HashSet<u64>,
    events: Vec<HubEvent>,
}

/// The learner's end of the remote workers: a zenoh session listening at the
/// endpoint, the link, the join queryable and the workers' liveliness.
pub struct Hub {
    state: Arc<Mutex<HubState>>,
    offer: Offer,
    endpoint: String,
    // Declared on `session`; dropped before it.
    _queryable: zenoh::query::Queryable<()>,
    _workers: zenoh::pubsub::Subscriber<()>,
    _token: zenoh::liveliness::LivelinessToken,
    link: Option<LinkThread>,
    session: zenoh::Session,
}

impl std::fmt::Debug for Hub {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Hub")
            .field("endpoint", &self.endpoint)
            .field("run", &self.offer.run)
            .finish_non_exhaustive()
    }
}

impl Hub {
    /// Listens at `endpoint` (zenoh config from `zenoh_config` if given) and
    /// bridges the services of `offer.run` in `domain`, which must exist.
    /// Refused ([`check_listen`]) where other hosts could reach it without
    /// authentication, unless `insecure`.
    pub fn listen<S: Service>(
        endpoint: &str,
        zenoh_config: Option<&Path>,
        insecure: bool,
        domain: &Config,
        offer: Offer,
    ) -> Result<Hub, LinkError> {
        transport::quiet();
        let config = session_config(zenoh_config, endpoint, Side::Listen)?;
        check_listen(endpoint, &config, insecure)?;
        let session = open_session(config, endpoint)?;
        let state = Arc::new(Mutex::new(HubState {
            first: offer.first_slot,
            slots: vec![Slot::Vacant; offer.count as usize],
            acked: vec![0; offer.count as usize],
            events: Vec::new(),
            gone: Default::default(),
        }));
        let token = session
            .liveliness()
            .declare_token(format!("rfsr/learner/{}", offer.run))
            .wait()
            .map_err(zerr("declare the learner's liveliness token"))?;
        let workers = session
            .liveliness()
            .declare_subscriber("rfsr/worker/*")
            .callback({
                let state = state.clone();
                move |sample| {
                    if sample.kind() != zenoh::sample::SampleKind::Delete {
                        return;
                    }
                    let nonce = sample
                        .key_expr()
                        .as_str()
                        .rsplit('/')
                        .next()
                        .and_then(|n| n.parse::<u64>().ok());
                    if let Some(nonce) = nonce {
                        lose(&state, nonce);
                    }
                }
            })
            .wait()
            .map_err(zerr("watch the workers' liveliness"))?;
        let queryable = session
            .declare_queryable(JOIN_KEY)
            .callback({
                let state = state.clone();
                let offer = offer.clone();
                move |query| {
                    let text = query
                        .payload()
                        .map(|p| p.try_to_string().map(|s| s.into_owned()));
                    let answer = match text {
                        Some(Ok(t)) => answer(&state, &offer, &t),
                        _ => Err("an empty or non-UTF-8 join request".to_string()),
                    };
                    let _ = match answer {
                        Ok(reply) => query
                            .reply(
                                JOIN_KEY,
                                serde_json::to_string(&reply).expect("replies serialize"),
                            )
                            .wait(),
                        Err(reason) => query.reply_err(reason).wait(),
                    };
                }
            })
            .wait()
            .map_err(zerr("answer join requests"))?;
        let link = LinkThread::spawn::<S>(&session, domain, &offer.run)?;
        Ok(Hub {
            state,
            offer,
            endpoint: endpoint.into(),
            _queryable: queryable,
            _workers: workers,
            _token: token,
            link: Some(link),
            session,
        })
    }

    /// How many remote slots have a worker.
    pub fn joined(&self) -> usize {
        let s = self.state.lock().expect("hub state");
        s.slots.iter().filter(|x| **x != Slot::Vacant).count()
    }

    /// How many remote workers the run takes.
    pub fn expected(&self) -> usize {
        self.offer.count as usize
    }

    /// Tells the hub the last accepted sequence of every worker (all slots,
    /// local ones included): what a worker joining in place of a lost one
    /// continues after.
    pub fn note_acked(&self, last_sequence: &[u64]) {
        let mut s = self.state.lock().expect("hub state");
        let first = self.offer.first_slot as usize;
        for (k, a) in s.acked.iter_mut().enumerate() {
            if let Some(&seq) = last_sequence.get(first + k) {
                *a = seq;
            }
        }
    }

    /// Drops the worker in `slot` (none: every remote worker) for `reason`:
    /// its slot is vacant again, its nonce is refused from now on, and it is
    /// told on `rfsr/drop/<nonce>` (it stops and does not join again).
    pub fn drop_worker(&self, slot: Option<u32>, reason: &str) {
        let dropped: Vec<u64> = {
            let mut s = self.state.lock().expect("hub state");
            let first = s.first;
            let mut nonces = Vec::new();
            for k in 0..s.slots.len() {
                let index = first + k as u32;
                if slot.is_some_and(|x| x != index) {
                    continue;
                }
                if let Slot::Taken { nonce, host } = std::mem::take(&mut s.slots[k]) {
                    s.gone.insert(nonce);
                    s.events.push(HubEvent::Dropped {
                        slot: index,
                        host,
                        reason: reason.into(),
                    });
                    nonces.push(nonce);
                }
            }
            nonces
        };
        for nonce in dropped {
            if let Err(e) = self.session.put(drop_key(nonce), reason).wait() {
                eprintln!("warning: unable to tell a dropped worker ({e})");
            }
        }
    }

    /// What happened since the last call.
    pub fn events(&self) -> Vec<HubEvent> {
        std::mem::take(&mut self.state.lock().expect("hub state").events)
    }

    /// The endpoint listened at.
    pub fn endpoint(&self) -> &str {
        &self.endpoint
    }

    /// Waits up to `timeout` for every joined worker to leave (they were told
    /// to stop), then stops the link and closes the session.
    pub fn close(mut self, timeout: Duration) -> Result<(), LinkError> {
        let deadline = Instant::now() + timeout;
        while self.joined() > 0 && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(20));
        }
        if let Some(link) = self.link.take() {
            link.stop()?;
        }
        self.session
            .close()
            .wait()
            .map_err(zerr("close the session"))
    }
}

/// Where the learner tells the worker with liveliness `nonce` it was dropped.
fn drop_key(nonce: u64) -> String {
    format!("rfsr/drop/{nonce}")
}

/// The worker with liveliness `nonce` vanished: its slot is vacant again.
fn lose(state: &Mutex<HubState>, nonce: u64) {
    let mut s = state.lock().expect("hub state");
    s.gone.insert(nonce);
    let found = s
        .slots
        .iter()
        .position(|x| matches!(x, Slot::Taken { nonce: n, .. } if *n == nonce));
    if let Some(k) = found {
        if let Slot::Taken { host, .. } = std::mem::take(&mut s.slots[k]) {
            let slot = s.first + k as u32;
            s.events.push(HubEvent::Lost { slot, host });
        }
    }
}

/// The longest join request the learner reads [bytes]: a request is a build
/// id, a run id, a nonce and a host name (about 200 bytes).
const MAX_JOIN_REQUEST: usize = 64 << 10;

/// The learner's answer to the request `text` (a refusal is also an event).
fn answer(state: &Mutex<HubState>, offer: &Offer, text: &str) -> Result<JoinReply, String> {
    if text.len() > MAX_JOIN_REQUEST {
        return Err(format!(
            "a join request of {} bytes (at most {MAX_JOIN_REQUEST}): is the worker an rfsr build?",
            text.len()
        ));
    }
    let request: JoinRequest = serde_json::from_str(text)
        .map_err(|e| format!("an unreadable join request ({e}): is the worker an rfsr build?"))?;
    let mut s = state.lock().expect("hub state");
    let answer = take_slot(&mut s, offer, &request);
    if let Err(reason) = &answer {
        s.events.push(HubEvent::Refused {
            host: request.host.clone(),
            reason: reason.clone(),
        });
    }
    answer
}

/// Checks `request` and gives it a slot: its own if it asked before (its
/// first reply was lost), else the first vacant one.
fn take_slot(s: &mut HubState, offer: &Offer, request: &JoinRequest) -> Result<JoinReply, String> {
    if request.build != offer.build {
        return Err(format!(
            "the learner is {}, the worker {}: run the same build on both machines",
            offer.build, request.build
        ));
    }
    if let Some(run) = request.run.as_ref().filter(|r| **r != offer.run) {
        return Err(format!(
            "the worker asks for run {run}, but run {} listens here",
            offer.run
        ));
    }
    if s.gone.contains(&request.nonce) {
        return Err("this worker left (its liveliness vanished) or was dropped".into());
    }
    let mine = |x: &Slot| matches!(x, Slot::Taken { nonce, .. } if *nonce == request.nonce);
    if let Some(k) = s.slots.iter().position(mine) {
        return Ok(reply(offer, k, s.acked[k]));
    }
    let Some(k) = s.slots.iter().position(|x| *x == Slot::Vacant) else {
        return Err(format!(
            "run {} already has all its {} remote workers",
            offer.run, offer.count
        ));
    };
    s.slots[k] = Slot::Taken {
        nonce: request.nonce,
        host: request.host.clone(),
    };
    s.events.push(HubEvent::Joined {
        slot: offer.first_slot + k as u32,
        host: request.host.clone(),
    });
    Ok(reply(offer, k, s.acked[k]))
}

fn reply(offer: &Offer, k: usize, acked: u64) -> JoinReply {
    JoinReply {
        run: offer.run.clone(),
        slot: offer.first_slot + k as u32,
        workers: offer.workers,
        config: offer.config.clone(),
        urdf: offer.urdf.clone(),
        acked,
    }
}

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
    let endpoint = &opts.connect;
    let started = Instant::now();
    let no_learner = || LinkError::NoLearner {
        endpoint: endpoint.clone(),
        seconds: opts.timeout.as_secs_f64(),
    };
    let config = session_config(
        opts.zenoh_config.as_deref(),
        endpoint,
        Side::Connect(opts.timeout),
    )?;
    let session = zenoh::open(config).wait().map_err(|_| no_learner())?;
    let nonce = nonce();
    let _token = session
        .liveliness()
        .declare_token(format!("rfsr/worker/{nonce}"))
        .wait()
        .map_err(zerr("declare the worker's liveliness token"))?;
    let request = JoinRequest {
        build: opts.build.clone(),
        run: opts.run.clone(),
        nonce,
        host: host_name(),
    };
    let reply = loop {
        if stop.load(Ordering::SeqCst) {
            return Err(no_learner());
        }
        let left = opts.timeout.saturating_sub(started.elapsed());
        if left.is_zero() {
            return Err(no_learner());
        }
        if let Some(answer) = ask(&session, &request, left.min(Duration::from_secs(2)))? {
            break answer.map_err(|reason| LinkError::Refused {
                endpoint: endpoint.clone(),
                reason,
            })?;
        }
        std::thread::sleep(Duration::from_millis(200).min(left));
    };
    let learner_alive = Arc::new(AtomicBool::new(true));
    let _learner = session
        .liveliness()
        .declare_subscriber(format!("rfsr/learner/{}", reply.run))
        .callback({
            let alive = learner_alive.clone();
            move |sample| {
                if sample.kind() == zenoh::sample::SampleKind::Delete {
                    alive.store(false, Ordering::SeqCst);
                }
            }
        })
        .wait()
        .map_err(zerr("watch the learner's liveliness"))?;
    let dropped = Arc::new(Mutex::new(None::<String>));
    let _dropped = session
        .declare_subscriber(drop_key(nonce))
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
    let work = Workdir::new()?;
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
        Learner::Flag(&learner_alive),
        stop,
    );
    if let Some(reason) = dropped.lock().expect("drop reason").take() {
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

/// One join query: None when no learner answered in `timeout`.
fn ask(
    session: &zenoh::Session,
    request: &JoinRequest,
    timeout: Duration,
) -> Result<Option<Result<JoinReply, String>>, LinkError> {
    let replies = session
        .get(JOIN_KEY)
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

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn offer() -> Offer {
        Offer {
            run: "r1".into(),
            build: build_id(Some("abc")),
            config: "[ppo]\n".into(),
            urdf: "<robot/>".into(),
            first_slot: 2,
            count: 2,
            workers: 4,
        }
    }

    fn hub_state() -> Mutex<HubState> {
        Mutex::new(HubState {
            first: 2,
            slots: vec![Slot::Vacant; 2],
            acked: vec![0; 2],
            ..Default::default()
        })
    }

    fn valid_request(nonce: u64) -> String {
        serde_json::to_string(&JoinRequest {
            build: build_id(Some("abc")),
            run: None,
            nonce,
            host: "worker-host".into(),
        })
        .unwrap()
    }

    proptest! {
        // The join handshake on bytes from anyone who reaches the endpoint:
        // arbitrary text and mutated valid requests get a reply or a
        // refusal, never a panic; a slot goes only to a request that parses
        // as an rfsr request of this build, and each slot at most once.
        #[test]
        fn any_join_request_gets_an_answer_and_no_panic(
            garbage in ".{0,400}",
            cuts in prop::collection::vec((0.0f64..1.0, any::<char>(), 0u8..3), 0..6),
        ) {
            let (state, offer) = (hub_state(), offer());
            let _ = answer(&state, &offer, &garbage);
            let mut text: Vec<char> = valid_request(7).chars().collect();
            for (at, c, op) in cuts {
                let k = ((at * text.len() as f64) as usize).min(text.len().saturating_sub(1));
                match op {
                    0 if !text.is_empty() => { text.remove(k); }
                    1 => text.insert(k, c),
                    _ if !text.is_empty() => text[k] = c,
                    _ => {}
                }
            }
            let text: String = text.into_iter().collect();
            if let Ok(reply) = answer(&state, &offer, &text) {
                let request: JoinRequest = serde_json::from_str(&text).unwrap();
                prop_assert_eq!(request.build, offer.build.clone());
                prop_assert!(reply.slot == 2 || reply.slot == 3);
            }
            let s = state.lock().unwrap();
            let taken = s.slots.iter().filter(|x| **x != Slot::Vacant).count();
            prop_assert!(taken <= 2);
        }
    }

    #[test]
    fn join_requests_are_bounded_and_slots_given_once() {
        let (state, offer) = (hub_state(), offer());
        let huge = format!("{{\"build\":\"{}\"}}", "x".repeat(MAX_JOIN_REQUEST));
        let e = answer(&state, &offer, &huge).unwrap_err();
        assert!(e.contains("at most 65536"), "{e}");
        let a = answer(&state, &offer, &valid_request(1)).unwrap();
        let again = answer(&state, &offer, &valid_request(1)).unwrap();
        assert_eq!(
            a.slot, again.slot,
            "the same worker asking twice keeps its slot"
        );
        let b = answer(&state, &offer, &valid_request(2)).unwrap();
        assert_ne!(a.slot, b.slot);
        let full = answer(&state, &offer, &valid_request(3)).unwrap_err();
        assert!(
            full.contains("already has all its 2 remote workers"),
            "{full}"
        );
        lose(&state, 1);
        let back = answer(&state, &offer, &valid_request(1)).unwrap_err();
        assert!(back.contains("left"), "{back}");
        assert_eq!(
            answer(&state, &offer, &valid_request(4)).unwrap().slot,
            a.slot
        );
    }

    fn config(endpoint: &str, mtls: Option<bool>) -> zenoh::Config {
        let mut c = session_config(None, endpoint, Side::Listen).unwrap();
        if let Some(on) = mtls {
            c.insert_json5("transport/link/tls/enable_mtls", &on.to_string())
                .unwrap();
        }
        c
    }

    #[test]
    fn a_listener_other_hosts_reach_needs_mutual_tls_or_insecure() {
        let ok = |e: &str, mtls, insecure| check_listen(e, &config(e, mtls), insecure).is_ok();
        for loopback in [
            "tcp/127.0.0.1:7447",
            "tcp/localhost:7447",
            "tcp/[::1]:7447",
            "tcp/127.0.0.2:1",
        ] {
            assert!(ok(loopback, None, false), "{loopback}");
        }
        for open in [
            "tcp/0.0.0.0:7447",
            "tcp/10.0.0.5:7447",
            "udp/[::]:7447",
            "tcp/example.org:7447",
        ] {
            assert!(!ok(open, None, false), "{open}");
            assert!(ok(open, None, true), "{open} with --insecure");
        }
        // TLS alone authenticates the learner, not the worker: mTLS it is.
        assert!(!ok("tls/0.0.0.0:7447", None, false));
        assert!(!ok("tls/0.0.0.0:7447", Some(false), false));
        assert!(ok("tls/0.0.0.0:7447", Some(true), false));
        assert!(ok("quic/0.0.0.0:7447", Some(true), false));
        // mTLS settings do not make plain tcp authenticated.
        assert!(!ok("tcp/0.0.0.0:7447", Some(true), false));
        // A password dictionary does, on any protocol; credentials alone
        // (a worker's side) do not.
        let with = |key: &str, value: &str| {
            let mut c = config("tcp/0.0.0.0:7447", None);
            c.insert_json5(key, value).unwrap();
            check_listen("tcp/0.0.0.0:7447", &c, false).is_ok()
        };
        assert!(with(
            "transport/auth/usrpwd/dictionary_file",
            "\"/etc/rfsr/passwords\""
        ));
        assert!(!with("transport/auth/usrpwd/user", "\"worker\""));
        let e = check_listen("tcp/0.0.0.0:7447", &config("tcp/0.0.0.0:7447", None), false)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("tcp/0.0.0.0:7447") && e.contains("enable_mtls") && e.contains("--insecure"),
            "{e}"
        );
    }
}
