//! The pipeline's transport (docs/DESIGN.md §6) on iceoryx2: rollouts from the workers to
//! the learner, weights from the learner to every worker, each a
//! publish/subscribe service paired with an event service so that both sides
//! sleep until something arrives (listener with a timeout, no spinning).
//!
//! Every service name carries the run id (`rfsr/<run>/...`), so two runs on one
//! machine never meet. Ports live in an iceoryx2 domain (a [`Config`] whose
//! prefix separates it; [`Config::global_config`] unless a remote worker brings
//! its own); [`crate::link`] mirrors a run's services between two domains.
//! Remote workers publish on a rollout service of their own
//! (`rfsr/<run>/remote-rollouts`, [`Route::Remote`]) so that the link carries
//! only their rollouts, never the local workers'. The code is generic over iceoryx2's service variant:
//! [`ipc::Service`] between processes, [`local::Service`] between the threads of
//! single-process mode, so tests exercise the code production runs.
//!
//! Messages: a rollout is a `[f32]` slice of one run-wide length (the
//! [`RolloutLayout`](crate::rollout::RolloutLayout)) behind a `#[repr(C)]`
//! [`RolloutHeader`] user header, written in place into the loaned sample by the
//! environment stepping itself. Weights are a `[f64]` slice (actor parameters,
//! exact in f64, then the observation normalizer) behind a [`WeightsHeader`].

mod worker_port;
use crate::names;
use crate::rl::RunningNormalizer;
use crate::rollout::RolloutHeader;
use iceoryx2::node::NodeView;
use iceoryx2::port::backpressure_strategy::BackpressureStrategy;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use std::time::Duration;
pub use worker_port::WorkerPort;

pub use iceoryx2::service::{ipc, local, Service};

/// Event id a listener sees when a notifier's process died.
const DEAD_NOTIFIER: usize = 7;

/// How long a port woken by an event of the link waits for its sample: the
/// link moves samples and events in separate passes, so an event may overtake
/// the sample it announces (in shared memory the sample always comes first).
const GRACE: Duration = Duration::from_millis(100);

/// Polls `arrived` every half millisecond for up to [`GRACE`].
fn grace(mut arrived: impl FnMut() -> Result<bool, TransportError>) -> Result<(), TransportError> {
    let until = std::time::Instant::now() + GRACE;
    while !arrived()? && std::time::Instant::now() < until {
        std::thread::sleep(Duration::from_micros(500));
    }
    Ok(())
}

/// What travels in front of the weights slice.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
pub struct WeightsHeader {
    /// Policy version (0 = the initial networks).
    pub version: u64,
    /// Number of actor parameters at the front of the slice.
    pub actor_len: u32,
    /// Observation length (normalizer entries).
    pub obs_dim: u32,
    /// 1: the run is over, workers exit.
    pub stop: u32,
    /// The tolerance curriculum's stage the workers' environments succeed at
    /// (`task.success_stages`; 0 without one).
    pub stage: u32,
}

/// Weights as a worker installs them.
#[derive(Clone, Debug, PartialEq)]
pub struct Weights {
    /// Policy version.
    pub version: u64,
    /// The learner asks the workers to exit.
    pub stop: bool,
    /// The curriculum stage to succeed at ([`WeightsHeader::stage`]).
    pub stage: u32,
    /// Actor parameters in visit order.
    pub actor: Vec<f32>,
    /// The normalizer the actor was trained with.
    pub normalizer: RunningNormalizer,
}

/// Length of the weights slice for `actor_len` parameters and `obs_dim` inputs.
pub fn weights_len(actor_len: usize, obs_dim: usize) -> usize {
    actor_len + 2 * obs_dim + 2
}

/// A transport failure (iceoryx2's error, with what we were doing).
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    /// An iceoryx2 call failed.
    #[error("iceoryx2: unable to {what}: {detail}")]
    Iceoryx {
        /// What was attempted.
        what: String,
        /// iceoryx2's error.
        detail: String,
    },
    /// The run id is not usable in service names.
    #[error("run id '{0}' must be 1-40 characters of [A-Za-z0-9_-]")]
    RunId(String),
}

/// A listener's wait, where a signal that cuts it short (Ctrl-C, SIGTERM:
/// iceoryx2 reports `InterruptSignal`) is an ordinary early wakeup: the
/// caller's loop sees the stop flag the signal's handler set and stops
/// cleanly, as it would after a timeout.
fn interruptible(
    wait: Result<u64, iceoryx2::port::listener::ListenerWaitError>,
    what: &str,
) -> Result<(), TransportError> {
    match wait {
        Ok(_) | Err(iceoryx2::port::listener::ListenerWaitError::InterruptSignal) => Ok(()),
        Err(e) => Err(iox(what)(e)),
    }
}

