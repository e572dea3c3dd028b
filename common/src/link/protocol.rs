//! What the control plane says: a [`JoinRequest`] and the learner's
//! [`JoinReply`], the learner's [`Offer`], and the build identity both
//! sides must share.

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
