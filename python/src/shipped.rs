//! The files shipped inside the module: the repository's configs, robots
//! and trained policies as they were when it was built, found by path or
//! name without touching the file system.

use std::path::{Component, Path, PathBuf};

/// The folder the shipped files live under: it exists nowhere, so a config
/// naming a file there can only be a shipped one.
pub(crate) const SHIPPED: &str = "/rfsr-shipped";

/// The repository's configs and robot, as they were when the module was built
/// (path under [`SHIPPED`], text).
const FILES: &[(&str, &str)] = &[
    (
        "configs/paper.toml",
        include_str!("../../configs/paper.toml"),
    ),
    (
        "configs/robust.toml",
        include_str!("../../configs/robust.toml"),
    ),
    (
        "configs/precision.toml",
        include_str!("../../configs/precision.toml"),
    ),
    (
        "configs/shielded.toml",
        include_str!("../../configs/shielded.toml"),
    ),
    (
        "configs/precision_wide.toml",
        include_str!("../../configs/precision_wide.toml"),
    ),
    (
        "configs/shielded_hold.toml",
        include_str!("../../configs/shielded_hold.toml"),
    ),
    (
        "configs/reward_log.toml",
        include_str!("../../configs/reward_log.toml"),
    ),
    (
        "configs/reward_norm.toml",
        include_str!("../../configs/reward_norm.toml"),
    ),
    (
        "configs/panda.toml",
        include_str!("../../configs/panda.toml"),
    ),
    (
        "configs/tumbling.toml",
        include_str!("../../configs/tumbling.toml"),
    ),
    (
        "configs/capture.toml",
        include_str!("../../configs/capture.toml"),
    ),
    (
        "configs/uncertain.toml",
        include_str!("../../configs/uncertain.toml"),
    ),
    (
        "configs/client.toml",
        include_str!("../../configs/client.toml"),
    ),
    (
        "configs/client_capture.toml",
        include_str!("../../configs/client_capture.toml"),
    ),
    (
        "configs/tumbling_client.toml",
        include_str!("../../configs/tumbling_client.toml"),
    ),
    (
        "configs/capture_client.toml",
        include_str!("../../configs/capture_client.toml"),
    ),
    (
        "configs/panda_contact.toml",
        include_str!("../../configs/panda_contact.toml"),
    ),
    (
        "configs/mission.toml",
        include_str!("../../configs/mission.toml"),
    ),
    ("assets/rfsr.urdf", include_str!("../../assets/rfsr.urdf")),
    ("assets/panda.urdf", include_str!("../../assets/panda.urdf")),
];

/// The shipped policies (`assets/policies/`), by name.
pub(crate) const POLICIES: &[(&str, &str)] = &[
    ("paper", include_str!("../../assets/policies/paper.json")),
    ("robust", include_str!("../../assets/policies/robust.json")),
    (
        "precision",
        include_str!("../../assets/policies/precision.json"),
    ),
    (
        "shielded",
        include_str!("../../assets/policies/shielded.json"),
    ),
    (
        "precision_wide",
        include_str!("../../assets/policies/precision_wide.json"),
    ),
    (
        "shielded_hold",
        include_str!("../../assets/policies/shielded_hold.json"),
    ),
    ("panda", include_str!("../../assets/policies/panda.json")),
    (
        "tumbling",
        include_str!("../../assets/policies/tumbling.json"),
    ),
    (
        "capture",
        include_str!("../../assets/policies/capture.json"),
    ),
    (
        "uncertain",
        include_str!("../../assets/policies/uncertain.json"),
    ),
    (
        "tumbling_client",
        include_str!("../../assets/policies/tumbling_client.json"),
    ),
    (
        "capture_client",
        include_str!("../../assets/policies/capture_client.json"),
    ),
    (
        "panda_contact",
        include_str!("../../assets/policies/panda_contact.json"),
    ),
];

/// `a/b/../c` -> `a/c`, without touching the file system.
fn lexical(path: &Path) -> PathBuf {
    let mut out = PathBuf::new();
    for c in path.components() {
        match c {
            Component::ParentDir => {
                out.pop();
            }
            Component::CurDir => {}
            other => out.push(other),
        }
    }
    out
}

/// The text of a shipped file, if `path` names one.
pub(crate) fn shipped(path: &Path) -> Option<&'static str> {
    let rel = lexical(path);
    let rel = rel.strip_prefix(SHIPPED).ok()?;
    FILES
        .iter()
        .find(|(p, _)| Path::new(p) == rel)
        .map(|(_, text)| *text)
}

/// The names of the shipped configs (`configs/<name>.toml`).
pub(crate) fn config_names() -> Vec<&'static str> {
    FILES
        .iter()
        .filter_map(|(p, _)| p.strip_prefix("configs/")?.strip_suffix(".toml"))
        .collect()
}