fn iox<E: std::fmt::Debug>(what: impl Into<String>) -> impl FnOnce(E) -> TransportError {
    let what = what.into();
    move |e| TransportError::Iceoryx {
        what,
        detail: format!("{e:?}"),
    }
}

/// Checks that `run` can name services.
pub fn check_run_id(run: &str) -> Result<(), TransportError> {
    let ok = !run.is_empty()
        && run.len() <= 40
        && run
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
    ok.then_some(())
        .ok_or_else(|| TransportError::RunId(run.into()))
}

/// The name of the rollout service `route` takes in `run` (what the link
/// leaves out for the local route: the local workers' rollouts stay local).
pub fn rollout_service_path(run: &str, route: Route) -> String {
    names::service_path(run, route.service())
}

fn service_name(run: &str, what: &str) -> Result<ServiceName, TransportError> {
    ServiceName::new(&names::service_path(run, what)).map_err(iox(format!("name service {what}")))
}

/// iceoryx2 logs at warning level by default (e.g. "no config file was
/// loaded"): errors only, unless `IOX2_LOG_LEVEL` says otherwise.
pub(crate) fn quiet() {
    static QUIET: std::sync::Once = std::sync::Once::new();
    QUIET.call_once(|| set_log_level_from_env_or(LogLevel::Error));
}

/// The config of the iceoryx2 domain `prefix` names: nodes and services of
/// different prefixes never see each other (the defaults otherwise).
pub fn domain(prefix: &str) -> Result<Config, TransportError> {
    quiet();
    let mut config = Config::global_config().clone();
    config.global.prefix = prefix
        .try_into()
        .map_err(iox(format!("use `{prefix}` as an iceoryx2 prefix")))?;
    Ok(config)
}

fn node<S: Service>(name: &str, domain: &Config) -> Result<Node<S>, TransportError> {
    quiet();
    let name = NodeName::new(name).map_err(iox(format!("name node {name}")))?;
    NodeBuilder::new()
        .name(&name)
        .config(domain)
        // Ctrl-C and SIGTERM belong to the learner's own handler.
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<S>()
        .map_err(iox(format!("create node {}", name.as_str())))
}

/// Sizes the learner creates the services with.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Sizing {
    /// Worker count.
    pub workers: usize,
    /// Rollouts a worker may publish on one policy version (1 = synchronous).
    pub rollouts_per_version: usize,
    /// Rollout slice length [f32 entries].
    pub rollout_len: usize,
    /// Weights slice length [f64 entries].
    pub weights_len: usize,
    /// Of `workers`, how many publish from other machines (over the link).
    pub remote_workers: usize,
}

/// Which rollout service a worker publishes on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Route {
    /// `rfsr/<run>/rollouts`, in the learner's domain.
    Local,
    /// `rfsr/<run>/remote-rollouts`, in the worker's own domain, which the
    /// link mirrors into the learner's.
    Remote,
}

impl Route {
    fn service(self) -> &'static str {
        match self {
            Route::Local => "rollouts",
            Route::Remote => "remote-rollouts",
        }
    }
}

/// The rollout service `route` names, with the sizes the learner creates it
/// with (`ports` publishers, a buffer of `buffer` samples).
fn rollout_service<S: Service>(
    node: &Node<S>,
    run: &str,
    route: Route,
    ports: usize,
    buffer: usize,
) -> Result<
    iceoryx2::service::builder::publish_subscribe::Builder<[f32], RolloutHeader, S>,
    TransportError,
> {
    Ok(node
        .service_builder(&service_name(run, route.service())?)
        .publish_subscribe::<[f32]>()
        .user_header::<RolloutHeader>()
        .max_publishers(ports)
        // The learner's subscriber, and the link's where it bridges the service.
        .max_subscribers(2)
        .max_nodes(ports + 1)
        .history_size(0)
        .subscriber_max_buffer_size(buffer)
        .subscriber_max_borrowed_samples(2)
        .enable_safe_overflow(false))
}

/// The weights service of `run` with the learner's sizes (`ports` subscribers).
fn weights_service<S: Service>(
    node: &Node<S>,
    run: &str,
    ports: usize,
) -> Result<
    iceoryx2::service::builder::publish_subscribe::Builder<[f64], WeightsHeader, S>,
    TransportError,
