//! `sim-worker` as scripts use it: the dynamics oracle answers JSON lines with
//! ABA's accelerations (and CRBA's mass matrix), bad input is one clear error line
//! and a non-zero exit (never a panic), and `bench` ends with its JSON line.

use rfsr_tests::TempDir;
use std::io::Write;
use std::process::{Command, Stdio};

fn sim_worker(args: &[&str], stdin: &str) -> (i32, String, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_sim-worker"))
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("sim-worker starts");
    child
        .stdin
        .take()
        .unwrap()
        .write_all(stdin.as_bytes())
        .unwrap();
    let out = child.wait_with_output().unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8(out.stdout).unwrap(),
        String::from_utf8(out.stderr).unwrap(),
    )
}

fn query(q3: f64) -> String {
    let mut q = vec![0.0; 16];
    q[2] = 0.35;
    q[6] = 1.0;
    q[8] = q3;
    let v: Vec<f64> = (0..15).map(|k| 0.1 * k as f64).collect();
    let tau: Vec<f64> = (0..15).map(|k| 0.5 - 0.05 * k as f64).collect();
    serde_json::json!({ "q": q, "v": v, "tau": tau }).to_string()
}

#[test]
fn dynamics_answers_every_line_with_aba() {
    let input = format!("{}\n{}\n", query(0.3), query(-1.0));
    let (code, out, err) = sim_worker(&["dynamics", "--mass-matrix"], &input);
    assert_eq!(code, 0, "{err}");
    let lines: Vec<serde_json::Value> = out
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 2);
    // Check against the library: M a + h = tau is verified by the tests of common;
    // here: the answer is ABA of this state, and M is symmetric 15 x 15.
    let model =
        rfsr_common::Model::from_urdf_file(rfsr_common::model::default_urdf_path()).unwrap();
    let mut data = rfsr_common::Data::new(&model);
    for (line, q3) in lines.iter().zip([0.3, -1.0]) {
        let input: serde_json::Value = serde_json::from_str(&query(q3)).unwrap();
        let get = |k: &str| -> Vec<f64> { serde_json::from_value(input[k].clone()).unwrap() };
        let a = rfsr_common::dynamics::aba(&model, &mut data, &get("q"), &get("v"), &get("tau"))
            .unwrap();
        let answer: Vec<f64> = serde_json::from_value(line["a"].clone()).unwrap();
        assert_eq!(answer.len(), 15);
        for (x, y) in answer.iter().zip(a.iter()) {
            assert!((x - y).abs() <= 1e-12 * (1.0 + y.abs()));
        }
        let m: Vec<Vec<f64>> = serde_json::from_value(line["M"].clone()).unwrap();
        assert_eq!((m.len(), m[0].len()), (15, 15));
        assert!((m[3][10] - m[10][3]).abs() < 1e-12);
    }
}

