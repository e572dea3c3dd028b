//! The config's own tests: the reference file, defaults, range checks,
//! `extends` and `--set`.

use super::load::folder_of;
use super::*;
use std::path::{Path, PathBuf};

/// `docs/CONFIG.md` is what the declarations say (regenerate with
/// `RFSR_BLESS=1`).
#[test]
fn config_reference_is_current() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/CONFIG.md");
    let now = RunConfig::reference();
    if std::env::var_os("RFSR_BLESS").is_some() {
        std::fs::write(&path, &now).unwrap();
    }
    let file = std::fs::read_to_string(&path).unwrap_or_default();
    assert!(
        file == now,
        "docs/CONFIG.md is stale: run `RFSR_BLESS=1 cargo test -p rfsr-common config_reference`"
    );
}

/// Every declared key appears in configs/paper.toml under its section, with
/// a comment in the lines above it (the file documents each key).
#[test]
fn paper_toml_documents_every_key() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/paper.toml");
    let text = std::fs::read_to_string(path).unwrap();
    let mut section = String::new();
    let mut commented = false;
    let mut found = Vec::new();
    for line in text.lines().map(str::trim) {
        if let Some(s) = line.strip_prefix('[') {
            section = s.trim_end_matches(']').to_string();
            commented = false;
        } else if line.starts_with('#') {
            commented = true;
        } else if let Some((key, _)) = line.split_once('=') {
            found.push((format!("{section}.{}", key.trim()), commented));
        } else if line.is_empty() {
            commented = false;
        }
    }
    for p in RunConfig::params() {
        let hit = found.iter().find(|(k, _)| k == p.key);
        assert!(hit.is_some(), "configs/paper.toml lacks `{}`", p.key);
        assert!(
            hit.unwrap().1,
            "configs/paper.toml: `{}` has no comment above it",
            p.key
        );
    }
    let declared: Vec<_> = RunConfig::params().iter().map(|p| p.key).collect();
    for (k, _) in &found {
        assert!(
            declared.contains(&k.as_str()),
            "configs/paper.toml sets undeclared `{k}`"
        );
    }
}

/// Every config the repository ships (configs/ and configs/ablation/)
/// reads and validates, `extends` chains included.
#[test]
fn every_shipped_config_loads() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs");
    let mut n = 0;
    for dir in [root.clone(), root.join("ablation")] {
        for entry in std::fs::read_dir(&dir).unwrap().flatten() {
            let path = entry.path();
            if path.extension().is_some_and(|e| e == "toml") {
                let c = RunConfig::from_file(&path);
                assert!(
                    c.is_ok(),
                    "{}: {}",
                    path.display(),
                    crate::error_chain(&c.unwrap_err())
                );
                n += 1;
            }
        }
    }
    assert!(n >= 10, "{n} configs");
}

/// The key an out-of-range error names.
fn range_key(e: &ConfigError) -> Option<&'static str> {
    match e {
        ConfigError::OutOfRange { key, .. } => Some(key),
        _ => None,
    }
}

/// `Default` and the validation come from the same declarations: the
/// defaults are valid, and each check fires on its key.
#[test]
fn defaults_are_valid_and_checks_name_their_key() {
    RunConfig::paper().validate().unwrap();
    let mut c = RunConfig::paper();
    c.ppo.envs = 0;
    let e = c.validate().unwrap_err();
    assert_eq!(range_key(&e), Some("ppo.envs"), "{e}");
    let mut c = RunConfig::paper();
    c.physics.dt = f64::NAN;
    let e = c.validate().unwrap_err();
    assert_eq!(range_key(&e), Some("physics.dt"), "{e}");
    // A file's `[baseline]` is read; an IK start of the wrong length is refused.
    let c = RunConfig::from_toml_str("[baseline]\nik_start = [0, -1.2, -2.4, -2.4, -1.57, 0]\n");
    assert_eq!(c.unwrap().baseline.ik_start[4], -1.57);
    let e = RunConfig::from_toml_str("[baseline]\nik_start = [0.0, -1.2]\n").unwrap_err();
    assert_eq!(range_key(&e), Some("baseline.ik_start"), "{e}");
}

/// An old config's `ppo.envs_per_worker` is an error that names `ppo.envs`.
#[test]
fn envs_per_worker_names_its_replacement() {
    let e = RunConfig::from_toml_str("[ppo]\nenvs_per_worker = 4\n").unwrap_err();
    assert!(matches!(e, ConfigError::Replaced { line: 2, .. }), "{e}");
    assert!(e.to_string().contains("`ppo.envs`"), "{e}");
}

/// A config given as a bare file name (no folder) reads, its URDF resolved
/// against the current folder (the bug: "cannot make an empty path absolute").
#[test]
fn folder_of_a_bare_file_name_is_the_current_folder() {
    assert_eq!(folder_of(Path::new("paper.toml")), PathBuf::from("."));
    assert_eq!(
        folder_of(Path::new("configs/paper.toml")),
        PathBuf::from("configs")
    );
}
