//! `rfsr._rfsr`: the Rust half of the Python package `rfsr` (python/rfsr/):
//! one environment ([`Env`]), a batch of them stepped in one call with the GIL
//! released ([`VecEnv`]), and a trained policy ([`Policy`]). The Gymnasium
//! classes in `rfsr/__init__.py` wrap these; everything physical is rfsr's own
//! code (`rfsr-common`: the environment, the policy network, its checkpoint
//! file, the evaluation action and the staging drawing), so a step here is the step `sim-worker replay` and training
//! take, bit for bit.
//!
//! Configs are named (`"paper"`, `"robust"`, ...: the repository's `configs/`,
//! shipped inside the module with the robot and the trained policies) or given
//! as a path to a TOML file. Every error of the Rust side arrives in Python as
//! an exception carrying the Rust message: `ValueError` for bad input (config,
//! shapes, NaN actions), `RuntimeError` for a physics failure.

mod policy;
mod shipped;
use numpy::{
    PyArray1, PyArray2, PyArray3, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArrayMethods,
};
use policy::Policy;
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use rayon::prelude::*;
use rfsr_common::checkpoint::Checkpoint;
use rfsr_common::config::RunConfig;
use rfsr_common::env::{Env as RustEnv, EnvError, VecEnv as RustVecEnv};
use rfsr_common::policy::Actor;
use rfsr_common::rl::RunningNormalizer;
use rfsr_common::staging::{Frame, Staging};
use rfsr_common::Model;
use shipped::{config_names, shipped, SHIPPED};
use std::path::Path;
use std::sync::Arc;

fn value_error(e: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(e.to_string())
}

/// Bad input (the action) is a `ValueError`; anything else a `RuntimeError`.
fn env_error(e: EnvError) -> PyErr {
    let message = rfsr_common::error_chain(&e);
    match e {
        EnvError::NonFiniteAction { .. } | EnvError::ActionLength { .. } => {
            PyValueError::new_err(message)
        }
        _ => PyRuntimeError::new_err(message),
    }
}

/// A config and its robot (URDF text, shared by the environments of a batch).
struct Setup {
    config: RunConfig,
    urdf: Arc<str>,
    model: Model,
}

impl Setup {
    /// `config`: a shipped config's name or a TOML file's path.
    fn load(config: &str) -> PyResult<Setup> {
        let is_name = !config.contains(['/', '\\', '.']);
        let config = if is_name {
            if !config_names().contains(&config) {
                return Err(value_error(format!(
                    "no shipped config '{config}' (shipped: {}); or give a path to a TOML file",
                    config_names().join(", ")
                )));
            }
            let path = Path::new(SHIPPED).join(format!("configs/{config}.toml"));
            RunConfig::from_file_with(&path, &mut |file| {
                shipped(file).map(str::to_owned).ok_or_else(|| {
                    std::io::Error::new(std::io::ErrorKind::NotFound, "not a shipped file")
                })
            })
        } else {
            RunConfig::from_file(config)
        }
        .map_err(|e| value_error(rfsr_common::error_chain(&e)))?;
        let path = &config.physics.urdf;
        let urdf: Arc<str> = match shipped(path) {
            Some(text) => text.into(),
            None => rfsr_common::fsio::read_bounded(path, rfsr_common::fsio::Limit::Urdf)
                .map_err(|e| {
                    value_error(format!("unable to read the robot {}: {e}", path.display()))
                })?
                .into(),
        };
        let model =
            Model::from_urdf_str(&urdf).map_err(|e| value_error(rfsr_common::error_chain(&e)))?;
        Ok(Setup {
            config,
            urdf,
            model,
        })
    }

    fn env(&self, seed: u64) -> PyResult<RustEnv> {
        RustEnv::with_model(&self.config, self.model.clone(), seed, 0).map_err(env_error)
    }
}

