//! The robot model: a URDF (read with urdf-rs) flattened into arrays for the
//! dynamics algorithms.
//!
//! Owns [`Model`] (bodies in topological order with parent indices, joint axes,
//! limits, q/v offsets and merged inertias; named frames for every link) and the
//! validation that turns a malformed file into a [`ModelError`] naming the element
//! and its line. The unique root link is the floating base (6-DOF free joint);
//! fixed joints are merged into their parent body; revolute and continuous joints
//! are the 1-DOF bodies. Coordinates follow Pinocchio: `q = [base position (world,
//! m), base quaternion (x, y, z, w), joint angles (rad)]`, `v = [base linear
//! velocity, base angular velocity (both in the base frame), joint rates]`.

use crate::spatial::{rpy, Inertia, Se3};
use nalgebra::{Matrix3, SymmetricEigen, Vector3};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

mod error;
mod geometry;
mod tree;
pub use error::ModelError;
pub use geometry::{Collider, Shape};
use tree::{check_masses, merge_inertias, merge_links, Tree};

/// Length of the free-flyer part of `q` (position 3 + quaternion 4).
pub const BASE_NQ: usize = 7;
/// Length of the free-flyer part of `v` (linear 3 + angular 3).
pub const BASE_NV: usize = 6;

/// How a body moves relative to its parent.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum JointKind {
    /// The floating base: 6-DOF free flyer (nq 7, nv 6).
    Free,
    /// Rotation about a unit `axis` of the joint frame (nq 1, nv 1).
    Revolute {
        /// Unit axis in the joint (= child body) frame.
        axis: Vector3<f64>,
    },
}

/// A joint axis that is a positive coordinate axis of the joint frame gets a
/// cheaper rotation in forward kinematics (two columns mixed, not a 3x3 product).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AxisKind {
    /// `+x`.
    X,
    /// `+y`.
    Y,
    /// `+z`.
    Z,
    /// Any other unit axis.
    General,
}

impl AxisKind {
    fn of(axis: &Vector3<f64>) -> AxisKind {
        match (axis.x, axis.y, axis.z) {
            (1.0, 0.0, 0.0) => AxisKind::X,
            (0.0, 1.0, 0.0) => AxisKind::Y,
            (0.0, 0.0, 1.0) => AxisKind::Z,
            _ => AxisKind::General,
        }
    }
}

/// Limits of a 1-DOF joint, from the URDF `<limit>` element.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointLimits {
    /// Lowest angle [rad] (`-inf` for continuous joints).
    pub lower: f64,
    /// Highest angle [rad] (`+inf` for continuous joints).
    pub upper: f64,
    /// Largest rate magnitude [rad/s].
    pub velocity: f64,
    /// Largest torque magnitude a motor applies [N m].
    pub effort: f64,
}

impl JointLimits {
    /// The rates [rad/s] a motor may target at angle `q` [rad] for a step of
    /// `dt` [s]: within the velocity limit, and not crossing a position limit
    /// in the step. The range always holds 0.
    pub fn rate_range(&self, q: f64, dt: f64) -> (f64, f64) {
        (
            (-self.velocity).max(((self.lower - q) / dt).min(0.0)),
            self.velocity.min(((self.upper - q) / dt).max(0.0)),
        )
    }
}

/// One rigid body of the flattened tree (a movable link plus every link fixed to it).
#[derive(Clone, Debug)]
pub struct Body {
    /// Name of the link that moves (the child of the joint).
    pub name: String,
    /// Name of the joint that moves it ("" for the root).
    pub joint_name: String,
    /// Index of the parent body; `None` for the floating root.
    pub parent: Option<usize>,
    /// Joint frame in the parent body's frame at zero joint angle.
    pub placement: Se3,
    /// Joint type and axis.
    pub kind: JointKind,
    /// Whether the axis is a coordinate axis (a forward-kinematics shortcut).
    pub axis_kind: AxisKind,
    /// Whether `placement.rot` is exactly the identity (another shortcut).
    pub placement_rot_identity: bool,
    /// Offset of this joint's coordinates in `q`.
    pub idx_q: usize,
    /// Offset of this joint's coordinates in `v` (and in `tau`).
    pub idx_v: usize,
    /// Limits (for the root: all infinite).
    pub limits: JointLimits,
    /// Inertia of the body and everything fixed to it, in the body frame.
    pub inertia: Inertia,
    /// Principal axes of `inertia.rot_inertia` (columns, body frame) and the
    /// moments about them [kg m^2]: forward kinematics rotates the tensor to the
    /// world as `Σ λ_k (R u_k)(R u_k)ᵀ`, cheaper than `R I Rᵀ`.
    pub principal: PrincipalInertia,
}

