//! Spatial (6-D) algebra in Pinocchio's conventions, on nalgebra fixed-size types.
//!
//! Owns rigid transforms ([`Se3`]), twists ([`Motion`]), wrenches ([`Force`]) and
//! rigid-body inertias ([`Inertia`]), with the operations the dynamics algorithms
//! need. Ordering is *linear first*: a motion is `[v (m/s); ω (rad/s)]`, a force is
//! `[f (N); n (N m)]`, both expressed in some frame named by the caller. A transform
//! `a_m_b` maps coordinates of frame `b` into frame `a`: `p_a = R p_b + t`.
//! Everything here is `Copy` and allocation-free.

use nalgebra::{Matrix3, Matrix6, UnitQuaternion, Vector3, Vector6};

/// The skew-symmetric matrix `[x]` with `[x] y = x × y`.
#[inline]
pub fn skew(x: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -x.z, x.y, x.z, 0.0, -x.x, -x.y, x.x, 0.0)
}

/// Rotation matrix about a unit `axis` by `angle` [rad]:
/// `R = c I + s [a] + (1 - c) a aᵀ` (Rodrigues), entry by entry.
#[inline]
pub fn axis_angle(axis: &Vector3<f64>, angle: f64) -> Matrix3<f64> {
    let (s, c) = angle.sin_cos();
    let t = 1.0 - c;
    let (x, y, z) = (axis.x, axis.y, axis.z);
    Matrix3::new(
        c + t * x * x,
        t * x * y - s * z,
        t * x * z + s * y,
        t * x * y + s * z,
        c + t * y * y,
        t * y * z - s * x,
        t * x * z - s * y,
        t * y * z + s * x,
        c + t * z * z,
    )
}

/// The unit quaternion of a rotation matrix (Shepperd's direct method; the
/// matrix must already be a rotation, as every `Se3::rot` here is).
#[inline]
pub fn quaternion_of(rot: &Matrix3<f64>) -> UnitQuaternion<f64> {
    UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_matrix_unchecked(*rot))
}

/// Rotation matrix from roll-pitch-yaw [rad] as URDF defines it: `Rz(y) Ry(p) Rx(r)`.
pub fn rpy(roll: f64, pitch: f64, yaw: f64) -> Matrix3<f64> {
    *nalgebra::Rotation3::from_euler_angles(roll, pitch, yaw).matrix()
}

/// A rigid transform `a_m_b`: rotation `rot` (columns = axes of `b` in `a`) and
/// translation `trans` [m] (origin of `b` in `a` coordinates).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Se3 {
    /// Rotation matrix, frame `b` to frame `a`.
    pub rot: Matrix3<f64>,
    /// Origin of `b` expressed in `a` [m].
    pub trans: Vector3<f64>,
}

impl Default for Se3 {
    fn default() -> Self {
        Self::identity()
    }
}

impl Se3 {
    /// The identity transform.
    pub fn identity() -> Self {
        Self {
            rot: Matrix3::identity(),
            trans: Vector3::zeros(),
        }
    }

    /// From a rotation matrix and a translation [m].
    pub fn new(rot: Matrix3<f64>, trans: Vector3<f64>) -> Self {
        Self { rot, trans }
    }

    /// From a unit quaternion and a translation [m].
    pub fn from_quaternion(q: &UnitQuaternion<f64>, trans: Vector3<f64>) -> Self {
        Self {
            rot: *q.to_rotation_matrix().matrix(),
            trans,
        }
    }

    /// `self * other`: `a_m_b * b_m_c = a_m_c`.
    #[inline]
    pub fn compose(&self, other: &Se3) -> Se3 {
        Se3 {
            rot: self.rot * other.rot,
            trans: self.rot * other.trans + self.trans,
        }
    }

    /// The inverse transform `b_m_a`.
    #[inline]
    pub fn inverse(&self) -> Se3 {
        let rt = self.rot.transpose();
        Se3 {
            rot: rt,
            trans: -(rt * self.trans),
        }
    }

    /// `self.inverse() * other`, without forming the inverse.
    #[inline]
    pub fn inv_compose(&self, other: &Se3) -> Se3 {
        let rt = self.rot.transpose();
        Se3 {
            rot: rt * other.rot,
            trans: rt * (other.trans - self.trans),
        }
    }

    /// Maps a point of `b` into `a` [m].
    #[inline]
    pub fn act_point(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.rot * p + self.trans
    }

