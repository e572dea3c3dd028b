//! The client body (`[client]`): the bus and its solar panels as colliders
//! in the client's frame, and that frame in the world from the fixture's
//! pose. The client's frame has its origin at the bus's centre, z along the
//! fixture's approach axis (the tool's x at the target) and x along the
//! tool's y there; the fixture is `standoff` in front of the bus's -z face.

use crate::config::ClientSection;
use crate::model::{Collider, Shape};
use crate::spatial::Se3;
use nalgebra::{Matrix3, UnitQuaternion, Vector3};

/// The client's axes in the fixture's frame (columns): client x = fixture
/// y, client y = fixture z, client z = fixture x (the approach axis).
const CLIENT_IN_FIXTURE: Matrix3<f64> = Matrix3::new(0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0);

/// A client with a body.
#[derive(Clone, Debug, PartialEq)]
pub struct ClientBody {
    /// The bus, then the panels (if any), in the client's frame.
    pub colliders: Vec<Collider>,
    /// The bus's centre from the fixture along the approach axis [m].
    pub lever: f64,
}

impl ClientBody {
    /// The body `config` describes; `None` without one.
    pub fn new(config: &ClientSection) -> Option<ClientBody> {
        if !config.has_body() {
            return None;
        }
        let size = Vector3::from(config.size);
        let part = |name: &str, index, trans: Vector3<f64>, size| Collider {
            link: name.into(),
            index,
            body: 0,
            placement: Se3::new(Matrix3::identity(), trans),
            shape: Shape::Box { size },
        };
        let mut colliders = vec![part("client_bus", 0, Vector3::zeros(), size)];
        if config.panel_span > 0.0 {
            let length = 0.5 * (config.panel_span - size.y);
            let panel = Vector3::new(config.panel_width, length, config.panel_thickness);
            for (k, side) in [1.0, -1.0].into_iter().enumerate() {
                let at = Vector3::new(0.0, side * 0.5 * (size.y + length), 0.0);
                colliders.push(part("client_panel", k, at, panel));
            }
        }
        Some(ClientBody {
            colliders,
            lever: 0.5 * size.z + config.standoff,
        })
    }

    /// The body's boxes (the bus, then the panels): each one's placement in
    /// the client's frame and its half edge lengths [m].
    pub fn boxes(&self) -> impl Iterator<Item = (Se3, Vector3<f64>)> + '_ {
        self.colliders.iter().filter_map(|c| match &c.shape {
            Shape::Box { size } => Some((c.placement, size / 2.0)),
            _ => None,
        })
    }

    /// The client's frame in the world when the fixture is at `position`
    /// [m, world] with the tool orientation `rotation` (world).
    pub fn frame(&self, position: &Vector3<f64>, rotation: &UnitQuaternion<f64>) -> Se3 {
        let r = rotation.to_rotation_matrix().into_inner();
        let approach = r.column(0).into_owned();
        Se3::new(r * CLIENT_IN_FIXTURE, position + approach * self.lever)
    }
}