/// A rotational inertia as principal moments and axes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PrincipalInertia {
    /// Principal axes as columns (body frame); exactly the identity when the
    /// tensor is diagonal.
    pub axes: Matrix3<f64>,
    /// Principal moments [kg m^2].
    pub moments: Vector3<f64>,
    /// Whether `axes` is the identity (diagonal tensor in the body frame).
    pub diagonal: bool,
}

impl PrincipalInertia {
    /// Decomposes a symmetric tensor.
    pub fn new(tensor: &Matrix3<f64>) -> PrincipalInertia {
        let off_diagonal = [tensor[(0, 1)], tensor[(0, 2)], tensor[(1, 2)]];
        if off_diagonal.iter().all(|&x| x == 0.0) {
            return PrincipalInertia {
                axes: Matrix3::identity(),
                moments: tensor.diagonal(),
                diagonal: true,
            };
        }
        let eig = SymmetricEigen::new(*tensor);
        PrincipalInertia {
            axes: eig.eigenvectors,
            moments: eig.eigenvalues,
            diagonal: false,
        }
    }

    /// The tensor in a frame rotated by `rot`: `rot I rotᵀ`.
    #[inline]
    pub fn rotated(&self, rot: &Matrix3<f64>) -> Matrix3<f64> {
        let r = if self.diagonal { *rot } else { rot * self.axes };
        let mut out = Matrix3::zeros();
        for k in 0..3 {
            let c = r.column(k);
            let w = c * self.moments[k];
            for a in 0..3 {
                for b in a..3 {
                    out[(a, b)] += w[a] * c[b];
                }
            }
        }
        out[(1, 0)] = out[(0, 1)];
        out[(2, 0)] = out[(0, 2)];
        out[(2, 1)] = out[(1, 2)];
        out
    }
}

/// One body's inertial parameters, as [`Model::body_inertia`] saves them.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BodyInertia {
    /// The body's merged inertia, its frame.
    pub inertia: Inertia,
    /// Its principal moments and axes.
    pub principal: PrincipalInertia,
}

/// A named frame rigidly attached to a body (one per URDF link).
#[derive(Clone, Debug)]
pub struct Frame {
    /// The link's name.
    pub name: String,
    /// Index of the body it is fixed to.
    pub body: usize,
    /// The frame in the body's frame.
    pub placement: Se3,
    /// The link's own inertia (URDF `<inertial>`), in the link frame: what
    /// the body's inertia is merged from ([`Model::scale_from`]).
    pub inertia: Inertia,
}

/// Factors on one body's inertial and motor parameters (1: the URDF's).
/// Every link fixed to the body gets the same factors.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BodyScale {
    /// On each link's mass (the CoM stays where it is).
    pub mass: f64,
    /// On each link's rotational inertia about its own CoM.
    pub inertia: f64,
    /// On the joint's effort limit (the root has none).
    pub effort: f64,
}

impl BodyScale {
    /// The URDF's own numbers.
    pub const ONE: BodyScale = BodyScale {
        mass: 1.0,
        inertia: 1.0,
        effort: 1.0,
    };
}

