//! The physics step: coupled implicit velocity motors, then integration.
//!
//! Owns [`Simulator`] (the model, dynamics scratch and solver scratch; no state of
//! its own between steps) and [`State`] (`q`, `v` in the conventions of
//! [`crate::model`]). One step reads as a straight pipeline:
//!
//! 1. `nonlinear_effects`: kinematics and `h(q, v)` by RNEA;
//! 2. `crba_from_placements`: the mass matrix `M(q)`;
//! 3. [`MotorSolver::solve`]: every joint motor reaches its target rate at the end of
//!    the step unless that needs more than its effort limit (then it applies exactly
//!    the limit); the 9 motors are solved together through the floating base;
//! 4. integration: semi-implicit Euler (`v += dt a`, then `q = q ⊕ dt v` with the
//!    SE(3) exponential) or RK4 (torques from step 3 held over the step, ABA for the
//!    accelerations, Munthe-Kaas stages on SE(3)).
//!
//! The step allocates nothing; the applied joint torques are returned.

use crate::dynamics::{
    aba, center_of_mass, crba_from_placements, forward_kinematics_velocity, integrate,
    integrate_in_place, nonlinear_effects, spatial_momentum, Data,
};
use crate::model::{Model, BASE_NV};
use crate::spatial::{Force, InertiaSum, Motion};
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt;
use faer::reborrow::{Reborrow, ReborrowMut};
use faer::{Conj, Mat, Par};
use nalgebra::{DVector, Matrix6, Vector6};

/// How a step integrates the dynamics.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Integrator {
    /// Semi-implicit (symplectic) Euler, as PyBullet and MuJoCo's default: motors
    /// hit their targets exactly at the end of the step.
    #[default]
    SemiImplicitEuler,
    /// Classical 4th-order Runge-Kutta with the step's motor torques held constant
    /// (zero-order hold): more accurate dynamics, motors reach their targets only
    /// to O(dt^2).
    Rk4,
}

/// Settings of the physics step.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PhysicsConfig {
    /// Step length [s]; default 1/240 (PyBullet's).
    pub dt: f64,
    /// Integration scheme; default semi-implicit Euler.
    pub integrator: Integrator,
    /// After integrating, correct the base twist so that the total spatial momentum
    /// equals its value at the start of the step plus the impulse of gravity (the
    /// only external wrench). Default true: plain semi-implicit Euler lets momentum
    /// drift at O(dt) and, while the robot tumbles, grow exponentially (~(ω dt)²/2
    /// per step); for a free-floating robot momentum is the law that matters most.
    /// Joint rates (the motors' result) are untouched.
    pub conserve_momentum: bool,
}

impl Default for PhysicsConfig {
    fn default() -> Self {
        Self {
            dt: 1.0 / 240.0,
            integrator: Integrator::SemiImplicitEuler,
            conserve_momentum: true,
        }
    }
}

/// Why a step could not be taken. The state is left unchanged.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum PhysicsError {
    /// A state or target entry is NaN or infinite.
    #[error("unable to step since {what}[{index}] is not finite")]
    NonFinite {
        /// "q", "v" or "target".
        what: &'static str,
        /// Index of the entry.
        index: usize,
    },
    /// A vector has the wrong length.
    #[error("unable to step since {what} has length {got}, expected {expected}")]
    BadLength {
        /// Which vector.
        what: &'static str,
        /// Its length.
        got: usize,
        /// The model's length.
        expected: usize,
    },
    /// The mass matrix lost positive definiteness (a corrupted state).
    #[error("unable to step since the mass matrix is not positive definite")]
    SingularMassMatrix,
    /// The motor solver did not converge (never seen; guards against cycling).
    #[error("unable to step since the motor solver did not converge in {iterations} iterations")]
    MotorSolver {
        /// Iterations spent.
        iterations: usize,
    },
}

/// Configuration and velocity of the robot.
#[derive(Clone, Debug, PartialEq)]
pub struct State {
    /// Configuration, length nq: base position [m] (world), base quaternion
    /// (x, y, z, w), joint angles [rad].
    pub q: DVector<f64>,
    /// Velocity, length nv: base linear [m/s] and angular [rad/s] velocity in the
    /// base frame, joint rates [rad/s].
    pub v: DVector<f64>,
}