    /// Motion in `b` to the same motion in `a`.
    #[inline]
    pub fn act_motion(&self, m: &Motion) -> Motion {
        let ang = self.rot * m.ang;
        Motion {
            lin: self.rot * m.lin + self.trans.cross(&ang),
            ang,
        }
    }

    /// Motion in `a` to the same motion in `b`.
    #[inline]
    pub fn inv_act_motion(&self, m: &Motion) -> Motion {
        let rt = self.rot.transpose();
        Motion {
            lin: rt * (m.lin - self.trans.cross(&m.ang)),
            ang: rt * m.ang,
        }
    }

    /// Force in `b` to the same force in `a`.
    #[inline]
    pub fn act_force(&self, f: &Force) -> Force {
        let lin = self.rot * f.lin;
        Force {
            lin,
            ang: self.rot * f.ang + self.trans.cross(&lin),
        }
    }

    /// Force in `a` to the same force in `b`.
    #[inline]
    pub fn inv_act_force(&self, f: &Force) -> Force {
        let rt = self.rot.transpose();
        Force {
            lin: rt * f.lin,
            ang: rt * (f.ang - self.trans.cross(&f.lin)),
        }
    }

    /// Inertia in `b` to the same inertia in `a`.
    #[inline]
    pub fn act_inertia(&self, i: &Inertia) -> Inertia {
        Inertia {
            mass: i.mass,
            com: self.act_point(&i.com),
            rot_inertia: self.rot * i.rot_inertia * self.rot.transpose(),
        }
    }

    /// The 6x6 motion transform matrix `aXb` (maps `[v; ω]` of `b` to `a`).
    pub fn motion_matrix(&self) -> Matrix6<f64> {
        let mut x = Matrix6::zeros();
        x.fixed_view_mut::<3, 3>(0, 0).copy_from(&self.rot);
        x.fixed_view_mut::<3, 3>(3, 3).copy_from(&self.rot);
        x.fixed_view_mut::<3, 3>(0, 3)
            .copy_from(&(skew(&self.trans) * self.rot));
        x
    }

    /// Transforms an articulated (any symmetric 6x6 spatial) inertia from `b` to `a`:
    /// `aX*b · I · bXa`, by 3x3 blocks (no 6x6 products).
    #[inline]
    pub fn act_inertia_matrix(&self, ib: &Matrix6<f64>) -> Matrix6<f64> {
        let r = &self.rot;
        let rt = r.transpose();
        let a = r * ib.fixed_view::<3, 3>(0, 0) * rt;
        let b = r * ib.fixed_view::<3, 3>(0, 3) * rt;
        let c = r * ib.fixed_view::<3, 3>(3, 3) * rt;
        let px = skew(&self.trans);
        // With T = [[I, -[p]], [0, I]] on the motion side: T^T I_rot T.
        let b2 = b - a * px;
        let c2 = c + px * b - b.transpose() * px - px * a * px;
        let mut out = Matrix6::zeros();
        out.fixed_view_mut::<3, 3>(0, 0).copy_from(&a);
        out.fixed_view_mut::<3, 3>(0, 3).copy_from(&b2);
        out.fixed_view_mut::<3, 3>(3, 0).copy_from(&b2.transpose());
        out.fixed_view_mut::<3, 3>(3, 3).copy_from(&c2);
        out
    }

    /// SE(3) exponential of a twist `ξ = [v; ω]` (unit time): the transform reached
    /// by moving with constant body-frame velocity `ξ` for 1 s.
    pub fn exp(xi: &Motion) -> Se3 {
        let w = xi.ang;
        let theta2 = w.norm_squared();
        let theta = theta2.sqrt();
        let wx = skew(&w);
        let wx2 = wx * wx;
        // Series below ~1e-4 rad keep full precision where the closed forms cancel.
        let (a, b, c) = if theta < 1e-4 {
            (
                1.0 - theta2 / 6.0,
                0.5 - theta2 / 24.0,
                1.0 / 6.0 - theta2 / 120.0,
            )
        } else {
            let (s, co) = theta.sin_cos();
            (
                s / theta,
                (1.0 - co) / theta2,
                (theta - s) / (theta2 * theta),
            )
        };
        let rot = Matrix3::identity() + wx * a + wx2 * b;
        let v = Matrix3::identity() + wx * b + wx2 * c;
        Se3 {
            rot,
            trans: v * xi.lin,
        }
    }

