//! `learner sweep`: one controller (a policy, the baseline, or both side by
//! side) evaluated on the same starts while config keys step over values:
//! success, steps and the worst base angle against, say, the target's spin
//! rate or the robot's mass error. Writes `sweep.csv` (one row per controller
//! and value), `sweep.md` (the same as a Markdown table) and `sweep.png`
//! (success, steps to goal and worst base angle against the value). With
//! `[grasp]` the rows also count captures, full missions and failed
//! captures by reason; a point whose client the wheels cannot store is a
//! row of its own, refused, rather than an error ending the sweep.

use crate::eval::{evaluate, Controller, Summary};
use crate::plot::{panel_plot, Panel, Series};
use anyhow::Context;
use rfsr_common::config::RunConfig;
use rfsr_common::env::{Env, EnvError};
use std::path::Path;

/// One point of a sweep.
#[derive(Clone, Debug)]
pub struct SweepRow {
    /// Who acted (`policy` or `baseline`).
    pub controller: String,
    /// The value every swept key had, as written.
    pub value: String,
    /// Its evaluation, or why the environment refused the point (a client
    /// beyond the wheels' momentum budget).
    pub summary: Result<Summary, String>,
}

/// Evaluates each `(name, controller)` with every key of `keys` set to each of
/// `values` in turn (on `config`, `episodes` episodes from `seed`: the same
/// starts for every point and controller); writes the table and the figure
/// into `out`. `x_label` names the swept quantity on the figure.
#[allow(clippy::too_many_arguments)]
pub fn sweep(
    config: &RunConfig,
    controllers: &[(String, Controller)],
    keys: &[String],
    values: &[String],
    episodes: usize,
    seed: u64,
    out: &Path,
    x_label: &str,
) -> anyhow::Result<Vec<SweepRow>> {
    anyhow::ensure!(!keys.is_empty(), "unable to sweep since no --key is given");
    anyhow::ensure!(
        !values.is_empty(),
        "unable to sweep since no --values are given"
    );
    std::fs::create_dir_all(out).with_context(|| format!("unable to create {}", out.display()))?;
    // Every point's config first, so a bad value fails before any evaluation.
    let mut points = Vec::with_capacity(values.len());
    for value in values {
        let mut c = config.clone();
        for key in keys {
            c.set(key, value)
                .with_context(|| format!("unable to sweep {key} over {value}"))?;
        }
        // A client the wheels cannot store is refused once per point,
        // whoever the controller.
        let refused = match Env::new(&c, seed, 0) {
            Err(e @ EnvError::Budget { .. }) => Some(e.to_string()),
            _ => None,
        };
        points.push((value.clone(), c, refused));
    }
    let bar = indicatif::ProgressBar::new((points.len() * controllers.len()) as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "sweep {bar:30} {pos}/{len} points, {elapsed} ({msg})",
        )
        .expect("a valid template"),
    );
    let mut rows = Vec::new();
    for (name, controller) in controllers {
        for (value, c, refused) in &points {
            bar.set_message(format!("{name} at {value}"));
            let summary = match refused {
                Some(why) => Err(why.clone()),
                None => Ok(evaluate(c, controller, episodes, seed, None)?),
            };
            rows.push(SweepRow {
                controller: name.clone(),
                value: value.clone(),
                summary,
            });
            bar.inc(1);
        }
    }
    bar.finish_and_clear();
    write(&rows, keys, out, x_label)?;
    Ok(rows)
}

/// The CSV, the Markdown table and the figure.
fn write(rows: &[SweepRow], keys: &[String], out: &Path, x_label: &str) -> anyhow::Result<()> {
    let (csv, md) = tables(rows, &keys.join("+"));
    std::fs::write(out.join("sweep.csv"), csv)
        .with_context(|| format!("unable to write {}", out.join("sweep.csv").display()))?;
    std::fs::write(out.join("sweep.md"), md)
        .with_context(|| format!("unable to write {}", out.join("sweep.md").display()))?;
    plot(rows, out, x_label)
}

