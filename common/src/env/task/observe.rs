//! What the sensors report: [`Env::observe`] writes the observation group
//! by group as its [`ObsLayout`] declares it, each group with its own
//! normals of the step's noise draw.

use super::Env;
use crate::env::observation::{ObsGroup, Quantity};
use crate::spatial::{quaternion_of, Se3};
use nalgebra::{UnitQuaternion, Vector3};

/// Quaternion as (x, y, z, w) with w >= 0 (one of the two signs, fixed).
pub(super) fn canonical(q: &UnitQuaternion<f64>) -> [f64; 4] {
    let c = q.coords;
    let s = if c.w < 0.0 { -1.0 } else { 1.0 };
    [c.x * s, c.y * s, c.z * s, c.w * s]
}

impl Env {
    /// Writes the observation into `out` (length [`Env::obs_dim`]), group by
    /// group as the layout declares them ([`Env::layout`]): base quaternion
    /// (x, y, z, w; w >= 0), the arm joint angles [rad], tool position [m,
    /// world], tool quaternion, base angular velocity [rad/s, base frame];
    /// extended: target position and quaternion, then as the options ask
    /// the target's linear [m/s] and angular [rad/s] velocity (world), arm
    /// joint rates and wheel speeds [rad/s], the tool errors in the tool
    /// frame ([`Env::tool_errors`]) and those errors squashed
    /// (`observation.fine_errors`: `tanh(error / scale)`, unitless). With
    /// `[sensing]` noise, every entry is as the sensors report it (the tool
    /// errors from the noisy tool and target poses).
    pub fn observe(&self, out: &mut [f32]) {
        for g in self.layout.observed() {
            let mut put = Put {
                out: &mut out[g.offset..g.offset + g.len()],
                k: 0,
            };
            self.write_group(g, &mut put);
            debug_assert_eq!(put.k, g.len(), "observation group {}", g.name);
        }
    }

    /// One group's entries as the sensors report them.
    fn write_group(&self, g: &ObsGroup, put: &mut Put<'_>) {
        let model = self.sim.model();
        let (q, v) = (&self.state.q, &self.state.v);
        let (wheels, arm) = self.roles.joints.split_at(self.roles.wheels);
        let mut sensor = self.sensor(g);
        let sigma = g.noise.sigma;
        match g.quantity {
            Quantity::BaseAttitude => {
                let base = crate::dynamics::base_rotation(q.as_slice());
                put.quaternion(&sensor.turn(base, sigma));
            }
            Quantity::ArmAngles => {
                for &j in arm {
                    put.one(sensor.add(q[model.bodies[j + 1].idx_q], sigma));
                }
            }
            Quantity::ToolPosition => put.vector(&self.sensed_tool().0),
            Quantity::ToolAttitude => put.quaternion(&self.sensed_tool().1),
            Quantity::BaseRate => {
                put.vector(&sensor.add3(v.fixed_rows::<3>(3).into_owned(), sigma));
            }
            Quantity::TargetPosition => put.vector(&self.sensed_target().0),
            Quantity::TargetAttitude => put.quaternion(&self.sensed_target().1),
            Quantity::TargetVelocity => put.vector(&sensor.add3(self.target_velocity().0, sigma)),
            Quantity::TargetRate => put.vector(&sensor.add3(self.target_velocity().1, sigma)),
            Quantity::ArmRates => {
                for &j in arm {
                    put.one(sensor.add(v[model.bodies[j + 1].idx_v], sigma));
                }
            }
            Quantity::WheelSpeeds => {
                for &j in wheels {
                    put.one(sensor.add(v[model.bodies[j + 1].idx_v], sigma));
                }
            }
            Quantity::ToolErrors => {
                let [p, r] = self.sensed_errors();
                put.vector(&p);
                put.vector(&r);
            }
            Quantity::FineErrors => {
                let [p, r] = self.sensed_errors();
                if let &[sp, so] = self.config.observation.fine_errors.as_slice() {
                    put.vector(&p.map(|x| (x / sp).tanh()));
                    put.vector(&r.map(|x| (x / so).tanh()));
                }
            }
            Quantity::GraspState => {
                let held = self.grasped();
                put.one(if held { 1.0 } else { 0.0 });
                put.one(self.wheel_margin());
            }
            Quantity::ContactDistances => {
                let cutoff = self.config.contact.cutoff;
                for d in self.contact_now.smallest {
                    put.one(d.min(cutoff));
                }
            }
        }
    }

