//! What carries an [`Env`] from one step to the next, saved and restored
//! (worker restarts, `--resume`).

use super::{Env, EnvError};
use crate::env::capture::{GraspFailure, Held};
use crate::env::target::TargetMotion;
use crate::model::BodyScale;
use crate::physics::State;
use nalgebra::{UnitQuaternion, Vector3};
use rand_chacha::ChaCha8Rng;

/// Everything of an [`Env`] that carries from one step to the next, so that a
/// restored environment continues bit for bit (worker restarts, `--resume`).
/// Derived data (tool pose, errors) is recomputed from it.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EnvSnapshot {
    /// Configuration (see [`State::q`]).
    pub q: Vec<f64>,
    /// Velocity (see [`State::v`]).
    pub v: Vec<f64>,
    /// Target position [m, world].
    pub target_position: [f64; 3],
    /// Target orientation, quaternion (x, y, z, w), world.
    pub target_rotation: [f64; 4],
    /// Previous clipped action.
    pub prev_action: Vec<f64>,
    /// Steps taken in the episode.
    pub steps: u32,
    /// The environment's random stream, at its position.
    pub rng: ChaCha8Rng,
    /// The episode's robot draw (`[robot]`): factors per body; absent when
    /// the robot is not randomized.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub robot: Option<Vec<BodyScale>>,
    /// The episode's target motion (`[target]`); absent when it stands still.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub motion: Option<TargetMotion>,
    /// Physics steps the tool has been within the thresholds (`task.hold_time`).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub held: u32,
    /// The observation noise drawn for the current step (standard normals,
    /// `[sensing]`); empty when sensing is perfect.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub noise: Vec<f64>,
    /// The episode's command delay and the commands in flight, oldest first
    /// (`sensing.action_delay`); absent when there is none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub delay: Option<(u32, Vec<f64>)>,
    /// The capture (`[grasp]`); absent without one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grasp: Option<GraspSnapshot>,
}

/// What carries the capture from one step to the next.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GraspSnapshot {
    /// The episode's client factors: on the mass, then on each moment.
    pub factors: [f64; 4],
    /// How the client is held; absent while it is not.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub held: Option<Held>,
    /// Physics steps the stack has been at rest and pointed.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub rest: u32,
    /// Why the capture failed, if it did.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub failure: Option<GraspFailure>,
}

fn is_zero(x: &u32) -> bool {
    *x == 0
}

impl Env {
    /// What the next steps depend on (see [`EnvSnapshot`]).
    pub fn snapshot(&self) -> EnvSnapshot {
        let r = self.target_rotation.quaternion();
        EnvSnapshot {
            q: self.state.q.as_slice().to_vec(),
            v: self.state.v.as_slice().to_vec(),
            target_position: self.target_position.into(),
            target_rotation: [r.i, r.j, r.k, r.w],
            prev_action: self.prev_action.clone(),
            steps: self.steps,
            rng: self.rng.clone(),
            robot: self.nominal.as_ref().map(|n| n.scales.clone()),
            motion: self.motion,
            held: self.held,
            noise: self.noise.clone(),
            delay: (self.config.sensing.action_delay > 0).then(|| {
                let n = self.command.len();
                (
                    self.delay,
                    self.in_flight[..self.delay as usize * n].to_vec(),
                )
            }),
            grasp: self.grasp.as_ref().map(|g| GraspSnapshot {
                factors: g.factors,
                held: g.held,
                rest: g.status.rest,
                failure: g.status.failure,
            }),
        }
    }

    /// Continues from `snap` (taken from an environment of the same config).
    pub fn restore(&mut self, snap: &EnvSnapshot) -> Result<(), EnvError> {
        let model = self.sim.model();
        let robot_fits = match (&self.nominal, &snap.robot) {
            (Some(n), Some(scales)) => scales.len() == n.scales.len(),
            (None, None) => true,
            _ => false,
        };
        if snap.q.len() != model.nq
            || snap.v.len() != model.nv
            || snap.prev_action.len() != self.prev_action.len()
            || !robot_fits
        {
            return Err(EnvError::Snapshot {
                nq: snap.q.len(),
                nv: snap.v.len(),
            });
        }
        let [x, y, z, w] = snap.target_rotation;
        self.target_position = Vector3::from(snap.target_position);
        self.target_rotation = UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(w, x, y, z));
        self.prev_action.copy_from_slice(&snap.prev_action);
        self.steps = snap.steps;
        self.motion = snap.motion;
        self.held = snap.held;
        if snap.noise.len() != self.noise.len() {
            return Err(EnvError::Snapshot {
                nq: snap.q.len(),
                nv: snap.v.len(),
            });
        }
        self.noise.copy_from_slice(&snap.noise);
        match &snap.delay {
            Some((d, queue))
                if queue.len() == *d as usize * self.command.len()
                    && queue.len() <= self.in_flight.len() =>
            {
                self.delay = *d;
                self.in_flight[..queue.len()].copy_from_slice(queue);
            }
            None if self.in_flight.is_empty() => self.delay = 0,
            _ => {
                return Err(EnvError::Snapshot {
                    nq: snap.q.len(),
                    nv: snap.v.len(),
                })
            }
        }
        if self.grasp.is_some() != snap.grasp.is_some() {
            return Err(EnvError::Snapshot {
                nq: snap.q.len(),
                nv: snap.v.len(),
            });
        }
        self.rng = snap.rng.clone();
        self.release();
        if let (Some(n), Some(scales)) = (self.nominal.as_mut(), &snap.robot) {
            n.scales.copy_from_slice(scales);
            self.sim.scale_model(&n.model, &n.scales);
        }
        self.sim.data_mut().invalidate_kinematics();
        if let (Some(g), Some(s)) = (self.grasp.as_mut(), &snap.grasp) {
            g.factors = s.factors;
            g.status.rest = s.rest;
            g.status.failure = s.failure;
            if let Some(held) = s.held {
                // The client carried as the grasp left it (the velocities
                // after it are the snapshot's).
                self.join(held, false)?;
            }
        }
        self.set_state(State {
            q: nalgebra::DVector::from_column_slice(&snap.q),
            v: nalgebra::DVector::from_column_slice(&snap.v),
        });
        Ok(())
    }
}