impl State {
    /// The model's neutral configuration, at rest.
    pub fn neutral(model: &Model) -> State {
        State {
            q: model.neutral(),
            v: DVector::zeros(model.nv),
        }
    }
}

/// Which bound of its box a motor torque sits on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Bound {
    Free,
    Lower,
    Upper,
}

/// Solves the coupled velocity motors of one step, exactly.
///
/// With the base unactuated, eliminating the base rows of `M a + h = tau` leaves
/// `S a_j + h~ = tau_j` on the joints (`S` the Schur complement of the base block,
/// SPD). Each motor wants `a_j = a*_j = (target - v_j) / dt`, with `|tau_j| <= effort`.
/// That is the box-constrained QP `min ½ tauᵀ S⁻¹ tau - tauᵀ (S⁻¹ h~ + a*)`, solved by
/// a primal active-set method in `S` form: unsaturated joints hit their targets,
/// saturated ones apply exactly their limit and stay on the side the limit allows.
/// Only the saturated block of `S` is ever factorised (faer, in place).
pub struct MotorSolver {
    n: usize,
    /// Schur complement `S` [kg m^2], n x n.
    s: DVector<f64>,
    /// `M_bb⁻¹ M_bj`, column per joint.
    w: Vec<Vector6<f64>>,
    /// `M_bb⁻¹ (h_b - tau_b)`.
    wb: Vector6<f64>,
    htilde: DVector<f64>,
    a_star: DVector<f64>,
    /// Joint accelerations [rad/s^2] of the solution.
    pub accel: DVector<f64>,
    /// Joint torques [N m] of the solution.
    pub torque: DVector<f64>,
    lo: DVector<f64>,
    hi: DVector<f64>,
    bound: Vec<Bound>,
    target_tau: DVector<f64>,
    clamped: Vec<usize>,
    llt: Mat<f64>,
    rhs: Mat<f64>,
    stack: MemBuffer,
    /// Active-set iterations of the last solve (0: no motor saturated).
    pub iterations: usize,
}

impl std::fmt::Debug for MotorSolver {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MotorSolver")
            .field("joints", &self.n)
            .field("iterations", &self.iterations)
            .finish_non_exhaustive()
    }
}

impl MotorSolver {
    /// Scratch for `n` motorised joints.
    pub fn new(n: usize) -> MotorSolver {
        let req = llt::factor::cholesky_in_place_scratch::<f64>(n, Par::Seq, Default::default())
            .or(llt::solve::solve_in_place_scratch::<f64>(n, 1, Par::Seq));
        MotorSolver {
            n,
            s: DVector::zeros(n * n),
            w: vec![Vector6::zeros(); n],
            wb: Vector6::zeros(),
            htilde: DVector::zeros(n),
            a_star: DVector::zeros(n),
            accel: DVector::zeros(n),
            torque: DVector::zeros(n),
            lo: DVector::zeros(n),
            hi: DVector::zeros(n),
            bound: vec![Bound::Free; n],
            target_tau: DVector::zeros(n),
            clamped: Vec::with_capacity(n),
            llt: Mat::zeros(n, n),
            rhs: Mat::zeros(n, 1),
            stack: MemBuffer::new(req),
            iterations: 0,
        }
    }

    #[inline]
    fn s(&self, i: usize, k: usize) -> f64 {
        self.s[i * self.n + k]
    }

    /// Reduces `M a + h = tau` (base wrench `tau_b`, here zero) to the joints:
    /// fills `S`, `h~` and the base elimination terms. `m` is the nv x nv mass
    /// matrix and `h` the nonlinear effects.
    fn reduce(&mut self, m: &nalgebra::DMatrix<f64>, h: &DVector<f64>) -> Result<(), PhysicsError> {
        let n = self.n;
        let mbb: Matrix6<f64> = m.fixed_view::<BASE_NV, BASE_NV>(0, 0).into_owned();
        let chol = mbb.cholesky().ok_or(PhysicsError::SingularMassMatrix)?;
        let col =
            |k: usize| -> Vector6<f64> { m.fixed_view::<BASE_NV, 1>(0, BASE_NV + k).into_owned() };
        for k in 0..n {
            self.w[k] = chol.solve(&col(k));
        }
        self.wb = chol.solve(&h.fixed_rows::<BASE_NV>(0).into_owned());
        for i in 0..n {
            let ci = col(i);
            for k in i..n {
                let x = m[(BASE_NV + i, BASE_NV + k)] - ci.dot(&self.w[k]);
                self.s[i * n + k] = x;
                self.s[k * n + i] = x;
            }
            self.htilde[i] = h[BASE_NV + i] - ci.dot(&self.wb);
        }
        Ok(())
    }

