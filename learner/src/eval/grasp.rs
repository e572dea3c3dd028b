//! What `learner eval` counts of the capture (`[grasp]`): the grasps that
//! closed, the failed captures by reason, the full missions (captured, then
//! at rest and pointed), how long the stack took to come to rest, the peak
//! joint torque, the smallest wheel-speed margin and the rate left at the
//! end; and the per-episode CSV's capture columns and the stack's figures.

use rfsr_common::env::{Env, GraspFailure, GraspStatus};
use std::collections::BTreeMap;
use std::path::Path;

/// The capture over an evaluation's episodes.
#[derive(Clone, Debug, serde::Serialize)]
pub struct GraspSummary {
    /// Episodes whose grasp closed (the client joined to the tool).
    pub captures: usize,
    /// Failed captures by reason (`misaligned`, `too_fast`, `spinning` at
    /// the grasp; `wheel_limit`, `effort_limit` after it).
    pub failures: BTreeMap<String, usize>,
    /// Full missions: captured, then the stack at rest and pointed (the
    /// episode's success).
    pub missions: usize,
    /// Mean time from the grasp until the stack came to rest for good, over
    /// the missions [s] (NaN without one).
    pub mean_time_to_rest: f64,
    /// The longest such time [s] (NaN without a mission).
    pub max_time_to_rest: f64,
    /// The largest arm joint torque over its effort limit after any grasp
    /// (1: at the limit).
    pub peak_effort: f64,
    /// The smallest wheel-speed margin after any grasp, `1 - |speed| /
    /// limit`.
    pub smallest_wheel_margin: f64,
    /// The fastest body's rate (the wheels excepted) at the end of the
    /// captured episodes, their mean [deg/s] (NaN without a capture).
    pub mean_residual_rate: f64,
    /// Its largest [deg/s] (NaN without a capture).
    pub max_residual_rate: f64,
    #[serde(skip)]
    rest_time_sum: f64,
    #[serde(skip)]
    residual_sum: f64,
}

impl Default for GraspSummary {
    fn default() -> Self {
        GraspSummary {
            captures: 0,
            failures: GraspFailure::ALL
                .iter()
                .map(|f| (f.name().to_string(), 0))
                .collect(),
            missions: 0,
            mean_time_to_rest: f64::NAN,
            max_time_to_rest: f64::NAN,
            peak_effort: 0.0,
            smallest_wheel_margin: 1.0,
            mean_residual_rate: f64::NAN,
            max_residual_rate: f64::NAN,
            rest_time_sum: 0.0,
            residual_sum: 0.0,
        }
    }
}

/// One episode's capture, step by step: the peak torque and the smallest
/// wheel margin while the client is held.
#[derive(Clone, Copy, Debug)]
pub(super) struct GraspTrack {
    peak_effort: f64,
    wheel_margin: f64,
}

impl Default for GraspTrack {
    fn default() -> Self {
        GraspTrack {
            peak_effort: 0.0,
            wheel_margin: 1.0,
        }
    }
}

impl GraspTrack {
    /// After a step whose grasp is `s`.
    pub(super) fn step(&mut self, s: &GraspStatus) {
        if s.held_since.is_some() {
            self.peak_effort = self.peak_effort.max(s.effort);
            self.wheel_margin = self.wheel_margin.min(s.wheel_margin);
        }
    }
}

/// How an episode with a grasp ended.
pub(super) struct GraspEnd {
    /// Its grasp at the end.
    pub(super) status: GraspStatus,
    /// Whether the episode succeeded.
    pub(super) success: bool,
    /// Its physics steps.
    pub(super) steps: u32,
    /// Physics steps at rest that make a success.
    pub(super) rest_steps: u32,
    /// Physics step length [s].
    pub(super) dt: f64,
}