/// The flattened kinematic tree. Bodies are in topological order (`parent < index`),
/// ordered like the movable joints of the file wherever the file lists parents first.
#[derive(Clone, Debug)]
pub struct Model {
    /// Name from the `<robot>` element.
    pub name: String,
    /// Body 0 is the floating root.
    pub bodies: Vec<Body>,
    /// One frame per link.
    pub frames: Vec<Frame>,
    /// Length of the configuration vector `q`.
    pub nq: usize,
    /// Length of the velocity vector `v` (and of `tau`).
    pub nv: usize,
    /// Gravity in the world frame [m/s^2]; zero by default (orbit).
    pub gravity: Vector3<f64>,
    /// Every link's collision shapes (empty: the robot has no surfaces,
    /// and contact is not checked).
    pub colliders: Vec<Collider>,
}

/// Element name -> 1-based line, for error messages.
#[derive(Default)]
struct Lines {
    links: HashMap<String, usize>,
    joints: HashMap<String, usize>,
}

impl Lines {
    fn link(&self, name: &str) -> usize {
        self.links.get(name).copied().unwrap_or(0)
    }
    fn joint(&self, name: &str) -> usize {
        self.joints.get(name).copied().unwrap_or(0)
    }
}

/// Reads an attribute `key="value"` (or single-quoted) from the text of one tag.
fn attribute<'a>(tag: &'a str, key: &str) -> Option<&'a str> {
    let mut rest = tag;
    while let Some(pos) = rest.find(key) {
        let before = rest[..pos].chars().last();
        let after = rest[pos + key.len()..].trim_start();
        rest = &rest[pos + key.len()..];
        if !matches!(before, Some(c) if c.is_whitespace()) {
            continue;
        }
        let Some(after_eq) = after.strip_prefix('=') else {
            continue;
        };
        let after_eq = after_eq.trim_start();
        let quote = after_eq.chars().next()?;
        if quote != '"' && quote != '\'' {
            continue;
        }
        let body = &after_eq[1..];
        return body.find(quote).map(|end| &body[..end]);
    }
    None
}

const KNOWN_JOINT_TYPES: [&str; 7] = [
    "revolute",
    "continuous",
    "prismatic",
    "fixed",
    "floating",
    "planar",
    "spherical",
];

/// Scans the raw text for `<link>`/`<joint>` tags: their lines, duplicate names and
/// joint types urdf-rs would reject without saying which joint is at fault.
fn scan(text: &str) -> Result<Lines, ModelError> {
    let mut lines = Lines::default();
    for (element, open) in [("link", "<link"), ("joint", "<joint")] {
        let mut from = 0;
        while let Some(pos) = text[from..].find(open) {
            let start = from + pos;
            from = start + open.len();
            let next = text[from..].chars().next();
            if !matches!(next, Some(c) if c.is_whitespace() || c == '>' || c == '/') {
                continue;
            }
            let end = text[from..].find('>').map_or(text.len(), |e| from + e);
            let tag = &text[from..end];
            let line = text[..start].matches('\n').count() + 1;
            let Some(name) = attribute(tag, "name") else {
                continue;
            };
            let table = if element == "link" {
                &mut lines.links
            } else {
                &mut lines.joints
            };
            if table.insert(name.to_string(), line).is_some() {
                return Err(ModelError::DuplicateName {
                    element,
                    name: name.to_string(),
                    line,
                });
            }
            if element == "joint" {
                if let Some(kind) = attribute(tag, "type") {
                    if !KNOWN_JOINT_TYPES.contains(&kind) {
                        return Err(ModelError::UnknownJointType {
                            joint: name.to_string(),
                            kind: kind.to_string(),
                            line,
                        });
                    }
                }
            }
        }
    }
    Ok(lines)
}

fn pose(p: &urdf_rs::Pose) -> Se3 {
    Se3::new(
        rpy(p.rpy[0], p.rpy[1], p.rpy[2]),
        Vector3::new(p.xyz[0], p.xyz[1], p.xyz[2]),
    )
}

fn all_finite(p: &urdf_rs::Pose) -> bool {
    p.xyz.iter().chain(p.rpy.iter()).all(|x| x.is_finite())
}

