//! The base-attitude safety layer (`action.base_shield`): a one-step control
//! barrier on the base attitude error, applied to the policy's rate commands
//! before the motors see them.
//!
//! With the base attitude error `e` as a rotation vector (`|e|` = the task's
//! base error [rad]), `d|e|/dt = ê · ω_b` exactly (ê is the rotation's own axis,
//! the same in the base and the world frame). Momentum conservation gives the
//! base's angular rate as an affine function of the commanded rates (the n
//! wheels' and the m arm joints'),
//! `ω_b = c_ω - Σ_k W_ω,k r_k` (`W = M_bb⁻¹ M_bj`, `c = M_bb⁻¹ h_b`: what the
//! baseline controller solves its wheels from). The layer keeps
//!
//! ```text
//! ê · ω_b(r)  <=  γ (θ_s - |e|)          (γ = action.shield_gain, θ_s = action.base_shield)
//! ```
//!
//! so `|e|` approaches `θ_s` no faster than exponentially and returns when past
//! it. A command that satisfies it passes unchanged; one that does not is moved
//! to the nearest command (weighted: the wheels first, the arm by
//! `action.shield_arm_weight`) that does, within what each motor can reach in
//! this step ([`project`]). What is left of an error is the model's: the motors
//! are solved together and may fall short of the box used here.

use crate::dynamics::{base_rotation, crba_from_placements, Data};
use crate::physics::State;
use crate::Model;
use nalgebra::Vector6;

/// The constraint `Σ_k alpha_k r_k >= b` on the rates `r` [rad/s] and the box
/// `lo <= r <= hi` each rate can reach; one entry per action entry.
#[derive(Clone, Debug, PartialEq)]
pub struct Barrier {
    /// Sensitivity of `-ê · ω_b` to each rate (dimensionless).
    pub alpha: Vec<f64>,
    /// Required value of `Σ alpha r` [rad/s].
    pub b: f64,
    /// Lowest reachable rate of each entry [rad/s].
    pub lo: Vec<f64>,
    /// Highest reachable rate of each entry [rad/s].
    pub hi: Vec<f64>,
}

impl Barrier {
    /// A barrier over `n` rates, all zero (filled by [`barrier`]).
    pub fn new(n: usize) -> Barrier {
        Barrier {
            alpha: vec![0.0; n],
            b: 0.0,
            lo: vec![0.0; n],
            hi: vec![0.0; n],
        }
    }
}

/// The buffers of [`Projector::project`], so that a projection allocates nothing.
#[derive(Clone, Debug)]
pub struct Projector {
    start: Vec<f64>,
    dir: Vec<f64>,
    end: Vec<f64>,
    reach: Vec<f64>,
    breaks: Vec<f64>,
    out: Vec<f64>,
}

impl Projector {
    /// Buffers for `n` rates.
    pub fn new(n: usize) -> Projector {
        Projector {
            start: vec![0.0; n],
            dir: vec![0.0; n],
            end: vec![0.0; n],
            reach: vec![0.0; n],
            breaks: vec![0.0; n],
            out: vec![0.0; n],
        }
    }

    /// The rates nearest to `r0` (clamped into the box first) in the metric
    /// `Σ (r_k - r0_k)² / d_k` that satisfy the barrier, or `None` when the
    /// clamped `r0` already does. When no rates in the box satisfy it, the ones
    /// that come closest (every entry at the bound that helps, where `d_k > 0`).
    ///
    /// The minimizer is `r(λ) = clamp(r0 + λ d ⊙ alpha)` for the smallest
    /// `λ >= 0` with `alpha · r(λ) >= b`; `alpha · r(λ)` is piecewise linear
    /// and nondecreasing in λ, so walking its breakpoints finds λ exactly.
    /// Allocates nothing. `r0` and `d` have one entry per barrier entry.
    pub fn project(&mut self, barrier: &Barrier, r0: &[f64], d: &[f64]) -> Option<&[f64]> {
        let Barrier { alpha, b, lo, hi } = barrier;
        let n = alpha.len();
        assert!(
            r0.len() == n && d.len() == n && self.start.len() == n,
            "one entry per rate"
        );
        for k in 0..n {
            self.start[k] = r0[k].clamp(lo[k], hi[k]);
        }
        let start = &self.start;
        let mut value = (0..n).map(|k| alpha[k] * start[k]).sum::<f64>();
        if value >= *b {
            return None;
        }
        // The bound each entry moves toward (its start if it does not move), and
        // the λ at which it gets there (infinite: never moves).
        for k in 0..n {
            let dir = d[k] * alpha[k];
            self.dir[k] = dir;
            self.end[k] = if dir > 0.0 {
                hi[k]
            } else if dir < 0.0 {
                lo[k]
            } else {
                start[k]
            };
            self.reach[k] = if dir == 0.0 {
                f64::INFINITY
            } else {
                (self.end[k] - start[k]) / dir
            };
        }
        let (dir, reach) = (&self.dir, &self.reach);
        self.breaks.copy_from_slice(reach);
        // Unstable sort allocates nothing; equal keys are equal bits.
        self.breaks.sort_unstable_by(f64::total_cmp);
        let mut lambda0 = 0.0f64;
        for &lambda1 in self.breaks.iter().take_while(|l| l.is_finite()) {
            let lambda1 = lambda1.max(lambda0);
            // On [lambda0, lambda1] the entries not yet at their bound move.
            let slope: f64 = (0..n)
                .filter(|&k| reach[k] > lambda0)
                .map(|k| alpha[k] * dir[k])
                .sum();
            if slope > 0.0 && value + slope * (lambda1 - lambda0) >= *b {
                let lambda = lambda0 + (*b - value) / slope;
                for k in 0..n {
                    self.out[k] = (start[k] + lambda * dir[k]).clamp(lo[k], hi[k]);
                }
                return Some(&self.out);
            }
            value += slope * (lambda1 - lambda0);
            lambda0 = lambda1;
        }
        // Infeasible: every entry that helps at the bound it moves toward.
        self.out.copy_from_slice(&self.end);
        Some(&self.out)
    }
}

