//! The learner's end: [`Hub`] listens at the endpoint, answers join
//! requests with slots, watches the workers' liveliness and drops a worker
//! that misbehaves.

use super::error::{zerr, LinkError};
use super::keys;
use super::mirror::LinkThread;
use super::presence::Presence;
use super::protocol::{JoinReply, JoinRequest, Offer};
use super::session::{check_listen, open_session, session_config, Side};
use crate::transport::{self, Service};
use iceoryx2::config::Config;
use std::path::Path;
use std::sync::{Arc, Mutex};
use zenoh::Wait;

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
    /// Each worker token's liveliness samples.
    presence: std::collections::HashMap<u64, Presence>,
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
            presence: Default::default(),
        }));
        let token = session
            .liveliness()
            .declare_token(keys::learner_token(&offer.run))
            .wait()
            .map_err(zerr("declare the learner's liveliness token"))?;
        let workers = session
            .liveliness()
            .declare_subscriber(keys::WORKER_TOKENS)
            .callback({
                let state = state.clone();
                move |sample| {
                    let Some(nonce) = keys::token_nonce(sample.key_expr().as_str()) else {
                        return;
                    };
                    let presence = {
                        let mut s = state.lock().expect("hub state");
                        s.presence.entry(nonce).or_default().clone()
                    };
                    let state = state.clone();
                    presence.sample(sample.kind(), move || lose(&state, nonce));
                }
            })
            .wait()
            .map_err(zerr("watch the workers' liveliness"))?;
        let queryable = session
            .declare_queryable(keys::JOIN)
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
                                keys::JOIN,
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
            if let Err(e) = self.session.put(keys::drop_key(nonce), reason).wait() {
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

    /// Stops the link and closes the session (the learner first waits for
    /// its workers to leave, telling them to stop: `joined` says who is in).
    pub fn close(mut self) -> Result<(), LinkError> {
        if let Some(link) = self.link.take() {
            link.stop()?;
        }
        self.session
            .close()
            .wait()
            .map_err(zerr("close the session"))
    }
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

#[cfg(test)]
mod tests {
    //! The control plane without a network: join requests answered, slots
    //! given once, bounded and fuzzed requests.
    use super::*;
    use crate::link::build_id;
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