    /// `tau_F = (S a + h~)_F` for the free joints, with `a` = current `accel`.
    fn free_torques(&mut self) {
        let n = self.n;
        let (s, accel) = (self.s.as_slice(), self.accel.as_slice());
        for i in 0..n {
            if self.bound[i] == Bound::Free {
                let row = &s[i * n..(i + 1) * n];
                let dot: f64 = row.iter().zip(accel).map(|(x, y)| x * y).sum();
                self.target_tau[i] = self.htilde[i] + dot;
            }
        }
    }

    /// Minimiser with the clamped joints' torques fixed: free joints at `a*`,
    /// clamped accelerations from `S_CC a_C = tau_C - h~_C - S_CF a*_F`.
    fn subproblem(&mut self) -> Result<(), PhysicsError> {
        self.clamped.clear();
        for i in 0..self.n {
            if self.bound[i] == Bound::Free {
                self.accel[i] = self.a_star[i];
            } else {
                self.clamped.push(i);
            }
        }
        let k = self.clamped.len();
        if k > 0 {
            for (r, &i) in self.clamped.iter().enumerate() {
                let mut b = self.torque[i] - self.htilde[i];
                for j in 0..self.n {
                    if self.bound[j] == Bound::Free {
                        b -= self.s(i, j) * self.a_star[j];
                    }
                }
                self.rhs[(r, 0)] = b;
                for (c, &j) in self.clamped.iter().enumerate() {
                    self.llt[(r, c)] = self.s(i, j);
                }
            }
            let mut stack = MemStack::new(&mut self.stack);
            let mut l = self.llt.as_mut().submatrix_mut(0, 0, k, k);
            llt::factor::cholesky_in_place(
                l.rb_mut(),
                Default::default(),
                Par::Seq,
                stack,
                Default::default(),
            )
            .map_err(|_| PhysicsError::SingularMassMatrix)?;
            stack = MemStack::new(&mut self.stack);
            let rhs = self.rhs.as_mut().submatrix_mut(0, 0, k, 1);
            llt::solve::solve_in_place_with_conj(l.rb(), Conj::No, rhs, Par::Seq, stack);
            for (r, &i) in self.clamped.iter().enumerate() {
                self.accel[i] = self.rhs[(r, 0)];
            }
        }
        self.free_torques();
        Ok(())
    }

    /// Solves for joint torques and accelerations given the Schur matrix, the
    /// bias, the target accelerations `a_star` [rad/s^2] and the torque bounds
    /// [N m] already in place (set by [`MotorSolver::solve_reduced`] or by the
    /// simulator).
    fn solve_box(&mut self) -> Result<(), PhysicsError> {
        let n = self.n;
        self.bound.iter_mut().for_each(|b| *b = Bound::Free);
        self.accel.copy_from(&self.a_star);
        self.free_torques();
        // Start: the unconstrained torques, clipped into the box (feasible).
        let mut any = false;
        for i in 0..n {
            let t = self.target_tau[i];
            self.torque[i] = t.clamp(self.lo[i], self.hi[i]);
            if t > self.hi[i] {
                self.bound[i] = Bound::Upper;
                any = true;
            } else if t < self.lo[i] {
                self.bound[i] = Bound::Lower;
                any = true;
            }
        }
        self.iterations = 0;
        if !any {
            return Ok(());
        }
        let max_iterations = 10 * n + 10;
        loop {
            self.iterations += 1;
            if self.iterations > max_iterations {
                return Err(PhysicsError::MotorSolver {
                    iterations: max_iterations,
                });
            }
            self.subproblem()?;
            // Ratio test: move the free torques toward the minimiser until a bound blocks.
            let mut alpha = 1.0;
            let mut blocking = None;
            for i in 0..n {
                if self.bound[i] != Bound::Free {
                    continue;
                }
                let (t0, t1) = (self.torque[i], self.target_tau[i]);
                let limit = if t1 > self.hi[i] {
                    Some((self.hi[i], Bound::Upper))
                } else if t1 < self.lo[i] {
                    Some((self.lo[i], Bound::Lower))
                } else {
                    None
                };
                if let Some((b, side)) = limit {
                    let r = ((b - t0) / (t1 - t0)).clamp(0.0, 1.0);
                    if r < alpha {
                        alpha = r;
                        blocking = Some((i, side, b));
                    }
                }
            }
            for i in 0..n {
                if self.bound[i] == Bound::Free {
                    self.torque[i] += alpha * (self.target_tau[i] - self.torque[i]);
                }
            }
            if let Some((i, side, b)) = blocking {
                self.bound[i] = side;
                self.torque[i] = b;
                continue;
            }
            // At the minimiser of this working set: check the clamped joints'
            // multipliers (a clamped joint must not want to leave its bound).
            let mut worst = None;
            let mut worst_violation = 0.0;
            for i in 0..n {
                let tol = 1e-9 * (1.0 + self.a_star[i].abs());
                let violation = match self.bound[i] {
                    Bound::Free => 0.0,
                    Bound::Upper => self.accel[i] - self.a_star[i],
                    Bound::Lower => self.a_star[i] - self.accel[i],
                };
                if violation > tol && violation > worst_violation {
                    worst_violation = violation;
                    worst = Some(i);
                }
            }
            match worst {
                Some(i) => self.bound[i] = Bound::Free,
                None => return Ok(()),
            }
        }
    }

