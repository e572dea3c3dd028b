//! Records the git commit the learner is built from (`RFSR_GIT_COMMIT`, written
//! into each run's `run.json`, as rsl_rl stores its code state); empty outside
//! a git checkout or without git.

fn main() {
    let commit = std::process::Command::new("git")
        .args(["rev-parse", "HEAD"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .unwrap_or_default();
    println!("cargo:rustc-env=RFSR_GIT_COMMIT={commit}");
    // Rebuilt when HEAD moves (a commit or a checkout).
    for path in ["../.git/HEAD", "../.git/refs/heads", "../.git/packed-refs"] {
        if std::path::Path::new(path).exists() {
            println!("cargo:rerun-if-changed={path}");
        }
    }
}
