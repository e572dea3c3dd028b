//! Floating-base rigid-body dynamics on a [`Model`](crate::Model), in Pinocchio's
//! conventions (see [`crate::model`]): forward kinematics and frame Jacobians,
//! RNEA (inverse dynamics), CRBA (mass matrix), ABA (forward dynamics), momentum
//! and kinetic energy, a plastic grasp's joining impulse, and integration on the configuration manifold. All
//! algorithms write into a preallocated [`Data`] and allocate nothing.

mod aba;
mod crba;
mod data;
mod grasp;
mod kinematics;
mod momentum;
mod rnea;

pub use aba::aba;
pub use crba::{crba, crba_from_placements};
pub use data::Data;
pub use grasp::{add_generalized_force, FreeBody, GraspError, Joining};
pub use kinematics::{
    base_placement, base_rotation, difference, forward_kinematics, forward_kinematics_like,
    forward_kinematics_velocity, frame_jacobian, frame_placement, frame_velocity, integrate,
    integrate_in_place, joint_motion, ReferenceFrame,
};
pub use momentum::{center_of_mass, centroidal_momentum, kinetic_energy, spatial_momentum};
pub use rnea::{nonlinear_effects, rnea};
