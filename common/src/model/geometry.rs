//! Collision geometry: each link's URDF `<collision>` elements as convex
//! shapes fixed to the model's bodies, in the bodies' frames.
//!
//! A shape's own frame is the `<collision>`'s `<origin>` in its link; the
//! collider stores it in the frame of the body the link is merged into, so
//! the world pose of a collider is `oMi[body] * placement`. Boxes are centred
//! on their frame, cylinders and capsules run along its z axis (URDF's
//! convention, and Pinocchio's and coal's). A mesh (STL, ASCII or binary)
//! is read as its convex hull, scaled by its `scale`: the hull is what GJK
//! and EPA measure, so a concave part is as large as the hull that wraps it
//! (split it into convex pieces, one `<collision>` each, where that
//! matters). A mesh file is found beside the URDF (a relative name), at an
//! absolute `file://` path, or for `package://NAME/REST` in the ancestor
//! directory of the URDF named NAME (or an ancestor's child named NAME),
//! as ROS lays packages out.

use super::{all_finite, pose, Lines, ModelError};
use crate::spatial::Se3;
use nalgebra::Vector3;
use std::path::{Path, PathBuf};

/// A convex collision shape in its own frame. Lengths in m.
#[derive(Clone, Debug, PartialEq)]
pub enum Shape {
    /// A box centred on the frame's origin, edges along its axes; `size` the
    /// full edge lengths along x, y, z.
    Box {
        /// Full edge lengths [m].
        size: Vector3<f64>,
    },
    /// A cylinder about the frame's z axis, centred on its origin.
    Cylinder {
        /// Radius [m].
        radius: f64,
        /// Full length along z [m].
        length: f64,
    },
    /// A segment on the frame's z axis, centred, swept by a sphere.
    Capsule {
        /// Radius [m].
        radius: f64,
        /// Length of the segment (without the end caps) [m].
        length: f64,
    },
    /// A sphere centred on the frame's origin.
    Sphere {
        /// Radius [m].
        radius: f64,
    },
    /// A convex polyhedron: a mesh's convex hull.
    Convex {
        /// The hull's vertices in the frame [m].
        points: Vec<Vector3<f64>>,
    },
}

impl Shape {
    /// The radius of the smallest sphere about the frame's origin that holds
    /// the shape [m]: the collision layer's broad phase.
    pub fn bounding_radius(&self) -> f64 {
        match self {
            Shape::Box { size } => 0.5 * size.norm(),
            Shape::Cylinder { radius, length } => radius.hypot(0.5 * length),
            Shape::Capsule { radius, length } => radius + 0.5 * length,
            Shape::Sphere { radius } => *radius,
            Shape::Convex { points } => points.iter().map(|p| p.norm()).fold(0.0, f64::max),
        }
    }
}

/// One `<collision>` element of a link, on the body the link belongs to.
#[derive(Clone, Debug, PartialEq)]
pub struct Collider {
    /// The link's name.
    pub link: String,
    /// Which of the link's `<collision>` elements (0-based, file order):
    /// Pinocchio names this one `<link>_<index>`.
    pub index: usize,
    /// Index of the body the link is fixed to.
    pub body: usize,
    /// The shape's frame in the body's frame.
    pub placement: Se3,
    /// The shape.
    pub shape: Shape,
}

impl Collider {
    /// `<link>_<index>`, the name Pinocchio's geometry model gives it.
    pub fn name(&self) -> String {
        format!("{}_{}", self.link, self.index)
    }
}

/// The colliders of every link, in link then element order. `link_frames[l]`
/// is link `l`'s body and its frame in that body; `dir` the URDF's folder
/// (`None`: URDF text without a file, whose meshes cannot be found).
pub(super) fn colliders(
    robot: &urdf_rs::Robot,
    lines: &Lines,
    link_frames: &[(usize, Se3)],
    dir: Option<&Path>,
) -> Result<Vec<Collider>, ModelError> {
    let mut out = Vec::new();
    for (link, &(body, frame)) in robot.links.iter().zip(link_frames) {
        for (index, c) in link.collision.iter().enumerate() {
            let bad = |why: String| ModelError::BadGeometry {
                link: link.name.clone(),
                index,
                why,
                line: lines.link(&link.name),
            };
            if !all_finite(&c.origin) {
                return Err(bad("its origin is not finite".into()));
            }
            out.push(Collider {
                link: link.name.clone(),
                index,
                body,
                placement: frame.compose(&pose(&c.origin)),
                shape: shape(&c.geometry, dir).map_err(bad)?,
            });
        }
    }
    Ok(out)
}