> {
    Ok(node
        .service_builder(&service_name(run, "weights")?)
        .publish_subscribe::<[f64]>()
        .user_header::<WeightsHeader>()
        // The learner's publisher, and the link's where it bridges the service.
        .max_publishers(2)
        .max_subscribers(ports)
        .max_nodes(ports + 1)
        // A (re)started worker gets the current weights at once.
        .history_size(1)
        .subscriber_max_buffer_size(1)
        .enable_safe_overflow(true))
}

/// The learner's end: receives rollouts, publishes weights.
pub struct LearnerPort<S: Service> {
    node: Node<S>,
    rollouts: Subscriber<S, [f32], RolloutHeader>,
    /// The remote workers' rollouts (mirrored by the link), if any.
    remote_rollouts: Option<Subscriber<S, [f32], RolloutHeader>>,
    rollout_ready: Listener<S>,
    weights: Publisher<S, [f64], WeightsHeader>,
    weights_ready: Notifier<S>,
    run: String,
}

impl<S: Service> std::fmt::Debug for LearnerPort<S> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LearnerPort")
            .field("run", &self.run)
            .finish_non_exhaustive()
    }
}

/// How a wait for rollouts ended.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Wakeup {
    /// Rollouts handed to the callback.
    pub rollouts: usize,
    /// A worker's notifier was reported dead.
    pub dead_worker: bool,
}

impl<S: Service> LearnerPort<S> {
    /// Creates the run's services (the learner owns them) and its ports in
    /// the default domain.
    pub fn create(run: &str, sizing: Sizing) -> Result<Self, TransportError> {
        quiet();
        Self::create_in(Config::global_config(), run, sizing)
    }

    /// Creates the run's services and the learner's ports in `domain`.
    pub fn create_in(domain: &Config, run: &str, sizing: Sizing) -> Result<Self, TransportError> {
        check_run_id(run)?;
        let node = node::<S>(&names::learner_node(run), domain)?;
        let ports = sizing.workers + 2; // room for restarted workers and the link
        let buffer = sizing.workers * sizing.rollouts_per_version + 2;
        let rollouts = rollout_service(&node, run, Route::Local, ports, buffer)?
            .create()
            .map_err(iox("create the rollout service"))?;
        let remote_rollouts = match sizing.remote_workers {
            0 => None,
            _ => Some(
                rollout_service(&node, run, Route::Remote, ports, buffer)?
                    .create()
                    .map_err(iox("create the remote rollout service"))?
                    .subscriber_builder()
                    .create()
                    .map_err(iox("create the remote rollout subscriber"))?,
            ),
        };
        // One more listener / notifier than the learner needs: the link's.
        let rollout_events = event_service(&node, run, "rollout-ready")?
            .max_notifiers(ports)
            .max_listeners(2)
            .max_nodes(ports + 1)
            .notifier_dead_event(EventId::new(DEAD_NOTIFIER))
            .create()
            .map_err(iox("create the rollout event service"))?;
        let weights = weights_service(&node, run, ports)?
            .create()
            .map_err(iox("create the weights service"))?;
        let weight_events = event_service(&node, run, "weights-ready")?
            .max_notifiers(2)
            .max_listeners(ports)
            .max_nodes(ports + 1)
            .create()
            .map_err(iox("create the weights event service"))?;
        Ok(LearnerPort {
            rollouts: rollouts
                .subscriber_builder()
                .create()
                .map_err(iox("create the rollout subscriber"))?,
            remote_rollouts,
            rollout_ready: rollout_events
                .listener_builder()
                .create()
                .map_err(iox("create the rollout listener"))?,
            weights: weights
                .publisher_builder()
                .initial_max_slice_len(sizing.weights_len)
                .allocation_strategy(AllocationStrategy::Static)
                .max_loaned_samples(1)
                .create()
                .map_err(iox("create the weights publisher"))?,
            weights_ready: weight_events
                .notifier_builder()
                .create()
                .map_err(iox("create the weights notifier"))?,
            node,
            run: run.into(),
        })
    }

