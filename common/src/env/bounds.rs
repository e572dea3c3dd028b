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

use super::observation::{Bound, ObsGroup, ObsLayout};
use super::{EnvError, Roles};
use crate::config::RunConfig;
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

    /// The bounds of `config`'s observation on `model` (the URDF's robot):
    /// each observed group of its [`ObsLayout`] by its [`Bound`], widened
    /// by the group's own sensing noise.
    pub fn new(config: &RunConfig, model: &Model, roles: &Roles) -> ObsBounds {
        let layout = ObsLayout::new(config);
        let limits = Limits::new(config, model, roles);
        let mut entries = Vec::with_capacity(layout.dim());
        for g in layout.observed() {
            let before = entries.len();
            limits.group(g, &mut entries);
            debug_assert_eq!(entries.len() - before, g.len(), "bounds of {}", g.name);
        }
        ObsBounds {
            entries,
            names: layout.names(),
        }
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

/// The physical limits the bounds are made of, from the config and the
/// URDF's robot.
struct Limits<'a> {
    model: &'a Model,
    roles: &'a Roles,
    /// Any position the env reports [m]: the target's distance from the
    /// origin, twice the robot's reach, 1 m, and the target's motion over
    /// an episode.
    position: f64,
    /// The base's rate: every joint's velocity limit summed [rad/s].
    base_rate: f64,
    /// The target's speed: drift plus spin times its lever, or with a
    /// grasp the held fixture's (drift plus the base rate times twice the
    /// reach) [m/s].
    target_speed: f64,
    /// The target's spin [rad/s] (with a grasp: the base rate).
    target_spin: f64,
    /// The position noise [m] (the tool errors subtract two noisy positions).
    position_noise: f64,
    /// The distances' ceiling (`contact.cutoff`) [m].
    cutoff: f64,
}

impl<'a> Limits<'a> {
    fn new(config: &RunConfig, model: &'a Model, roles: &'a Roles) -> Limits<'a> {
        let reach: f64 = model.bodies.iter().map(|b| b.placement.trans.norm()).sum();
        let t = &config.target;
        let episode = config.task.max_steps as f64 * config.physics.dt;
        let spin = t.spin_rate.to_radians();
        // The fixture's distance from the spin axis: the client body's
        // lever where it has one.
        let lever = super::ClientBody::new(&config.client).map_or(t.spin_radius, |b| b.lever);
        let target_motion = t.drift_speed * episode + lever;
        let position = nalgebra::Vector3::from(config.task.target_position).norm()
            + 2.0 * reach
            + 1.0
            + target_motion;
        let base_rate: f64 = roles
            .joints
            .iter()
            .map(|&j| model.bodies[j + 1].limits.velocity)
            .sum();
        // Held (`[grasp]`), the fixture moves with the tool: the stack's
        // centre at most as fast as the client drifted (momentum), the tool
        // about it, within twice the reach, at any rate a body can turn at.
        let (held_speed, held_spin) = if config.grasp.enabled {
            (t.drift_speed + base_rate * 2.0 * reach, base_rate)
        } else {
            (0.0, 0.0)
        };
        Limits {
            model,
            roles,
            position,
            base_rate,
            target_speed: (t.drift_speed + spin * lever).max(held_speed),
            target_spin: spin.max(held_spin),
            position_noise: config.sensing.position_noise,
            cutoff: config.contact.cutoff,
        }
    }

    /// Appends group `g`'s entries.
    fn group(&self, g: &ObsGroup, out: &mut Vec<Entry>) {
        let sigma = g.noise.sigma;
        let limit = |j: usize| &self.model.bodies[j + 1].limits;
        let rate = |j: usize| sym(RATE_FACTOR * limit(j).velocity + 2.0, sigma);
        let (wheels, arm) = self.roles.joints.split_at(self.roles.wheels);
        match g.bound {
            Bound::Quaternion => out.extend(QUATERNION),
            Bound::Position => out.extend([sym(self.position, sigma); 3]),
            Bound::ArmAngles => out.extend(arm.iter().map(|&j| {
                let l = limit(j);
                range(l.lower - ANGLE_SLACK, l.upper + ANGLE_SLACK, sigma)
            })),
            Bound::BaseRate => out.extend([sym(self.base_rate, sigma); 3]),
            Bound::TargetSpeed => out.extend([sym(self.target_speed, sigma); 3]),
            Bound::TargetSpin => out.extend([sym(self.target_spin, sigma); 3]),
            Bound::ArmRates => out.extend(arm.iter().map(|&j| rate(j))),
            Bound::WheelSpeeds => out.extend(wheels.iter().map(|&j| rate(j))),
            Bound::ToolErrors => {
                out.extend([sym(2.0 * self.position, 2.0 * self.position_noise); 3]);
                out.extend([sym(std::f64::consts::PI, 0.0); 3]);
            }
            Bound::Unit => out.extend(std::iter::repeat_n(sym(1.0, 0.0), g.len())),
            Bound::Distance => {
                out.extend(std::iter::repeat_n(range(-1.0, self.cutoff, 0.0), g.len()))
            }
        }
    }
}

/// `lo <= x <= hi`, widened by [`SIGMAS`] deviations and [`SLACK`].
fn range(lo: f64, hi: f64, sigma: f64) -> Entry {
    let pad = SIGMAS * sigma + SLACK;
    Entry::Range((lo - pad) as f32, (hi + pad) as f32)
}

/// `|x| <= b`, widened as [`range`].
fn sym(b: f64, sigma: f64) -> Entry {
    range(-b, b, sigma)
}