/// A URDF geometry as a [`Shape`], every size finite and > 0.
fn shape(g: &urdf_rs::Geometry, dir: Option<&Path>) -> Result<Shape, String> {
    use urdf_rs::Geometry;
    let positive = |what: &str, x: f64| {
        if x > 0.0 && x.is_finite() {
            Ok(x)
        } else {
            Err(format!("its {what} is {x} m; it must be finite and > 0"))
        }
    };
    Ok(match g {
        Geometry::Box { size } => Shape::Box {
            size: Vector3::new(
                positive("box size x", size[0])?,
                positive("box size y", size[1])?,
                positive("box size z", size[2])?,
            ),
        },
        Geometry::Cylinder { radius, length } => Shape::Cylinder {
            radius: positive("cylinder radius", *radius)?,
            length: positive("cylinder length", *length)?,
        },
        Geometry::Capsule { radius, length } => Shape::Capsule {
            radius: positive("capsule radius", *radius)?,
            length: positive("capsule length", *length)?,
        },
        Geometry::Sphere { radius } => Shape::Sphere {
            radius: positive("sphere radius", *radius)?,
        },
        Geometry::Mesh { filename, scale } => {
            let scale = scale.map_or(Vector3::repeat(1.0), |s| Vector3::new(s[0], s[1], s[2]));
            if !scale.iter().all(|&x| x > 0.0 && x.is_finite()) {
                return Err(format!(
                    "its mesh '{filename}' has the scale {scale:?}; each factor must be finite and > 0"
                ));
            }
            let path = mesh_path(filename, dir)?;
            Shape::Convex {
                points: convex_hull(&path, &scale)
                    .map_err(|why| format!("its mesh {}: {why}", path.display()))?,
            }
        }
    })
}

/// Where the mesh `filename` of a URDF in `dir` is.
fn mesh_path(filename: &str, dir: Option<&Path>) -> Result<PathBuf, String> {
    if let Some(absolute) = filename.strip_prefix("file://") {
        return Ok(PathBuf::from(absolute));
    }
    let Some(dir) = dir else {
        return Err(format!(
            "it is the mesh '{filename}', and URDF text read without its file has no folder to find it in"
        ));
    };
    let Some(rest) = filename.strip_prefix("package://") else {
        return Ok(dir.join(filename));
    };
    let (package, inside) = rest.split_once('/').unwrap_or((rest, ""));
    for ancestor in dir.ancestors() {
        if ancestor.file_name().is_some_and(|n| n == package) {
            return Ok(ancestor.join(inside));
        }
        let child = ancestor.join(package);
        if child.is_dir() {
            return Ok(child.join(inside));
        }
    }
    Err(format!(
        "its mesh '{filename}': no folder named '{package}' at or above {}",
        dir.display()
    ))
}

/// The convex hull of the STL file at `path`, scaled per axis, as its
/// vertices [m].
fn convex_hull(path: &Path, scale: &Vector3<f64>) -> Result<Vec<Vector3<f64>>, String> {
    let mut file = std::fs::File::open(path).map_err(|e| format!("unable to open it: {e}"))?;
    let mesh = stl_io::read_stl(&mut file)
        .map_err(|e| format!("not an STL file rfsr can read (ASCII or binary): {e}"))?;
    let points: Vec<parry3d_f64::math::Vector> = mesh
        .vertices
        .iter()
        .map(|v| {
            let [x, y, z] = v.0.map(f64::from);
            parry3d_f64::math::Vector::new(x * scale.x, y * scale.y, z * scale.z)
        })
        .collect();
    if !points.iter().all(|p| p.is_finite()) {
        return Err("a vertex is not finite".into());
    }
    let flat = || {
        format!(
            "its {} vertices have no convex hull with a volume (fewer than 4, or all in one plane)",
            points.len()
        )
    };
    let hull = parry3d_f64::shape::ConvexPolyhedron::from_convex_hull(&points).ok_or_else(flat)?;
    // parry returns the polygon of a flat set: its volume is 0 (relative to
    // its size cubed).
    let volume = parry3d_f64::shape::Shape::mass_properties(&hull, 1.0).mass();
    let size = hull.local_aabb().extents().length();
    if volume.is_nan() || volume <= 1e-9 * size.powi(3) {
        return Err(flat());
    }
    Ok(hull
        .points()
        .iter()
        .map(|p| Vector3::new(p.x, p.y, p.z))
        .collect())
}