    /// Publishes `actor` and `normalizer` as policy `version`, to act at
    /// curriculum stage `stage` (`stop`: workers exit).
    pub fn publish_weights(
        &self,
        version: u64,
        stage: u32,
        actor: &[f32],
        normalizer: &RunningNormalizer,
        stop: bool,
    ) -> Result<(), TransportError> {
        let d = normalizer.mean.len();
        let len = weights_len(actor.len(), d);
        let mut sample = self
            .weights
            .loan_slice(len)
            .map_err(iox("loan a weights sample"))?;
        *sample.user_header_mut() = WeightsHeader {
            version,
            actor_len: actor.len() as u32,
            obs_dim: d as u32,
            stop: u32::from(stop),
            stage,
        };
        let out = sample.payload_mut();
        let (a, rest) = out.split_at_mut(actor.len());
        a.iter_mut()
            .zip(actor)
            .for_each(|(o, &x)| *o = f64::from(x));
        let (mean, rest) = rest.split_at_mut(d);
        let (var, rest) = rest.split_at_mut(d);
        mean.copy_from_slice(&normalizer.mean);
        var.copy_from_slice(&normalizer.var);
        rest[0] = normalizer.count;
        rest[1] = normalizer.clip;
        sample.send().map_err(iox("send weights"))?;
        self.weights_ready
            .notify()
            .map_err(iox("notify the workers"))?;
        Ok(())
    }

    /// Hands every rollout already waiting to `f` without sleeping (benchmarks
    /// time the data path with it); returns how many.
    pub fn try_receive(
        &self,
        mut f: impl FnMut(Route, &RolloutHeader, &[f32]),
    ) -> Result<usize, TransportError> {
        let mut n = 0;
        let remote = self.remote_rollouts.iter().map(|s| (Route::Remote, s));
        for (route, subscriber) in std::iter::once((Route::Local, &self.rollouts)).chain(remote) {
            while let Some(sample) = subscriber.receive().map_err(iox("receive a rollout"))? {
                f(route, sample.user_header(), sample.payload());
                n += 1;
            }
        }
        Ok(n)
    }

    /// Hands every waiting rollout to `f` (the service it came on, header,
    /// slice), in arrival order;
    /// sleeps up to `timeout` for the first one. Each sample is released after `f`.
    pub fn receive(
        &self,
        timeout: Duration,
        mut f: impl FnMut(Route, &RolloutHeader, &[f32]),
    ) -> Result<Wakeup, TransportError> {
        let mut wake = Wakeup::default();
        let mut drain = |wake: &mut Wakeup| -> Result<(), TransportError> {
            wake.rollouts += self.try_receive(&mut f)?;
            Ok(())
        };
        drain(&mut wake)?;
        if wake.rollouts == 0 {
            let (mut dead, mut woken) = (false, false);
            interruptible(
                self.rollout_ready.timed_wait(
                    |e| {
                        woken = true;
                        dead |= e.id == EventId::new(DEAD_NOTIFIER);
                    },
                    timeout,
                ),
                "wait for rollouts",
            )?;
            wake.dead_worker = dead;
            drain(&mut wake)?;
            if woken && !dead && wake.rollouts == 0 && self.remote_rollouts.is_some() {
                grace(|| {
                    drain(&mut wake)?;
                    Ok(wake.rollouts > 0)
                })?;
            }
            if wake.rollouts == 0 {
                self.connect_new_workers()?;
            }
        }
        Ok(wake)
    }

    /// Hands the current weights (history) to workers that subscribed since the
    /// last publish and wakes them.
    pub fn connect_new_workers(&self) -> Result<(), TransportError> {
        self.weights
            .update_connections()
            .map_err(iox("connect new workers"))?;
        self.weights_ready
            .notify()
            .map_err(iox("notify the workers"))?;
        Ok(())
    }

    /// Removes what dead nodes of this service variant left behind; returns how
    /// many nodes were cleaned.
    pub fn clean_dead_nodes(&self) -> u64 {
        self.node.try_cleanup_dead_nodes().cleanups
    }
}

/// The event service `what` of `run`.
fn event_service<S: Service>(
    node: &Node<S>,
    run: &str,
    what: &str,
) -> Result<iceoryx2::service::builder::event::Builder<S>, TransportError> {
    Ok(node.service_builder(&service_name(run, what)?).event())
}

/// Removes the resources of dead nodes of any run (iceoryx2's stale-resource
/// cleanup; never by deleting files). Returns how many nodes were cleaned.
pub fn clean_stale_resources<S: Service>() -> usize {
    quiet();
    let mut dead = Vec::new();
    let _ = Node::<S>::list(Config::global_config(), |state| {
        if let NodeState::Dead(view) = state {
            dead.push(view);
        }
        CallbackProgression::Continue
    });
    dead.into_iter()
        .filter(|v| v.clone().try_remove_stale_resources().is_ok())
        .count()
}

