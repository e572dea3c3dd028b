//! The run's workers on other machines, as one type the loop calls the same
//! way with or without the `remote` feature: [`Remote`], the learner's end
//! of the link (`--listen`), or nothing. Without the feature it is always
//! nothing, and a run that asks for remote workers is refused before
//! anything is made.

use super::options::TrainOptions;
use crate::checkpoint::RunState;
use rfsr_common::config::RunConfig;
use rfsr_common::transport::Service;
use std::time::Duration;

/// With remote workers: how long rollouts may be missing before the current
/// weights go out again (zenoh keeps no history: weights sent before a
/// (re)joined worker's link subscribed never reach it).
#[cfg_attr(not(feature = "remote"), allow(dead_code))]
const REPUBLISH: Duration = Duration::from_secs(1);

/// How long the end of a run waits for its remote workers to leave.
#[cfg_attr(not(feature = "remote"), allow(dead_code))]
const LEAVE: Duration = Duration::from_secs(10);

/// The learner's end of the link to its remote workers, if the run takes any.
pub(super) struct Remote {
    #[cfg(feature = "remote")]
    hub: Option<rfsr_common::link::Hub>,
    /// How long a remote slot may stay empty (`--join-timeout`): at the
    /// start ([`Remote::wait_for_workers`]) and after its worker was lost.
    #[cfg(feature = "remote")]
    join_timeout: Option<Duration>,
    /// Since when a slot has been empty mid-run (its worker lost or dropped).
    #[cfg(feature = "remote")]
    vacant_since: std::cell::Cell<Option<std::time::Instant>>,
}

impl Remote {
    /// Checks `opts`' remote workers before anything is made: a listener
    /// that is not authenticated is refused; without the feature, any.
    pub(super) fn check(opts: &TrainOptions) -> anyhow::Result<()> {
        #[cfg(feature = "remote")]
        if let Some(r) = &opts.remote {
            use rfsr_common::link::{check_listen, session_config, Side};
            let session = session_config(r.zenoh_config.as_deref(), &r.listen, Side::Listen)?;
            check_listen(&r.listen, &session, r.insecure)?;
        }
        #[cfg(not(feature = "remote"))]
        anyhow::ensure!(
            opts.remote.is_none(),
            "this learner was built without workers on other machines: build it with \
             `cargo build --release -p learner --features remote` (docs/REMOTE.md)"
        );
        Ok(())
    }