    /// Sets up and solves a problem given directly in reduced form: Schur matrix `s`
    /// (row-major n x n, SPD), bias `htilde` [N m], target accelerations `a_star`
    /// [rad/s^2] and torque bounds `lo <= tau <= hi` [N m]. For tests and
    /// reference comparisons.
    pub fn solve_reduced(
        &mut self,
        s: &[f64],
        htilde: &[f64],
        a_star: &[f64],
        lo: &[f64],
        hi: &[f64],
    ) -> Result<(), PhysicsError> {
        self.s.as_mut_slice().copy_from_slice(s);
        self.htilde.as_mut_slice().copy_from_slice(htilde);
        self.a_star.as_mut_slice().copy_from_slice(a_star);
        self.lo.as_mut_slice().copy_from_slice(lo);
        self.hi.as_mut_slice().copy_from_slice(hi);
        self.solve_box()
    }

    /// Base acceleration [m/s^2; rad/s^2] implied by the joint accelerations.
    fn base_accel(&self) -> Vector6<f64> {
        let mut a = -self.wb;
        for k in 0..self.n {
            a -= self.w[k] * self.accel[k];
        }
        a
    }
}

/// The physics engine for one robot: model, scratch, and the step.
#[derive(Debug)]
pub struct Simulator {
    model: Model,
    config: PhysicsConfig,
    data: Data,
    motors: MotorSolver,
    tau: DVector<f64>,
    accel: DVector<f64>,
    rk_q: DVector<f64>,
    rk_v: DVector<f64>,
    rk_k: DVector<f64>,
    rk_ksum: DVector<f64>,
    rk_lsum: DVector<f64>,
    rk_q0: DVector<f64>,
    rk_l: DVector<f64>,
}

impl Simulator {
    /// A simulator for `model` with step settings `config`.
    pub fn new(model: Model, config: PhysicsConfig) -> Simulator {
        let (nq, nv, n) = (model.nq, model.nv, model.n_joints());
        Simulator {
            data: Data::new(&model),
            motors: MotorSolver::new(n),
            tau: DVector::zeros(nv),
            accel: DVector::zeros(nv),
            rk_q: DVector::zeros(nq),
            rk_v: DVector::zeros(nv),
            rk_k: DVector::zeros(nv),
            rk_ksum: DVector::zeros(nv),
            rk_lsum: DVector::zeros(nv),
            rk_q0: DVector::zeros(nq),
            rk_l: DVector::zeros(nv),
            model,
            config,
        }
    }

    /// The robot model.
    pub fn model(&self) -> &Model {
        &self.model
    }

    /// Makes the stepped robot `nominal` scaled per body
    /// ([`Model::scale_from`]); the memoised kinematics are dropped.
    /// Allocates nothing.
    pub fn scale_model(&mut self, nominal: &Model, scales: &[crate::model::BodyScale]) {
        self.model.scale_from(nominal, scales);
        self.data.invalidate_kinematics();
    }

