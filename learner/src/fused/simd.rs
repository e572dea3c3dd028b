//! The element-wise passes of the fused MLP, vectorized: `tanh(z + b)` over
//! the rows of a layer (forward) and `g · (1 - y²)` (backward).
//!
//! The tanh is ours: `1 - 2 / (e^{2x} + 1)` with a branch-free `exp`
//! (Cody–Waite reduction `2x = n ln2 + r`, a degree-7 Taylor polynomial in `r`,
//! `2^n` from the exponent bits), written as plain scalar code that the compiler
//! vectorizes. Each pass runs under [`pulp::Arch::dispatch`], which picks the
//! widest instruction set the CPU has at run time (AVX2 here; SSE2 on a CPU
//! without it: the binary still runs everywhere). The arithmetic is the same
//! operations in the same order on every path (no fused multiply-add is
//! introduced: Rust does not contract `a * b + c`), so results do not depend
//! on which path ran.
//!
//! Accuracy (tested): within 2.5e-7 absolute of `f64::tanh` on [-20, 20]
//! (the same form as the burn network's tanh, `common/src/policy.rs`), exactly
//! ±1 beyond ±9.1, NaN stays NaN.

use pulp::{Arch, Simd, WithSimd};

/// |x| beyond which tanh(x) rounds to ±1 in f32 (1 - tanh(9.1) = 2.5e-8, under
/// half the spacing of f32 below 1).
const SATURATION: f32 = 9.1;

/// tanh of one value (the body every vectorized pass inlines).
#[inline(always)]
pub fn tanh(x: f32) -> f32 {
    // `clamp`, not min/max: NaN passes through (the update's non-finite
    // guard must see it).
    let x = x.clamp(-SATURATION, SATURATION);
    let y = 2.0 * x;
    // n = round(y / ln 2) by the 1.5·2^23 trick (|y / ln 2| < 26): t's low
    // mantissa bits hold n, t - ROUND is n as a float. (No float-to-int
    // conversion: Rust's saturating `as` would keep the loop scalar.)
    const ROUND: f32 = 12_582_912.0;
    let t = y * std::f32::consts::LOG2_E + ROUND;
    let n = t - ROUND;
    // ln 2 split so that n · LN2_HI is exact.
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    let r = (y - n * LN2_HI) - n * LN2_LO;
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0
                    + r * (1.0 / 24.0
                        + r * (1.0 / 120.0 + r * (1.0 / 720.0 + r * (1.0 / 5040.0)))))));
    // 2^n: exponent field n + 127 (ROUND's bits are 0x4B40_0000 + 0). NaN:
    // p is NaN and so is the result.
    let scale = f32::from_bits(t.to_bits().wrapping_sub(0x4B40_0000 - 127) << 23);
    1.0 - 2.0 / (p * scale + 1.0)
}

/// `z[i, j] = tanh(z[i, j] + b[j])` for the rows of `z` (row length `b.len()`).
pub fn bias_tanh(z: &mut [f32], b: &[f32]) {
    struct Pass<'a>(&'a mut [f32], &'a [f32]);
    impl WithSimd for Pass<'_> {
        type Output = ();
        #[inline(always)]
        fn with_simd<S: Simd>(self, _: S) {
            for row in self.0.chunks_exact_mut(self.1.len()) {
                for (v, &b) in row.iter_mut().zip(self.1) {
                    *v = tanh(*v + b);
                }
            }
        }
    }
    Arch::new().dispatch(Pass(z, b));
}

/// `g[k] *= 1 - y[k]²`: the gradient through tanh from its output `y`.
pub fn tanh_backward(g: &mut [f32], y: &[f32]) {
    struct Pass<'a>(&'a mut [f32], &'a [f32]);
    impl WithSimd for Pass<'_> {
        type Output = ();
        #[inline(always)]
        fn with_simd<S: Simd>(self, _: S) {
            for (g, &y) in self.0.iter_mut().zip(self.1) {
                *g *= 1.0 - y * y;
            }
        }
    }
    Arch::new().dispatch(Pass(g, y));
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Dense grid on [-20, 20] plus the special values.
    #[test]
    fn tanh_is_accurate_saturates_and_keeps_nan() {
        let mut worst = 0.0f64;
        let n = 400_001;
        let xs: Vec<f32> = (0..n)
            .map(|i| -20.0 + 40.0 * i as f32 / (n - 1) as f32)
            .collect();
        let mut ys = xs.clone();
        bias_tanh(&mut ys, &[0.0]);
        for (x, y) in xs.iter().zip(&ys) {
            worst = worst.max((f64::from(*y) - f64::from(*x).tanh()).abs());
            // The vectorized pass and the scalar body agree exactly.
            assert_eq!(y.to_bits(), tanh(*x).to_bits(), "x = {x}");
        }
        assert!(worst <= 2.5e-7, "max abs error {worst}");
        for (x, want) in [
            (9.2f32, 1.0f32),
            (-9.2, -1.0),
            (1e30, 1.0),
            (-30.0, -1.0),
            (f32::INFINITY, 1.0),
            (f32::NEG_INFINITY, -1.0),
            (0.0, 0.0),
        ] {
            assert_eq!(tanh(x), want, "tanh({x})");
        }
        assert!(tanh(f32::NAN).is_nan());
        let mut v = vec![1.0, f32::NAN, 2.0];
        bias_tanh(&mut v, &[0.0, 0.0, 0.0]);
        assert!(v[1].is_nan() && v[0].is_finite() && v[2].is_finite());
    }

    /// Bias broadcast over rows whose length is not a multiple of the vector
    /// width, and the backward pass's closed form.
    #[test]
    fn bias_rows_and_backward() {
        let (rows, cols) = (3, 11);
        let z: Vec<f32> = (0..rows * cols)
            .map(|k| (k as f32 * 0.37).sin() * 3.0)
            .collect();
        let b: Vec<f32> = (0..cols).map(|j| j as f32 * 0.1 - 0.5).collect();
        let mut y = z.clone();
        bias_tanh(&mut y, &b);
        for i in 0..rows {
            for j in 0..cols {
                let want = f64::from(z[i * cols + j] + b[j]).tanh();
                assert!((f64::from(y[i * cols + j]) - want).abs() <= 2.5e-7);
            }
        }
        let mut g: Vec<f32> = (0..rows * cols).map(|k| k as f32 - 7.0).collect();
        let g0 = g.clone();
        tanh_backward(&mut g, &y);
        for k in 0..g.len() {
            assert_eq!(g[k], g0[k] * (1.0 - y[k] * y[k]));
        }
    }
}
