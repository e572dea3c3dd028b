//! One episode's time series for `learner eval --out`'s figures: the
//! paper's figures 4-9 (the tool against the target, the base, the commanded
//! rates), the tracking error (figure 10) and the paths (figure 11).

use rfsr_common::env::Env;
use std::path::Path;

/// The first commanded-rate column of a [`Figures`] row.
const RATES: usize = 21;

/// Time series of one episode for the paper's figures 4-9, the tracking
/// error (figure 10) and the tool and target paths (figure 11).
#[derive(Default)]
pub(super) struct Figures {
    /// Per step: time [s], then the plotted quantities (18), the position
    /// [m] and orientation [rad] errors (columns 19, 20), then the commanded
    /// rates (one per action, from column [`RATES`]).
    rows: Vec<Vec<f64>>,
    /// Names of the wheel joints (the first commanded rates).
    wheels: Vec<String>,
}

fn euler_deg(q: &nalgebra::UnitQuaternion<f64>) -> [f64; 3] {
    let (r, p, y) = q.euler_angles();
    [r.to_degrees(), p.to_degrees(), y.to_degrees()]
}

impl Figures {
    pub(super) fn record(&mut self, env: &Env, action: &[f32]) {
        let t = f64::from(env.steps()) * env.config().physics.dt;
        let tool = env.tool_pose();
        let (target, target_rot) = env.target();
        let q = &env.state().q;
        let base = rfsr_common::dynamics::base_rotation(q.as_slice());
        let tool_rot = rfsr_common::spatial::quaternion_of(&tool.rot);
        let mut row = vec![0.0; RATES + action.len()];
        row[0] = t;
        row[1..4].copy_from_slice(tool.trans.as_slice());
        row[4..7].copy_from_slice(target.as_slice());
        row[7..10].copy_from_slice(&euler_deg(&tool_rot));
        row[10..13].copy_from_slice(&euler_deg(&target_rot));
        row[13..16].copy_from_slice(&q.as_slice()[..3]);
        row[16..19].copy_from_slice(&euler_deg(&base));
        let e = env.errors();
        row[19] = e.position;
        row[20] = e.orientation;
        for (k, (&a, &scale)) in action.iter().zip(env.action_scales()).enumerate() {
            row[RATES + k] = f64::from(a) * scale;
        }
        if self.wheels.is_empty() {
            self.wheels = env.config().task.wheel_joints.clone();
        }
        self.rows.push(row);
    }

    fn series(&self, name: &str, col: usize) -> (String, Vec<(f64, f64)>) {
        (
            name.to_string(),
            self.rows.iter().map(|r| (r[0], r[col])).collect(),
        )
    }

    /// Writes fig4 ... fig11 PNGs into `dir`.
    pub(super) fn write(&self, dir: &Path) -> anyhow::Result<()> {
        self.write_poses(dir)?;
        self.write_commands(dir)
    }

    /// Figures 4-7: the tool against the target, the base's pose.
    fn write_poses(&self, dir: &Path) -> anyhow::Result<()> {
        use crate::plot::multi_line_plot as plot;
        let xyz = ["x", "y", "z"];
        let rpy = ["roll", "pitch", "yaw"];
        let pair = |a: &str,
                    b: &str,
                    names: [&str; 3],
                    c0: usize,
                    c1: usize|
         -> Vec<(String, Vec<(f64, f64)>)> {
            (0..3)
                .flat_map(|k| {
                    [
                        self.series(&format!("{a} {}", names[k]), c0 + k),
                        self.series(&format!("{b} {}", names[k]), c1 + k),
                    ]
                })
                .collect()
        };
        let three = |a: &str, names: [&str; 3], c0: usize| -> Vec<(String, Vec<(f64, f64)>)> {
            (0..3)
                .map(|k| self.series(&format!("{a} {}", names[k]), c0 + k))
                .collect()
        };
        plot(
            &dir.join("fig4_ee_position.png"),
            "End-effector vs target: position",
            "t [s]",
            "m",
            &pair("ee", "target", xyz, 1, 4),
        )?;
        plot(
            &dir.join("fig5_ee_euler.png"),
            "End-effector vs target: Euler angles",
            "t [s]",
            "deg",
            &pair("ee", "target", rpy, 7, 10),
        )?;
        plot(
            &dir.join("fig6_base_position.png"),
            "Satellite base: position",
            "t [s]",
            "m",
            &three("base", xyz, 13),
        )?;
        plot(
            &dir.join("fig7_base_orientation.png"),
            "Satellite base: orientation",
            "t [s]",
            "deg",
            &three("base", rpy, 16),
        )
    }

    /// Figures 8-11: the commanded rates, the tracking error, the paths.
    fn write_commands(&self, dir: &Path) -> anyhow::Result<()> {
        use crate::plot::multi_line_plot as plot;
        plot(
            &dir.join("fig8_wheel_commands.png"),
            "Reaction wheels: commanded rates",
            "t [s]",
            "rad/s",
            &self
                .wheels
                .iter()
                .enumerate()
                .map(|(k, name)| self.series(name, RATES + k))
                .collect::<Vec<_>>(),
        )?;
        let n = self.wheels.len();
        let arm = self.rows.first().map_or(0, |r| r.len() - RATES - n);
        let joints: Vec<(String, Vec<(f64, f64)>)> = (0..arm)
            .map(|k| self.series(&format!("joint {}", k + 1), RATES + n + k))
            .collect();
        plot(
            &dir.join("fig9_joint_commands.png"),
            "Arm joints: commanded rates",
            "t [s]",
            "rad/s",
            &joints,
        )?;
        plot(
            &dir.join("fig10_tracking_error.png"),
            "Tool to target: tracking error",
            "t [s]",
            "m, rad",
            &[
                self.series("position error [m]", 19),
                self.series("orientation error [rad]", 20),
            ],
        )?;
        // The paths seen from above (x-y) and from the side (y-z).
        let path = |name: &str, a: usize, b: usize| -> (String, Vec<(f64, f64)>) {
            (
                name.to_string(),
                self.rows.iter().map(|r| (r[a], r[b])).collect(),
            )
        };
        plot(
            &dir.join("fig11_paths.png"),
            "Tool and target paths: top (x-y) and side (y-z) views",
            "x, y [m]",
            "y, z [m]",
            &[
                path("tool x-y", 1, 2),
                path("target x-y", 4, 5),
                path("tool y-z", 2, 3),
                path("target y-z", 5, 6),
            ],
        )?;
        Ok(())
    }
}