/// Settings of the layer (from `[action]`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ShieldGains {
    /// `θ_s`: the attitude error the layer holds the base below [rad].
    pub bound: f64,
    /// `γ`: how fast the error may approach the bound [1/s].
    pub gain: f64,
    /// Weight of the arm's rates against the wheels' in the projection
    /// (normalized action units; wheels 1).
    pub arm_weight: f64,
}

/// Fills `out` with the barrier at `state` for commands to the joints
/// `joints` (model joint index, body - 1, action order) with rate scales
/// `scales` [rad/s at action 1], steps of `dt` [s]; false (and `out` left as
/// it was) while the base is level (no error axis).
///
/// Each rate's box is what its motor can reach at the end of the step: the
/// scale, the joint's velocity and position limits (`JointLimits::rate_range`,
/// as the simulator clamps targets) and `v ± effort dt / M_kk` (the joint's own
/// inertia: the coupled motors reach at least this much).
///
/// `data` must hold the kinematics of `state` (placements and world inertias,
/// as [`Env`](super::Env) keeps them after every step, reset and restore): the
/// mass matrix is built from them without running forward kinematics again.
#[allow(clippy::too_many_arguments)]
pub fn barrier(
    model: &Model,
    data: &mut Data,
    state: &State,
    joints: &[usize],
    scales: &[f64],
    dt: f64,
    gains: &ShieldGains,
    out: &mut Barrier,
) -> bool {
    let axis_angle = base_rotation(state.q.as_slice()).scaled_axis();
    let angle = axis_angle.norm();
    if angle < 1e-9 {
        return false;
    }
    let axis = axis_angle / angle;
    let mut map = MomentumMap::new(joints.len());
    if !map.fill(model, data, state, joints, scales, dt) {
        return false;
    }
    map.base_barrier(&axis, angle, gains, out);
    true
}

/// The base's twist as an affine function of the commanded rates, from
/// momentum conservation: `v_b = c - Σ_k w_k r_k` (base frame: linear, then
/// angular), and the box each rate can reach in the step.
#[derive(Clone, Debug)]
pub struct MomentumMap {
    /// `M_bb⁻¹ h_b`: the base twist with every commanded rate 0.
    pub c: Vector6<f64>,
    /// `M_bb⁻¹ M_bk` per action entry.
    pub w: Vec<Vector6<f64>>,
    /// Lowest reachable rate of each entry [rad/s].
    pub lo: Vec<f64>,
    /// Highest reachable rate of each entry [rad/s].
    pub hi: Vec<f64>,
}

impl MomentumMap {
    /// Buffers for `n` actions.
    pub fn new(n: usize) -> MomentumMap {
        MomentumMap {
            c: Vector6::zeros(),
            w: vec![Vector6::zeros(); n],
            lo: vec![0.0; n],
            hi: vec![0.0; n],
        }
    }