/// The actions as a flat slice, checked to be `rows` rows of `width` (the
/// robot's action length; one row: shape `(width,)` or `(1, width)`).
fn action_rows<'a>(
    actions: &'a PyReadonlyArrayDyn<'_, f32>,
    rows: usize,
    width: usize,
) -> PyResult<&'a [f32]> {
    let shape = actions.shape();
    let ok = match shape {
        [n] => rows == 1 && *n == width,
        [r, n] => *r == rows && *n == width,
        _ => false,
    };
    if !ok {
        return Err(value_error(format!(
            "actions have shape {shape:?}, expected {}",
            if rows == 1 {
                format!("({width},)")
            } else {
                format!("({rows}, {width})")
            }
        )));
    }
    actions
        .as_slice()
        .map_err(|_| value_error("actions must be a contiguous array"))
}

/// One environment: the config's task, stepped one action at a time.
#[pyclass(module = "rfsr._rfsr")]
struct Env {
    setup: Setup,
    env: RustEnv,
    seed: u64,
    /// The first reset without a seed draws the construction seed's first
    /// episode (the one `Env::new(config, seed, 0)` starts in).
    first_reset: bool,
    staging: Option<Staging>,
    /// The last step's contact (`[contact]`).
    contact: rfsr_common::env::Contact,
}

/// A step's contact as Python sees it: the deepest penetration [m], the
/// smallest distance of each pair group (`arm_base`, `arm_self`, `client`)
/// [m], and the deepest pair's collider names (`None`: nothing touched).
type ContactRow = (f64, [f64; 3], Option<(String, String)>);

impl Env {
    fn observation<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f32>> {
        let out = PyArray1::<f32>::zeros(py, self.env.obs_dim(), false);
        let mut w = out.readwrite();
        self.env
            .observe(w.as_slice_mut().expect("a new array is contiguous"));
        drop(w);
        out
    }
}

#[pymethods]
impl Env {
    #[new]
    fn new(config: &str, seed: u64) -> PyResult<Env> {
        let setup = Setup::load(config)?;
        let env = setup.env(seed)?;
        Ok(Env {
            setup,
            env,
            seed,
            first_reset: true,
            staging: None,
            contact: rfsr_common::env::Contact::NONE,
        })
    }

