//! The moving target (`[target]`): a grasp fixture on a client body that
//! drifts at a constant velocity and spins at a constant rate about an axis
//! through its centre. Owns [`TargetMotion`] (one episode's motion, drawn at
//! reset) and its closed-form pose and twist at any time: the client's centre
//! moves as `c(t) = c₀ + u t`, the body turns by `R(t) = exp(t ω)`, and the
//! fixture sits at `c(t) + R(t) r₀` with orientation `R(t) R₀` (`r₀ ⊥ ω`, so
//! the fixture point moves on a circle of radius `|r₀|` about the drifting
//! axis, as a handle on a tumbling satellite does). Every vector is in the
//! world frame.

use crate::config::{MotionDraw, TargetSection};
use nalgebra::{UnitQuaternion, Vector3};
use rand::Rng;

/// One episode's target motion.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TargetMotion {
    /// The client body's centre at t = 0 [m, world].
    pub centre: [f64; 3],
    /// Drift velocity of the centre [m/s, world].
    pub drift: [f64; 3],
    /// Spin: axis times rate [rad/s, world].
    pub spin: [f64; 3],
    /// The fixture relative to the centre at t = 0 [m, world] (normal to the
    /// spin without a client body).
    pub offset: [f64; 3],
    /// The fixture's orientation at t = 0, quaternion (x, y, z, w), world.
    pub rotation: [f64; 4],
}

/// A uniformly random unit vector.
pub(crate) fn random_direction(rng: &mut impl Rng) -> Vector3<f64> {
    loop {
        let v = Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        );
        let n = v.norm();
        if n > 1e-3 && n <= 1.0 {
            return v / n;
        }
    }
}

impl TargetMotion {
    /// Draws a motion whose fixture is at `position` [m] with `rotation` at
    /// t = 0, from `config`'s ranges. Draw order: drift direction and speed,
    /// spin axis and rate, the offset's direction about the axis. With a
    /// client body, `lever` [m] is its centre's distance from the fixture
    /// along the approach axis (the tool's x at the target): the centre is
    /// there, whatever the spin axis (the offset's direction is still drawn,
    /// and not used).
    pub fn draw(
        config: &TargetSection,
        position: Vector3<f64>,
        rotation: UnitQuaternion<f64>,
        lever: Option<f64>,
        rng: &mut impl Rng,
    ) -> TargetMotion {
        let mut magnitude = |max: f64| match config.draw {
            _ if max == 0.0 => 0.0,
            MotionDraw::Uniform => rng.random_range(0.0..=max),
            MotionDraw::Max => max,
        };
        let speed = magnitude(config.drift_speed);
        let rate = magnitude(config.spin_rate.to_radians());
        let drift = random_direction(rng) * speed;
        let axis = random_direction(rng);
        // A direction normal to the axis, uniform about it.
        let helper = if axis.x.abs() < 0.9 {
            Vector3::x()
        } else {
            Vector3::y()
        };
        let e1 = axis.cross(&helper).normalize();
        let e2 = axis.cross(&e1);
        let angle = rng.random_range(0.0..std::f64::consts::TAU);
        let offset = match lever {
            Some(l) => -(rotation * Vector3::x()) * l,
            None => (e1 * angle.cos() + e2 * angle.sin()) * config.spin_radius,
        };
        let q = rotation.coords;
        TargetMotion {
            centre: (position - offset).into(),
            drift: drift.into(),
            spin: (axis * rate).into(),
            offset: offset.into(),
            rotation: [q.x, q.y, q.z, q.w],
        }
    }

    /// The body's rotation from t = 0 to `t` [s].
    fn turn(&self, t: f64) -> UnitQuaternion<f64> {
        UnitQuaternion::from_scaled_axis(Vector3::from(self.spin) * t)
    }

    /// The fixture's pose at `t` [s]: position [m] and orientation, world.
    pub fn pose_at(&self, t: f64) -> (Vector3<f64>, UnitQuaternion<f64>) {
        let turn = self.turn(t);
        let [x, y, z, w] = self.rotation;
        let r0 = UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(w, x, y, z));
        let position = Vector3::from(self.centre)
            + Vector3::from(self.drift) * t
            + turn * Vector3::from(self.offset);
        (position, turn * r0)
    }

    /// The client body's centre at `t` [s] [m, world].
    pub fn centre_at(&self, t: f64) -> Vector3<f64> {
        Vector3::from(self.centre) + Vector3::from(self.drift) * t
    }

    /// The fixture's twist at `t` [s]: its point's linear velocity [m/s] and
    /// the body's angular velocity [rad/s], world.
    pub fn velocity_at(&self, t: f64) -> (Vector3<f64>, Vector3<f64>) {
        let spin = Vector3::from(self.spin);
        let arm = self.turn(t) * Vector3::from(self.offset);
        (Vector3::from(self.drift) + spin.cross(&arm), spin)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn moving() -> TargetSection {
        TargetSection {
            drift_speed: 0.02,
            spin_rate: 5.0,
            spin_radius: 0.1,
            draw: MotionDraw::Uniform,
        }
    }

    /// The twist is the pose's time derivative (central differences, 1e-8),
    /// the fixture starts where it was drawn, keeps its distance from the
    /// drifting axis, and the draws stay within their ranges.
    #[test]
    fn twist_is_the_derivative_of_the_pose() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for _ in 0..50 {
            let p0 = Vector3::new(-0.25, 0.6, 1.25);
            let r0 = UnitQuaternion::from_scaled_axis(Vector3::new(0.3, -0.2, 0.1));
            let m = TargetMotion::draw(&moving(), p0, r0, None, &mut rng);
            let (p, r) = m.pose_at(0.0);
            assert!((p - p0).norm() < 1e-12 && r.angle_to(&r0) < 1e-12);
            assert!(Vector3::from(m.drift).norm() <= 0.02);
            assert!(Vector3::from(m.spin).norm() <= 5f64.to_radians() + 1e-15);
            for t in [0.0, 1.3, 7.9] {
                let h = 1e-5;
                let (pp, rp) = m.pose_at(t + h);
                let (pm, rm) = m.pose_at(t - h);
                let (v, w) = m.velocity_at(t);
                assert!(((pp - pm) / (2.0 * h) - v).norm() < 1e-8);
                let w_fd = (rp * rm.inverse()).scaled_axis() / (2.0 * h);
                assert!((w_fd - w).norm() < 1e-8);
                let (p, _) = m.pose_at(t);
                let centre = Vector3::from(m.centre) + Vector3::from(m.drift) * t;
                let axis = Vector3::from(m.spin).normalize();
                let radial = (p - centre) - axis * axis.dot(&(p - centre));
                assert!((radial.norm() - 0.1).abs() < 1e-12);
            }
        }
    }

    /// `"max"` puts speed and rate at their maxima.
    #[test]
    fn max_draw_is_at_the_maxima() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        let c = TargetSection {
            draw: MotionDraw::Max,
            ..moving()
        };
        let m = TargetMotion::draw(
            &c,
            Vector3::zeros(),
            UnitQuaternion::identity(),
            None,
            &mut rng,
        );
        assert!((Vector3::from(m.drift).norm() - 0.02).abs() < 1e-15);
        assert!((Vector3::from(m.spin).norm() - 5f64.to_radians()).abs() < 1e-15);
    }
}