    /// SE(3) logarithm, the inverse of [`Se3::exp`] for rotations below π.
    pub fn log(&self) -> Motion {
        let rq = quaternion_of(&self.rot);
        let w = rq.scaled_axis();
        let theta2 = w.norm_squared();
        let theta = theta2.sqrt();
        let wx = skew(&w);
        let coef = if theta < 1e-4 {
            1.0 / 12.0 + theta2 / 720.0
        } else {
            let (s, c) = theta.sin_cos();
            (1.0 - theta * s / (2.0 * (1.0 - c))) / theta2
        };
        let vinv = Matrix3::identity() - wx * 0.5 + wx * wx * coef;
        Motion {
            lin: vinv * self.trans,
            ang: w,
        }
    }
}

/// A spatial motion (twist or spatial acceleration): `lin` [m/s or m/s^2] is the
/// velocity of the frame's origin, `ang` [rad/s or rad/s^2], both in that frame.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Motion {
    /// Linear part [m/s] (or [m/s^2]).
    pub lin: Vector3<f64>,
    /// Angular part [rad/s] (or [rad/s^2]).
    pub ang: Vector3<f64>,
}

/// A spatial force (wrench or momentum): `lin` [N or kg m/s], `ang` [N m or
/// kg m^2/s] about the frame's origin, both in that frame.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Force {
    /// Linear part [N] (or [kg m/s]).
    pub lin: Vector3<f64>,
    /// Angular part about the origin [N m] (or [kg m^2/s]).
    pub ang: Vector3<f64>,
}

/// The vector-space side shared by motions and forces: construction, conversion
/// to and from `[lin; ang]` 6-vectors, sums and scaling.
macro_rules! spatial_vector {
    ($t:ident) => {
        impl $t {
            /// The zero vector.
            pub fn zero() -> Self {
                Self::default()
            }

            /// From linear and angular parts.
            pub fn new(lin: Vector3<f64>, ang: Vector3<f64>) -> Self {
                Self { lin, ang }
            }

            /// From a `[lin; ang]` 6-vector.
            #[inline]
            pub fn from_vector(v: &Vector6<f64>) -> Self {
                Self {
                    lin: v.fixed_rows::<3>(0).into(),
                    ang: v.fixed_rows::<3>(3).into(),
                }
            }

            /// As a `[lin; ang]` 6-vector.
            #[inline]
            pub fn to_vector(&self) -> Vector6<f64> {
                Vector6::new(
                    self.lin.x, self.lin.y, self.lin.z, self.ang.x, self.ang.y, self.ang.z,
                )
            }
        }

        impl std::ops::Add for $t {
            type Output = $t;
            #[inline]
            fn add(self, o: $t) -> $t {
                $t {
                    lin: self.lin + o.lin,
                    ang: self.ang + o.ang,
                }
            }
        }

        impl std::ops::AddAssign for $t {
            #[inline]
            fn add_assign(&mut self, o: $t) {
                self.lin += o.lin;
                self.ang += o.ang;
            }
        }

        impl std::ops::Sub for $t {
            type Output = $t;
            #[inline]
            fn sub(self, o: $t) -> $t {
                $t {
                    lin: self.lin - o.lin,
                    ang: self.ang - o.ang,
                }
            }
        }

        impl std::ops::Mul<f64> for $t {
            type Output = $t;
            #[inline]
            fn mul(self, s: f64) -> $t {
                $t {
                    lin: self.lin * s,
                    ang: self.ang * s,
                }
            }
        }
    };
}

spatial_vector!(Motion);
spatial_vector!(Force);

impl Motion {
    /// Motion cross product `self × m` (the Lie bracket of se(3)).
    #[inline]
    pub fn cross(&self, m: &Motion) -> Motion {
        Motion {
            lin: self.ang.cross(&m.lin) + self.lin.cross(&m.ang),
            ang: self.ang.cross(&m.ang),
        }
    }

    /// Dual cross product `self ×* f` (how a force changes in a moving frame).
    #[inline]
    pub fn cross_force(&self, f: &Force) -> Force {
        Force {
            lin: self.ang.cross(&f.lin),
            ang: self.ang.cross(&f.ang) + self.lin.cross(&f.lin),
        }
    }

    /// Power `self · f` [W] of a force on this motion.
    #[inline]
    pub fn dot(&self, f: &Force) -> f64 {
        self.lin.dot(&f.lin) + self.ang.dot(&f.ang)
    }
}

/// Rigid-body spatial inertia: `mass` [kg], centre of mass `com` [m] and rotational
/// inertia about the CoM `rot_inertia` [kg m^2], all in the body's frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Inertia {
    /// Mass [kg].
    pub mass: f64,
    /// Centre of mass in the body frame [m].
    pub com: Vector3<f64>,
    /// Rotational inertia about the CoM, body-frame axes [kg m^2].
    pub rot_inertia: Matrix3<f64>,
}

