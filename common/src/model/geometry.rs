//! Collision geometry: each link's URDF `<collision>` elements as convex
//! shapes fixed to the model's bodies, in the bodies' frames.
//!
//! A shape's own frame is the `<collision>`'s `<origin>` in its link; the
//! collider stores it in the frame of the body the link is merged into, so
//! the world pose of a collider is `oMi[body] * placement`. Boxes are centred
//! on their frame, cylinders and capsules run along its z axis (URDF's
//! convention, and Pinocchio's and coal's). Meshes are not read: a mesh is an
//! error naming its link, so that no surface is silently left out.

use super::{all_finite, pose, Lines, ModelError};
use crate::spatial::Se3;
use nalgebra::Vector3;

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
}

impl Shape {
    /// The radius of the smallest sphere about the frame's origin that holds
    /// the shape [m]: the collision layer's broad phase.
    pub fn bounding_radius(&self) -> f64 {
        match *self {
            Shape::Box { size } => 0.5 * size.norm(),
            Shape::Cylinder { radius, length } => radius.hypot(0.5 * length),
            Shape::Capsule { radius, length } => radius + 0.5 * length,
            Shape::Sphere { radius } => radius,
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
/// is link `l`'s body and its frame in that body.
pub(super) fn colliders(
    robot: &urdf_rs::Robot,
    lines: &Lines,
    link_frames: &[(usize, Se3)],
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
                shape: shape(&c.geometry).map_err(bad)?,
            });
        }
    }
    Ok(out)
}

/// A URDF geometry as a [`Shape`], every size finite and > 0.
fn shape(g: &urdf_rs::Geometry) -> Result<Shape, String> {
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
        Geometry::Mesh { filename, .. } => {
            return Err(format!(
                "it is the mesh '{filename}': rfsr reads boxes, cylinders, capsules and spheres as collision geometry, not meshes"
            ))
        }
    })
}