    /// The map at `state` (arguments as [`barrier`]); false where the base's
    /// mass matrix block is not positive definite.
    pub fn fill(
        &mut self,
        model: &Model,
        data: &mut Data,
        state: &State,
        joints: &[usize],
        scales: &[f64],
        dt: f64,
    ) -> bool {
        crba_from_placements(model, data);
        let m = &data.mass_matrix;
        let Some(chol) = m.fixed_view::<6, 6>(0, 0).into_owned().cholesky() else {
            return false;
        };
        let h_b: Vector6<f64> = m.fixed_rows::<6>(0) * &state.v;
        self.c = chol.solve(&h_b);
        for (k, &j) in joints.iter().enumerate() {
            let body = &model.bodies[j + 1];
            let iv = body.idx_v;
            self.w[k] = chol.solve(&m.fixed_view::<6, 1>(0, iv).into_owned());
            let l = &body.limits;
            let q = state.q[body.idx_q];
            let v = state.v[iv];
            let reach = l.effort * dt / m[(iv, iv)];
            let (lo, hi) = l.rate_range(q, dt);
            let lo = lo.max(-scales[k]).max(v - reach);
            let hi = hi.min(scales[k]).min(v + reach);
            self.lo[k] = lo;
            self.hi[k] = hi.max(lo);
        }
        true
    }

    /// The base-attitude barrier for the error `angle` [rad] about `axis`.
    fn base_barrier(
        &self,
        axis: &nalgebra::Vector3<f64>,
        angle: f64,
        gains: &ShieldGains,
        out: &mut Barrier,
    ) {
        out.b = axis.dot(&self.c.fixed_rows::<3>(3)) - gains.gain * (gains.bound - angle);
        for k in 0..self.w.len() {
            out.alpha[k] = axis.dot(&self.w[k].fixed_rows::<3>(3));
        }
        out.lo.copy_from_slice(&self.lo);
        out.hi.copy_from_slice(&self.hi);
    }
}

/// Dykstra rounds of [`Shield::apply`] when barriers are solved together.
const ROUNDS: usize = 200;

/// A round that moves no rate by more than this [rad/s] ends them.
const SETTLED: f64 = 1e-10;

/// The layer with its buffers: one per environment, sized for its actions
/// and for `max_rows` distance barriers.
#[derive(Clone, Debug)]
pub struct Shield {
    barrier: Barrier,
    /// Each distance row in turn, for the projection (the box the map's).
    distance: Barrier,
    projector: Projector,
    r0: Vec<f64>,
    d: Vec<f64>,
    map: MomentumMap,
    /// Distance barriers (`Σ alpha r >= b`), `rows` of them in use: their
    /// sensitivities, `n` per row, and bounds.
    rows_alpha: Vec<f64>,
    rows_b: Vec<f64>,
    rows: usize,
    /// Dykstra's iterate, trial point and one increment per barrier.
    x: Vec<f64>,
    y: Vec<f64>,
    increments: Vec<f64>,
}

impl Shield {
    /// The layer for `n` actions and up to `max_rows` distance barriers.
    pub fn new(n: usize, max_rows: usize) -> Shield {
        Shield {
            barrier: Barrier::new(n),
            distance: Barrier::new(n),
            projector: Projector::new(n),
            r0: vec![0.0; n],
            d: vec![0.0; n],
            map: MomentumMap::new(n),
            rows_alpha: vec![0.0; n * max_rows],
            rows_b: vec![0.0; max_rows],
            rows: 0,
            x: vec![0.0; n],
            y: vec![0.0; n],
            increments: vec![0.0; n * (max_rows + 1)],
        }
    }

    /// The momentum map at `state` (arguments as [`barrier`]): what the
    /// distance barriers are built from. False where it cannot be made.
    pub fn prepare(
        &mut self,
        model: &Model,
        data: &mut Data,
        state: &State,
        joints: &[usize],
        scales: &[f64],
        dt: f64,
    ) -> bool {
        self.rows = 0;
        let ok = self.map.fill(model, data, state, joints, scales, dt);
        self.distance.lo.copy_from_slice(&self.map.lo);
        self.distance.hi.copy_from_slice(&self.map.hi);
        ok
    }

    /// Adds the barrier `ḋ >= -gain (distance - margin)` on a distance
    /// whose rate is `g · v + extra` (`g` over the generalized velocity, its
    /// first 6 entries the base twist's, base frame; `extra` [m/s] what moves
    /// without the robot: the client), `joints` the action's model joints.
    /// After [`Shield::prepare`]; ignored beyond the buffers' rows.
    pub fn keep_distance(
        &mut self,
        model: &Model,
        joints: &[usize],
        g: &[f64],
        extra: f64,
        distance: f64,
        margin: f64,
        gain: f64,
    ) {
        let n = self.r0.len();
        if self.rows == self.rows_b.len() {
            return;
        }
        let gb = Vector6::from_column_slice(&g[..6]);
        let row = &mut self.rows_alpha[self.rows * n..(self.rows + 1) * n];
        for (k, &j) in joints.iter().enumerate() {
            row[k] = g[model.bodies[j + 1].idx_v] - gb.dot(&self.map.w[k]);
        }
        self.rows_b[self.rows] = -gain * (distance - margin) - gb.dot(&self.map.c) - extra;
        self.rows += 1;
    }