    /// Listens for the run's remote workers where `opts` asks for them: the
    /// link mirrors the run's services (created before) and the join
    /// queryable hands out the config, the robot description and the slots
    /// after the `local` local workers.
    #[cfg_attr(
        not(feature = "remote"),
        allow(unused_variables, clippy::extra_unused_type_parameters)
    )]
    pub(super) fn listen<S: Service>(
        opts: &TrainOptions,
        run: &str,
        config: &RunConfig,
        local: usize,
        state: &RunState,
    ) -> anyhow::Result<Remote> {
        #[cfg(feature = "remote")]
        {
            let hub = match &opts.remote {
                Some(r) => Some(hub::<S>(r, run, config, local, state)?),
                None => None,
            };
            let join_timeout = opts.remote.as_ref().and_then(|r| r.join_timeout);
            Ok(Remote {
                hub,
                join_timeout,
                vacant_since: std::cell::Cell::new(None),
            })
        }
        #[cfg(not(feature = "remote"))]
        Ok(Remote {})
    }

    /// Blocks until every remote worker joined (or `stopping()`), saying who
    /// joined; `local` looks after the local workers meanwhile. An error when
    /// the join timeout passes first.
    #[cfg_attr(not(feature = "remote"), allow(unused_variables, unused_mut))]
    pub(super) fn wait_for_workers(
        &self,
        bar: &indicatif::ProgressBar,
        stopping: fn() -> bool,
        mut local: impl FnMut() -> anyhow::Result<()>,
    ) -> anyhow::Result<()> {
        #[cfg(feature = "remote")]
        if let Some(hub) = &self.hub {
            super::control::say(
                bar,
                format!(
                    "waiting for {} remote worker(s) at {} (`sim-worker join --connect <this host's address>`)",
                    hub.expected(),
                    hub.endpoint()
                ),
            );
            let started = std::time::Instant::now();
            while hub.joined() < hub.expected() && !stopping() {
                if let Some(limit) = self.join_timeout.filter(|l| started.elapsed() > *l) {
                    anyhow::bail!(
                        "{} of {} remote worker(s) joined at {} within {} s (--join-timeout)",
                        hub.joined(),
                        hub.expected(),
                        hub.endpoint(),
                        limit.as_secs_f64()
                    );
                }
                self.events(bar, None);
                // Local workers that die meanwhile are restarted as ever.
                local()?;
                std::thread::sleep(Duration::from_millis(50));
            }
            self.events(bar, None);
        }
        Ok(())
    }

    /// After a receive: tells the link what was accepted, reports what
    /// happened to the remote workers (counting the lost ones), and says
    /// whether the current weights should go out again (rollouts still
    /// missing `REPUBLISH` after the last publish; workers that have them
    /// ignore them). An error when a slot whose worker was lost has stayed
    /// empty for longer than the join timeout.
    #[cfg_attr(not(feature = "remote"), allow(unused_variables))]
    pub(super) fn after_receive(
        &self,
        state: &mut RunState,
        bar: &indicatif::ProgressBar,
        ready: bool,
        since_published: Duration,
    ) -> anyhow::Result<bool> {
        #[cfg(feature = "remote")]
        if let Some(hub) = &self.hub {
            hub.note_acked(&state.last_sequence);
            self.events(bar, Some(&mut state.counters));
            self.check_vacancy(hub)?;
            return Ok(!ready && since_published >= REPUBLISH);
        }
        Ok(false)
    }

    /// Mid-run, a slot whose worker was lost waits for another to join in
    /// its place, for at most the join timeout.
    #[cfg(feature = "remote")]
    fn check_vacancy(&self, hub: &rfsr_common::link::Hub) -> anyhow::Result<()> {
        if hub.joined() == hub.expected() {
            self.vacant_since.set(None);
            return Ok(());
        }
        let since = self
            .vacant_since
            .get()
            .unwrap_or_else(std::time::Instant::now);
        self.vacant_since.set(Some(since));
        if let Some(limit) = self.join_timeout.filter(|l| since.elapsed() > *l) {
            anyhow::bail!(
                "{} of {} remote worker slot(s) at {} stayed empty for {} s after their worker \
                 was lost, and no worker joined in its place (--join-timeout)",
                hub.expected() - hub.joined(),
                hub.expected(),
                hub.endpoint(),
                limit.as_secs_f64()
            );
        }
        Ok(())
    }

    /// Drops the remote worker that sent a rollout that failed validation:
    /// `slot` where it is a remote worker's, else every remote worker.
    #[cfg_attr(not(feature = "remote"), allow(unused_variables))]
    pub(super) fn drop_worker(&self, slot: Option<u32>, why: &str) {
        #[cfg(feature = "remote")]
        if let Some(hub) = &self.hub {
            hub.drop_worker(slot, why);
        }
    }

    /// After the run's stop went out: waits up to `LEAVE` for every remote
    /// worker to leave, sending the stop again every `REPUBLISH` (zenoh
    /// keeps no history, and a loaded worker may be slow to see it); says
    /// so when some stay (they will see the learner gone).
    #[cfg_attr(not(feature = "remote"), allow(unused_variables, unused_mut))]
    pub(super) fn see_workers_out(
        &self,
        bar: &indicatif::ProgressBar,
        mut republish: impl FnMut(),
    ) {
        #[cfg(feature = "remote")]
        if let Some(hub) = &self.hub {
            let started = std::time::Instant::now();
            let mut sent = started;
            while hub.joined() > 0 && started.elapsed() < LEAVE {
                if sent.elapsed() >= REPUBLISH {
                    republish();
                    sent = std::time::Instant::now();
                }
                std::thread::sleep(Duration::from_millis(20));
            }
            if hub.joined() > 0 {
                super::control::say(
                    bar,
                    format!(
                        "warning: {} remote worker(s) had not left {} s after the stop: they will \
                         see the learner gone",
                        hub.joined(),
                        LEAVE.as_secs_f64()
                    ),
                );
            }
        }
    }

    /// Closes the link (after [`Remote::see_workers_out`]).
    pub(super) fn close(self) {
        #[cfg(feature = "remote")]
        if let Some(hub) = self.hub {
            if let Err(e) = hub.close() {
                eprintln!("warning: closing the link: {e}");
            }
        }
    }

    /// Reports what happened to the remote workers; counts the lost ones.
    #[cfg(feature = "remote")]
    fn events(
        &self,
        bar: &indicatif::ProgressBar,
        counters: Option<&mut crate::storage::Counters>,
    ) {
        use rfsr_common::link::HubEvent;
        let Some(hub) = &self.hub else {
            return;
        };
        let mut lost = 0;
        for e in hub.events() {
            let line = match e {
                HubEvent::Joined { slot, host } => {
                    format!("remote worker {slot} joined from {host}")
                }
                HubEvent::Lost { slot, host } => {
                    lost += 1;
                    format!(
                        "warning: remote worker {slot} ({host}) lost; waiting for a worker to join in its place"
                    )
                }
                HubEvent::Refused { host, reason } => {
                    format!("refused a worker from {host}: {reason}")
                }
                HubEvent::Dropped { slot, host, reason } => {
                    lost += 1;
                    format!(
                        "warning: dropped remote worker {slot} ({host}): {reason}; waiting for a worker to join in its place"
                    )
                }
            };
            super::control::say(bar, line);
        }
        if let Some(c) = counters {
            c.remote_lost += lost;
        }
    }
}

/// The link's hub for `r`'s workers (see [`Remote::listen`]).
#[cfg(feature = "remote")]
fn hub<S: Service>(
    r: &super::options::RemoteWorkers,
    run: &str,
    config: &RunConfig,
    local: usize,
    state: &RunState,
) -> anyhow::Result<rfsr_common::link::Hub> {
    use anyhow::Context;
    use rfsr_common::link::{build_id, Hub, Offer};
    let urdf =
        rfsr_common::fsio::read_bounded(&config.physics.urdf, rfsr_common::fsio::Limit::Urdf)
            .with_context(|| {
                format!(
                    "unable to read the robot description {} for the remote workers",
                    config.physics.urdf.display()
                )
            })?;
    let offer = Offer {
        run: run.into(),
        build: build_id(crate::supervisor::build_commit()),
        config: config.to_toml().context("unable to serialize the config")?,
        urdf,
        first_slot: local as u32,
        count: r.workers as u32,
        workers: (local + r.workers) as u32,
    };
    let hub = Hub::listen::<S>(
        &r.listen,
        r.zenoh_config.as_deref(),
        r.insecure,
        iceoryx2::config::Config::global_config(),
        offer,
    )
    .with_context(|| format!("unable to listen for remote workers at {}", r.listen))?;
    hub.note_acked(&state.last_sequence);
    Ok(hub)
}
