//! `sim-worker dynamics`: a forward-dynamics oracle over JSON lines, for checking
//! rfsr against other simulators (Pinocchio, MuJoCo) state by state.

use crate::load_model;
use anyhow::{bail, Context};
use rfsr_common::dynamics::{aba, crba};
use rfsr_common::Data;
use serde::Deserialize;
use std::io::{BufRead, Write};
use std::path::Path;

/// One input line: `q` (nq), `v` (nv), `tau` (nv) in rfsr's (Pinocchio's) conventions.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Query {
    q: Vec<f64>,
    v: Vec<f64>,
    tau: Vec<f64>,
}

/// Largest deviation of the base quaternion's norm from 1 that is accepted.
const QUATERNION_TOLERANCE: f64 = 1e-6;

fn check(name: &str, x: &[f64], expected: usize) -> anyhow::Result<()> {
    if x.len() != expected {
        bail!("\"{name}\" has {} entries, expected {expected}", x.len());
    }
    if let Some(i) = x.iter().position(|v| !v.is_finite()) {
        bail!("\"{name}\"[{i}] is not finite");
    }
    Ok(())
}

/// Reads queries from `input` until EOF, writes one JSON answer per line to
/// `output`. Stops at the first bad line with an error naming its line number.
pub fn run(
    urdf: Option<&Path>,
    mass_matrix: bool,
    input: impl BufRead,
    mut output: impl Write,
) -> anyhow::Result<()> {
    let model = load_model(urdf)?;
    let mut data = Data::new(&model);
    for (n, line) in input.lines().enumerate() {
        let n = n + 1;
        let line = line.with_context(|| format!("unable to read input line {n}"))?;
        if line.trim().is_empty() {
            continue;
        }
        let answer = (|| -> anyhow::Result<String> {
            let query: Query = serde_json::from_str(&line).context("invalid JSON")?;
            check("q", &query.q, model.nq)?;
            check("v", &query.v, model.nv)?;
            check("tau", &query.tau, model.nv)?;
            let norm = query.q[3..7].iter().map(|x| x * x).sum::<f64>().sqrt();
            if (norm - 1.0).abs() > QUATERNION_TOLERANCE {
                bail!("the base quaternion q[3..7] has norm {norm}, expected 1");
            }
            let a = aba(&model, &mut data, &query.q, &query.v, &query.tau)
                .context("the base's articulated inertia is singular")?;
            let mut out = serde_json::json!({ "a": a.as_slice() });
            if mass_matrix {
                let m = crba(&model, &mut data, &query.q);
                let rows: Vec<Vec<f64>> =
                    m.row_iter().map(|r| r.iter().copied().collect()).collect();
                out["M"] = serde_json::json!(rows);
            }
            Ok(out.to_string())
        })()
        .with_context(|| format!("unable to answer input line {n}"))?;
        writeln!(output, "{answer}").context("unable to write to stdout")?;
    }
    Ok(())
}