    /// Starts an episode: from `seed`'s stream when given, else the next
    /// episode of the current stream. Returns the observation.
    #[pyo3(signature = (seed=None))]
    fn reset<'py>(&mut self, py: Python<'py>, seed: Option<u64>) -> Bound<'py, PyArray1<f32>> {
        let seed = seed.or(self.first_reset.then_some(self.seed));
        if let Some(s) = seed {
            self.seed = s;
            self.env.reseed(s, 0);
        }
        self.first_reset = false;
        self.env.reset();
        self.observation(py)
    }

    /// One step: `(obs, reward, terminated, truncated, e_p, e_ee, e_b, success,
    /// shield)` (shield: how much the safety layer changed the command).
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        action: PyReadonlyArrayDyn<'py, f32>,
    ) -> PyResult<(
        Bound<'py, PyArray1<f32>>,
        f64,
        bool,
        bool,
        f64,
        f64,
        f64,
        bool,
        f64,
    )> {
        let a = action_rows(&action, 1, self.env.action_dim())?;
        let info = self.env.step(a).map_err(env_error)?;
        self.first_reset = false;
        self.contact = info.contact;
        let e = info.errors;
        Ok((
            self.observation(py),
            info.reward,
            info.terminated,
            info.truncated,
            e.position,
            e.orientation,
            e.base,
            info.success,
            info.shield,
        ))
    }

    /// The robot and target drawn as the staging figure draws them, as a
    /// `(height, width, 3)` uint8 array.
    #[pyo3(signature = (width=560, height=480))]
    fn render<'py>(
        &mut self,
        py: Python<'py>,
        width: u32,
        height: u32,
    ) -> PyResult<Bound<'py, PyArray3<u8>>> {
        if self.staging.is_none() {
            let robot = urdf_rs::read_from_string(&self.setup.urdf)
                .map_err(|e| value_error(format!("unable to read the robot: {e}")))?;
            let staging = Staging::from_robot(&self.setup.config, self.setup.model.clone(), &robot)
                .map_err(|e| PyRuntimeError::new_err(format!("{e:#}")))?;
            self.staging = Some(staging);
        }
        let (target, _) = self.env.target();
        let frame = Frame {
            step: self.env.steps(),
            q: self.env.state().q.as_slice().to_vec(),
            target: [target.x, target.y, target.z],
            client: self.env.target_client_centre().map(Into::into),
            client_frame: self.env.client().map(|_| self.env.client_frame()),
            held: self.env.grasped(),
        };
        let staging = self.staging.as_mut().expect("just built");
        let pixels = staging
            .render_rgb(&frame, width, height)
            .map_err(|e| PyRuntimeError::new_err(format!("{e:#}")))?;
        PyArray1::from_vec(py, pixels).reshape([height as usize, width as usize, 3])
    }

    /// The last step's contact (`contact.check`; `None` without it):
    /// `(depth, (d_arm_base, d_arm_self, d_client), pair)`, the deepest
    /// penetration [m] (0: none), the smallest distance of each pair group
    /// [m] (at least `contact.cutoff` where none is closer, `inf` for a group
    /// without pairs) and the deepest pair's collider names.
    fn contact(&self) -> Option<ContactRow> {
        let set = self.env.collision_set()?;
        let c = &self.contact;
        let pair = c
            .pair
            .map(|(a, b, _)| (set.name(a.into()).to_owned(), set.name(b.into()).to_owned()));
        Some((c.depth, c.smallest, pair))
    }

    /// The capture (`[grasp]`; `None` without it): `(held, failure, rate,
    /// wheel_margin)`: whether the client is held, why the capture failed
    /// (`None` while it has not), the fastest body's angular rate but the
    /// wheels' [rad/s, world; 0 before the grasp] and the wheels' smallest
    /// speed margin `1 - |speed| / fastest` (`fastest` the speed limit or
    /// `action.wheel_speed`, whichever is lower).
    fn grasp(&self) -> Option<(bool, Option<&'static str>, f64, f64)> {
        let s = self.env.grasp_status()?;
        Some((
            s.held_since.is_some(),
            s.failure.map(|f| f.name()),
            s.rate,
            s.wheel_margin,
        ))
    }

    /// Length of the observation.
    #[getter]
    fn obs_dim(&self) -> usize {
        self.env.obs_dim()
    }

    /// Length of the action: one rate command per wheel, then per arm joint.
    #[getter]
    fn action_dim(&self) -> usize {
        self.env.action_dim()
    }

    /// Step cap of an episode (`task.max_steps`).
    #[getter]
    fn max_steps(&self) -> u32 {
        self.setup.config.task.max_steps
    }

    /// Duration of one step [s] (`physics.dt`).
    #[getter]
    fn dt(&self) -> f64 {
        self.setup.config.physics.dt
    }

    /// Steps taken in the current episode.
    #[getter]
    fn steps(&self) -> u32 {
        self.env.steps()
    }

    /// The configuration `q` (base position [m, world], base quaternion
    /// (x, y, z, w), joint angles [rad]) and velocity `v` (base linear and
    /// angular velocity, base frame; joint rates [rad/s]).
    fn state<'py>(
        &self,
        py: Python<'py>,
    ) -> (Bound<'py, PyArray1<f64>>, Bound<'py, PyArray1<f64>>) {
        let s = self.env.state();
        (
            PyArray1::from_slice(py, s.q.as_slice()),
            PyArray1::from_slice(py, s.v.as_slice()),
        )
    }

    /// The merged config as TOML.
    fn config_toml(&self) -> PyResult<String> {
        toml_of(&self.setup.config)
    }

    /// The robot's URDF text (what the environment's model was read from).
    #[getter]
    fn urdf(&self) -> &str {
        &self.setup.urdf
    }

    /// The URDF's link names, in the order of [`Env::link_poses`]'s rows.
    fn link_names(&self) -> Vec<String> {
        self.setup
            .model
            .frames
            .iter()
            .map(|f| f.name.clone())
            .collect()
    }

    /// Every URDF link's frame in the world now, one row each: position [m]
    /// and orientation quaternion (x, y, z, w), shape `(links, 7)`.
    fn link_poses<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let model = &self.setup.model;
        let mut data = rfsr_common::Data::new(model);
        rfsr_common::dynamics::forward_kinematics(model, &mut data, self.env.state().q.as_slice());
        let rows: Vec<f64> = (0..model.frames.len())
            .flat_map(|f| pose_row(&rfsr_common::dynamics::frame_placement(model, &data, f)))
            .collect();
        PyArray1::from_vec(py, rows).reshape([model.frames.len(), 7])
    }

    /// The tool frame (`task.tool_frame`) in the world: position [m] and
    /// quaternion (x, y, z, w).
    fn tool_pose<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_vec(py, pose_row(&self.env.tool_pose()).to_vec())
    }

    /// The target pose the tool must reach, as `tool_pose` (true, not as
    /// sensed).
    fn target_pose<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        let (p, r) = self.env.target();
        let q = r.coords;
        PyArray1::from_vec(py, vec![p.x, p.y, p.z, q.x, q.y, q.z, q.w])
    }

    /// The centre of the client body that carries a moving target [m,
    /// world]; None for a target at rest.
    fn client_centre(&self) -> Option<[f64; 3]> {
        self.env.target_client_centre().map(Into::into)
    }

    /// The client body's frame now (`[client]`), as `tool_pose`; None
    /// without a body.
    fn client_frame(&self) -> Option<[f64; 7]> {
        self.env
            .client()
            .map(|_| pose_row(&self.env.client_frame()))
    }

    /// The client body's boxes (its bus, then its panels), each as
    /// `(centre, half sizes)` [m] in the client's frame; None without a body.
    #[allow(clippy::type_complexity)]
    fn client_boxes(&self) -> Option<Vec<([f64; 3], [f64; 3])>> {
        let body = self.env.client()?;
        Some(
            body.boxes()
                .map(|(placement, half)| (placement.trans.into(), half.into()))
                .collect(),
        )
    }
}

