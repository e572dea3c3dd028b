//! The fused tanh MLP: forward with the activations kept for the backward,
//! and the backward into a flat gradient, on plain row-major slices.
//!
//! Layout is burn's `Linear` (`y = x W + b`, `W` row-major `[in, out]`), the
//! parameters in burn's visit order `[W1, b1, ..., WL, bL]`, so a burn module's
//! tensors are read where they are and the flat gradient splits back into
//! burn's `GradientsParams` (`super::update`). Per layer, forward: one
//! matrix product (faer, sequential) into the output, then bias and tanh in one
//! vectorized pass (`super::simd`); the output is kept for the backward.
//! Backward: one pass `g · (1 - y²)` from the kept output, the bias gradient as
//! column sums, two matrix products (weights, and the input gradient unless it
//! is the first layer). No allocation once a [`Tape`] has seen its largest
//! batch.
//!
//! A row-major `[r, c]` buffer is read by faer as the column-major `[c, r]`
//! matrix, its transpose; so `Zᵀ = Wᵀ Xᵀ`, `dWᵀ = Gᵀ X`, `dXᵀ = W Gᵀ`.
//!
//! Generic over [`Real`] so that the tests can check the f32 kernels against
//! the same code in f64 and the f64 code against central finite differences.

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};

/// A float the fused kernels run on (f32 for training, f64 for the
/// finite-difference tests).
pub trait Real: faer::traits::RealField + num_traits::Float + Send + Sync + 'static {
    /// `z[i, j] = tanh(z[i, j] + b[j])` for the rows of `z`.
    fn bias_tanh(z: &mut [Self], b: &[Self]);
    /// `g[k] *= 1 - y[k]²`.
    fn tanh_backward(g: &mut [Self], y: &[Self]);
    /// From f64 (constants).
    fn of(x: f64) -> Self;
}

impl Real for f32 {
    fn bias_tanh(z: &mut [f32], b: &[f32]) {
        super::simd::bias_tanh(z, b);
    }
    fn tanh_backward(g: &mut [f32], y: &[f32]) {
        super::simd::tanh_backward(g, y);
    }
    fn of(x: f64) -> f32 {
        x as f32
    }
}

impl Real for f64 {
    fn bias_tanh(z: &mut [f64], b: &[f64]) {
        for row in z.chunks_exact_mut(b.len()) {
            for (v, &b) in row.iter_mut().zip(b) {
                *v = (*v + b).tanh();
            }
        }
    }
    fn tanh_backward(g: &mut [f64], y: &[f64]) {
        for (g, &y) in g.iter_mut().zip(y) {
            *g *= 1.0 - y * y;
        }
    }
    fn of(x: f64) -> f64 {
        x
    }
}

/// Where each parameter of an MLP with layer widths `sizes` (`[in, hidden...,
/// out]`) starts in the flat visit-order vector: `[W1, b1, W2, b2, ...]`, and
/// the total length.
pub fn offsets(sizes: &[usize]) -> (Vec<usize>, usize) {
    let mut at = 0;
    let mut out = Vec::with_capacity(2 * sizes.len());
    for w in sizes.windows(2) {
        out.push(at);
        at += w[0] * w[1];
        out.push(at);
        at += w[1];
    }
    (out, at)
}

/// One shard's scratch for one MLP: each layer's output for the rows of the
/// last forward, and two gradient buffers for the backward.
#[derive(Clone, Debug, Default)]
pub struct Tape<T> {
    rows: usize,
    acts: Vec<Vec<T>>,
    /// The gradient of the loss with respect to the current layer's output
    /// (`[rows, width]`); the caller fills it for the last layer.
    pub delta: Vec<T>,
    spare: Vec<T>,
}

impl<T: Real> Tape<T> {
    /// The network's output of the last forward, `[rows, out]`.
    pub fn output(&self) -> &[T] {
        self.acts.last().map_or(&[], |a| a.as_slice())
    }

    /// Rows of the last forward.
    pub fn rows(&self) -> usize {
        self.rows
    }
}

fn col_major<T>(s: &[T], nrows: usize, ncols: usize) -> MatRef<'_, T> {
    MatRef::from_column_major_slice(&s[..nrows * ncols], nrows, ncols)
}

