//! Momentum, centre of mass and kinetic energy (after
//! [`forward_kinematics_velocity`](super::forward_kinematics_velocity)).

use super::Data;
use crate::model::Model;
use crate::spatial::Force;
use nalgebra::Vector3;

/// Total spatial momentum about the world origin, world axes: `[kg m/s; kg m^2/s]`.
/// Constant when no external wrench acts (whatever the internal joint torques).
pub fn spatial_momentum(model: &Model, data: &Data) -> Force {
    let mut h = Force::zero();
    for i in 0..model.bodies.len() {
        h += data.o_inertia[i].mul_motion(&data.v[i]);
    }
    h
}

/// Centre of mass of the whole robot in the world [m].
pub fn center_of_mass(model: &Model, data: &Data) -> Vector3<f64> {
    let mut sum = Vector3::zeros();
    for inertia in &data.o_inertia[..model.bodies.len()] {
        sum += inertia.com * inertia.mass;
    }
    sum / model.total_mass()
}

/// Centroidal momentum: linear momentum [kg m/s] and angular momentum about the
/// centre of mass [kg m^2/s], world axes. Returns `(com [m], momentum)`.
pub fn centroidal_momentum(model: &Model, data: &Data) -> (Vector3<f64>, Force) {
    let com = center_of_mass(model, data);
    let h = spatial_momentum(model, data);
    (com, Force::new(h.lin, h.ang - com.cross(&h.lin)))
}

/// Kinetic energy [J].
pub fn kinetic_energy(model: &Model, data: &Data) -> f64 {
    (0..model.bodies.len())
        .map(|i| data.o_inertia[i].kinetic_energy(&data.v[i]))
        .sum()
}