/// A pose as (x, y, z, qx, qy, qz, qw).
fn pose_row(pose: &rfsr_common::spatial::Se3) -> [f64; 7] {
    let q = rfsr_common::spatial::quaternion_of(&pose.rot).coords;
    let t = pose.trans;
    [t.x, t.y, t.z, q.x, q.y, q.z, q.w]
}

fn toml_of(config: &RunConfig) -> PyResult<String> {
    config
        .to_toml()
        .map_err(|e| PyRuntimeError::new_err(e.to_string()))
}

/// `num_envs` environments of one config, environment `i` seeded `seed + i`
/// (as Gymnasium's vector environments seed theirs), stepped in one call
/// without the GIL on `threads` threads (each steps a contiguous part). An
/// episode that ends resets at once, in the same step (Gymnasium's same-step
/// autoreset); the observation that ended it comes back beside.
#[pyclass(module = "rfsr._rfsr")]
struct VecEnv {
    shards: Vec<RustVecEnv>,
    num_envs: usize,
    obs_dim: usize,
    action_dim: usize,
    seed: u64,
    first_reset: bool,
    config: RunConfig,
    /// The threads (none: the caller's thread steps the one shard).
    pool: Option<rayon::ThreadPool>,
}

/// What one batch step returns: observations, rewards, terminated,
/// truncated, e_p, e_ee, e_b, success, shield, and the final observations of
/// the episodes that ended (`None` if none did).
type BatchStep<'py> = (
    Bound<'py, PyArray2<f32>>,
    Bound<'py, PyArray1<f64>>,
    Bound<'py, PyArray1<bool>>,
    Bound<'py, PyArray1<bool>>,
    Bound<'py, PyArray1<f64>>,
    Bound<'py, PyArray1<f64>>,
    Bound<'py, PyArray1<f64>>,
    Bound<'py, PyArray1<bool>>,
    Bound<'py, PyArray1<f64>>,
    Option<Bound<'py, PyArray2<f32>>>,
);

