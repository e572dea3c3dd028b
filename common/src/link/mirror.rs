//! The data plane: a [`LinkThread`] drives iceoryx2's link between a
//! process's domain and the zenoh session, mirroring the run's services
//! (but the local workers' rollouts).

use super::error::LinkError;
use crate::transport::{self, Service};
use iceoryx2::config::Config;
use iceoryx2::prelude::*;
use iceoryx2_integrations_zenoh_link_carrier::ZenohCarrier;
use iceoryx2_link::Link;
use iceoryx2_link_tunnel::Tunnel;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// How often a link looks for new or vanished services.
const DISCOVER_EVERY: Duration = Duration::from_millis(100);

/// How long a link sleeps between two propagations.
const PROPAGATE_EVERY: Duration = Duration::from_millis(1);

type RfsrLink<S> = Link<S, Tunnel<ZenohCarrier>>;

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

fn make_link<S: Service>(
    session: &zenoh::Session,
    domain: &Config,
    run: &str,
) -> Result<RfsrLink<S>, LinkError> {
    let name = crate::names::link_node(run);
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
    let prefix = crate::names::service_prefix(run);
    let local_rollouts = transport::rollout_service_path(run, transport::Route::Local);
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