/// Validated inertia of one link in its own frame.
fn link_inertia(link: &urdf_rs::Link, lines: &Lines) -> Result<Inertia, ModelError> {
    let line = lines.link(&link.name);
    let i = &link.inertial;
    let m = i.mass.value;
    let t = &i.inertia;
    let values = [m, t.ixx, t.ixy, t.ixz, t.iyy, t.iyz, t.izz];
    if !values.iter().all(|x| x.is_finite()) || !all_finite(&i.origin) {
        return Err(ModelError::NonFinite {
            element: "link",
            name: link.name.clone(),
            field: "inertial",
            line,
        });
    }
    if m < 0.0 {
        return Err(ModelError::NegativeMass {
            link: link.name.clone(),
            mass: m,
            line,
        });
    }
    let local = Matrix3::new(
        t.ixx, t.ixy, t.ixz, t.ixy, t.iyy, t.iyz, t.ixz, t.iyz, t.izz,
    );
    if m > 0.0 {
        let eig = SymmetricEigen::new(local).eigenvalues;
        if eig.iter().any(|&e| e <= 0.0) {
            return Err(ModelError::InertiaNotPositiveDefinite {
                link: link.name.clone(),
                eigenvalues: [eig[0], eig[1], eig[2]],
                line,
            });
        }
    }
    // The inertial frame: CoM at its origin, tensor in its axes.
    let frame = pose(&i.origin);
    Ok(Inertia {
        mass: m,
        com: frame.trans,
        rot_inertia: frame.rot * local * frame.rot.transpose(),
    })
}

/// Validated limits of a motorised joint.
fn joint_limits(j: &urdf_rs::Joint, line: usize) -> Result<JointLimits, ModelError> {
    let l = &j.limit;
    let bad = |field, value, why| ModelError::BadLimit {
        joint: j.name.clone(),
        field,
        value,
        why,
        line,
    };
    if !(l.effort > 0.0 && l.effort.is_finite()) {
        return Err(bad(
            "effort",
            l.effort,
            "a motorised joint needs a finite effort > 0 N m",
        ));
    }
    if !(l.velocity > 0.0 && l.velocity.is_finite()) {
        return Err(bad(
            "velocity",
            l.velocity,
            "a motorised joint needs a finite velocity > 0 rad/s",
        ));
    }
    let (lower, upper) = if j.joint_type == urdf_rs::JointType::Continuous {
        (f64::NEG_INFINITY, f64::INFINITY)
    } else {
        if l.lower.is_nan() || l.upper.is_nan() || l.lower > l.upper {
            return Err(bad("lower/upper", l.lower, "lower must not exceed upper"));
        }
        (l.lower, l.upper)
    };
    Ok(JointLimits {
        lower,
        upper,
        velocity: l.velocity,
        effort: l.effort,
    })
}

impl Model {
    /// Loads and validates a URDF file.
    pub fn from_urdf_file(path: impl AsRef<Path>) -> Result<Model, ModelError> {
        let path = path.as_ref();
        let wrap = |e: ModelError| ModelError::InFile {
            path: path.to_path_buf(),
            source: Box::new(e),
        };
        let text = crate::fsio::read_bounded(path, crate::fsio::Limit::Urdf)
            .map_err(|e| wrap(e.into()))?;
        let dir = path.parent().unwrap_or(Path::new("."));
        Model::from_urdf_text(&text, Some(dir)).map_err(wrap)
    }

    /// Parses and validates URDF text (its meshes, having no folder to be
    /// found in, are an error: [`Model::from_urdf_file`] reads them).
    pub fn from_urdf_str(text: &str) -> Result<Model, ModelError> {
        Model::from_urdf_text(text, None)
    }

    fn from_urdf_text(text: &str, dir: Option<&Path>) -> Result<Model, ModelError> {
        let lines = scan(text)?;
        let robot = urdf_rs::read_from_string(text).map_err(|e| ModelError::Xml {
            message: e.to_string(),
        })?;
        Model::from_robot(&robot, &lines, dir)
    }

