//! Why a URDF could not become a model: every error names the element and
//! its line.

use std::path::PathBuf;

/// Why a URDF could not become a [`Model`](super::Model). Every variant names the element (and
/// its 1-based line in the file where it can be found).
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// Wraps any other variant with the file it came from.
    #[error("unable to load the robot model from {path}")]
    InFile {
        /// The URDF file.
        path: PathBuf,
        /// What is wrong with it.
        source: Box<ModelError>,
    },
    /// The file could not be read.
    #[error("unable to read the file")]
    Io(#[from] std::io::Error),
    /// The XML (or its URDF structure) could not be parsed.
    #[error("unable to parse the URDF since {message}")]
    Xml {
        /// The parser's own message.
        message: String,
    },
    /// A joint's `type` is not a URDF joint type.
    #[error("joint '{joint}' (line {line}) has unknown type '{kind}'")]
    UnknownJointType {
        /// Joint name.
        joint: String,
        /// The type attribute as written.
        kind: String,
        /// Line of the `<joint>` element.
        line: usize,
    },
    /// A URDF joint type rfsr does not simulate (only revolute, continuous, fixed).
    #[error("joint '{joint}' (line {line}) has type '{kind}', which rfsr does not support (revolute, continuous and fixed are)")]
    UnsupportedJointType {
        /// Joint name.
        joint: String,
        /// The type attribute.
        kind: String,
        /// Line of the `<joint>` element.
        line: usize,
    },
    /// The file has no links at all.
    #[error("the URDF has no links")]
    NoLinks,
    /// Every link has a parent joint: the joints form a loop and there is no root.
    #[error(
        "the URDF has no root link: every link is the child of a joint, so the joints form a loop"
    )]
    NoRoot,
    /// More than one link has no parent joint.
    #[error("the URDF has more than one root link: {links:?} (the floating base must be the only link without a parent joint)")]
    MultipleRoots {
        /// The parentless links.
        links: Vec<String>,
    },
    /// A link is not reachable from the root: it sits on a loop of joints.
    #[error(
        "link '{link}' (line {line}) lies on a loop of joints and is not reachable from the root"
    )]
    Loop {
        /// A link on (or below) the loop.
        link: String,
        /// Line of the `<link>` element.
        line: usize,
    },
    /// A joint refers to a link that does not exist.
    #[error("joint '{joint}' (line {line}) refers to unknown link '{link}'")]
    UnknownLink {
        /// Joint name.
        joint: String,
        /// The missing link's name.
        link: String,
        /// Line of the `<joint>` element.
        line: usize,
    },
    /// A link is the child of two joints.
    #[error(
        "link '{link}' is the child of both joint '{first}' and joint '{second}' (line {line})"
    )]
    MultipleParents {
        /// Link name.
        link: String,
        /// First parent joint.
        first: String,
        /// Second parent joint.
        second: String,
        /// Line of the second joint.
        line: usize,
    },
    /// Two links or two joints share a name.
    #[error("two {element}s are named '{name}' (second at line {line})")]
    DuplicateName {
        /// "link" or "joint".
        element: &'static str,
        /// The repeated name.
        name: String,
        /// Line of the second one.
        line: usize,
    },
    /// A link has negative mass.
    #[error("link '{link}' (line {line}) has negative mass {mass} kg")]
    NegativeMass {
        /// Link name.
        link: String,
        /// The mass [kg].
        mass: f64,
        /// Line of the `<link>` element.
        line: usize,
    },
    /// A link with mass has a rotational inertia that is not positive definite.
    #[error("link '{link}' (line {line}) has an inertia that is not positive definite (eigenvalues {eigenvalues:?} kg m^2)")]
    InertiaNotPositiveDefinite {
        /// Link name.
        link: String,
        /// Eigenvalues of its inertia about the CoM [kg m^2].
        eigenvalues: [f64; 3],
        /// Line of the `<link>` element.
        line: usize,
    },
    /// A number is NaN or infinite where it must be finite.
    #[error("{element} '{name}' (line {line}) has a non-finite {field}")]
    NonFinite {
        /// "link" or "joint".
        element: &'static str,
        /// Its name.
        name: String,
        /// Which attribute.
        field: &'static str,
        /// Its line.
        line: usize,
    },
    /// A joint's axis is zero.
    #[error("joint '{joint}' (line {line}) has a zero axis")]
    ZeroAxis {
        /// Joint name.
        joint: String,
        /// Its line.
        line: usize,
    },
    /// A motorised joint's limit is missing or invalid.
    #[error("joint '{joint}' (line {line}) has an invalid limit: {field} = {value} ({why})")]
    BadLimit {
        /// Joint name.
        joint: String,
        /// "effort", "velocity" or "lower/upper".
        field: &'static str,
        /// The offending value.
        value: f64,
        /// What a valid value is.
        why: &'static str,
        /// Its line.
        line: usize,
    },
    /// A `<collision>` element that is not a valid shape.
    #[error(
        "link '{link}' (line {line}): its collision element {index} is not usable since {why}"
    )]
    BadGeometry {
        /// Link name.
        link: String,
        /// Which of its `<collision>` elements (0-based).
        index: usize,
        /// What is wrong.
        why: String,
        /// Line of the `<link>` element.
        line: usize,
    },
    /// A moving body (with everything fixed to it) has no positive-definite inertia,
    /// so the mass matrix would be singular.
    #[error(
        "body '{link}' carries no mass or a degenerate inertia: the mass matrix would be singular"
    )]
    MasslessBody {
        /// The body's link name.
        link: String,
    },
}

impl ModelError {
    /// The underlying error, with any file context removed.
    pub fn kind(&self) -> &ModelError {
        match self {
            ModelError::InFile { source, .. } => source.kind(),
            other => other,
        }
    }
}