impl VecEnv {
    /// The shards' `[k, obs_dim]` buffers `rows` (observations or final
    /// observations) stacked into one `(num_envs, obs_dim)` array.
    fn stacked<'py>(
        &self,
        py: Python<'py>,
        rows: impl Fn(&RustVecEnv) -> &[f32],
    ) -> Bound<'py, PyArray2<f32>> {
        let out = PyArray2::<f32>::zeros(py, [self.num_envs, self.obs_dim], false);
        let mut w = out.readwrite();
        let dst = w.as_slice_mut().expect("a new array is contiguous");
        let mut at = 0;
        for s in &self.shards {
            let src = rows(s);
            dst[at..at + src.len()].copy_from_slice(src);
            at += src.len();
        }
        drop(w);
        out
    }

    fn observations<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f32>> {
        self.stacked(py, |v| &v.obs)
    }
}

/// Each shard's per-environment values `get`, in order, as one array.
fn gather<'py, T: Copy + numpy::Element>(
    py: Python<'py>,
    shards: &[RustVecEnv],
    n: usize,
    get: impl Fn(&RustVecEnv, usize) -> T,
) -> Bound<'py, PyArray1<T>> {
    let mut v = Vec::with_capacity(n);
    for s in shards {
        v.extend((0..s.len()).map(|i| get(s, i)));
    }
    PyArray1::from_vec(py, v)
}

#[pymethods]
impl VecEnv {
    #[new]
    #[pyo3(signature = (config, num_envs, seed, threads=1))]
    fn new(config: &str, num_envs: usize, seed: u64, threads: usize) -> PyResult<VecEnv> {
        if num_envs == 0 {
            return Err(value_error("num_envs must be at least 1"));
        }
        if threads == 0 {
            return Err(value_error("threads must be at least 1"));
        }
        let setup = Setup::load(config)?;
        let threads = threads.min(num_envs);
        let mut shards = Vec::with_capacity(threads);
        for t in 0..threads {
            let range = t * num_envs / threads..(t + 1) * num_envs / threads;
            let envs = range
                .map(|i| setup.env(seed.wrapping_add(i as u64)))
                .collect::<PyResult<Vec<_>>>()?;
            shards.push(RustVecEnv::from_envs(envs));
        }
        let pool = (threads > 1)
            .then(|| rayon::ThreadPoolBuilder::new().num_threads(threads).build())
            .transpose()
            .map_err(|e| {
                PyRuntimeError::new_err(format!("unable to start {threads} threads: {e}"))
            })?;
        Ok(VecEnv {
            pool,
            obs_dim: shards[0].obs_dim(),
            action_dim: shards[0].action_dim(),
            shards,
            num_envs,
            seed,
            first_reset: true,
            config: setup.config,
        })
    }

