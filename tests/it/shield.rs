//! The base-attitude safety layer (`action.base_shield`): its projection is the
//! nearest admissible command (against a bisection on the multiplier), it holds
//! the base below its bound where the same commands without it tumble the base,
//! and where it has nothing to correct it changes nothing, bit for bit.

use proptest::prelude::*;
use rand::Rng;
use rfsr_common::env::{Barrier, Env, Projector};

/// The paper robot's action length (3 wheels, 6 arm joints).
const N: usize = 9;

/// `clamp(r0 + λ d ⊙ alpha)` into the box.
fn along(b: &Barrier, r0: &[f64; N], d: &[f64; N], lambda: f64) -> [f64; N] {
    std::array::from_fn(|k| {
        (r0[k].clamp(b.lo[k], b.hi[k]) + lambda * d[k] * b.alpha[k]).clamp(b.lo[k], b.hi[k])
    })
}

fn dot(a: &[f64; N], r: &[f64; N]) -> f64 {
    (0..N).map(|k| a[k] * r[k]).sum()
}

fn arrays(lo: f64, hi: f64) -> impl Strategy<Value = [f64; N]> {
    proptest::array::uniform9(lo..hi)
}

proptest! {
    /// The result lies in the box, satisfies the barrier whenever any rates in
    /// the box do (else it is the box corner that comes closest), and is the
    /// point on the projection path `clamp(r0 + λ d alpha)` with the smallest
    /// admissible λ, found here by 200 bisection steps (tolerance 1e-7 rad/s).
    #[test]
    fn projection_is_the_nearest_admissible_command(
        alpha in arrays(-1.0, 1.0),
        lo in arrays(-2.0, 0.0),
        width in arrays(0.0, 3.0),
        r0 in arrays(-3.0, 3.0),
        d in arrays(0.0, 2.0),
        b in -3.0f64..3.0,
    ) {
        let hi: [f64; N] = std::array::from_fn(|k| lo[k] + width[k]);
        let barrier = Barrier { alpha: alpha.to_vec(), b, lo: lo.to_vec(), hi: hi.to_vec() };
        let start = along(&barrier, &r0, &d, 0.0);
        let mut projector = Projector::new(N);
        let Some(r) = projector.project(&barrier, &r0, &d) else {
            prop_assert!(dot(&alpha, &start) >= b);
            return Ok(());
        };
        prop_assert!(dot(&alpha, &start) < b);
        let r: [f64; N] = r.try_into().expect("one entry per rate");
        for k in 0..N {
            prop_assert!(r[k] >= lo[k] && r[k] <= hi[k], "entry {k}: {} not in [{}, {}]", r[k], lo[k], hi[k]);
        }
        let best = dot(&alpha, &along(&barrier, &r0, &d, 1e12));
        if best < b {
            // Infeasible: every entry that can help sits at the bound it moves toward.
            for k in 0..N {
                let moving = d[k] * alpha[k] != 0.0;
                let want = if !moving { start[k] } else if alpha[k] > 0.0 { hi[k] } else { lo[k] };
                prop_assert!((r[k] - want).abs() < 1e-9, "entry {k}: {} vs {want}", r[k]);
            }
            return Ok(());
        }
        prop_assert!(dot(&alpha, &r) >= b - 1e-9, "{} < {b}", dot(&alpha, &r));
        let (mut a, mut z) = (0.0f64, 1e12f64);
        for _ in 0..200 {
            let m = 0.5 * (a + z);
            if dot(&alpha, &along(&barrier, &r0, &d, m)) >= b { z = m } else { a = m }
        }
        let reference = along(&barrier, &r0, &d, z);
        for k in 0..N {
            prop_assert!((r[k] - reference[k]).abs() < 1e-7, "entry {k}: {} vs {}", r[k], reference[k]);
        }
    }
}

/// A command that swings the arm at full rate, reversing every 150 steps, with
/// the wheels still: the reaction turns the base.
fn swing(k: u32, r: &mut impl Rng) -> [f32; N] {
    let s = if (k / 150) % 2 == 0 { 1.0 } else { -1.0 };
    std::array::from_fn(|i| if i < 3 { r.random_range(-0.2..0.2) } else { s })
}

/// Largest base error over 600 steps of `swing` from 8 wide starts.
fn worst_base(c: &rfsr_common::config::RunConfig) -> (f64, f64) {
    let mut worst = 0.0f64;
    let mut shielded = 0.0;
    for seed in 0..8 {
        let mut env = Env::new(c, seed, 0).unwrap();
        let mut r = rfsr_tests::rng(seed);
        for k in 0..600 {
            let info = env.step(&swing(k, &mut r)).unwrap();
            worst = worst.max(info.worst_base);
            shielded += info.shield;
        }
    }
    (worst, shielded)
}

/// From the wide starts, the swinging arm takes the base past 0.15 rad; with
/// the layer at 0.12 rad the same commands keep it within 0.12 rad + 2 mrad
/// (what the one-step model leaves out) at every step.
#[test]
fn shield_holds_the_base_where_the_command_would_not() {
    let mut c = rfsr_tests::wide_config();
    c.task.base_limit = f64::INFINITY;
    c.task.max_steps = 100_000;
    c.validate().unwrap();
    let (free, none) = worst_base(&c);
    assert_eq!(none, 0.0, "off by default");
    assert!(
        free > 0.15,
        "without the layer the base passes the bound: {free}"
    );
    c.action.base_shield = 0.12;
    c.validate().unwrap();
    let (held, shielded) = worst_base(&c);
    eprintln!(
        "worst base error: {free:.3} rad free, {held:.4} rad shielded (total change {shielded:.1})"
    );
    assert!(held <= 0.122, "shielded: {held}");
    assert!(shielded > 0.0);
}

/// Far from its bound (3 rad, so `d|e|/dt` may be up to ~6 rad/s) the layer
/// lets random commands through: the same trajectory bit for bit as without it.
#[test]
fn shield_changes_nothing_it_does_not_have_to() {
    let c = rfsr_tests::wide_config();
    let mut s = c.clone();
    s.action.base_shield = 3.0;
    s.validate().unwrap();
    let (mut a, mut b) = (Env::new(&c, 4, 0).unwrap(), Env::new(&s, 4, 0).unwrap());
    let mut r = rfsr_tests::rng(5);
    let (mut oa, mut ob) = (vec![0.0f32; a.obs_dim()], vec![0.0f32; b.obs_dim()]);
    for _ in 0..300 {
        let act: [f32; N] = std::array::from_fn(|_| r.random_range(-1.0..1.0));
        let (x, y) = (a.step(&act).unwrap(), b.step(&act).unwrap());
        assert_eq!(y.shield, 0.0);
        assert_eq!(x, y);
        a.observe(&mut oa);
        b.observe(&mut ob);
        assert_eq!(oa, ob);
    }
}
