//! Every zenoh key and liveliness token name of the control plane, spelled
//! once (the services the link mirrors are named by
//! [`crate::names::service_prefix`]).

/// The key the learner answers join requests on.
pub(super) const JOIN: &str = "rfsr/join";

/// The link's own keys (iceoryx2's carrier publishes under them): blocking
/// congestion control, so a multi-MB rollout is never dropped.
pub(super) const LINK_FRAMES: &str = "iox2/**";

/// Every joined worker's liveliness token.
pub(super) const WORKER_TOKENS: &str = "rfsr/worker/*";

/// The learner's liveliness token for run `run`.
pub(super) fn learner_token(run: &str) -> String {
    format!("rfsr/learner/{run}")
}

/// A joined worker's liveliness token (its nonce).
pub(super) fn worker_token(nonce: u64) -> String {
    format!("rfsr/worker/{nonce}")
}

/// The nonce of a worker token (`rfsr/worker/<nonce>`), if it is one.
pub(super) fn token_nonce(key: &str) -> Option<u64> {
    key.strip_prefix("rfsr/worker/")?.parse().ok()
}

/// Where the learner tells the worker with liveliness `nonce` it was dropped.
pub(super) fn drop_key(nonce: u64) -> String {
    format!("rfsr/drop/{nonce}")
}
