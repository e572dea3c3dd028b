//! The robot's collision pairs as the environment's roles define them: the
//! base side is the root body and the wheels, the arm everything else, the
//! home pose the config's `reset.home_joints`.

use super::Roles;
use crate::collision::CollisionSet;
use crate::dynamics::{forward_kinematics, Data};
use crate::model::{Collider, Model};

/// The collision set of `model` with these roles, the pairs that touch at
/// the home joint angles (`home`, [rad], arm order) left out, and the
/// client's colliders (its frame's) if it has a body.
pub fn collision_set(
    model: &Model,
    roles: &Roles,
    home: &[f64],
    client: &[Collider],
) -> CollisionSet {
    let mut base_side = vec![false; model.bodies.len()];
    base_side[0] = true;
    for &joint in &roles.joints[..roles.wheels] {
        base_side[joint + 1] = true;
    }
    let mut q = model.neutral();
    for (&joint, &angle) in roles.arm().iter().zip(home) {
        q[model.bodies[joint + 1].idx_q] = angle;
    }
    let mut data = Data::new(model);
    forward_kinematics(model, &mut data, q.as_slice());
    CollisionSet::new(model, &base_side, client, &data.o_m_i)
}
