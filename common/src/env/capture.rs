//! The capture's state (`[grasp]`): why a capture fails, the grasp as an
//! episode has it, how the client is held, the buffers of the joining
//! impulse, and the momentum budget of a robot's wheels against what a
//! client brings. The environment's grasp itself (closing, joining, the
//! stack after it) is `task::grasp`.

use crate::dynamics::Joining;
use crate::model::BodyInertia;
use crate::spatial::{quaternion_of, Inertia, Se3};
use nalgebra::{Matrix3, UnitQuaternion, Vector3};

/// Why a capture failed, at the grasp or after it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GraspFailure {
    /// The tool's orientation error past `grasp.orientation` as it closed.
    Misaligned,
    /// The tool's point moving relative to the fixture's faster than
    /// `grasp.speed` as it closed.
    TooFast,
    /// The tool turning relative to the client faster than `grasp.spin` as
    /// it closed.
    Spinning,
    /// After the grasp: a wheel at its speed limit (the wheels' stored
    /// momentum, the budget, spent).
    WheelLimit,
    /// After the grasp: an arm joint at its effort limit.
    EffortLimit,
}

impl GraspFailure {
    /// Every reason, in report order.
    pub const ALL: [GraspFailure; 5] = [
        GraspFailure::Misaligned,
        GraspFailure::TooFast,
        GraspFailure::Spinning,
        GraspFailure::WheelLimit,
        GraspFailure::EffortLimit,
    ];

    /// The reason's name in reports.
    pub fn name(self) -> &'static str {
        match self {
            GraspFailure::Misaligned => "misaligned",
            GraspFailure::TooFast => "too_fast",
            GraspFailure::Spinning => "spinning",
            GraspFailure::WheelLimit => "wheel_limit",
            GraspFailure::EffortLimit => "effort_limit",
        }
    }
}

/// A wheel within this fraction of its speed limit is at it.
pub(crate) const AT_LIMIT: f64 = 1e-3;

/// The grasp as the episode has it now.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GraspStatus {
    /// The physics step of the episode at which the client was joined
    /// (`None`: not yet).
    pub held_since: Option<u32>,
    /// Why the capture failed (the episode then ended).
    pub failure: Option<GraspFailure>,
    /// Physics steps in a row the stack has been at rest and pointed.
    pub rest: u32,
    /// The fastest body's angular rate, the wheels excepted [rad/s, world].
    pub rate: f64,
    /// The largest arm joint torque over its effort limit in the last
    /// physics step (1: at the limit).
    pub effort: f64,
    /// The smallest wheel-speed margin, `1 - |speed| / limit` (0: at it).
    pub wheel_margin: f64,
}

impl GraspStatus {
    pub(crate) const OPEN: GraspStatus = GraspStatus {
        held_since: None,
        failure: None,
        rest: 0,
        rate: 0.0,
        effort: 0.0,
        wheel_margin: 1.0,
    };
}

/// How the client is held: the pose of its frame and of the fixture in the
/// frame of the tool's body, and since when. Saved in the snapshot.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Held {
    /// The physics step of the episode at which the grasp closed.
    pub at: u32,
    /// The client's frame in the tool body's frame: quaternion (x, y, z,
    /// w), then position [m].
    pub client: [f64; 7],
    /// The fixture's pose (the target) in the tool body's frame, as
    /// `client`.
    pub fixture: [f64; 7],
}

pub(crate) fn pose_of(s: &Se3) -> [f64; 7] {
    let q = quaternion_of(&s.rot).coords;
    [q.x, q.y, q.z, q.w, s.trans.x, s.trans.y, s.trans.z]
}

pub(crate) fn se3_of(p: &[f64; 7]) -> Se3 {
    let q = UnitQuaternion::new_normalize(nalgebra::Quaternion::new(p[3], p[0], p[1], p[2]));
    Se3::from_quaternion(&q, Vector3::new(p[4], p[5], p[6]))
}

/// What an environment with `[grasp]` carries.
#[derive(Debug)]
pub(crate) struct Grasp {
    /// The joining impulse's buffers.
    pub(crate) joining: Joining,
    /// The tool frame's body.
    pub(crate) body: usize,
    /// The episode's client factors: on the mass, then on each moment.
    pub(crate) factors: [f64; 4],
    /// How the client is held (`None`: not).
    pub(crate) held: Option<Held>,
    /// The tool body's own inertial parameters (put back at release):
    /// the simulated robot's, the controller's.
    pub(crate) saved: Option<(BodyInertia, Option<BodyInertia>)>,
    /// The grasp as the episode has it now.
    pub(crate) status: GraspStatus,
    /// Whether a command has begun since the grasp: the effort limit
    /// counts from then (the command the grasp interrupts was chosen for
    /// the robot without the client).
    pub(crate) commanded: bool,
}

