//! A write that fails loses nothing: a checkpoint or a metrics file that
//! cannot be written (ENOSPC, from a file that leads to `/dev/full`) stops
//! the run with one clear error and a non-zero exit, leaves the last
//! checkpoint loadable and no half-written file beside it, and `--resume`
//! then continues to the same networks, bit for bit, as a run that never
//! failed; a metrics line torn by such a failure does not stop a resume.

use crate::support;

use std::path::Path;
use std::process::Command;

const UPDATE: u64 = 256; // 4 envs x 64 steps

fn learner(config: &Path, run: &Path, updates: u64, resume: bool) -> (bool, String) {
    let mut c = Command::new(env!("CARGO_BIN_EXE_learner"));
    c.args([
        "train",
        "--config",
        config.to_str().unwrap(),
        "--single-process",
    ])
    .args(["--steps", &(updates * UPDATE).to_string()])
    .args(["--run-dir", run.to_str().unwrap()])
    .current_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/.."));
    if resume {
        c.arg("--resume");
    }
    let out = c.output().unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn checkpoint(run: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(run.join("checkpoint.json")).unwrap()).unwrap()
}

fn setup(name: &str) -> (support::TempDir, std::path::PathBuf, serde_json::Value) {
    let (dir, config) = support::small_config_file(&format!("full-disk-{name}"), 2, 1);
    let (ok, err) = learner(&config, &dir.join("straight"), 4, false);
    assert!(ok, "{err}");
    let straight = checkpoint(&dir.join("straight"));
    (dir, config, straight)
}

#[cfg(unix)]
#[test]
fn a_checkpoint_that_cannot_be_written_keeps_the_last_one() {
    let (dir, config, straight) = setup("checkpoint");
    let run = dir.join("run");
    let (ok, err) = learner(&config, &run, 2, false);
    assert!(ok, "{err}");
    // The next checkpoint's temporary file leads to a full device.
    let tmp = run.join("checkpoint.json.tmp");
    std::os::unix::fs::symlink("/dev/full", &tmp).unwrap();
    let (ok, err) = learner(&config, &run, 4, true);
    assert!(!ok, "a failed checkpoint is not a success");
    let line = err.lines().last().unwrap();
    assert!(
        line.starts_with("error: training failed: unable to checkpoint update 3")
            && line.contains("still holds update 2")
            && line.contains("No space left on device"),
        "{err}"
    );
    assert!(!tmp.exists() && !tmp.is_symlink(), "no temporary file left");
    assert_eq!(checkpoint(&run)["updates"], 2, "the last checkpoint loads");
    let (ok, err) = learner(&config, &run, 4, true);
    assert!(ok, "{err}");
    let done = checkpoint(&run);
    assert_eq!(done["updates"], 4);
    assert_eq!(done["actor"], straight["actor"]);
    assert_eq!(done["critic"], straight["critic"]);
}

#[cfg(unix)]
#[test]
fn metrics_that_cannot_be_written_stop_the_run_and_a_torn_line_resumes() {
    let (dir, config, straight) = setup("metrics");
    let run = dir.join("run");
    let (ok, err) = learner(&config, &run, 2, false);
    assert!(ok, "{err}");
    // The metrics' CSV, made anew with the history when the run resumes,
    // leads to a full device.
    let tmp = run.join("metrics.csv.tmp");
    std::os::unix::fs::symlink("/dev/full", &tmp).unwrap();
    let metrics = run.join("metrics.jsonl");
    let before = std::fs::read_to_string(&metrics).unwrap();
    let (ok, err) = learner(&config, &run, 4, true);
    assert!(!ok);
    let line = err.lines().last().unwrap();
    assert!(
        line.starts_with("error: training failed:")
            && line.contains("metrics.csv.tmp")
            && line.contains("No space left on device"),
        "{err}"
    );
    assert!(!tmp.exists() && !tmp.is_symlink(), "no temporary file left");
    assert_eq!(checkpoint(&run)["updates"], 2);
    assert_eq!(
        std::fs::read_to_string(&metrics).unwrap(),
        before,
        "the history whole"
    );
    assert_eq!(before.lines().count(), 2);
    // The disk has room again; the JSONL ends in a line torn mid-write.
    std::fs::write(&metrics, format!("{before}{{\"update\":3,\"env_steps\":7")).unwrap();
    let (ok, err) = learner(&config, &run, 4, true);
    assert!(ok, "{err}");
    let done = checkpoint(&run);
    assert_eq!(done["actor"], straight["actor"]);
    let lines: Vec<serde_json::Value> = std::fs::read_to_string(&metrics)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let updates: Vec<u64> = lines
        .iter()
        .map(|r| r["update"].as_u64().unwrap())
        .collect();
    assert_eq!(updates, [1, 2, 3, 4]);
}