impl GraspSummary {
    /// An episode ended as `end` says, tracked as `track`.
    pub(super) fn end_episode(&mut self, track: &GraspTrack, end: &GraspEnd) {
        let s = &end.status;
        if let Some(f) = s.failure {
            *self.failures.entry(f.name().to_string()).or_default() += 1;
        }
        let Some(at) = s.held_since else {
            return;
        };
        self.captures += 1;
        self.peak_effort = self.peak_effort.max(track.peak_effort);
        self.smallest_wheel_margin = self.smallest_wheel_margin.min(track.wheel_margin);
        let residual = s.rate.to_degrees();
        self.residual_sum += residual;
        self.mean_residual_rate = self.residual_sum / self.captures as f64;
        // NaN until the first capture (`f64::max` takes the number).
        self.max_residual_rate = self.max_residual_rate.max(residual);
        if end.success {
            self.missions += 1;
            let rested = end.steps.saturating_sub(end.rest_steps).saturating_sub(at);
            let t = f64::from(rested) * end.dt;
            self.rest_time_sum += t;
            self.mean_time_to_rest = self.rest_time_sum / self.missions as f64;
            self.max_time_to_rest = self.max_time_to_rest.max(t);
        }
    }
}

/// The per-episode CSV's columns with `[grasp]` (after the contact ones):
/// whether the client is held (1) or not (0), the fastest body's rate but
/// the wheels' [deg/s], the wheels' smallest speed margin, then each
/// wheel's angular momentum about its axis [N m s].
pub(super) fn columns(env: &Env) -> String {
    let mut h = String::from(",held,stack_rate,wheel_margin");
    for k in 0..env.roles().wheels {
        h.push_str(&format!(",h_wheel{k}"));
    }
    h
}

/// One row's [`columns`] values.
pub(super) fn row(env: &Env, status: &GraspStatus, out: &mut Vec<f64>) {
    out.push(f64::from(u8::from(status.held_since.is_some())));
    out.push(env.stack_rate().to_degrees());
    out.push(status.wheel_margin);
    out.extend(env.wheel_momenta());
}

/// The first episode's stack over time for `fig12_stack.png` (the
/// fastest body's rate, the grasp marked) and `fig13_wheel_momentum.png`.
#[derive(Default)]
pub(super) struct StackSeries {
    /// Per step: time [s], held (0/1), the stack rate [deg/s], then each
    /// wheel's momentum [N m s].
    rows: Vec<Vec<f64>>,
}

impl StackSeries {
    /// After a step of an environment with `[grasp]`.
    pub(super) fn record(&mut self, env: &Env) {
        let Some(status) = env.grasp_status() else {
            return;
        };
        let mut r = vec![
            f64::from(env.steps()) * env.config().physics.dt,
            f64::from(u8::from(status.held_since.is_some())),
            env.stack_rate().to_degrees(),
        ];
        r.extend(env.wheel_momenta());
        self.rows.push(r);
    }

    /// Writes the two figures into `dir` (nothing without a grasp).
    pub(super) fn write(&self, dir: &Path) -> anyhow::Result<()> {
        use crate::plot::multi_line_plot as plot;
        let Some(first) = self.rows.first() else {
            return Ok(());
        };
        let col = |name: &str, c: usize| -> (String, Vec<(f64, f64)>) {
            (
                name.to_string(),
                self.rows.iter().map(|r| (r[0], r[c])).collect(),
            )
        };
        let peak = self.rows.iter().map(|r| r[2]).fold(0.0, f64::max);
        // The grasp as a step from 0 to the peak rate, so that it shows on
        // the rate's own scale.
        let held = (
            "client held (scaled)".to_string(),
            self.rows.iter().map(|r| (r[0], r[1] * peak)).collect(),
        );
        plot(
            &dir.join("fig12_stack.png"),
            "The stack: fastest body's rate (the wheels excepted)",
            "t [s]",
            "deg/s",
            &[col("stack rate", 2), held],
        )?;
        let wheels: Vec<(String, Vec<(f64, f64)>)> = (3..first.len())
            .map(|c| col(&format!("wheel {}", c - 2), c))
            .collect();
        plot(
            &dir.join("fig13_wheel_momentum.png"),
            "Reaction wheels: stored angular momentum",
            "t [s]",
            "N m s",
            &wheels,
        )
    }
}
