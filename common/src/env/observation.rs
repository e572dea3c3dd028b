//! The observation declared once: [`ObsLayout`], a list of named groups built
//! from the config, each with its entries' names, whether the policy sees it,
//! the bound an arriving value is checked against ([`Bound`]) and the sensing
//! noise it draws ([`NoiseDraw`]). Every view of the observation derives from
//! it: its length ([`ObsLayout::dim`], [`super::obs_dim`]), its entry names
//! ([`ObsLayout::names`], an exported policy's metadata), what
//! [`super::Env::observe`] writes, the noise it draws and the learner's
//! [`super::ObsBounds`].
//!
//! Every group draws its noise whether the policy sees it or not, so the
//! random stream does not depend on the observation's options.

use crate::config::{ObservationKind, RunConfig};

/// What a group of observation entries measures.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Quantity {
    /// The base's attitude, a quaternion `(x, y, z, w)`, `w >= 0`, world.
    BaseAttitude,
    /// The arm joints' angles [rad], `task.arm_joints` order.
    ArmAngles,
    /// The tool's position [m, world].
    ToolPosition,
    /// The tool's attitude, a quaternion `(x, y, z, w)`, `w >= 0`, world.
    ToolAttitude,
    /// The base's angular velocity [rad/s, base frame].
    BaseRate,
    /// The target's position [m, world].
    TargetPosition,
    /// The target's attitude, a quaternion `(x, y, z, w)`, `w >= 0`, world.
    TargetAttitude,
    /// The target's linear velocity [m/s, world].
    TargetVelocity,
    /// The target's angular velocity [rad/s, world].
    TargetRate,
    /// The arm joints' rates [rad/s].
    ArmRates,
    /// The wheels' speeds [rad/s], `task.wheel_joints` order.
    WheelSpeeds,
    /// The tool's errors to the target in the tool frame: position [m] (3),
    /// then rotation vector [rad] (3).
    ToolErrors,
    /// The tool errors squashed, `tanh(error / scale)` (unitless, 6).
    FineErrors,
    /// The smallest signed distance of each pair group [m] (`arm_base`,
    /// `arm_self`, `client`), at most `contact.cutoff`.
    ContactDistances,
    /// The grasp (`[grasp]`): 1 while the client is held (else 0), then
    /// the wheels' smallest speed margin, `1 - |speed| / limit` (unitless).
    GraspState,
}

/// What an arriving value of a group may be ([`super::ObsBounds`] turns it
/// into numbers with the robot's model).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Bound {
    /// A unit quaternion, `w >= 0` (the env's sign).
    Quaternion,
    /// A position within the target's distance plus twice the robot's
    /// reach, plus the target's motion over an episode [m].
    Position,
    /// The arm joints' URDF position limits (with slack) [rad].
    ArmAngles,
    /// The base's rate: within the sum of every joint's velocity limit [rad/s].
    BaseRate,
    /// The target's speed: drift plus spin times its radius [m/s].
    TargetSpeed,
    /// The target's spin rate [rad/s].
    TargetSpin,
    /// The arm joints' rates within their velocity limits (times a factor).
    ArmRates,
    /// The wheels' speeds within their velocity limits (times a factor).
    WheelSpeeds,
    /// Tool errors: positions as two positions allow, rotations within pi.
    ToolErrors,
    /// Within [-1, 1] (a `tanh`).
    Unit,
    /// A signed distance: a penetration up to 1 m deep, at most
    /// `contact.cutoff` [m].
    Distance,
}

/// The standard normals a group's noise takes from the step's draw, and
/// their deviation (`[sensing]`, the group's unit).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NoiseDraw {
    /// First normal of the group in the step's draw.
    pub start: usize,
    /// Normals it takes (0: derived from other groups' readings).
    pub len: usize,
    /// Their standard deviation [the group's unit; rad for attitudes].
    pub sigma: f64,
}

impl NoiseDraw {
    /// The group's normals within the step's draw.
    pub fn range(&self) -> std::ops::Range<usize> {
        self.start..self.start + self.len
    }
}

/// One group of observation entries.
#[derive(Clone, Debug, PartialEq)]
pub struct ObsGroup {
    /// What it measures.
    pub quantity: Quantity,
    /// The group's name (`base_attitude`, `arm_angles`, ...).
    pub name: &'static str,
    /// One name per entry (an exported policy's metadata carries them).
    pub names: Vec<String>,
    /// Whether the policy sees it (the config's `[observation]`).
    pub observed: bool,
    /// Its first entry in the observation (where observed).
    pub offset: usize,
    /// The bound an arriving value is checked against.
    pub bound: Bound,
    /// The noise it draws.
    pub noise: NoiseDraw,
}

impl ObsGroup {
    /// Entries in the group.
    pub fn len(&self) -> usize {
        self.names.len()
    }