#[test]
fn bad_lines_are_one_clear_error_and_a_non_zero_exit() {
    let cases = [
        ("{not json", "invalid JSON"),
        (
            r#"{"q":[1,2],"v":[],"tau":[]}"#,
            "\"q\" has 2 entries, expected 16",
        ),
        (&query(0.0).replace("0.35", "NaN"), "invalid JSON"),
        (
            &query(0.0).replace(
                "\"q\":[0.0,0.0,0.35,0.0,0.0,0.0,1.0",
                "\"q\":[0.0,0.0,0.35,0.0,0.0,0.0,2.0",
            ),
            "unit quaternion",
        ),
        (r#"{"q":[],"v":[],"tau":[],"extra":1}"#, "unknown field"),
    ];
    for (bad, expected) in cases {
        let input = format!("{}\n{bad}\n{}\n", query(0.1), query(0.2));
        let (code, out, err) = sim_worker(&["dynamics"], &input);
        assert_ne!(code, 0, "{bad}");
        assert_eq!(out.lines().count(), 1, "the good first line was answered");
        assert_eq!(err.trim().lines().count(), 1, "one error line: {err}");
        assert!(err.contains("line 2"), "names the line: {err}");
        assert!(
            err.contains(expected) || expected == "unit quaternion" && err.contains("norm"),
            "{err}"
        );
        assert!(!err.contains("panicked"), "{err}");
    }
}

#[test]
fn missing_urdf_is_a_clear_error() {
    let (code, _, err) = sim_worker(&["dynamics", "--urdf", "/nonexistent.urdf"], "");
    assert_ne!(code, 0);
    assert!(
        err.contains("/nonexistent.urdf") && err.trim().lines().count() == 1,
        "{err}"
    );
}

#[test]
fn bench_prints_its_figures_as_the_last_json_line() {
    let (code, out, err) = sim_worker(&["bench", "--seconds", "0.2"], "");
    assert_eq!(code, 0, "{err}");
    let last: serde_json::Value = serde_json::from_str(out.lines().last().unwrap()).unwrap();
    for key in [
        "aba_ns",
        "crba_ns",
        "rnea_ns",
        "step_ns",
        "physics_steps_per_s",
    ] {
        assert!(
            last[key].as_f64().is_some_and(|x| x > 0.0),
            "{key} in {last}"
        );
    }
}

fn paper_config() -> String {
    format!("{}/../configs/paper.toml", env!("CARGO_MANIFEST_DIR"))
}

/// `actions.jsonl` in a fresh temporary folder (removed with it).
fn write_actions(name: &str, lines: &[String]) -> (TempDir, std::path::PathBuf) {
    let dir = TempDir::new(&format!("replay-{name}"));
    let path = dir.join("actions.jsonl");
    std::fs::write(&path, lines.join("\n")).unwrap();
    (dir, path)
}

/// `sim-worker replay` of the paper config over the actions file `path`.
fn replay(path: &std::path::Path) -> (i32, String, String) {
    sim_worker(
        &[
            "replay",
            "--config",
            &paper_config(),
            "--actions",
            path.to_str().unwrap(),
        ],
        "",
    )
}

#[test]
fn replay_prints_one_json_line_per_step() {
    let lines: Vec<String> = (0..25)
        .map(|k| serde_json::json!({ "action": [0.0, 0.0, 0.1, 0.5, -0.2, 0.1, 0.0, 0.3, (k as f64) / 25.0] }).to_string())
        .collect();
    let (_dir, path) = write_actions("ok", &lines);
    let (code, out, err) = replay(&path);
    assert_eq!(code, 0, "{err}");
    let steps: Vec<serde_json::Value> = out
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(steps.len(), 25);
    let last = &steps[24];
    assert_eq!(last["obs"].as_array().unwrap().len(), 20);
    assert_eq!(last["tau"].as_array().unwrap().len(), 9);
    assert_eq!(last["q"].as_array().unwrap().len(), 16);
    assert_eq!(last["v"].as_array().unwrap().len(), 15);
    assert_eq!(last["terminated"], false);
    assert_eq!(last["truncated"], false);
    // The shoulder pan joint (q[10]) moved at 0.5 x the config's joint speed for
    // 25 steps of 1/240 s.
    let speed = rfsr_common::config::RunConfig::from_file(paper_config())
        .unwrap()
        .action
        .joint_speed;
    let pan = last["q"][10].as_f64().unwrap();
    assert!((pan - 0.5 * speed * 25.0 / 240.0).abs() < 1e-9, "pan {pan}");
    for key in ["reward", "e_p", "e_ee", "e_b"] {
        assert!(last[key].as_f64().is_some(), "{key}");
    }
    // Replays are deterministic.
    let (_, again, _) = replay(&path);
    assert_eq!(out, again);
}

#[test]
fn replay_rejects_bad_actions_with_the_line() {
    let good = serde_json::json!({ "action": vec![0.0; 9] }).to_string();
    for (bad, expected) in [
        (r#"{"action":[1,2,3]}"#.to_string(), "has 3 entries"),
        (
            "{\"action\":[0,0,0,0,0,0,0,0,1e999]}".to_string(),
            "invalid JSON",
        ),
        ("nonsense".to_string(), "invalid JSON"),
    ] {
        let (_dir, path) = write_actions("bad", &[good.clone(), bad.clone()]);
        let (code, out, err) = replay(&path);
        assert_ne!(code, 0, "{bad}");
        assert_eq!(out.lines().count(), 1);
        assert!(
            err.contains("line 2") && err.contains(expected) && err.trim().lines().count() == 1,
            "{err}"
        );
    }
    let (code, _, err) = sim_worker(
        &[
            "replay",
            "--config",
            "/missing.toml",
            "--actions",
            "/missing.jsonl",
        ],
        "",
    );
    assert_ne!(code, 0);
    assert!(err.contains("/missing.toml"), "{err}");
}

/// A config given as a bare file name, from its own folder, works (it once
/// failed with "cannot make an empty path absolute"), and gives the same
/// replay as the full path.
#[test]
fn replay_takes_a_config_by_bare_file_name() {
    let (_dir, path) = write_actions(
        "bare",
        &[serde_json::json!({ "action": vec![0.1; 9] }).to_string()],
    );
    let configs = format!("{}/../configs", env!("CARGO_MANIFEST_DIR"));
    let out = Command::new(env!("CARGO_BIN_EXE_sim-worker"))
        .current_dir(&configs)
        .args(["replay", "--config", "paper.toml", "--actions"])
        .arg(&path)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    let (code, full, _) = replay(&path);
    assert_eq!(code, 0);
    assert_eq!(String::from_utf8_lossy(&out.stdout), full);
}

/// Each cause of an error chain is printed once: a robot with a non-finite
/// inertial, named by a config, reports the file and the link once each.
#[test]
fn error_causes_are_printed_once() {
    let dir = TempDir::new("chain");
    let urdf = std::fs::read_to_string(format!(
        "{}/../assets/rfsr.urdf",
        env!("CARGO_MANIFEST_DIR")
    ))
    .unwrap();
    let at = urdf.find("<mass value=\"").expect("a mass") + "<mass value=\"".len();
    let end = at + urdf[at..].find('"').unwrap();
    let bad = format!("{}nan{}", &urdf[..at], &urdf[end..]);
    std::fs::write(dir.join("bad.urdf"), bad).unwrap();
    std::fs::write(dir.join("bad.toml"), "[physics]\nurdf = \"bad.urdf\"\n").unwrap();
    let (_dir, path) = write_actions(
        "chain",
        &[serde_json::json!({ "action": vec![0.0; 9] }).to_string()],
    );
    let config = dir.join("bad.toml");
    let (code, _, err) = sim_worker(
        &[
            "replay",
            "--config",
            config.to_str().unwrap(),
            "--actions",
            path.to_str().unwrap(),
        ],
        "",
    );
    assert_ne!(code, 0);
    assert_eq!(err.matches("non-finite").count(), 1, "{err}");
    assert_eq!(err.matches("bad.urdf").count(), 1, "{err}");
    // A missing config: its path and the OS reason, once each.
    let (_, _, err) = sim_worker(
        &[
            "replay",
            "--config",
            "/no/such.toml",
            "--actions",
            path.to_str().unwrap(),
        ],
        "",
    );
    assert_eq!(err.matches("/no/such.toml").count(), 1, "{err}");
    assert_eq!(err.matches("No such file").count(), 1, "{err}");
}