    /// The normals of the step's noise draw that group `g` takes (none
    /// when sensing is perfect).
    fn sensor(&self, g: &ObsGroup) -> Sensor<'_> {
        Sensor(self.noise.get(g.noise.range()).unwrap_or(&[]).iter())
    }

    /// The tool's pose as the sensors report it: position [m, world], attitude.
    fn sensed_tool(&self) -> (Vector3<f64>, UnitQuaternion<f64>) {
        let position = self.layout.group(Quantity::ToolPosition);
        let attitude = self.layout.group(Quantity::ToolAttitude);
        (
            self.sensor(position)
                .add3(self.tool_pose.trans, position.noise.sigma),
            self.sensor(attitude)
                .turn(quaternion_of(&self.tool_pose.rot), attitude.noise.sigma),
        )
    }

    /// The target's pose as the sensors report it: position [m, world], attitude.
    fn sensed_target(&self) -> (Vector3<f64>, UnitQuaternion<f64>) {
        let position = self.layout.group(Quantity::TargetPosition);
        let attitude = self.layout.group(Quantity::TargetAttitude);
        (
            self.sensor(position)
                .add3(self.target_position, position.noise.sigma),
            self.sensor(attitude)
                .turn(self.target_rotation, attitude.noise.sigma),
        )
    }

    /// The tool errors from the sensed tool and target poses (exact where
    /// sensing is perfect).
    fn sensed_errors(&self) -> [Vector3<f64>; 2] {
        let (tool_position, tool_rotation) = self.sensed_tool();
        let tool = if self.noise.is_empty() {
            self.tool_pose
        } else {
            Se3::from_quaternion(&tool_rotation, tool_position)
        };
        let (target_position, target_rotation) = self.sensed_target();
        tool_errors(&tool, &target_position, &target_rotation)
    }

    /// The tool's errors in the tool frame: the target position minus the
    /// tool's [m], and the rotation from the tool's orientation to the
    /// target's as a rotation vector [rad] (norm = [`Errors::orientation`]).
    pub fn tool_errors(&self) -> [Vector3<f64>; 2] {
        tool_errors(
            &self.tool_pose,
            &self.target_position,
            &self.target_rotation,
        )
    }
}

/// The step's observation noise as [`Env::observe`] uses it: each call takes
/// the next standard normal(s) times the deviation; with none left (perfect
/// sensing) it returns its input untouched.
struct Sensor<'a>(std::slice::Iter<'a, f64>);

impl Sensor<'_> {
    fn add(&mut self, x: f64, sigma: f64) -> f64 {
        self.0.next().map_or(x, |z| x + z * sigma)
    }

    fn add3(&mut self, x: Vector3<f64>, sigma: f64) -> Vector3<f64> {
        Vector3::new(
            self.add(x.x, sigma),
            self.add(x.y, sigma),
            self.add(x.z, sigma),
        )
    }

    /// `q` turned by a rotation vector of three normals times `sigma` [rad].
    fn turn(&mut self, q: UnitQuaternion<f64>, sigma: f64) -> UnitQuaternion<f64> {
        if self.0.len() == 0 {
            return q;
        }
        UnitQuaternion::from_scaled_axis(self.add3(Vector3::zeros(), sigma)) * q
    }
}

/// The errors of a tool at `tool` to a target (`position` [m], `rotation`,
/// world) in the tool frame: position [m] and rotation vector [rad].
fn tool_errors(
    tool: &Se3,
    position: &Vector3<f64>,
    rotation: &UnitQuaternion<f64>,
) -> [Vector3<f64>; 2] {
    let p = tool.rot.transpose() * (position - tool.trans);
    let r = (quaternion_of(&tool.rot).inverse() * rotation).scaled_axis();
    [p, r]
}

/// Writes one group's entries (float32) in order.
struct Put<'a> {
    out: &'a mut [f32],
    k: usize,
}

impl Put<'_> {
    fn one(&mut self, x: f64) {
        self.out[self.k] = x as f32;
        self.k += 1;
    }

    fn vector(&mut self, x: &Vector3<f64>) {
        x.iter().for_each(|&x| self.one(x));
    }

    fn quaternion(&mut self, q: &UnitQuaternion<f64>) {
        canonical(q).into_iter().for_each(|x| self.one(x));
    }
}
