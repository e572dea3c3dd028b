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
//!   a closed socket, within zenoh's lease of 10 s otherwise) and does not
//!   come back within a second (`presence`: zenoh declares tokens again when
//!   it sets a transport up again) is a lost worker or a gone learner.
//!
//! A remote worker runs the same worker loop as a local one
//! ([`run_worker`](crate::worker::run_worker)) over `local::Service` in a
//! domain of its own: nothing of it is in shared memory, so a worker killed
//! with -9 leaves nothing behind on its machine.
//!
//! By role: `error`, `keys` (every key name once), `session` (the zenoh
//! session's config and the listener's check), `mirror` (the data plane's
//! thread), `protocol` (the join's messages), `presence` (liveliness with
//! its flicker forgiven), `hub` (the learner's end),
//! `join` (a worker's end).

mod error;
mod hub;
mod join;
mod keys;
mod mirror;
mod presence;
mod protocol;
mod session;

pub use error::LinkError;
pub use hub::{Hub, HubEvent};
pub use join::{join, JoinOptions, Joined};
pub use mirror::LinkThread;
pub use protocol::{build_id, JoinReply, JoinRequest, Offer};
pub use session::{check_listen, open_session, session_config, Side};

/// zenoh's session (the link's and the control plane's).
pub use zenoh::Session;