    /// Whether the group has no entries (an arm without joints).
    pub fn is_empty(&self) -> bool {
        self.names.is_empty()
    }
}

/// A config's observation, group by group, in the order the entries appear.
#[derive(Clone, Debug, PartialEq)]
pub struct ObsLayout {
    groups: Vec<ObsGroup>,
    dim: usize,
    noise_len: usize,
}

/// How a group is declared (see [`group`]).
struct Declared {
    quantity: Quantity,
    name: &'static str,
    names: Vec<String>,
    bound: Bound,
    observed: bool,
    noise: (usize, f64),
}

fn xyz(prefix: &str) -> Vec<String> {
    ["x", "y", "z"].map(|a| format!("{prefix}{a}")).into()
}

fn quat(prefix: &str) -> Vec<String> {
    ["x", "y", "z", "w"].map(|a| format!("{prefix}q{a}")).into()
}

fn joined(a: Vec<String>, b: Vec<String>) -> Vec<String> {
    a.into_iter().chain(b).collect()
}

/// One name per joint, `<prefix>/<joint>`.
fn per_joint(prefix: &str, joints: &[String]) -> Vec<String> {
    joints.iter().map(|j| format!("{prefix}/{j}")).collect()
}

/// A group as declared: its quantity, name, entry names, bound, whether
/// observed, and its noise (normals, deviation).
fn group(
    quantity: Quantity,
    name: &'static str,
    names: Vec<String>,
    bound: Bound,
    observed: bool,
    noise: (usize, f64),
) -> Declared {
    Declared {
        quantity,
        name,
        names,
        bound,
        observed,
        noise,
    }
}

/// The paper's five groups, always observed.
fn paper_groups(config: &RunConfig) -> [Declared; 5] {
    use Quantity as Q;
    let n = &config.sensing;
    let arm = &config.task.arm_joints;
    [
        group(
            Q::BaseAttitude,
            "base_attitude",
            quat("base_"),
            Bound::Quaternion,
            true,
            (3, n.attitude_noise),
        ),
        group(
            Q::ArmAngles,
            "arm_angles",
            per_joint("angle", arm),
            Bound::ArmAngles,
            true,
            (arm.len(), n.joint_noise),
        ),
        group(
            Q::ToolPosition,
            "tool_position",
            xyz("tool_"),
            Bound::Position,
            true,
            (3, n.position_noise),
        ),
        group(
            Q::ToolAttitude,
            "tool_attitude",
            quat("tool_"),
            Bound::Quaternion,
            true,
            (3, n.attitude_noise),
        ),
        group(
            Q::BaseRate,
            "base_rate",
            xyz("base_w"),
            Bound::BaseRate,
            true,
            (3, n.rate_noise),
        ),
    ]
}

/// The extended observation's groups, observed as `[observation]` asks
/// (their noise drawn either way).
fn extended_groups(config: &RunConfig) -> [Declared; 10] {
    use Quantity as Q;
    let o = &config.observation;
    let n = &config.sensing;
    let (arm, wheels) = (&config.task.arm_joints, &config.task.wheel_joints);
    let extended = o.kind == ObservationKind::Extended;
    let velocity = extended && o.target_velocity;
    let errors = joined(xyz("error_"), xyz("error_r"));
    let fine = joined(xyz("fine_error_"), xyz("fine_error_r"));
    [
        group(
            Q::TargetPosition,
            "target_position",
            xyz("target_"),
            Bound::Position,
            extended,
            (3, n.position_noise),
        ),
        group(
            Q::TargetAttitude,
            "target_attitude",
            quat("target_"),
            Bound::Quaternion,
            extended,
            (3, n.attitude_noise),
        ),
        group(
            Q::TargetVelocity,
            "target_velocity",
            xyz("target_v"),
            Bound::TargetSpeed,
            velocity,
            (3, n.velocity_noise),
        ),
        group(
            Q::TargetRate,
            "target_rate",
            xyz("target_w"),
            Bound::TargetSpin,
            velocity,
            (3, n.rate_noise),
        ),
        group(
            Q::ArmRates,
            "arm_rates",
            per_joint("rate", arm),
            Bound::ArmRates,
            extended && o.joint_rates,
            (arm.len(), n.rate_noise),
        ),
        group(
            Q::WheelSpeeds,
            "wheel_speeds",
            per_joint("rate", wheels),
            Bound::WheelSpeeds,
            extended && o.wheel_speeds,
            (wheels.len(), n.rate_noise),
        ),
        group(
            Q::ToolErrors,
            "tool_errors",
            errors,
            Bound::ToolErrors,
            extended && o.tool_errors,
            (0, 0.0),
        ),
        group(
            Q::FineErrors,
            "fine_errors",
            fine,
            Bound::Unit,
            extended && !o.fine_errors.is_empty(),
            (0, 0.0),
        ),
        group(
            Q::ContactDistances,
            "contact_distances",
            ["d_arm_base", "d_arm_self", "d_client"]
                .map(String::from)
                .to_vec(),
            Bound::Distance,
            extended && o.contact_distances,
            (0, 0.0),
        ),
        group(
            Q::GraspState,
            "grasp_state",
            ["grasp_held", "wheel_margin"].map(String::from).to_vec(),
            Bound::Unit,
            extended && config.grasp.enabled,
            (0, 0.0),
        ),
    ]
}

