//! What a config's environment can put in an observation, entry by entry:
//! the learner's check of rollouts that arrive from workers it does not
//! control (a corrupted or hostile worker must not feed the normalizer and
//! the networks values no simulation of this robot makes).
//!
//! Every bound is physical and generous (a false rejection would drop a
//! valid rollout): unit quaternions with `w >= 0` (the env's canonical
//! sign); joint angles within the URDF's limits (and 0.5 rad); rates within 4x the
//! URDF's velocity limits (the motors are velocity servos; the other joints'
//! reactions carry a joint past its limit); the base's
//! angular velocity within the sum of every joint's limit (the base turns
//! only through the joints' reactions, each slower than its joint for a base
//! heavier than the arm); positions
//! within the target's distance from the origin plus twice the robot's reach
//! (the sum of its joint offsets) plus the target's motion over an episode;
//! errors as the positions allow, rotations within pi; the fine errors'
//! `tanh` within 1. Sensing noise widens each bound by 10 of its standard
//! deviations (a Gaussian passes that with probability 1 - 1e-23).

use super::{EnvError, Roles};
use crate::config::{ObservationKind, RunConfig};
use crate::model::Model;

/// How far an observation entry may be from what the env makes.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Entry {
    /// `lo <= x <= hi`.
    Range(f32, f32),
    /// The first of four entries of a unit quaternion `(x, y, z, w)`, `w >= 0`.
    Quaternion,
    /// One of the three entries after a [`Entry::Quaternion`] (checked with it).
    Covered,
}

/// A unit quaternion's four entries.
const QUATERNION: [Entry; 4] = [
    Entry::Quaternion,
    Entry::Covered,
    Entry::Covered,
    Entry::Covered,
];

/// Absolute slack added to every range [the entry's unit], beyond the
/// noise: float32 rounding and integration error.
const SLACK: f64 = 1e-3;
/// How far past a position limit a joint may be observed [rad]: the limit
/// holds the commanded rate, the other joints' reactions carry a joint past
/// it (seen: 0.07 rad on the Panda's wrist under full-scale random commands).
const ANGLE_SLACK: f64 = 0.5;
/// A joint's observed rate within this many times its velocity limit (+ 2
/// rad/s): the motors servo the commanded rate within the limit, but the
/// other joints' reactions on a free-floating robot carry a joint past it
/// (seen: 1.8x on the Panda's wrist under full-scale random commands).
const RATE_FACTOR: f64 = 4.0;
/// How far from 1 a quaternion's norm may be (float32 storage of a unit one).
const UNIT: f32 = 1e-4;
/// Noise standard deviations a bound allows.
const SIGMAS: f64 = 10.0;

/// Per-entry bounds of one config's observation ([`super::obs_names`]'s order).
#[derive(Clone, Debug, PartialEq)]
pub struct ObsBounds {
    entries: Vec<Entry>,
    /// The entries' names, for the rejection's reason.
    names: Vec<String>,
}

impl ObsBounds {
    /// The bounds of `config`'s observation on the robot its
    /// `physics.urdf` names.
    pub fn of(config: &RunConfig) -> Result<ObsBounds, EnvError> {
        let model = Model::from_urdf_file(&config.physics.urdf)?;
        let roles = Roles::resolve(&config.task, &model, &config.physics.urdf)?;
        Ok(ObsBounds::new(config, &model, &roles))
    }