fn col_major_mut<T>(s: &mut [T], nrows: usize, ncols: usize) -> MatMut<'_, T> {
    MatMut::from_column_major_slice_mut(&mut s[..nrows * ncols], nrows, ncols)
}

/// Forward of `rows` rows of `x` (`[rows, sizes[0]]`) through the MLP with
/// parameters `params` (`[W1, b1, ...]`, burn's layout); tanh after every layer
/// but the last. The activations stay in `tape`; the output is
/// [`Tape::output`].
pub fn forward<T: Real>(
    sizes: &[usize],
    params: &[&[T]],
    x: &[T],
    rows: usize,
    tape: &mut Tape<T>,
) {
    let layers = sizes.len() - 1;
    debug_assert_eq!(params.len(), 2 * layers);
    debug_assert_eq!(x.len(), rows * sizes[0]);
    tape.rows = rows;
    tape.acts.resize_with(layers, Vec::new);
    for l in 0..layers {
        let (n_in, n_out) = (sizes[l], sizes[l + 1]);
        let (done, rest) = tape.acts.split_at_mut(l);
        let input: &[T] = if l == 0 { x } else { &done[l - 1] };
        let out = &mut rest[0];
        out.resize(rows * n_out, T::zero());
        let (w, b) = (params[2 * l], params[2 * l + 1]);
        if rows > 0 {
            matmul(
                col_major_mut(out, n_out, rows),
                Accum::Replace,
                col_major(w, n_out, n_in),
                col_major(input, n_in, rows),
                T::one(),
                Par::Seq,
            );
        }
        if l + 1 < layers {
            T::bias_tanh(out, b);
        } else {
            for row in out.chunks_exact_mut(n_out) {
                for (v, &b) in row.iter_mut().zip(b) {
                    *v += b;
                }
            }
        }
    }
}

/// Backward of the last [`forward`] (same `sizes`, `params`, `x`) from the
/// output gradient in `tape.delta` (`[rows, out]`): writes every parameter's
/// gradient into `grads` (flat, visit order, [`offsets`]), overwriting it.
pub fn backward<T: Real>(
    sizes: &[usize],
    params: &[&[T]],
    x: &[T],
    tape: &mut Tape<T>,
    grads: &mut [T],
) {
    let layers = sizes.len() - 1;
    let rows = tape.rows;
    debug_assert_eq!(grads.len(), offsets(sizes).1);
    debug_assert_eq!(tape.delta.len(), rows * sizes[layers]);
    if rows == 0 {
        grads.fill(T::zero());
        return;
    }
    // Layer l's `[W, b]` end where layer l + 1's begin (the last at the end).
    let mut end = grads.len();
    for l in (0..layers).rev() {
        let (n_in, n_out) = (sizes[l], sizes[l + 1]);
        let input: &[T] = if l == 0 { x } else { &tape.acts[l - 1] };
        let start = end - n_in * n_out - n_out;
        let (gw, gb) = grads[start..end].split_at_mut(n_in * n_out);
        end = start;
        let g = &tape.delta;
        matmul(
            col_major_mut(gw, n_out, n_in),
            Accum::Replace,
            col_major(g, n_out, rows),
            col_major(input, n_in, rows).transpose(),
            T::one(),
            Par::Seq,
        );
        let gb = &mut gb[..n_out];
        gb.copy_from_slice(&g[..n_out]);
        for row in g.chunks_exact(n_out).skip(1) {
            for (s, &v) in gb.iter_mut().zip(row) {
                *s += v;
            }
        }
        if l > 0 {
            let spare = &mut tape.spare;
            spare.resize(rows * n_in, T::zero());
            matmul(
                col_major_mut(spare, n_in, rows),
                Accum::Replace,
                col_major(params[2 * l], n_out, n_in).transpose(),
                col_major(g, n_out, rows),
                T::one(),
                Par::Seq,
            );
            T::tanh_backward(&mut spare[..rows * n_in], input);
            std::mem::swap(&mut tape.delta, &mut tape.spare);
            tape.delta.truncate(rows * n_in);
        }
    }
}
