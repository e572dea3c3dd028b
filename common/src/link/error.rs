//! What can fail on the link and its control plane: [`LinkError`].

use crate::transport::TransportError;
use crate::worker::WorkerError;
use std::path::PathBuf;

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
    /// No learner answered within the join timeout. zenoh (1.10) reports a
    /// refused TLS handshake or password exactly as an absent learner
    /// ("Unable to connect ... Timeout!"), so the message names both.
    #[error("no rfsr learner answered at {endpoint} within {seconds:.0} s (is `learner train --listen` running there, the address reachable, and this worker's --zenoh-config the credentials the learner asks for?)")]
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

/// Maps a zenoh error to [`LinkError::Zenoh`] naming `what` was attempted.
pub(super) fn zerr<E: std::fmt::Display>(what: impl Into<String>) -> impl FnOnce(E) -> LinkError {
    let what = what.into();
    move |e| LinkError::Zenoh {
        what,
        detail: e.to_string(),
    }
}