    /// Body `body` of the stepped robot carries `payload` too (a grasped
    /// client: [`Model::carry`]); the memoised kinematics are dropped.
    /// Allocates nothing.
    pub fn carry(&mut self, body: usize, payload: &crate::spatial::Inertia) {
        self.model.carry(body, payload);
        self.data.invalidate_kinematics();
    }

    /// Puts body `body`'s inertial parameters back as they were (what
    /// [`Simulator::carry`] added, released); the memoised kinematics are
    /// dropped.
    pub fn restore_body(&mut self, body: usize, saved: &crate::model::BodyInertia) {
        self.model.restore_body(body, saved);
        self.data.invalidate_kinematics();
    }

    /// Step settings.
    pub fn config(&self) -> &PhysicsConfig {
        &self.config
    }

    /// Dynamics scratch; after a step it holds the kinematics of the state at the
    /// *start* of that step.
    pub fn data(&self) -> &Data {
        &self.data
    }

    /// Mutable dynamics scratch, for callers that run their own algorithms.
    pub fn data_mut(&mut self) -> &mut Data {
        &mut self.data
    }

    /// The model and the mutable scratch together.
    pub fn model_and_data(&mut self) -> (&Model, &mut Data) {
        (&self.model, &mut self.data)
    }

    /// Generalized accelerations of the last step (its first stage for RK4).
    pub fn last_acceleration(&self) -> &DVector<f64> {
        &self.accel
    }

    /// Active-set iterations of the last motor solve (0: no motor saturated).
    pub fn last_motor_iterations(&self) -> usize {
        self.motors.iterations
    }

    fn check(&self, state: &State, targets: &[f64]) -> Result<(), PhysicsError> {
        let m = &self.model;
        for (what, got, expected) in [
            ("q", state.q.len(), m.nq),
            ("v", state.v.len(), m.nv),
            ("target", targets.len(), m.n_joints()),
        ] {
            if got != expected {
                return Err(PhysicsError::BadLength {
                    what,
                    got,
                    expected,
                });
            }
        }
        for (what, xs) in [
            ("q", state.q.as_slice()),
            ("v", state.v.as_slice()),
            ("target", targets),
        ] {
            if let Some(index) = xs.iter().position(|x| !x.is_finite()) {
                return Err(PhysicsError::NonFinite { what, index });
            }
        }
        Ok(())
    }

    /// Advances `state` by one step with joint rate targets `targets` [rad/s]
    /// (one per joint, model order; clamped to the joint's velocity limit and so
    /// that the step does not cross a position limit). Returns the joint torques
    /// [N m] the motors applied during the step.
    pub fn step(&mut self, state: &mut State, targets: &[f64]) -> Result<&[f64], PhysicsError> {
        self.check(state, targets)?;
        let dt = self.config.dt;
        let (model, data) = (&self.model, &mut self.data);
        // 1-2. Kinematics, bias forces, mass matrix.
        nonlinear_effects(model, data, state.q.as_slice(), state.v.as_slice());
        crba_from_placements(model, data);
        // 3. Motors.
        let motors = &mut self.motors;
        motors.reduce(&data.mass_matrix, &data.tau)?;
        for (k, body) in model.bodies[1..].iter().enumerate() {
            let l = &body.limits;
            let q = state.q[body.idx_q];
            let (lo, hi) = l.rate_range(q, dt);
            let target = targets[k].clamp(lo, hi);
            motors.a_star[k] = (target - state.v[body.idx_v]) / dt;
            motors.lo[k] = -l.effort;
            motors.hi[k] = l.effort;
        }
        motors.solve_box()?;
        // The momentum the step must end with (used if conserve_momentum).
        let target_momentum = self.config.conserve_momentum.then(|| {
            let mass = model.total_mass();
            let weight = model.gravity * mass;
            let com = center_of_mass(model, data);
            spatial_momentum(model, data) + Force::new(weight, com.cross(&weight)) * dt
        });
        self.tau.fill(0.0);
        self.tau
            .rows_mut(BASE_NV, motors.n)
            .copy_from(&motors.torque);
        self.accel
            .fixed_rows_mut::<BASE_NV>(0)
            .copy_from(&motors.base_accel());
        self.accel
            .rows_mut(BASE_NV, motors.n)
            .copy_from(&motors.accel);
        // 4. Integration.
        match self.config.integrator {
            Integrator::SemiImplicitEuler => {
                state.v.axpy(dt, &self.accel, 1.0);
                integrate_in_place(model, state.q.as_mut_slice(), state.v.as_slice(), dt);
            }
            Integrator::Rk4 => self.rk4(state)?,
        }
        if let Some(h) = target_momentum {
            project_momentum(&self.model, &mut self.data, state, &h)?;
        }
        Ok(self.tau.as_slice()[BASE_NV..].as_ref())
    }