/// Which service variant: shared memory between processes (`ipc::Service`)
/// or within one process (`local::Service`, single-process runs).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Variant {
    /// `ipc::Service`.
    Ipc,
    /// `local::Service`.
    Local,
}

/// Names of the nodes and services of `run` that exist in `variant` (empty
/// after a clean stop). Not generic, so that iceoryx2's listing (and the
/// TOML reading of every service's static config under it) is compiled
/// once, here, not in each test crate that asks.
pub fn resources_of_run(run: &str, variant: Variant) -> Vec<String> {
    match variant {
        Variant::Ipc => resources_of::<ipc::Service>(run),
        Variant::Local => resources_of::<local::Service>(run),
    }
}

fn resources_of<S: Service>(run: &str) -> Vec<String> {
    quiet();
    let mut found = Vec::new();
    let tag = names::node_prefix(run);
    let _ = Node::<S>::list(Config::global_config(), |state| {
        let details = match &state {
            NodeState::Alive(v) => v.details().clone(),
            NodeState::Dead(v) => v.details().clone(),
            _ => None,
        };
        if let Some(d) = details.filter(|d| d.name().as_str().starts_with(&tag)) {
            found.push(format!("node {}", d.name().as_str()));
        }
        CallbackProgression::Continue
    });
    let prefix = names::service_prefix(run);
    let _ = S::list(Config::global_config(), |s| {
        let name = s.static_details.name().as_str();
        if name.starts_with(&prefix) {
            found.push(format!("service {name}"));
        }
        CallbackProgression::Continue
    });
    found
}

#[cfg(test)]
mod tests {
    //! Round trips over `local::Service` (the single-process variant): what is
    //! published arrives bit for bit; nothing of the run is left after drop.
    use super::*;

    fn sizing(len: usize) -> Sizing {
        Sizing {
            workers: 1,
            rollouts_per_version: 1,
            rollout_len: len,
            weights_len: weights_len(3, 2),
            remote_workers: 0,
        }
    }

    #[test]
    fn weights_and_rollouts_arrive_exactly() {
        let run = "unit-roundtrip";
        {
            let learner = LearnerPort::<local::Service>::create(run, sizing(5)).unwrap();
            let worker = WorkerPort::<local::Service>::open(run, 0, 5).unwrap();
            let norm = RunningNormalizer {
                mean: vec![0.1, -3e-9],
                var: vec![2.5, 1.0 / 3.0],
                count: 17.0,
                clip: 10.0,
            };
            let actor = [1.5f32, -0.0, f32::MIN_POSITIVE];
            learner.publish_weights(4, 2, &actor, &norm, false).unwrap();
            let w = worker
                .receive_weights(Duration::from_secs(1))
                .unwrap()
                .expect("weights arrive");
            assert_eq!((w.version, w.stage, w.stop), (4, 2, false));
            assert_eq!(
                w.actor.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
                actor.iter().map(|x| x.to_bits()).collect::<Vec<_>>()
            );
            assert_eq!(w.normalizer, norm);
            let header = RolloutHeader {
                worker: 0,
                envs: 1,
                steps: 5,
                sequence: 9,
                policy_version: 4,
                ..Default::default()
            };
            let sent = worker
                .publish(|buf| {
                    buf.copy_from_slice(&[1.0, 2.0, f32::NAN, 4.0, 5.0]);
                    Ok::<_, ()>(header)
                })
                .unwrap()
                .unwrap();
            assert!(sent, "the learner subscribed");
            let mut got = Vec::new();
            let wake = learner
                .receive(Duration::from_secs(1), |_, h, data| {
                    got.push((*h, data.to_vec()));
                })
                .unwrap();
            assert_eq!(wake.rollouts, 1);
            assert_eq!(got[0].0, header);
            assert_eq!(got[0].1[..2], [1.0, 2.0]);
            assert!(got[0].1[2].is_nan());
            assert!(!resources_of_run(run, Variant::Local).is_empty());
        }
        assert_eq!(resources_of_run(run, Variant::Local), Vec::<String>::new());
    }

    #[test]
    fn run_ids_are_checked() {
        assert!(check_run_id("ab-12_x").is_ok());
        for bad in ["", "a/b", "a b", &"x".repeat(41)] {
            assert!(
                matches!(check_run_id(bad), Err(TransportError::RunId(_))),
                "{bad}"
            );
        }
    }
}