    fn from_robot(
        robot: &urdf_rs::Robot,
        lines: &Lines,
        dir: Option<&Path>,
    ) -> Result<Model, ModelError> {
        if robot.links.is_empty() {
            return Err(ModelError::NoLinks);
        }
        let inertias = robot
            .links
            .iter()
            .map(|l| link_inertia(l, lines))
            .collect::<Result<Vec<_>, _>>()?;
        let tree = Tree::of(robot, lines)?;
        let root = tree.root()?;
        let anchor = tree.anchors(root)?;
        let (mut bodies, body_of_link) = tree.bodies(root, &anchor)?;
        let frames = merge_links(robot, &anchor, &inertias, &body_of_link, &mut bodies);
        check_masses(&bodies)?;
        let link_frames: Vec<_> = frames.iter().map(|f| (f.body, f.placement)).collect();
        let colliders = geometry::colliders(robot, lines, &link_frames, dir)?;
        let n = bodies.len() - 1;
        Ok(Model {
            name: robot.name.clone(),
            bodies,
            frames,
            nq: BASE_NQ + n,
            nv: BASE_NV + n,
            gravity: Vector3::zeros(),
            colliders,
        })
    }

    /// Number of 1-DOF (motorised) joints: `nv - 6`.
    pub fn n_joints(&self) -> usize {
        self.nv - BASE_NV
    }

    /// Index of the frame named `name`.
    pub fn frame_id(&self, name: &str) -> Option<usize> {
        self.frames.iter().position(|f| f.name == name)
    }

    /// Index of the body moved by the joint named `name`.
    pub fn joint_id(&self, name: &str) -> Option<usize> {
        self.bodies.iter().position(|b| b.joint_name == name)
    }

    /// Total mass [kg].
    pub fn total_mass(&self) -> f64 {
        self.bodies.iter().map(|b| b.inertia.mass).sum()
    }

    /// Makes this model `nominal` with body `i`'s links' masses and rotational
    /// inertias and its joint's effort limit times `scales[i]` (one per
    /// body), every derived quantity (the bodies' merged inertias, centres of
    /// mass, principal axes) recomputed as loading a URDF written with the
    /// scaled numbers would. `self` must be a copy of `nominal` (same
    /// structure); allocates nothing. Factors must be > 0.
    pub fn scale_from(&mut self, nominal: &Model, scales: &[BodyScale]) {
        assert!(
            scales.len() == nominal.bodies.len() && self.bodies.len() == nominal.bodies.len(),
            "one factor set per body of the same model"
        );
        for (b, n) in self.bodies.iter_mut().zip(&nominal.bodies) {
            b.limits.effort = n.limits.effort;
        }
        for (b, s) in self.bodies.iter_mut().zip(scales).skip(1) {
            b.limits.effort *= s.effort;
        }
        merge_inertias(&nominal.frames, &mut self.bodies, |i| scales[i]);
    }

    /// Body `body` carries `payload` too (an inertia in the body's frame:
    /// a grasped client), every derived quantity of the body (its merged
    /// inertia, principal axes) recomputed. Allocates nothing; undone by
    /// [`Model::restore_body`] with what [`Model::body_inertia`] saved.
    pub fn carry(&mut self, body: usize, payload: &Inertia) {
        let b = &mut self.bodies[body];
        b.inertia = b.inertia.add(payload);
        b.principal = PrincipalInertia::new(&b.inertia.rot_inertia);
    }

    /// Body `body`'s inertial parameters as they are now (to put back with
    /// [`Model::restore_body`] after a [`Model::carry`]).
    pub fn body_inertia(&self, body: usize) -> BodyInertia {
        let b = &self.bodies[body];
        BodyInertia {
            inertia: b.inertia,
            principal: b.principal,
        }
    }

    /// Puts body `body`'s inertial parameters back as `saved` holds them.
    pub fn restore_body(&mut self, body: usize, saved: &BodyInertia) {
        let b = &mut self.bodies[body];
        b.inertia = saved.inertia;
        b.principal = saved.principal;
    }

    /// The neutral configuration: base at the origin with identity attitude, all
    /// joints at 0 rad.
    pub fn neutral(&self) -> nalgebra::DVector<f64> {
        let mut q = nalgebra::DVector::zeros(self.nq);
        q[6] = 1.0;
        q
    }
}

/// The repository's robot file, `assets/rfsr.urdf`, as a path.
pub fn default_urdf_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/rfsr.urdf")
}
