//! A perfectly plastic grasp: a free rigid body (the client) joined rigidly
//! to one body of the robot in one instant. The joining impulse acts only
//! between the client and that body (the joints are passive during it: a
//! motor cannot apply an impulse), so the robot's generalized momentum
//! changes by `Jᵀ λ` and the client's spatial momentum by `-λ`, and after it
//! the client moves with the body (`V_c = J v⁺`). Eliminating `λ`:
//!
//! `(M + Jᵀ I_c J) v⁺ = M v⁻ + Jᵀ h_c`,
//!
//! where `M + Jᵀ I_c J` is the mass matrix of the joined model (the client's
//! inertia added to the body: [`Model::carry`](crate::Model::carry)) and
//! `h_c = I_c V_c` the client's spatial momentum. Total linear and angular
//! momentum are unchanged by construction; kinetic energy can only fall
//! (the loss is the plastic impact's). Everything is in world coordinates
//! at the world origin (spatial vectors: `[m/s; rad/s]`, `[kg m/s; kg m²/s]`).

use super::{crba, Data};
use crate::model::{Model, BASE_NV};
use crate::spatial::{Force, Inertia, InertiaSum, Motion, Se3};
use nalgebra::{Cholesky, DMatrix, DVector, Vector3};

/// A free rigid body as the grasp meets it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FreeBody {
    /// Its inertia about its own frame's origin, in its frame (mass [kg],
    /// centre of mass [m], rotational inertia about it [kg m²]).
    pub inertia: Inertia,
    /// Its frame in the world.
    pub placement: Se3,
    /// Velocity of its frame's origin [m/s], world axes.
    pub velocity: Vector3<f64>,
    /// Angular velocity [rad/s], world axes.
    pub spin: Vector3<f64>,
}

impl FreeBody {
    /// Its inertia in world coordinates.
    pub fn world_inertia(&self) -> Inertia {
        self.placement.act_inertia(&self.inertia)
    }

    /// Its spatial velocity at the world origin.
    pub fn twist(&self) -> Motion {
        let o = self.placement.trans;
        Motion::new(self.velocity - self.spin.cross(&o), self.spin)
    }

    /// Its spatial momentum about the world origin, world axes.
    pub fn momentum(&self) -> Force {
        InertiaSum::from(&self.world_inertia()).mul_motion(&self.twist())
    }

    /// Its kinetic energy [J].
    pub fn kinetic_energy(&self) -> f64 {
        self.world_inertia().kinetic_energy(&self.twist())
    }

    /// Its inertia in the frame `o_m_b` of the body that holds it.
    pub fn inertia_in(&self, o_m_b: &Se3) -> Inertia {
        o_m_b.inverse().act_inertia(&self.world_inertia())
    }
}

/// Why the joined velocities could not be solved.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum GraspError {
    /// The joined mass matrix is not positive definite (a massless body).
    #[error("the joined robot's mass matrix is not positive definite")]
    Singular,
}

/// The buffers of [`Joining::join`]: one per environment, so that a grasp
/// allocates nothing.
#[derive(Clone, Debug)]
pub struct Joining {
    /// The generalized momentum, then the velocities after.
    p: DVector<f64>,
    /// The joined mass matrix, factorized in place.
    m: DMatrix<f64>,
}

impl Joining {
    /// Buffers for a robot with `nv` velocity coordinates.
    pub fn new(nv: usize) -> Joining {
        Joining {
            p: DVector::zeros(nv),
            m: DMatrix::zeros(nv, nv),
        }
    }

    /// The robot's velocities just after the grasp joins `client` to body
    /// `body`: `robot` the model before, `joined` the same with the client
    /// carried by `body` ([`Model::carry`](crate::Model::carry) with
    /// [`FreeBody::inertia_in`] the body's placement); `q` the configuration
    /// (unchanged by an impulse), `v` the velocities before (overwritten with
    /// those after). `data` is left with `joined`'s kinematics at `q`
    /// (placements and world inertias; not its velocities). The same as
    /// [`Joining::momentum`] with `robot`, then [`Joining::solve`] with
    /// `joined`: one model changed in place between them needs no copy.
    pub fn join(
        &mut self,
        robot: &Model,
        joined: &Model,
        data: &mut Data,
        q: &[f64],
        v: &mut [f64],
        body: usize,
        client: &FreeBody,
    ) -> Result<(), GraspError> {
        self.momentum(robot, data, q, v, body, client);
        self.solve(joined, data, q, v)
    }

    /// The grasp's first half, with the robot before it: the generalized
    /// momentum of robot and client together, `M v⁻ + Jᵀ h_c`.
    pub fn momentum(
        &mut self,
        robot: &Model,
        data: &mut Data,
        q: &[f64],
        v: &[f64],
        body: usize,
        client: &FreeBody,
    ) {
        let m = crba(robot, data, q);
        for (i, p) in self.p.iter_mut().enumerate() {
            *p = m.row(i).iter().zip(v.iter()).map(|(a, b)| a * b).sum();
        }
        add_generalized_force(robot, data, body, &client.momentum(), self.p.as_mut_slice());
    }

    /// The grasp's second half, with the joined robot: the velocities `v`
    /// whose momentum is [`Joining::momentum`]'s.
    pub fn solve(
        &mut self,
        joined: &Model,
        data: &mut Data,
        q: &[f64],
        v: &mut [f64],
    ) -> Result<(), GraspError> {
        // The kinematics memo is keyed by `q` alone: the joined model's
        // world inertias differ at the same `q`.
        data.invalidate_kinematics();
        self.m.copy_from(crba(joined, data, q));
        let Some(cholesky) = Cholesky::new(std::mem::take(&mut self.m)) else {
            self.m = DMatrix::zeros(joined.nv, joined.nv);
            return Err(GraspError::Singular);
        };
        cholesky.solve_mut(&mut self.p);
        self.m = cholesky.unpack();
        v.copy_from_slice(self.p.as_slice());
        Ok(())
    }
}

/// Adds `Jᵀ f` to `out`: the generalized force of a spatial force `f` (world
/// origin, world axes) acting on body `body` (after forward kinematics).
pub fn add_generalized_force(model: &Model, data: &Data, body: usize, f: &Force, out: &mut [f64]) {
    let mut j = body;
    while let Some(p) = model.bodies[j].parent {
        out[model.bodies[j].idx_v] += data.o_s[j].dot(f);
        j = p;
    }
    // The base's rows: the force in the base's frame.
    let base = data.o_m_i[0].inv_act_force(f);
    let rows = [
        base.lin.x, base.lin.y, base.lin.z, base.ang.x, base.ang.y, base.ang.z,
    ];
    for (o, r) in out[..BASE_NV].iter_mut().zip(rows) {
        *o += r;
    }
}