    /// Applies the layer to the clipped action `action` (in place; the first
    /// `wheels` entries are the wheels): the base-attitude barrier where
    /// `gains` is given (and the base is not level), and the distance
    /// barriers added since [`Shield::prepare`], all at once: the weighted
    /// nearest rates that satisfy every barrier within the reachable box
    /// (Dykstra's alternating projections where there is more than one).
    /// Returns the size of the change (L1, normalized action units; 0 when
    /// the command passed). `state` and `scales` as [`barrier`];
    /// [`Shield::prepare`] must have run at this state.
    #[allow(clippy::too_many_arguments)]
    pub fn apply(
        &mut self,
        state: &State,
        scales: &[f64],
        wheels: usize,
        gains: Option<&ShieldGains>,
        action: &mut [f64],
    ) -> f64 {
        let base = gains.and_then(|g| {
            let axis_angle = base_rotation(state.q.as_slice()).scaled_axis();
            let angle = axis_angle.norm();
            (angle >= 1e-9).then(|| {
                self.map
                    .base_barrier(&(axis_angle / angle), angle, g, &mut self.barrier);
            })
        });
        let arm_weight = gains.map_or(1.0, |g| g.arm_weight);
        for k in 0..action.len() {
            self.r0[k] = action[k] * scales[k];
            self.d[k] = scales[k] * scales[k] * if k < wheels { 1.0 } else { arm_weight };
        }
        let r: &[f64] = match (base.is_some(), self.rows) {
            (false, 0) => return 0.0,
            (true, 0) => match self.projector.project(&self.barrier, &self.r0, &self.d) {
                Some(r) => r,
                None => return 0.0,
            },
            _ => {
                if !self.solve_together(base.is_some()) {
                    return 0.0;
                }
                &self.x
            }
        };
        let mut change = 0.0;
        for k in 0..action.len() {
            let start = self.r0[k].clamp(self.map.lo[k], self.map.hi[k]);
            if r[k] != start {
                let a = (r[k] / scales[k]).clamp(-1.0, 1.0);
                change += (a - action[k]).abs();
                action[k] = a;
            }
        }
        change
    }

    /// Dykstra's projection of `r0` onto every barrier (the base's first,
    /// where `with_base`) within the box, into `x`; false when the clamped
    /// `r0` satisfies all of them already.
    fn solve_together(&mut self, with_base: bool) -> bool {
        let n = self.r0.len();
        let sets = self.rows + usize::from(with_base);
        for k in 0..n {
            self.x[k] = self.r0[k].clamp(self.map.lo[k], self.map.hi[k]);
        }
        let satisfied = |alpha: &[f64], b: f64, x: &[f64]| {
            alpha.iter().zip(x).map(|(a, x)| a * x).sum::<f64>() >= b
        };
        let all_hold = (!with_base || satisfied(&self.barrier.alpha, self.barrier.b, &self.x))
            && (0..self.rows).all(|i| {
                satisfied(
                    &self.rows_alpha[i * n..(i + 1) * n],
                    self.rows_b[i],
                    &self.x,
                )
            });
        if all_hold {
            return false;
        }
        self.increments[..sets * n].fill(0.0);
        for _ in 0..ROUNDS {
            let mut moved: f64 = 0.0;
            for set in 0..sets {
                let row = if with_base {
                    set.checked_sub(1)
                } else {
                    Some(set)
                };
                let inc = &mut self.increments[set * n..(set + 1) * n];
                for k in 0..n {
                    self.y[k] = self.x[k] + inc[k];
                }
                let barrier = match row {
                    None => &self.barrier,
                    Some(i) => {
                        self.distance
                            .alpha
                            .copy_from_slice(&self.rows_alpha[i * n..(i + 1) * n]);
                        self.distance.b = self.rows_b[i];
                        &self.distance
                    }
                };
                let projected = self.projector.project(barrier, &self.y, &self.d);
                for k in 0..n {
                    let p =
                        projected.map_or(self.y[k].clamp(self.map.lo[k], self.map.hi[k]), |r| r[k]);
                    inc[k] = self.y[k] - p;
                    moved = moved.max((p - self.x[k]).abs());
                    self.x[k] = p;
                }
            }
            if moved < SETTLED {
                break;
            }
        }
        true
    }
}