impl Grasp {
    /// The grasp of a robot whose tool frame is on `body` (`nv` velocity
    /// coordinates).
    pub(crate) fn new(body: usize, nv: usize) -> Grasp {
        Grasp {
            joining: Joining::new(nv),
            body,
            factors: [1.0; 4],
            held: None,
            saved: None,
            status: GraspStatus::OPEN,
            commanded: false,
        }
    }
}

/// The client's inertia about its frame's origin (the bus's centre, its
/// CoM) from `[client]`, with factors on the mass and the moments.
pub(crate) fn client_inertia(config: &crate::config::ClientSection, factors: &[f64; 4]) -> Inertia {
    let i = config.inertia;
    Inertia {
        mass: config.mass * factors[0],
        com: Vector3::zeros(),
        rot_inertia: Matrix3::from_diagonal(&Vector3::new(
            i[0] * factors[1],
            i[1] * factors[2],
            i[2] * factors[3],
        )),
    }
}

/// A revolute joint's axis (its body's frame) and the body's moment of
/// inertia about it [kg m^2]; `None` for another joint.
pub(crate) fn axial_inertia(b: &crate::model::Body) -> Option<(Vector3<f64>, f64)> {
    let crate::model::JointKind::Revolute { axis } = b.kind else {
        return None;
    };
    Some((axis, axis.dot(&(b.inertia.rot_inertia * axis))))
}

/// The angular momentum [N m s] the wheels (joints `wheels`, on the base)
/// can take in along their weakest direction: the smallest over unit
/// directions `d` of `Σ I_w ω_w |a_w · d|`, `I_w` each wheel's inertia
/// about its axis `a_w` (base frame), `ω_w` the fastest it can be driven:
/// its speed limit or the rate target at action ±1 (`command` [rad/s],
/// `action.wheel_speed`), whichever is lower. That sum is a
/// polyhedral norm of `d`, least on the sphere where two of its terms
/// vanish: at the directions normal to two wheel axes, the ones tried (0
/// where the axes do not span 3-D).
pub fn wheel_budget(model: &crate::Model, wheels: &[usize], command: f64) -> f64 {
    let axes: Vec<(Vector3<f64>, f64)> = wheels
        .iter()
        .filter_map(|&j| {
            let b = &model.bodies[j + 1];
            let (axis, inertia) = axial_inertia(b)?;
            let store = inertia * b.limits.velocity.min(command);
            Some((b.placement.rot * axis, store))
        })
        .collect();
    let spans = axes.iter().enumerate().any(|(i, a)| {
        axes[i + 1..]
            .iter()
            .any(|b| axes.iter().any(|c| a.0.cross(&b.0).dot(&c.0).abs() > 1e-9))
    });
    if !spans {
        return 0.0;
    }
    let mut least = f64::INFINITY;
    for (i, a) in axes.iter().enumerate() {
        for b in &axes[i + 1..] {
            let Some(d) = a.0.cross(&b.0).try_normalize(1e-12) else {
                continue;
            };
            least = least.min(axes.iter().map(|(w, s)| s * w.dot(&d).abs()).sum());
        }
    }
    least
}

/// The largest angular momentum [N m s] a drawn client brings to the
/// stack, about the stack's centre of mass: its spin
/// (`(1 + grasp.mass_spread)` times its largest moment times
/// `target.spin_rate`) plus its drift (the reduced mass of client and
/// robot, `robot_mass` [kg], times `target.drift_speed` times the
/// client's centre's distance from the world origin at the nominal
/// target, the robot's base near the origin).
pub fn client_momentum(config: &crate::config::RunConfig, robot_mass: f64, lever: f64) -> f64 {
    let c = &config.client;
    let grow = config.grasp.mass_scale * (1.0 + config.grasp.mass_spread);
    let moment = c.inertia.iter().copied().fold(0.0, f64::max) * grow;
    let spin = moment * config.target.spin_rate.to_radians();
    let mass = c.mass * grow;
    let reduced = mass * robot_mass / (mass + robot_mass);
    let distance = Vector3::from(config.task.target_position).norm() + lever;
    spin + reduced * config.target.drift_speed * distance
}
