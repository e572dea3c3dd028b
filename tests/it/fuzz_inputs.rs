//! Outside bytes never panic the loaders: the config loader and the URDF
//! loader get arbitrary text and valid files mutated at random (characters
//! deleted, inserted, replaced; lines dropped or repeated) and must answer
//! with a value or an error, never a panic. proptest, 256 cases each in
//! `cargo test`; a longer run: `PROPTEST_CASES=100000 cargo test -p
//! rfsr-tests --test fuzz_inputs --release`.

use proptest::prelude::*;
use rfsr_common::config::RunConfig;
use rfsr_common::Model;

const PAPER: &str = include_str!("../../configs/paper.toml");
const SHIELDED: &str = include_str!("../../configs/shielded_hold.toml");
/// The files `shielded_hold.toml` extends, base last.
const CHAIN: [(&str, &str); 4] = [
    ("shielded_hold.toml", SHIELDED),
    ("shielded.toml", include_str!("../../configs/shielded.toml")),
    ("robust.toml", include_str!("../../configs/robust.toml")),
    ("paper.toml", PAPER),
];

/// Loads `name` through the file loader (`extends` and all) from an
/// in-memory folder holding the shipped chain, with `name` replaced by `text`.
fn load(name: &str, text: &str) -> Result<RunConfig, rfsr_common::config::ConfigError> {
    let folder = std::path::Path::new("/in-memory/configs");
    let mut read = |p: &std::path::Path| -> std::io::Result<String> {
        let file = p.file_name().and_then(|f| f.to_str()).unwrap_or("");
        if p.parent() != Some(folder) {
            return Err(std::io::ErrorKind::NotFound.into());
        }
        if file == name {
            return Ok(text.to_string());
        }
        CHAIN
            .iter()
            .find(|(f, _)| *f == file)
            .map(|(_, t)| t.to_string())
            .ok_or_else(|| std::io::ErrorKind::NotFound.into())
    };
    RunConfig::from_file_with(&folder.join(name), &mut read)
}

/// The in-memory folder is the real one: the shipped chain loads through it
/// as it does from `configs/`, so the mutated cases below reach `extends`
/// and validation.
#[test]
fn the_in_memory_chain_loads_as_the_shipped_files_do() {
    let configs = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs");
    for (name, text) in CHAIN {
        let mut from_memory = load(name, text).expect(name);
        let mut from_disk = RunConfig::from_file(configs.join(name)).expect(name);
        // physics.urdf is resolved against each folder.
        from_memory.physics.urdf = Default::default();
        from_disk.physics.urdf = Default::default();
        assert_eq!(from_memory, from_disk, "{name}");
    }
}
const URDF: &str = include_str!("../../assets/rfsr.urdf");
const PANDA: &str = include_str!("../../assets/panda.urdf");

/// One edit: at a fraction of the text, delete, insert or replace a
/// character, or drop or repeat the line there.
#[derive(Clone, Debug)]
enum Edit {
    Delete(f64),
    Insert(f64, char),
    Replace(f64, char),
    DropLine(f64),
    RepeatLine(f64),
}

fn edit() -> impl Strategy<Value = Edit> {
    // Characters that matter to TOML and XML, and any other.
    let special = prop::sample::select(vec![
        '"', '\'', '=', '[', ']', '{', '}', ',', '.', '-', '+', 'e', '<', '>', '/', '&', ';', '\n',
        ' ', '0', '9', '#', '\\', '\u{0}', 'é',
    ]);
    let ch = prop_oneof![special, any::<char>()];
    let at = 0.0..1.0f64;
    prop_oneof![
        at.clone().prop_map(Edit::Delete),
        (at.clone(), ch.clone()).prop_map(|(a, c)| Edit::Insert(a, c)),
        (at.clone(), ch).prop_map(|(a, c)| Edit::Replace(a, c)),
        at.clone().prop_map(Edit::DropLine),
        at.prop_map(Edit::RepeatLine),
    ]
}

