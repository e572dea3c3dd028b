//! A worker's end of the run's services: [`WorkerPort`] receives the
//! weights and publishes its rollouts in place in loaned shared memory.

use super::*;

/// A worker's end: publishes rollouts, receives weights.
pub struct WorkerPort<S: Service> {
    node: Node<S>,
    rollouts: Publisher<S, [f32], RolloutHeader>,
    rollout_ready: Notifier<S>,
    weights: Subscriber<S, [f64], WeightsHeader>,
    weights_ready: Listener<S>,
    learner: String,
    rollout_len: usize,
    /// Its services are mirrored by a link (a remote worker).
    remote: bool,
}

impl<S: Service> std::fmt::Debug for WorkerPort<S> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("WorkerPort")
            .field("learner", &self.learner)
            .finish_non_exhaustive()
    }
}

impl<S: Service> WorkerPort<S> {
    /// Opens the services of `run` in the default domain (the learner must
    /// have created them) as worker `worker`, publishing rollouts of
    /// `rollout_len` entries.
    pub fn open(run: &str, worker: u32, rollout_len: usize) -> Result<Self, TransportError> {
        quiet();
        Self::open_in(
            Config::global_config(),
            Route::Local,
            run,
            worker,
            rollout_len,
        )
    }

    /// Opens the services of `run` in `domain` as worker `worker`. On
    /// [`Route::Remote`] the domain is the worker's own: it creates the
    /// services there (sized for itself and the link), before any link runs.
    pub fn open_in(
        domain: &Config,
        route: Route,
        run: &str,
        worker: u32,
        rollout_len: usize,
    ) -> Result<Self, TransportError> {
        check_run_id(run)?;
        let node = node::<S>(&names::worker_node(run, worker), domain)?;
        // An event service of the worker's own domain: its port and the link's.
        let own_events = |what: &str| -> Result<_, TransportError> {
            event_service(&node, run, what)?
                .max_notifiers(2)
                .max_listeners(2)
                .create()
                .map_err(iox(format!("create the event service {what}")))
        };
        let (rollouts, rollout_events, weights, weight_events) = match route {
            Route::Local => (
                rollout_service(&node, run, route, 1, 1)?
                    .open()
                    .map_err(iox("open the rollout service (is the learner running?)"))?,
                event_service(&node, run, "rollout-ready")?
                    .open()
                    .map_err(iox("open the rollout event service"))?,
                weights_service(&node, run, 1)?
                    .open()
                    .map_err(iox("open the weights service"))?,
                event_service(&node, run, "weights-ready")?
                    .open()
                    .map_err(iox("open the weights event service"))?,
            ),
            // The worker and the link's mirrors: two ports of each kind.
            Route::Remote => (
                rollout_service(&node, run, route, 2, 4)?
                    .create()
                    .map_err(iox("create the remote rollout service"))?,
                own_events("rollout-ready")?,
                weights_service(&node, run, 2)?
                    .create()
                    .map_err(iox("create the weights service"))?,
                own_events("weights-ready")?,
            ),
        };
        Ok(WorkerPort {
            rollouts: rollouts
                .publisher_builder()
                .initial_max_slice_len(rollout_len)
                .allocation_strategy(AllocationStrategy::Static)
                .max_loaned_samples(1)
                // The learner's buffer holds every rollout a worker may have in
                // flight; if it were full anyway, the sample is dropped (and the
                // sequence gap shows it), never a worker blocked forever.
                .backpressure_strategy(BackpressureStrategy::DiscardData)
                .create()
                .map_err(iox("create the rollout publisher"))?,
            rollout_ready: rollout_events
                .notifier_builder()
                .create()
                .map_err(iox("create the rollout notifier"))?,
            weights: weights
                .subscriber_builder()
                .create()
                .map_err(iox("create the weights subscriber"))?,
            weights_ready: weight_events
                .listener_builder()
                .create()
                .map_err(iox("create the weights listener"))?,
            node,
            learner: names::learner_node(run),
            rollout_len,
            remote: route == Route::Remote,
        })
    }

    /// The newest weights that arrived, waiting up to `timeout` if none did.
    pub fn receive_weights(&self, timeout: Duration) -> Result<Option<Weights>, TransportError> {
        let mut newest = self.newest_weights()?;
        if newest.is_none() && !timeout.is_zero() {
            let mut woken = false;
            interruptible(
                self.weights_ready.timed_wait(|_| woken = true, timeout),
                "wait for weights",
            )?;
            newest = self.newest_weights()?;
            if woken && self.remote && newest.is_none() {
                grace(|| {
                    newest = self.newest_weights()?;
                    Ok(newest.is_some())
                })?;
            }
        }
        Ok(newest)
    }

    fn newest_weights(&self) -> Result<Option<Weights>, TransportError> {
        let mut newest = None;
        while let Some(sample) = self.weights.receive().map_err(iox("receive weights"))? {
            newest = Some(sample);
        }
        Ok(newest.map(|s| {
            let h = *s.user_header();
            let p = s.payload();
            let (n, d) = (h.actor_len as usize, h.obs_dim as usize);
            Weights {
                version: h.version,
                stop: h.stop != 0,
                stage: h.stage,
                actor: p[..n].iter().map(|&x| x as f32).collect(),
                normalizer: RunningNormalizer {
                    mean: p[n..n + d].to_vec(),
                    var: p[n + d..n + 2 * d].to_vec(),
                    count: p[n + 2 * d],
                    clip: p[n + 2 * d + 1],
                },
            }
        }))
    }

    /// Loans a rollout sample, lets `fill` write it in place (header and slice),
    /// sends it and wakes the learner. Returns whether the learner got it.
    pub fn publish<E>(
        &self,
        fill: impl FnOnce(&mut [f32]) -> Result<RolloutHeader, E>,
    ) -> Result<Result<bool, E>, TransportError> {
        let mut sample = self
            .rollouts
            .loan_slice(self.rollout_len)
            .map_err(iox("loan a rollout sample"))?;
        let header = match fill(sample.payload_mut()) {
            Ok(h) => h,
            Err(e) => return Ok(Err(e)),
        };
        *sample.user_header_mut() = header;
        let delivered = sample.send().map_err(iox("send a rollout"))?;
        self.rollout_ready
            .notify()
            .map_err(iox("notify the learner"))?;
        Ok(Ok(delivered > 0))
    }

    /// Whether the run's learner node is alive (iceoryx2's node monitoring: a
    /// learner killed with -9 shows as dead).
    pub fn learner_alive(&self) -> bool {
        let mut alive = false;
        let _ = Node::<S>::list(self.node.config(), |state| {
            if let NodeState::Alive(view) = &state {
                if view
                    .details()
                    .as_ref()
                    .is_some_and(|d| d.name().as_str() == self.learner)
                {
                    alive = true;
                    return CallbackProgression::Stop;
                }
            }
            CallbackProgression::Continue
        });
        alive
    }
}