/// `sweep.csv` and `sweep.md`: a row per controller and value (the capture
/// columns where any point grasped), a refused point's reason in place of
/// its figures.
fn tables(rows: &[SweepRow], key: &str) -> (String, String) {
    let grasp = rows
        .iter()
        .any(|r| r.summary.as_ref().is_ok_and(|s| s.grasp.is_some()));
    let mut csv = String::from(
        "controller,key,value,episodes,success_rate,mean_steps_to_goal,mean_worst_base_angle,\
         max_base_angle,episodes_base_over_threshold,mean_final_position_error,shielded_step_fraction",
    );
    let mut md = format!(
        "| controller | {key} | success | steps to goal | mean worst base [rad] | max base [rad] | base over bound | shielded steps |"
    );
    if grasp {
        csv.push_str(",captures,missions,failures");
        md.push_str(" captures | full missions | failed captures |");
    }
    csv.push_str(",refused\n");
    let columns = md.matches('|').count() - 1;
    md.push_str(&format!("\n|{}\n", "---|".repeat(columns)));
    for r in rows {
        let s = match &r.summary {
            Ok(s) => s,
            Err(why) => {
                let blanks = if grasp { 11 } else { 8 };
                csv.push_str(&format!(
                    "{},{key},{}{},\"{}\"\n",
                    r.controller,
                    r.value,
                    ",".repeat(blanks),
                    why.replace('"', "'")
                ));
                md.push_str(&format!(
                    "| {} | {} | refused: the wheels cannot store the client's momentum |{}\n",
                    r.controller,
                    r.value,
                    " |".repeat(columns - 3)
                ));
                continue;
            }
        };
        csv.push_str(&format!(
            "{},{key},{},{},{},{},{},{},{},{},{}",
            r.controller,
            r.value,
            s.episodes,
            s.success_rate,
            s.mean_steps_to_goal,
            s.mean_worst_base_angle,
            s.max_base_angle,
            s.episodes_base_over_threshold,
            s.mean_final_position_error,
            s.shielded_step_fraction
        ));
        // Starts that could not be drawn are left out of the point's
        // episodes; the table says how many.
        let value = match s.unreachable_starts {
            0 => r.value.clone(),
            n => format!("{} ({n} starts not drawable)", r.value),
        };
        md.push_str(&format!(
            "| {} | {} | {:.3} | {:.0} | {:.4} | {:.4} | {} | {:.1} % |",
            r.controller,
            value,
            s.success_rate,
            s.mean_steps_to_goal,
            s.mean_worst_base_angle,
            s.max_base_angle,
            s.episodes_base_over_threshold,
            100.0 * s.shielded_step_fraction
        ));
        if grasp {
            let (captures, missions, failures) = grasp_cells(s);
            csv.push_str(&format!(",{captures},{missions},\"{failures}\""));
            md.push_str(&format!(" {captures} | {missions} | {failures} |"));
        }
        csv.push_str(",\n");
        md.push('\n');
    }
    (csv, md)
}

/// A grasping point's captures, full missions and failed captures by reason.
fn grasp_cells(s: &Summary) -> (usize, usize, String) {
    s.grasp.as_ref().map_or_else(
        || (0, 0, String::new()),
        |g| {
            let failures: Vec<String> = g
                .failures
                .iter()
                .filter(|(_, &n)| n > 0)
                .map(|(why, n)| format!("{n} {why}"))
                .collect();
            (g.captures, g.missions, failures.join("; "))
        },
    )
}

/// `sweep.png`: success, steps to goal and the worst base angle over the
/// swept value, a line per controller.
fn plot(rows: &[SweepRow], out: &Path, x_label: &str) -> anyhow::Result<()> {
    let mut names: Vec<&str> = rows.iter().map(|r| r.controller.as_str()).collect();
    names.dedup();
    let lines = |f: fn(&Summary) -> f64| -> Vec<Series> {
        names
            .iter()
            .enumerate()
            .map(|(k, name)| Series {
                name: name.to_string(),
                colour: k,
                points: rows
                    .iter()
                    .filter(|r| r.controller == *name)
                    .filter_map(|r| {
                        let s = r.summary.as_ref().ok()?;
                        Some((r.value.parse().unwrap_or(f64::NAN), f(s)))
                    })
                    .collect(),
            })
            .collect()
    };
    let panel = |title: &str, y: &str, f: fn(&Summary) -> f64| Panel {
        title: title.into(),
        x_label: x_label.into(),
        y_label: y.into(),
        series: lines(f),
    };
    panel_plot(
        &out.join("sweep.png"),
        &[
            panel("Success", "success rate", |s| s.success_rate),
            panel("Steps to goal", "steps", |s| s.mean_steps_to_goal),
            panel("Worst base angle", "rad (mean of episodes' worst)", |s| {
                s.mean_worst_base_angle
            }),
        ],
    )
}
