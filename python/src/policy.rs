//! `rfsr.Policy`: a trained policy (a checkpoint or a shipped one), its
//! deterministic and sampled actions, and its export as ONNX.

use super::*;

/// A trained policy: its actor and observation normalizer.
#[pyclass(module = "rfsr._rfsr", unsendable)]
pub(crate) struct Policy {
    actor: Actor,
    norm: RunningNormalizer,
    log_std: Vec<f32>,
    checkpoint: Checkpoint,
    /// The shipped policy's name (its config has the same name).
    shipped: Option<&'static str>,
}

#[pymethods]
impl Policy {
    /// A checkpoint file (`checkpoint.json`, `best.json`, `learner export`'s
    /// output) or a shipped policy's name (`"paper"`, `"robust"`, `"precision"`,
    /// `"shielded"`).
    #[staticmethod]
    fn load(path: &str) -> PyResult<Policy> {
        let shipped = super::shipped::POLICIES
            .iter()
            .find(|(name, _)| *name == path);
        let checkpoint = match shipped {
            Some((name, text)) => {
                <Checkpoint>::from_json(text, &format!("the shipped policy {name}"))
            }
            None => <Checkpoint>::load(Path::new(path)),
        }
        .map_err(|e| value_error(format!("{e:#}")))?;
        let actor = checkpoint.actor();
        let log_std = actor.log_std_values();
        Ok(Policy {
            actor,
            norm: checkpoint.normalizer(),
            log_std,
            checkpoint,
            shipped: shipped.map(|(name, _)| *name),
        })
    }

    /// Writes the deterministic policy as an ONNX graph to `path` (as
    /// `learner export --format onnx`); `config` (a shipped config's name or
    /// a TOML file) is the one it was trained with, by default a shipped
    /// policy's own.
    #[pyo3(signature = (path, config=None))]
    fn to_onnx(&self, path: &str, config: Option<&str>) -> PyResult<()> {
        let config = match (config, self.shipped) {
            (Some(c), _) => c,
            (None, Some(name)) => name,
            (None, None) => {
                return Err(value_error(
                    "to_onnx needs the config the policy was trained with: \
                     to_onnx(path, config=...) (its run folder's config.toml)",
                ))
            }
        };
        let setup = Setup::load(config)?;
        rfsr_common::onnx::write_policy(&self.checkpoint, &setup.config, config, Path::new(path))
            .map_err(|e| value_error(format!("{e:#}")))
    }

    /// The deterministic actions (the Gaussian's mean, clamped to [-1, 1]) of
    /// observations `(obs_dim,)` or `(n, obs_dim)`, one row at a time exactly
    /// as `learner eval` computes them.
    fn mean<'py>(
        &self,
        py: Python<'py>,
        obs: PyReadonlyArrayDyn<'py, f32>,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let d = self.norm.mean.len();
        let shape = obs.shape().to_vec();
        let rows = match shape.as_slice() {
            [n] if *n == d => 1,
            [r, n] if *n == d => *r,
            _ => {
                return Err(value_error(format!(
                    "observations have shape {shape:?}, expected ({d},) or (n, {d})"
                )))
            }
        };
        let flat = obs
            .as_slice()
            .map_err(|_| value_error("observations must be a contiguous array"))?;
        let width = self.log_std.len();
        let mut out = Vec::with_capacity(rows * width);
        let mut row = vec![0.0f32; d];
        for r in 0..rows {
            row.copy_from_slice(&flat[r * d..(r + 1) * d]);
            out.extend(rfsr_common::policy::mean_action(
                &self.actor,
                &self.norm,
                &mut row,
            ));
        }
        PyArray1::from_vec(py, out).reshape([rows, width])
    }

    /// Length of the observation the policy takes.
    #[getter]
    fn obs_dim(&self) -> usize {
        self.norm.mean.len()
    }

    /// Length of the action the policy gives.
    #[getter]
    fn action_dim(&self) -> usize {
        self.log_std.len()
    }

    /// Log standard deviation of the Gaussian, per action.
    #[getter]
    fn log_std<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f32>> {
        PyArray1::from_slice(py, &self.log_std)
    }
}