    /// Starts an episode in every environment (environment `i` from stream
    /// `seed + i` when `seed` is given, else its next episode). Returns the
    /// observations `(num_envs, obs_dim)`.
    #[pyo3(signature = (seed=None))]
    fn reset<'py>(&mut self, py: Python<'py>, seed: Option<u64>) -> Bound<'py, PyArray2<f32>> {
        let seed = seed.or(self.first_reset.then_some(self.seed));
        self.first_reset = false;
        let mut first = 0u64;
        for shard in &mut self.shards {
            shard.reset_all(|i, env| {
                if let Some(s) = seed {
                    env.reseed(s.wrapping_add(first + i as u64), 0);
                }
            });
            first += shard.len() as u64;
        }
        if let Some(s) = seed {
            self.seed = s;
        }
        self.observations(py)
    }

    /// Steps every environment with its row of `actions` `(num_envs, action_dim)`.
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: PyReadonlyArrayDyn<'py, f32>,
    ) -> PyResult<BatchStep<'py>> {
        let a = action_rows(&actions, self.num_envs, self.action_dim)?;
        // Every action is checked before any environment moves.
        if let Some((index, &value)) = a.iter().enumerate().find(|(_, x)| !x.is_finite()) {
            return Err(env_error(EnvError::NonFiniteAction { index, value }));
        }
        self.first_reset = false;
        let shards = &mut self.shards;
        let pool = &self.pool;
        let result: Result<(), EnvError> = py.detach(|| match pool {
            None => shards[0].step(a),
            Some(pool) => {
                let mut rest = a;
                let mut work = Vec::with_capacity(shards.len());
                for shard in shards.iter_mut() {
                    let (mine, others) = rest.split_at(shard.len() * self.action_dim);
                    rest = others;
                    work.push((shard, mine));
                }
                pool.install(|| {
                    work.into_par_iter()
                        .map(|(shard, mine)| shard.step(mine))
                        .collect()
                })
            }
        });
        result.map_err(env_error)?;
        let n = self.num_envs;
        let s = &self.shards;
        let ended = s.iter().any(|v| !v.finished.is_empty());
        let final_obs = ended.then(|| self.stacked(py, |v| &v.final_obs));
        Ok((
            self.observations(py),
            gather(py, s, n, |v, i| v.rewards[i]),
            gather(py, s, n, |v, i| v.terminated[i]),
            gather(py, s, n, |v, i| v.truncated[i]),
            gather(py, s, n, |v, i| v.errors[i].position),
            gather(py, s, n, |v, i| v.errors[i].orientation),
            gather(py, s, n, |v, i| v.errors[i].base),
            gather(py, s, n, |v, i| v.success[i]),
            gather(py, s, n, |v, i| v.shield[i]),
            final_obs,
        ))
    }

    /// The last step's contact of every environment (`contact.check`;
    /// `None` without it): the deepest penetration [m] `(num_envs,)` and the
    /// smallest distance of each pair group [m] `(num_envs, 3)` (see
    /// `Env.contact`).
    #[allow(clippy::type_complexity)]
    fn contact<'py>(
        &self,
        py: Python<'py>,
    ) -> Option<(Bound<'py, PyArray1<f64>>, Bound<'py, PyArray2<f64>>)> {
        self.shards.first()?.envs().first()?.collision_set()?;
        let s = &self.shards;
        let n = self.num_envs;
        let depth = gather(py, s, n, |v, i| v.contact[i].depth);
        let rows: Vec<Vec<f64>> = s
            .iter()
            .flat_map(|v| v.contact.iter().map(|c| c.smallest.to_vec()))
            .collect();
        let smallest = PyArray2::from_vec2(py, &rows).expect("rows of 3");
        Some((depth, smallest))
    }

    /// Number of environments.
    #[getter]
    fn num_envs(&self) -> usize {
        self.num_envs
    }

    /// Length of one observation.
    #[getter]
    fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// Length of one environment's action: its wheels, then its arm joints.
    #[getter]
    fn action_dim(&self) -> usize {
        self.action_dim
    }

    /// Threads that step the batch.
    #[getter]
    fn threads(&self) -> usize {
        self.shards.len()
    }

    /// The merged config as TOML.
    fn config_toml(&self) -> PyResult<String> {
        toml_of(&self.config)
    }
}

/// The names of the shipped configs.
#[pyfunction]
fn configs() -> Vec<&'static str> {
    config_names()
}

/// The names of the shipped policies.
#[pyfunction]
fn policies() -> Vec<&'static str> {
    shipped::POLICIES.iter().map(|(n, _)| *n).collect()
}

#[pymodule]
fn _rfsr(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Env>()?;
    m.add_class::<VecEnv>()?;
    m.add_class::<Policy>()?;
    m.add_function(wrap_pyfunction!(configs, m)?)?;
    m.add_function(wrap_pyfunction!(policies, m)?)?;
    Ok(())
}
