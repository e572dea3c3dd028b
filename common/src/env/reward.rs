//! Rewards (docs/DESIGN.md §4, paper §4.2): the scheduled table, eq. 10's penalty, the
//! success bonus, and the standard norm (eq. 11) and log (eq. 12) rewards.

use crate::config::{RewardKind, RewardSection};

/// The task errors of one state.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Errors {
    /// `|p_T - p_ee|` [m].
    pub position: f64,
    /// Rotation angle of `q_T q_ee⁻¹` [rad], in [0, π].
    pub orientation: f64,
    /// Rotation angle of `q_B,des q_B⁻¹` [rad], in [0, π] (desired: identity).
    pub base: f64,
    /// `|ω_B|` [rad/s], base angular speed.
    pub base_rate: f64,
}

/// The paper's 8-branch table. An error counts as small when strictly below
/// `threshold`; at exactly the threshold it counts as large (the paper writes
/// `<` and `>` and leaves equality open).
pub fn scheduled(threshold: f64, e: &Errors) -> f64 {
    let (p, o, b) = (e.position, e.orientation, e.base);
    let small = |x: f64| x < threshold;
    match (small(p), small(o), small(b)) {
        (true, true, true) => (-p - o - b) / 10.0,
        (true, true, false) => (-p - o - 3.0 * b) / 5.0,
        (true, false, true) => (-p - 3.0 * o - b) / 5.0,
        (true, false, false) => (-p - 3.0 * o - 5.0 * b) / 10.0,
        (false, true, true) => (-3.0 * p - o - b) / 5.0,
        (false, true, false) => (-3.0 * p - o - 5.0 * b) / 10.0,
        (false, false, true) => (-5.0 * p - 3.0 * o - 2.0 * b) / 10.0,
        (false, false, false) => (-3.0 * p - 2.0 * o - 5.0 * b) / 10.0,
    }
}

/// Eq. 10's penalty (to subtract): `scale (w_ω |ω_B| + w_a |a_t - a_{t-1}|)`,
/// actions in normalised [-1, 1] units.
pub fn penalty(r: &RewardSection, e: &Errors, action: &[f64], previous: &[f64]) -> f64 {
    let change = action
        .iter()
        .zip(previous)
        .map(|(a, b)| (a - b) * (a - b))
        .sum::<f64>()
        .sqrt();
    r.penalty_scale * (r.base_rate_weight * e.base_rate + r.action_change_weight * change)
}

/// The reward of one step. All three kinds subtract eq. 10's penalty and add the
/// success bonus on the terminating step, so they differ only in how the errors
/// are shaped (an assumption: the paper applies eq. 10 to its scheduled reward and
/// does not say whether its baselines had it).
pub fn reward(
    r: &RewardSection,
    e: &Errors,
    action: &[f64],
    previous: &[f64],
    success: bool,
) -> f64 {
    let shaped = match r.kind {
        RewardKind::Scheduled => scheduled(r.threshold, e),
        RewardKind::Norm => -r.a * e.position - r.b * e.orientation - r.c * e.base,
        RewardKind::Log => {
            let l = |w: f64, x: f64| -(w * x).max(r.log_floor).ln();
            l(r.a, e.position) + l(r.b, e.orientation) + l(r.c, e.base)
        }
    };
    let bonus = if success { r.success_bonus } else { 0.0 };
    shaped - penalty(r, e, action, previous) + bonus
}

#[cfg(test)]
mod tests {
    //! Each branch of the table with a hand-computed value (tolerance 1e-12).
    use super::*;

    fn e(p: f64, o: f64, b: f64) -> Errors {
        Errors {
            position: p,
            orientation: o,
            base: b,
            base_rate: 0.0,
        }
    }

    #[test]
    fn every_branch_of_the_scheduled_table() {
        // (e_p, e_ee, e_B) and the value worked out by hand from the paper's table.
        let cases = [
            ((0.1, 0.2, 0.05), -0.035), // all small: (-0.1-0.2-0.05)/10
            ((0.1, 0.2, 0.6), -0.42),   // base large: (-0.1-0.2-1.8)/5
            ((0.1, 0.7, 0.2), -0.48),   // orientation large: (-0.1-2.1-0.2)/5
            ((0.2, 0.5, 0.4), -0.37),   // orientation, base large: (-0.2-1.5-2.0)/10
            ((0.4, 0.2, 0.1), -0.30),   // position large: (-1.2-0.2-0.1)/5
            ((0.4, 0.2, 0.6), -0.44),   // position, base large: (-1.2-0.2-3.0)/10
            ((0.4, 0.6, 0.1), -0.40),   // position, orientation large: (-2.0-1.8-0.2)/10
            ((0.4, 0.5, 0.6), -0.52),   // all large: (-1.2-1.0-3.0)/10
        ];
        for ((p, o, b), value) in cases {
            let got = scheduled(0.3, &e(p, o, b));
            assert!(
                (got - value).abs() < 1e-12,
                "({p}, {o}, {b}): {got} vs {value}"
            );
        }
    }

    #[test]
    fn threshold_itself_counts_as_large() {
        assert!((scheduled(0.3, &e(0.3, 0.0, 0.0)) - (-0.9 / 5.0)).abs() < 1e-12);
    }

    #[test]
    fn penalty_and_bonus() {
        let r = RewardSection::default();
        let mut x = e(0.1, 0.1, 0.1);
        x.base_rate = 2.0;
        let a = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0];
        let prev = [0.0; 9];
        // 0.25 (0.1 * 2 + 0.1 * sqrt(2)) = 0.05 + 0.035355...
        let pen = 0.25 * (0.2 + 0.1 * 2f64.sqrt());
        assert!((penalty(&r, &x, &a, &prev) - pen).abs() < 1e-12);
        let base = -0.03;
        assert!((reward(&r, &x, &a, &prev, false) - (base - pen)).abs() < 1e-12);
        assert!((reward(&r, &x, &a, &prev, true) - (base - pen + 100.0)).abs() < 1e-12);
    }

    #[test]
    fn norm_and_log_rewards() {
        let mut r = RewardSection {
            kind: RewardKind::Norm,
            a: 2.0,
            b: 3.0,
            c: 4.0,
            ..Default::default()
        };
        let x = e(0.5, 0.2, 0.1);
        let zero = [0.0; 9];
        assert!((reward(&r, &x, &zero, &zero, false) - (-1.0 - 0.6 - 0.4)).abs() < 1e-12);
        r.kind = RewardKind::Log;
        let expected = -(1.0f64).ln() - (0.6f64).ln() - (0.4f64).ln();
        assert!((reward(&r, &x, &zero, &zero, false) - expected).abs() < 1e-12);
        // Guarded: a zero error gives -ln(floor), not infinity.
        let g = reward(&r, &e(0.0, 0.0, 0.0), &zero, &zero, false);
        assert!((g - 3.0 * -(1e-3f64).ln()).abs() < 1e-9 && g.is_finite());
    }
}