fn apply(text: &str, edits: &[Edit]) -> String {
    let mut chars: Vec<char> = text.chars().collect();
    for e in edits {
        let at = |f: f64, n: usize| ((f * n as f64) as usize).min(n.saturating_sub(1));
        match *e {
            Edit::Delete(f) if !chars.is_empty() => {
                chars.remove(at(f, chars.len()));
            }
            Edit::Insert(f, c) => chars.insert(at(f, chars.len() + 1), c),
            Edit::Replace(f, c) if !chars.is_empty() => {
                let i = at(f, chars.len());
                chars[i] = c;
            }
            Edit::DropLine(f) | Edit::RepeatLine(f) => {
                let s: String = chars.iter().collect();
                let mut lines: Vec<&str> = s.split('\n').collect();
                let i = at(f, lines.len());
                if matches!(e, Edit::DropLine(_)) {
                    lines.remove(i);
                } else {
                    lines.insert(i, lines[i]);
                }
                chars = lines.join("\n").chars().collect();
            }
            _ => {}
        }
    }
    chars.into_iter().collect()
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: std::env::var("PROPTEST_CASES").ok().and_then(|n| n.parse().ok()).unwrap_or(256),
        ..ProptestConfig::default()
    })]

    #[test]
    fn the_config_loader_never_panics_on_mutated_configs(
        edits in prop::collection::vec(edit(), 1..8),
        shielded in any::<bool>(),
    ) {
        // Through the file loader, so shielded_hold.toml's `extends` chain
        // is followed (from an in-memory folder) and the merged config
        // validated: a config that loads is a valid one.
        let (name, original) = if shielded { CHAIN[0] } else { CHAIN[3] };
        let text = apply(original, &edits);
        if let Ok(config) = load(name, &text) {
            prop_assert!(config.validate().is_ok());
        }
    }

    #[test]
    fn the_config_loader_never_panics_on_arbitrary_text(text in ".{0,400}") {
        let _ = RunConfig::from_toml_str(&text);
    }

    #[test]
    fn the_urdf_loader_never_panics_on_mutated_robots(
        edits in prop::collection::vec(edit(), 1..8),
        panda in any::<bool>(),
    ) {
        let text = apply(if panda { PANDA } else { URDF }, &edits);
        let _ = Model::from_urdf_str(&text);
    }

    #[test]
    fn the_urdf_loader_never_panics_on_arbitrary_text(text in "(<[a-z]{0,8}( [a-z]{1,6}=\"[-0-9. a-z]{0,12}\")*/?>|.){0,60}") {
        let _ = Model::from_urdf_str(&text);
    }
}

/// A path naming a device that never ends (here `/dev/zero`, as a link to it
/// would) is refused at the loader's limit with the limit named, for every
/// loader of outside files (the checkpoint loader's own test:
/// `common/src/checkpoint.rs`), instead of reading until memory runs out.
#[test]
fn a_file_that_never_ends_is_refused_at_its_limit() {
    use rfsr_common::fsio::{read_bounded, Limit};
    let zero = std::path::Path::new("/dev/zero");
    for (limit, what) in [
        (Limit::Config, "4 MiB a config"),
        (Limit::Urdf, "64 MiB a robot description"),
        (Limit::Checkpoint, "256 MiB a checkpoint"),
        (Limit::RunFile, "256 MiB a run file"),
    ] {
        let e = read_bounded(zero, limit).unwrap_err().to_string();
        assert!(e.contains(what), "{e}");
    }
    let e = rfsr_common::error_chain(&RunConfig::from_file(zero).unwrap_err());
    assert!(e.contains("/dev/zero") && e.contains("4 MiB"), "{e}");
    let e = rfsr_common::error_chain(&Model::from_urdf_file(zero).unwrap_err());
    assert!(e.contains("/dev/zero") && e.contains("64 MiB"), "{e}");
    // A file at its limit is read whole.
    let dir = rfsr_tests::TempDir::new("bounded");
    let at = dir.join("at-limit.toml");
    std::fs::write(&at, vec![b'#'; Limit::Config.bytes() as usize]).unwrap();
    assert_eq!(
        read_bounded(&at, Limit::Config).unwrap().len() as u64,
        Limit::Config.bytes()
    );
    std::fs::write(&at, vec![b'#'; Limit::Config.bytes() as usize + 1]).unwrap();
    assert!(read_bounded(&at, Limit::Config).is_err());
}