impl Default for Inertia {
    fn default() -> Self {
        Self::zero()
    }
}

impl Inertia {
    /// The inertia of nothing.
    pub fn zero() -> Self {
        Self {
            mass: 0.0,
            com: Vector3::zeros(),
            rot_inertia: Matrix3::zeros(),
        }
    }

    /// `I v`: the momentum [kg m/s; kg m^2/s] of a body moving with `v`.
    #[inline]
    pub fn mul_motion(&self, v: &Motion) -> Force {
        // Velocity of the CoM, then momentum about the CoM shifted to the origin.
        let lin = (v.lin + v.ang.cross(&self.com)) * self.mass;
        Force {
            lin,
            ang: self.rot_inertia * v.ang + self.com.cross(&lin),
        }
    }

    /// The sum of two inertias expressed in the same frame (parallel-axis theorem:
    /// each part's CoM tensor shifted by `m (|d|² I - d dᵀ)`).
    #[inline]
    pub fn add(&self, o: &Inertia) -> Inertia {
        let mass = self.mass + o.mass;
        if mass == 0.0 {
            return Inertia::zero();
        }
        let com = (self.com * self.mass + o.com * o.mass) / mass;
        // Both shifts at once: Σ m_k (|d_k|² I - d_k d_kᵀ) with d_k = c_k - c.
        let (d1, d2) = (self.com - com, o.com - com);
        let (m1, m2) = (self.mass, o.mass);
        let diag = m1 * d1.norm_squared() + m2 * d2.norm_squared();
        let outer = d1 * (d1.transpose() * m1) + d2 * (d2.transpose() * m2);
        let shift = Matrix3::from_diagonal_element(diag) - outer;
        Inertia {
            mass,
            com,
            rot_inertia: self.rot_inertia + o.rot_inertia + shift,
        }
    }

    /// The 6x6 matrix with `[f; n] = M [v; ω]`.
    pub fn to_matrix(&self) -> Matrix6<f64> {
        let m = self.mass;
        let cx = skew(&self.com);
        let mut out = Matrix6::zeros();
        out.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&(Matrix3::identity() * m));
        out.fixed_view_mut::<3, 3>(0, 3).copy_from(&(cx * -m));
        out.fixed_view_mut::<3, 3>(3, 0).copy_from(&(cx * m));
        out.fixed_view_mut::<3, 3>(3, 3)
            .copy_from(&(self.rot_inertia - cx * cx * m));
        out
    }

    /// Kinetic energy `½ vᵀ I v` [J] of a body moving with `v`.
    #[inline]
    pub fn kinetic_energy(&self, v: &Motion) -> f64 {
        0.5 * v.dot(&self.mul_motion(v))
    }
}

/// A spatial inertia stored about the frame's *origin*: mass [kg], first moment
/// `h = m c` [kg m] and rotational inertia about the origin `I_O = I_c - m [c]²`
/// [kg m^2]. Sums of bodies in one frame are plain component sums, which makes it
/// the form for composite inertias.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct InertiaSum {
    /// Mass [kg].
    pub mass: f64,
    /// First moment of mass `m c` [kg m].
    pub first_moment: Vector3<f64>,
    /// Rotational inertia about the origin [kg m^2].
    pub origin_inertia: Matrix3<f64>,
}

impl InertiaSum {
    /// `I v` [kg m/s; kg m^2/s].
    #[inline]
    pub fn mul_motion(&self, v: &Motion) -> Force {
        Force {
            lin: v.lin * self.mass - self.first_moment.cross(&v.ang),
            ang: self.origin_inertia * v.ang + self.first_moment.cross(&v.lin),
        }
    }

    /// Back to CoM form (the robot's total: mass > 0).
    pub fn to_inertia(&self) -> Inertia {
        let com = self.first_moment / self.mass;
        let shift = Matrix3::from_diagonal_element(com.norm_squared()) - com * com.transpose();
        Inertia {
            mass: self.mass,
            com,
            rot_inertia: self.origin_inertia - shift * self.mass,
        }
    }
}

impl From<&Inertia> for InertiaSum {
    #[inline]
    fn from(i: &Inertia) -> InertiaSum {
        let c = i.com;
        let shift = Matrix3::from_diagonal_element(c.norm_squared()) - c * c.transpose();
        InertiaSum {
            mass: i.mass,
            first_moment: c * i.mass,
            origin_inertia: i.rot_inertia + shift * i.mass,
        }
    }
}