    /// The bounds of `config`'s observation on `model` (the URDF's robot).
    pub fn new(config: &RunConfig, model: &Model, roles: &Roles) -> ObsBounds {
        let n = &config.sensing;
        let (wheels, arm) = roles.joints.split_at(roles.wheels);
        let limit = |j: usize| &model.bodies[j + 1].limits;
        let range = |lo: f64, hi: f64, sigma: f64| {
            let pad = SIGMAS * sigma + SLACK;
            Entry::Range((lo - pad) as f32, (hi + pad) as f32)
        };
        let sym = |b: f64, sigma: f64| range(-b, b, sigma);
        let rate = |j: usize| sym(RATE_FACTOR * limit(j).velocity + 2.0, n.rate_noise);
        let reach: f64 = model.bodies.iter().map(|b| b.placement.trans.norm()).sum();
        let t = &config.target;
        let episode = config.task.max_steps as f64 * config.physics.dt;
        let spin = t.spin_rate.to_radians();
        let target_motion = t.drift_speed * episode + t.spin_radius;
        let position = nalgebra::Vector3::from(config.task.target_position).norm()
            + 2.0 * reach
            + 1.0
            + target_motion;
        let base_rate: f64 = roles.joints.iter().map(|&j| limit(j).velocity).sum();

        let mut entries = QUATERNION.to_vec();
        for &j in arm {
            let l = limit(j);
            entries.push(range(
                l.lower - ANGLE_SLACK,
                l.upper + ANGLE_SLACK,
                n.joint_noise,
            ));
        }
        entries.extend([sym(position, n.position_noise); 3]);
        entries.extend(QUATERNION);
        entries.extend([sym(base_rate, n.rate_noise); 3]);
        let o = &config.observation;
        if o.kind == ObservationKind::Extended {
            entries.extend([sym(position, n.position_noise); 3]);
            entries.extend(QUATERNION);
            if o.target_velocity {
                let v = t.drift_speed + spin * t.spin_radius;
                entries.extend([sym(v, n.velocity_noise); 3]);
                entries.extend([sym(spin, n.rate_noise); 3]);
            }
            if o.joint_rates {
                entries.extend(arm.iter().map(|&j| rate(j)));
            }
            if o.wheel_speeds {
                entries.extend(wheels.iter().map(|&j| rate(j)));
            }
            if o.tool_errors {
                entries.extend([sym(2.0 * position, n.position_noise * 2.0); 3]);
                entries.extend([sym(std::f64::consts::PI, 0.0); 3]);
            }
            if !o.fine_errors.is_empty() {
                entries.extend([sym(1.0, 0.0); 6]);
            }
        }
        let names = super::obs_names(config);
        debug_assert_eq!(entries.len(), names.len());
        ObsBounds { entries, names }
    }

    /// Observation length.
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    /// Whether there are no entries.
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// The entry of `rows` nearest its bound: (how far it went, as a
    /// fraction of the way from the middle of its range to the bound; its
    /// name). Quaternions are not counted (their check is the norm).
    pub fn closest(&self, rows: &[f32]) -> (f32, &str) {
        let d = self.entries.len();
        let mut worst = (0.0f32, "");
        for row in rows.chunks_exact(d) {
            for (k, (e, &x)) in self.entries.iter().zip(row).enumerate() {
                if let Entry::Range(lo, hi) = *e {
                    let (mid, half) = ((hi + lo) / 2.0, (hi - lo) / 2.0);
                    let f = (x - mid).abs() / half;
                    if half.is_finite() && f > worst.0 {
                        worst = (f, self.names[k].as_str());
                    }
                }
            }
        }
        worst
    }

    /// Checks `rows` (row-major, [`ObsBounds::len`] entries each): the name
    /// of the first entry no env of the config could have made.
    pub fn check(&self, rows: &[f32]) -> Result<(), &str> {
        let d = self.entries.len();
        if d == 0 || rows.len() % d != 0 {
            return Err("the observation's length");
        }
        for row in rows.chunks_exact(d) {
            let mut k = 0;
            while k < d {
                match self.entries[k] {
                    Entry::Range(lo, hi) => {
                        if !(lo..=hi).contains(&row[k]) {
                            return Err(&self.names[k]);
                        }
                        k += 1;
                    }
                    Entry::Quaternion => {
                        let q = &row[k..k + 4];
                        let norm2: f32 = q.iter().map(|x| x * x).sum();
                        if !((1.0 - UNIT)..=(1.0 + UNIT)).contains(&norm2.sqrt()) || q[3] < 0.0 {
                            return Err(&self.names[k]);
                        }
                        k += 4;
                    }
                    Entry::Covered => k += 1,
                }
            }
        }
        Ok(())
    }
}
