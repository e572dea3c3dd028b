//! The zenoh session of either side: its config (peer mode, only the
//! endpoint given, blocking congestion control on the link's frames), the
//! check that a listener is authenticated, and opening it.

use super::error::{zerr, LinkError};
use super::keys;
use std::path::Path;
use std::time::Duration;
use zenoh::Wait;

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
        &format!(
            r#"[{{"key_exprs": ["{}"], "config": {{"congestion_control": "block"}}}}]"#,
            keys::LINK_FRAMES
        ),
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