impl std::ops::AddAssign<&InertiaSum> for InertiaSum {
    #[inline]
    fn add_assign(&mut self, o: &InertiaSum) {
        self.mass += o.mass;
        self.first_moment += o.first_moment;
        self.origin_inertia += o.origin_inertia;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use proptest::prelude::*;

    fn v3() -> impl Strategy<Value = Vector3<f64>> {
        (-2.0..2.0f64, -2.0..2.0f64, -2.0..2.0f64).prop_map(|(x, y, z)| Vector3::new(x, y, z))
    }

    fn se3() -> impl Strategy<Value = Se3> {
        (v3(), v3()).prop_map(|(w, t)| Se3::new(*nalgebra::Rotation3::new(w).matrix(), t))
    }

    proptest! {
        /// Tolerance 1e-12: all identities are exact up to rounding of O(1) values.
        #[test]
        fn transforms_match_6x6_matrices(x in se3(), a in v3(), b in v3(), m in 0.1..5.0f64, c in v3()) {
            let mo = Motion::new(a, b);
            let xm = x.motion_matrix();
            assert_relative_eq!(x.act_motion(&mo).to_vector(), xm * mo.to_vector(), epsilon = 1e-12);
            assert_relative_eq!(x.inv_act_motion(&x.act_motion(&mo)).to_vector(), mo.to_vector(), epsilon = 1e-12);
            let f = Force::new(b, a);
            // Force transform is the inverse transpose of the motion transform.
            let xf = xm.try_inverse().unwrap().transpose();
            assert_relative_eq!(x.act_force(&f).to_vector(), xf * f.to_vector(), epsilon = 1e-10);
            assert_relative_eq!(x.inv_act_force(&x.act_force(&f)).to_vector(), f.to_vector(), epsilon = 1e-12);
            // Power is frame independent.
            assert_relative_eq!(x.act_motion(&mo).dot(&x.act_force(&f)), mo.dot(&f), epsilon = 1e-10);
            let ine = Inertia { mass: m, com: c, rot_inertia: Matrix3::from_diagonal(&Vector3::new(0.3, 0.4, 0.5)) };
            assert_relative_eq!(ine.mul_motion(&mo).to_vector(), ine.to_matrix() * mo.to_vector(), epsilon = 1e-12);
            let moved = x.act_inertia(&ine);
            assert_relative_eq!(moved.to_matrix(), x.act_inertia_matrix(&ine.to_matrix()), epsilon = 1e-10);
            assert_relative_eq!(moved.to_matrix(), xf * ine.to_matrix() * xm.try_inverse().unwrap(), epsilon = 1e-9);
        }

        #[test]
        fn exp_log_round_trip(a in v3(), b in v3()) {
            let xi = Motion::new(a, b * 0.7);
            let back = Se3::exp(&xi).log();
            assert_relative_eq!(back.to_vector(), xi.to_vector(), epsilon = 1e-9);
        }

        /// The cross products agree with the derivative of the transform action.
        #[test]
        fn cross_is_derivative_of_action(a in v3(), b in v3(), c in v3(), d in v3()) {
            let xi = Motion::new(a, b);
            let m = Motion::new(c, d);
            let h = 1e-6;
            let fd = (Se3::exp(&(xi * h)).act_motion(&m) - Se3::exp(&(xi * -h)).act_motion(&m)) * (0.5 / h);
            assert_relative_eq!(fd.to_vector(), xi.cross(&m).to_vector(), epsilon = 1e-7);
            let f = Force::new(c, d);
            let fdf = (Se3::exp(&(xi * h)).act_force(&f) - Se3::exp(&(xi * -h)).act_force(&f)).to_vector() * (0.5 / h);
            assert_relative_eq!(fdf, xi.cross_force(&f).to_vector(), epsilon = 1e-7);
        }
    }

    #[test]
    fn inertia_sum_is_matrix_sum() {
        let a = Inertia {
            mass: 2.0,
            com: Vector3::new(0.1, 0.2, 0.3),
            rot_inertia: Matrix3::identity() * 0.1,
        };
        let b = Inertia {
            mass: 3.0,
            com: Vector3::new(-0.4, 0.0, 0.1),
            rot_inertia: Matrix3::identity() * 0.2,
        };
        assert_relative_eq!(
            a.add(&b).to_matrix(),
            a.to_matrix() + b.to_matrix(),
            epsilon = 1e-12
        );
    }
}