    /// One RK4 step on R^3 x SO(3) x R^n with `self.tau` held; `self.accel` already
    /// holds the first stage's acceleration (the motor solve's, equal to ABA's).
    fn rk4(&mut self, state: &mut State) -> Result<(), PhysicsError> {
        let dt = self.config.dt;
        let model = &self.model;
        self.rk_q0.copy_from(&state.q);
        // Stage 1: k = v, l = accel.
        self.rk_ksum.copy_from(&state.v);
        self.rk_lsum.copy_from(&self.accel);
        self.rk_k.copy_from(&state.v);
        self.rk_l.copy_from(&self.accel);
        for (c, w) in [(0.5, 2.0), (0.5, 2.0), (1.0, 1.0)] {
            // Stage configuration q0 ⊕ (c dt k_prev), velocity v0 + c dt l_prev.
            integrate(
                model,
                self.rk_q0.as_slice(),
                self.rk_k.as_slice(),
                c * dt,
                self.rk_q.as_mut_slice(),
            );
            self.rk_v.copy_from(&state.v);
            self.rk_v.axpy(c * dt, &self.rk_l, 1.0);
            // Config derivative in the chart at q0: dexp⁻¹ correction on the base.
            let xi = motion_of(&self.rk_k) * (c * dt);
            let vb = motion_of(&self.rk_v);
            let half = xi.cross(&vb);
            let kb = vb + half * 0.5 + xi.cross(&half) * (1.0 / 12.0);
            self.rk_k.copy_from(&self.rk_v);
            self.rk_k
                .fixed_rows_mut::<BASE_NV>(0)
                .copy_from(&kb.to_vector());
            let l = aba(
                model,
                &mut self.data,
                self.rk_q.as_slice(),
                self.rk_v.as_slice(),
                self.tau.as_slice(),
            )
            .ok_or(PhysicsError::SingularMassMatrix)?;
            self.rk_l.copy_from(l);
            self.rk_ksum.axpy(w, &self.rk_k, 1.0);
            self.rk_lsum.axpy(w, &self.rk_l, 1.0);
        }
        integrate(
            model,
            self.rk_q0.as_slice(),
            self.rk_ksum.as_slice(),
            dt / 6.0,
            state.q.as_mut_slice(),
        );
        state.v.axpy(dt / 6.0, &self.rk_lsum, 1.0);
        Ok(())
    }
}

/// Corrects the base twist of `state` so that the world-frame spatial momentum
/// equals `target` (one exact linear solve: momentum is linear in the base twist
/// with the composite inertia of the whole robot as the matrix).
fn project_momentum(
    model: &Model,
    data: &mut Data,
    state: &mut State,
    target: &Force,
) -> Result<(), PhysicsError> {
    forward_kinematics_velocity(model, data, state.q.as_slice(), state.v.as_slice());
    let error = *target - spatial_momentum(model, data);
    let mut composite = InertiaSum::default();
    for inertia in &data.o_inertia {
        composite += &inertia.into();
    }
    let dv = composite
        .to_inertia()
        .to_matrix()
        .cholesky()
        .ok_or(PhysicsError::SingularMassMatrix)?
        .solve(&error.to_vector());
    let dv = data.o_m_i[0].inv_act_motion(&Motion::from_vector(&dv));
    let mut vb = state.v.fixed_rows_mut::<BASE_NV>(0);
    vb += dv.to_vector();
    Ok(())
}

fn motion_of(v: &DVector<f64>) -> Motion {
    Motion::from_vector(&v.fixed_rows::<BASE_NV>(0).into_owned())
}
