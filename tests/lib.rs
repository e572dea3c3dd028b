//! Shared helpers of rfsr's integration tests (these, the learner's and the
//! worker's): the robot model, the shipped configs, seeded random states,
//! small numeric utilities and a temporary folder that removes itself. The tests themselves are the
//! other files of this folder, each a law the code must obey with its tolerance.

use nalgebra::{DVector, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rfsr_common::model::default_urdf_path;
use rfsr_common::{Model, State};

/// The repository's robot (`assets/rfsr.urdf`).
pub fn robot() -> Model {
    Model::from_urdf_file(default_urdf_path()).expect("assets/rfsr.urdf loads")
}

/// The second shipped robot (`assets/panda.urdf`): four pyramid wheels, a
/// 7-joint Panda arm.
pub fn panda() -> Model {
    Model::from_urdf_file(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/panda.urdf"),
    )
    .expect("assets/panda.urdf loads")
}

/// Both shipped robots, the rfsr robot first.
pub fn robots() -> Vec<Model> {
    vec![robot(), panda()]
}

/// The shipped `configs/<name>.toml`.
pub fn shipped_config(name: &str) -> rfsr_common::config::RunConfig {
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../configs/{name}.toml"));
    rfsr_common::config::RunConfig::from_file(&path)
        .unwrap_or_else(|e| panic!("configs/{name}.toml loads: {e}"))
}

/// `configs/panda.toml`: the Panda robot on the wide-start, shielded task.
pub fn panda_config() -> rfsr_common::config::RunConfig {
    shipped_config("panda")
}

/// The wide randomized starts of `configs/robust.toml`: arm
/// +-0.5 rad, base up to 0.1 rad and 0.02 rad/s, target +-0.15 m and up to
/// 0.5 rad, IK-checked targets.
pub fn wide_config() -> rfsr_common::config::RunConfig {
    shipped_config("robust")
}

/// A deterministic generator for test inputs.
pub fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

/// Speeds of a random state: base linear [m/s], base angular [rad/s], wheels
/// [rad/s], arm joints [rad/s].
#[derive(Clone, Copy, Debug)]
pub struct Speeds {
    /// Base linear speed per axis [m/s].
    pub base_lin: f64,
    /// Base angular speed per axis [rad/s].
    pub base_ang: f64,
    /// Wheel rate [rad/s].
    pub wheel: f64,
    /// Arm joint rate [rad/s].
    pub joint: f64,
}

/// Moderate speeds.
pub const MODERATE: Speeds = Speeds {
    base_lin: 0.5,
    base_ang: 0.5,
    wheel: 50.0,
    joint: 1.0,
};
/// Fast spins: base at several rad/s, wheels near their 600 rad/s limit.
pub const FAST: Speeds = Speeds {
    base_lin: 2.0,
    base_ang: 5.0,
    wheel: 600.0,
    joint: 3.0,
};

/// A random state: any base pose, joint angles in [-pi, pi], uniform speeds.
pub fn random_state(model: &Model, rng: &mut impl Rng, s: Speeds) -> State {
    let mut q = DVector::zeros(model.nq);
    let mut v = DVector::zeros(model.nv);
    for k in 0..3 {
        q[k] = rng.random_range(-1.0..1.0);
        v[k] = rng.random_range(-s.base_lin..s.base_lin);
        v[3 + k] = rng.random_range(-s.base_ang..s.base_ang);
    }
    let axis = Vector3::new(
        rng.random_range(-1.0..1.0),
        rng.random_range(-1.0..1.0),
        rng.random_range(-1.0..1.0),
    );
    let quat = UnitQuaternion::from_scaled_axis(axis * 2.0);
    let c = quat.into_inner().coords;
    q.rows_mut(3, 4).copy_from_slice(&[c.x, c.y, c.z, c.w]);
    for b in &model.bodies[1..] {
        q[b.idx_q] = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
        let limit = if b.name.starts_with("rw_") {
            s.wheel
        } else {
            s.joint
        };
        v[b.idx_v] = rng.random_range(-limit..limit);
    }
    State { q, v }
}

/// A random vector with entries uniform in `[-scale, scale]`.
pub fn random_vector(n: usize, rng: &mut impl Rng, scale: f64) -> DVector<f64> {
    DVector::from_fn(n, |_, _| rng.random_range(-scale..scale))
}

/// Largest absolute entry.
pub fn max_abs(v: &DVector<f64>) -> f64 {
    v.iter().fold(0.0, |m, x| m.max(x.abs()))
}

/// Steps `env` `steps` times with `action` (resetting after each episode's
/// end, as a batch does) and returns each step's observation.
pub fn observe_run(env: &mut rfsr_common::env::Env, action: &[f32], steps: usize) -> Vec<Vec<f32>> {
    let mut obs = vec![0.0f32; env.obs_dim()];
    (0..steps)
        .map(|_| {
            let info = env.step(action).unwrap();
            if info.terminated || info.truncated {
                env.reset();
            }
            env.observe(&mut obs);
            obs.clone()
        })
        .collect()
}

/// A fresh temporary folder `rfsr-<name>-<pid>`, removed when dropped (a
/// failing test leaves nothing behind; `RFSR_KEEP_TEST_DIRS=1` keeps it to
/// look at).
#[derive(Debug)]
pub struct TempDir(std::path::PathBuf);

impl TempDir {
    /// Makes the folder anew (a leftover of an earlier run is removed).
    pub fn new(name: &str) -> TempDir {
        let dir = std::env::temp_dir().join(format!("rfsr-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        TempDir(dir)
    }
}

impl std::ops::Deref for TempDir {
    type Target = std::path::Path;

    fn deref(&self) -> &std::path::Path {
        &self.0
    }
}

impl AsRef<std::path::Path> for TempDir {
    fn as_ref(&self) -> &std::path::Path {
        &self.0
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        if std::env::var_os("RFSR_KEEP_TEST_DIRS").is_none() {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}