impl ObsLayout {
    /// The layout of `config`'s observation: the paper's groups (base
    /// attitude, arm angles, tool position and attitude, base rate), then
    /// where `observation.kind = "extended"` the target's pose, and the
    /// options' groups (target velocity, joint rates, wheel speeds, tool
    /// errors, fine errors).
    pub fn new(config: &RunConfig) -> ObsLayout {
        ObsLayout::from_groups(
            paper_groups(config)
                .into_iter()
                .chain(extended_groups(config)),
        )
    }

    fn from_groups(declared: impl IntoIterator<Item = Declared>) -> ObsLayout {
        let (mut dim, mut noise_len) = (0, 0);
        let groups = declared
            .into_iter()
            .map(|d| {
                let g = ObsGroup {
                    quantity: d.quantity,
                    name: d.name,
                    observed: d.observed,
                    offset: dim,
                    bound: d.bound,
                    noise: NoiseDraw {
                        start: noise_len,
                        len: d.noise.0,
                        sigma: d.noise.1,
                    },
                    names: d.names,
                };
                if g.observed {
                    dim += g.len();
                }
                noise_len += g.noise.len;
                g
            })
            .collect();
        ObsLayout {
            groups,
            dim,
            noise_len,
        }
    }

    /// Every group, observed or not, in order.
    pub fn groups(&self) -> &[ObsGroup] {
        &self.groups
    }

    /// The groups the policy sees, in the observation's order.
    pub fn observed(&self) -> impl Iterator<Item = &ObsGroup> {
        self.groups.iter().filter(|g| g.observed)
    }

    /// The group that measures `quantity`.
    pub fn group(&self, quantity: Quantity) -> &ObsGroup {
        self.groups
            .iter()
            .find(|g| g.quantity == quantity)
            .expect("every quantity has a group")
    }

    /// Length of the observation vector.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Standard normals one observation's noise takes (every group's).
    pub fn noise_len(&self) -> usize {
        self.noise_len
    }

    /// The name of each observation entry, in order (length [`ObsLayout::dim`]).
    pub fn names(&self) -> Vec<String> {
        self.observed()
            .flat_map(|g| g.names.iter().cloned())
            .collect()
    }
}

/// Length of `config`'s observation ([`ObsLayout::dim`]).
pub fn obs_dim(config: &RunConfig) -> usize {
    ObsLayout::new(config).dim()
}

/// The name of each entry of `config`'s observation, in order
/// ([`ObsLayout::names`]): `base_q{x,y,z,w}`, `angle/<arm joint>` [rad],
/// `tool_{x,y,z}` [m, world], `tool_q{x,y,z,w}`, `base_w{x,y,z}` [rad/s,
/// base frame]; extended: `target_{x,y,z}`, `target_q{x,y,z,w}`,
/// `target_v{x,y,z}` [m/s] and `target_w{x,y,z}` [rad/s, world], `rate/<arm
/// joint>` and `rate/<wheel joint>` [rad/s], `error_{x,y,z}` [m] and
/// `error_r{x,y,z}` [rad] (tool frame), `fine_error_{x,y,z,rx,ry,rz}`
/// (tanh-squashed, unitless). What an exported policy's metadata carries.
pub fn obs_names(config: &RunConfig) -> Vec<String> {
    ObsLayout::new(config).names()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn groups_follow_each_other_without_gaps() {
        let mut config = RunConfig::default();
        config.observation.kind = ObservationKind::Extended;
        config.observation.joint_rates = true;
        let layout = ObsLayout::new(&config);
        let mut offset = 0;
        let mut start = 0;
        for g in layout.groups() {
            assert_eq!(g.noise.start, start, "{}", g.name);
            start += g.noise.len;
            if g.observed {
                assert_eq!(g.offset, offset, "{}", g.name);
                offset += g.len();
            }
        }
        assert_eq!(offset, layout.dim());
        assert_eq!(start, layout.noise_len());
        assert_eq!(layout.names().len(), layout.dim());
    }

    #[test]
    fn every_quantity_has_one_group() {
        let layout = ObsLayout::new(&RunConfig::default());
        for (i, g) in layout.groups().iter().enumerate() {
            assert_eq!(layout.group(g.quantity), g);
            assert!(layout.groups()[..i]
                .iter()
                .all(|h| h.quantity != g.quantity));
        }
        assert_eq!(layout.groups().len(), 15);
    }
}
