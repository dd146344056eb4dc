//! ∇ₛΦ of SPEC §1 and its reverse-mode derivative, written as plain `f32` loops and matrix
//! products on the host, for the CPU devices.
//!
//! The tensor formula ([`super::ValueFn::gradient_from`]) spends most of its time in the
//! overhead of many small element-wise operations and in scalar `tanh`, `exp` and `log1p`
//! calls, each done once forward and again in the backward pass. Here σ(u) and tanh(u) come
//! from a single exponential, the matrix products go to register tiles of our own (`square`
//! for output rows 16–64 wide, `narrow` for a side of at most 8) or the `gemm` crate, the
//! element-wise work on a product is done on its tiles while they are in L1 (the
//! `Epilogue`s: these loops are bound by moving buffers, not by arithmetic), the batch is
//! split over the cores, and the backward pass is derived by hand (below) and reuses what the
//! forward pass kept.
//!
//! # Forward (rows are samples, weights stored `[in, out]`)
//!
//! ```text
//!     U₀ = S K₀ + b₀,  T₀ = tanh U₀,  A₀ = σ(U₀)
//!     U_i = A_{i−1} K_i + b_i,  T_i = tanh U_i,  A_i = A_{i−1} + h σ(U_i)      i = 1 … L
//!     Z_L = w,  Z_{i−1} = Z_i + h (T_i ⊙ Z_i) K_iᵀ                              i = L … 1
//!     G = (T₀ ⊙ Z₀) K₀ᵀ + (S A)Aᵀ + b
//! ```
//!
//! with L = n_th − 1 and S = (z, t) the space-time points (A is stored as Aᵀ `[d+1, r]`, so
//! (S A)Aᵀ = S AᵀA in the SPEC's orientation).
//!
//! # Backward, given Ḡ = ∂J/∂G
//!
//! ```text
//!     b̄ = Σ_rows Ḡ;  Ā = Sᵀ(Ḡ A) + Ḡᵀ(S A);  S̄ = (Ḡ A)Aᵀ
//!     V̄ = Ḡ K₀;  K̄₀ = Ḡᵀ(T₀ ⊙ Z₀);  Z̄₀ = V̄ ⊙ T₀;  Ū₀ = V̄ ⊙ Z₀ ⊙ (1 − T₀²)
//!     for i = 1 … L:  Ȳ = h Z̄_{i−1} K_i;  K̄_i += h Z̄_{i−1}ᵀ(T_i ⊙ Z_i);
//!                     Ū_i = Ȳ ⊙ Z_i ⊙ (1 − T_i²);  Z̄_i = Z̄_{i−1} + Ȳ ⊙ T_i
//!     w̄ = Σ_rows Z̄_L;  Ā_L = 0
//!     for i = L … 1:  Ū_i += h Ā_i ⊙ T_i;  b̄_i = Σ_rows Ū_i;  K̄_i += A_{i−1}ᵀ Ū_i;
//!                     Ā_{i−1} = Ā_i + Ū_i K_iᵀ
//!     Ū₀ += Ā₀ ⊙ T₀;  b̄₀ = Σ_rows Ū₀;  K̄₀ += Sᵀ Ū₀;  S̄ += Ū₀ K₀ᵀ
//! ```
//!
//! and z̄ is the first d columns of S̄ (t is not differentiated).

use std::marker::PhantomData;
use std::ops::Range;
use std::sync::Arc;

use std::sync::Mutex;

#[cfg(target_arch = "x86_64")]
use super::{amx, narrow, square};
use super::{buffers, pool};
use crate::fast_math::{MulAdd, by_target_features, tanh_sigma_with, tanh_with};
pub use crate::fast_math::{tanh, tanh_sigma};

/// Where each parameter of Φ sits in the packed vector θ: for each layer i = 0 … n_th−1, K_i
/// `[fan_in, m]` then b_i `[m]`; then w `[m]`, Aᵀ `[d+1, r]` and b `[d+1]`, all row-major
/// (c does not enter ∇Φ).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Layout {
    pub d: usize,
    pub m: usize,
    pub n_th: usize,
    pub r: usize,
}

impl Layout {
    /// d + 1, the width of a space-time point.
    pub fn d1(&self) -> usize {
        self.d + 1
    }

    /// The ResNet step h = 1/(n_th − 1).
    pub fn h(&self) -> f32 {
        1.0 / (self.n_th as f32 - 1.0)
    }

    fn fan_in(&self, i: usize) -> usize {
        if i == 0 { self.d + 1 } else { self.m }
    }

    fn layer_start(&self, i: usize) -> usize {
        if i == 0 {
            0
        } else {
            (self.d1() + 1) * self.m + (i - 1) * (self.m + 1) * self.m
        }
    }

    /// K_i, `[fan_in, m]`.
    pub fn k(&self, i: usize) -> Range<usize> {
        let s = self.layer_start(i);
        s..s + self.fan_in(i) * self.m
    }

    /// b_i, `[m]`.
    pub fn bias(&self, i: usize) -> Range<usize> {
        let s = self.k(i).end;
        s..s + self.m
    }

    /// w, `[m]`.
    pub fn w(&self) -> Range<usize> {
        let s = self.layer_start(self.n_th);
        s..s + self.m
    }

    /// Aᵀ, `[d+1, r]`.
    pub fn a(&self) -> Range<usize> {
        let s = self.w().end;
        s..s + self.d1() * self.r
    }

    /// b, `[d+1]`.
    pub fn b(&self) -> Range<usize> {
        let s = self.a().end;
        s..s + self.d1()
    }

    /// The length of θ.
    pub fn len(&self) -> usize {
        self.b().end
    }

    /// Whether θ is empty (never, for a valid Φ).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

// ---------------------------------------------------------------------------------------------
// Matrix products
// ---------------------------------------------------------------------------------------------

/// A row-major `[rows, cols]` matrix used as itself or transposed; `weights` when it is made
/// of one θ's values alone (see [`Op::weights`]).
#[derive(Clone, Copy)]
struct Op<'a> {
    data: &'a [f32],
    rows: usize,
    cols: usize,
    transposed: bool,
    weights: Option<(&'a Arc<[f32]>, usize)>,
}

fn mat(data: &[f32], rows: usize, cols: usize) -> Op<'_> {
    Op {
        data,
        rows,
        cols,
        transposed: false,
        weights: None,
    }
}

fn tr(data: &[f32], rows: usize, cols: usize) -> Op<'_> {
    Op {
        data,
        rows,
        cols,
        transposed: true,
        weights: None,
    }
}

impl<'a> Op<'a> {
    /// The same operand, marked as weights of `theta`: values of θ, or (outside θ's memory)
    /// the one operand made from θ alone (diag(w) K_Lᵀ). The tile unit keeps its packing for
    /// the other stages with the same θ, told apart by where in θ the values are.
    fn weights(self, theta: &'a Arc<[f32]>) -> Op<'a> {
        let offset = (self.data.as_ptr() as usize).wrapping_sub(theta.as_ptr() as usize) / 4;
        let id = if offset < theta.len() {
            offset
        } else {
            usize::MAX
        };
        Op {
            weights: Some((theta, id)),
            ..self
        }
    }
}

impl Op<'_> {
    fn shape(&self) -> (usize, usize) {
        if self.transposed {
            (self.cols, self.rows)
        } else {
            (self.rows, self.cols)
        }
    }

    fn strides(&self) -> (isize, isize) {
        if self.transposed {
            (1, self.cols as isize)
        } else {
            (self.cols as isize, 1)
        }
    }
}

/// c ← α op(a) op(b) + β c, c row-major `[m, n]`: with AVX-512, products whose output rows are
/// 16–64 wide (the corridor's m = 32) by the register tiles of [`square`] (hot, 1024 × 32 × 32:
/// 14–15 µs against `gemm`'s 16 µs; its B-transposed form 15 against 16); with AVX2 and FMA,
/// products with a side of at most 8 (the corridor's d + 1 and r) by the loops of [`narrow`],
/// which run nine of the corridor's ten such shapes 1.4–4× quicker than the libraries below
/// (per shape in docs/performance.md; (S A)Aᵀ added into ∇Φ is slower, 9.9 against 7.3 µs);
/// the others by the `gemm` crate (its AVX-512 kernels where the CPU has them), except short
/// inner dimensions, which matrixmultiply does quicker than `gemm` (where `narrow` cannot run).
fn gemm(alpha: f32, a: Op, b: Op, beta: f32, c: &mut [f32]) {
    let (m, k) = a.shape();
    let (k2, n) = b.shape();
    assert_eq!(k, k2, "gemm: inner dimensions differ");
    assert!(a.data.len() >= a.rows * a.cols && b.data.len() >= b.rows * b.cols);
    assert_eq!(c.len(), m * n, "gemm: wrong output size");
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        c.iter_mut().for_each(|v| *v *= beta);
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if square::usable() && square::fits(n) && !(a.transposed && b.transposed) {
        let (a_data, b_data) = (&a.data[..a.rows * a.cols], &b.data[..b.rows * b.cols]);
        if a.transposed {
            return square::transposed_times(alpha, a_data, m, b_data, n, beta, c);
        }
        return square::rows_times(alpha, a_data, k, b_data, n, b.transposed, beta, c);
    }
    #[cfg(target_arch = "x86_64")]
    if amx::worth(m, k, n) && amx::usable() {
        let (a_data, b_data) = (&a.data[..a.rows * a.cols], &b.data[..b.rows * b.cols]);
        let (b_op, shape) = ((b_data, b.transposed, b.weights), (m, k, n));
        return amx::times(alpha, a_data, a.transposed, b_op, shape, beta, c);
    }
    #[cfg(target_arch = "x86_64")]
    if narrow::usable() {
        let (a_data, b_data) = (&a.data[..a.rows * a.cols], &b.data[..b.rows * b.cols]);
        let short = narrow::SHORT;
        if !a.transposed && k <= short {
            return narrow::short_inner(alpha, a_data, k, b_data, n, b.transposed, beta, c);
        }
        if !a.transposed && n <= short {
            return narrow::short_outer(alpha, a_data, k, b_data, n, b.transposed, beta, c);
        }
        if a.transposed && !b.transposed && m <= short && n <= short {
            return narrow::short_sides(alpha, a_data, m, b_data, n, beta, c);
        }
    }
    let (rsa, csa) = a.strides();
    let (rsb, csb) = b.strides();
    if k <= SHORT_INNER && !b.transposed {
        // z K₀ₓ-like products with a short inner dimension: matrixmultiply is quicker there.
        // SAFETY: the asserts above keep every index of op(a) (< m·k), op(b) (< k·n) and c
        // (< m·n) inside its slice; c is a unique borrow, so it aliases neither input.
        unsafe {
            matrixmultiply::sgemm(
                m,
                k,
                n,
                alpha,
                a.data.as_ptr(),
                rsa,
                csa,
                b.data.as_ptr(),
                rsb,
                csb,
                beta,
                c.as_mut_ptr(),
                n as isize,
                1,
            );
        }
        return;
    }
    // SAFETY: as above. `gemm::gemm` computes dst ← α·dst + β·lhs·rhs (its α and β are the
    // other way round from BLAS), reading dst only when asked to.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            c.as_mut_ptr(),
            1,
            n as isize,
            beta != 0.0,
            a.data.as_ptr(),
            csa,
            rsa,
            b.data.as_ptr(),
            csb,
            rsb,
            beta,
            alpha,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
}

/// Inner dimensions up to which a product with an untransposed right operand goes to
/// matrixmultiply (measured quicker there than `gemm` for k ≤ 5 at m = 32).
const SHORT_INNER: usize = 8;

/// Rows of the strips in which [`product_then`] runs products on the tile unit: 128 rows of
/// m = 512 are 256 KiB (swarm-train 1.57–1.58 s against 1.54–1.56 s, and 1.55–1.62 with 256).
#[cfg(target_arch = "x86_64")]
const STRIP_ROWS: usize = 128;

/// What becomes of a product's rows: the forward pass's element-wise work on a product (σ and
/// tanh of a layer, a row added) done while a tile of it is in L1 (`square`'s loops hand it
/// over tile by tile), so that the product is neither written to memory nor read back.
pub(super) trait Epilogue {
    /// Rows `row0 …` of the product, `tile` `[rows, n]` row-major.
    fn finish(&mut self, row0: usize, tile: &[f32]);
}

/// α op(a) op(b), `[rows, n]`, given to `epilogue`: tile by tile where `square` runs it, else
/// whole from a buffer. Inlined, so that the epilogue is compiled with the target features of
/// the chunk function that calls it (else its loops would run unvectorised and
/// `f32::mul_add` would be a library call).
#[inline(always)]
fn product_then<E: Epilogue>(alpha: f32, a: Op, b: Op, epilogue: &mut E) {
    let (rows, k) = a.shape();
    let (k2, n) = b.shape();
    assert_eq!(k, k2, "product_then: inner dimensions differ");
    #[cfg(target_arch = "x86_64")]
    if square::usable() && square::fits(n) && !a.transposed && k > 0 {
        let (a_data, b_data) = (&a.data[..a.rows * a.cols], &b.data[..b.rows * b.cols]);
        return square::rows_times_then(alpha, a_data, k, b_data, n, b.transposed, rows, epilogue);
    }
    // On the tile unit, with B one of Φ's weights (packed once, kept), in strips of rows: the
    // epilogue reads each strip from L2 instead of the whole product from memory.
    #[cfg(target_arch = "x86_64")]
    if !a.transposed
        && b.weights.is_some()
        && rows > STRIP_ROWS
        && amx::worth(STRIP_ROWS, k, n)
        && amx::usable()
    {
        let mut c = buffers::take(STRIP_ROWS * n);
        for row0 in (0..rows).step_by(STRIP_ROWS) {
            let r = STRIP_ROWS.min(rows - row0);
            let strip = Op {
                data: &a.data[row0 * k..(row0 + r) * k],
                rows: r,
                ..a
            };
            gemm(alpha, strip, b, 0.0, &mut c[..r * n]);
            epilogue.finish(row0, &c[..r * n]);
        }
        buffers::give(c);
        return;
    }
    let mut c = buffers::take(rows * n);
    gemm(alpha, a, b, 0.0, &mut c);
    epilogue.finish(0, &c);
    buffers::give(c);
}

/// A hidden layer's T = tanh(U + b) and A = σ(U + b), or A_prev + h σ(U + b) after the first,
/// from U = A_prev K (or z K₀ₓ), `[rows, m]` each.
struct Activate<'a, M> {
    bias: &'a [f32],
    th: &'a mut [f32],
    act: &'a mut [f32],
    prev: Option<&'a [f32]>,
    h: f32,
    m: usize,
    how: PhantomData<M>,
}

impl<M: MulAdd> Epilogue for Activate<'_, M> {
    #[inline(always)]
    fn finish(&mut self, row0: usize, tile: &[f32]) {
        let (m, h) = (self.m, self.h);
        let at = row0 * m..row0 * m + tile.len();
        let outs = self.th[at.clone()]
            .chunks_exact_mut(m)
            .zip(self.act[at.clone()].chunks_exact_mut(m));
        for (row, (urow, (trow, arow))) in tile.chunks_exact(m).zip(outs).enumerate() {
            let cols = urow
                .iter()
                .zip(self.bias)
                .zip(trow.iter_mut().zip(arow.iter_mut()));
            match self.prev {
                None => {
                    for ((uv, bv), (tv, av)) in cols {
                        let (tanh_u, sigma_u) = tanh_sigma_with::<M>(uv + bv);
                        *tv = tanh_u;
                        *av = sigma_u;
                    }
                }
                Some(prev) => {
                    let prow = &prev[at.start + row * m..][..m];
                    for (((uv, bv), (tv, av)), pv) in cols.zip(prow) {
                        let (tanh_u, sigma_u) = tanh_sigma_with::<M>(uv + bv);
                        *tv = tanh_u;
                        *av = pv + h * sigma_u;
                    }
                }
            }
        }
    }
}

/// The last layer's T_L = tanh(U + b), `[rows, m]`.
struct TanhOnly<'a, M> {
    bias: &'a [f32],
    th: &'a mut [f32],
    m: usize,
    how: PhantomData<M>,
}

impl<M: MulAdd> Epilogue for TanhOnly<'_, M> {
    #[inline(always)]
    fn finish(&mut self, row0: usize, tile: &[f32]) {
        let m = self.m;
        let th = &mut self.th[row0 * m..row0 * m + tile.len()];
        for (urow, trow) in tile.chunks_exact(m).zip(th.chunks_exact_mut(m)) {
            for ((uv, bv), tv) in urow.iter().zip(self.bias).zip(trow.iter_mut()) {
                *tv = tanh_with::<M>(uv + bv);
            }
        }
    }
}

/// One step back through the ResNet, Z_{i−1} = Z_i + P for P = h (T_i ⊙ Z_i) K_iᵀ, with
/// Z_i `[rows, m]` or one row (Z_L = w); at i = 1 also V₀ = Z₀ ⊙ T₀ into `v0`.
struct BackStep<'a> {
    z: &'a [f32],
    next: &'a mut [f32],
    v0: Option<(&'a [f32], &'a mut [f32])>,
    m: usize,
}

impl Epilogue for BackStep<'_> {
    #[inline(always)]
    fn finish(&mut self, row0: usize, tile: &[f32]) {
        let m = self.m;
        let at = row0 * m..row0 * m + tile.len();
        let next = &mut self.next[at.clone()];
        if self.z.len() == m {
            for (nrow, prow) in next.chunks_exact_mut(m).zip(tile.chunks_exact(m)) {
                for ((o, p), zv) in nrow.iter_mut().zip(prow).zip(self.z) {
                    *o = p + zv;
                }
            }
        } else {
            for ((o, p), zv) in next.iter_mut().zip(tile).zip(&self.z[at.clone()]) {
                *o = p + zv;
            }
        }
        if let Some((t0, v0)) = &mut self.v0 {
            for ((v, zv), tv) in v0[at.clone()].iter_mut().zip(next.iter()).zip(&t0[at]) {
                *v = zv * tv;
            }
        }
    }
}

/// The reverse pass through T_i ⊙ Z_i from the tile Ȳ (h Z̄_{i−1} K_i, or Ḡ K₀ at i = 0):
/// Ū_i = Ȳ ⊙ Z_i ⊙ (1 − T_i²) into `u_bar`, Z̄_i = Z̄_{i−1} + Ȳ ⊙ T_i (Ȳ ⊙ T₀ without a
/// previous Z̄) into `z_bar`; with `sums`, the column sums of Z̄_i and Ū_i are added into them
/// (w̄ and b̄_L at i = L, where Ū_L is final). `z` may be one row (Z_L = w).
struct BackTanh<'a> {
    z_bar_prev: Option<&'a [f32]>,
    t: &'a [f32],
    z: &'a [f32],
    u_bar: &'a mut [f32],
    z_bar: &'a mut [f32],
    sums: Option<(&'a mut [f32], &'a mut [f32])>,
    m: usize,
}

impl Epilogue for BackTanh<'_> {
    #[inline(always)]
    fn finish(&mut self, row0: usize, tile: &[f32]) {
        let m = self.m;
        let at = row0 * m..row0 * m + tile.len();
        let rows = tile.len() / m;
        let (u_bar, z_bar) = (&mut self.u_bar[at.clone()], &mut self.z_bar[at.clone()]);
        let z = if self.z.len() == m {
            self.z
        } else {
            &self.z[at.clone()]
        };
        let outs = z_bar.chunks_exact_mut(m).zip(u_bar.chunks_exact_mut(m));
        let ins = tile.chunks_exact(m).zip(self.t[at.clone()].chunks_exact(m));
        for (r, ((zb_row, u_row), (yb_row, t_row))) in outs.zip(ins).enumerate() {
            let z_row = if z.len() == m {
                z
            } else {
                &z[r * m..(r + 1) * m]
            };
            let cols = zb_row
                .iter_mut()
                .zip(u_row.iter_mut())
                .zip(yb_row.iter().zip(t_row))
                .zip(z_row);
            match self.z_bar_prev {
                Some(prev) => {
                    let prev_row = &prev[at.start + r * m..][..m];
                    for ((((zb, ub), (yb, tv)), zv), pv) in cols.zip(prev_row) {
                        *ub = yb * zv * (1.0 - tv * tv);
                        *zb = pv + yb * tv;
                    }
                }
                None => {
                    for (((zb, ub), (yb, tv)), zv) in cols {
                        *ub = yb * zv * (1.0 - tv * tv);
                        *zb = yb * tv;
                    }
                }
            }
        }
        if let Some((z_sums, u_sums)) = &mut self.sums {
            add_column_sums(z_sums, &z_bar[..rows * m]);
            add_column_sums(u_sums, &u_bar[..rows * m]);
        }
    }
}

/// Back to the first layer from the tile Ū₁ K₁ᵀ: Ā₀ = Ā₁ + Ū₁ K₁ᵀ (Ā₁ = 0 when L = 1), then
/// Ū₀ += Ā₀ ⊙ T₀ in place, and the column sums of the final Ū₀ added into `sums`.
struct BackInput<'a> {
    a_bar: Option<&'a [f32]>,
    t0: &'a [f32],
    u0: &'a mut [f32],
    sums: &'a mut [f32],
    m: usize,
}

impl Epilogue for BackInput<'_> {
    #[inline(always)]
    fn finish(&mut self, row0: usize, tile: &[f32]) {
        let m = self.m;
        let at = row0 * m..row0 * m + tile.len();
        let u0 = &mut self.u0[at.clone()];
        let t0 = &self.t0[at.clone()];
        match self.a_bar {
            Some(a_bar) => {
                let a_bar = &a_bar[at];
                for (((ub, p), ab), tv) in u0.iter_mut().zip(tile).zip(a_bar).zip(t0) {
                    *ub += (ab + p) * tv;
                }
            }
            None => {
                for ((ub, p), tv) in u0.iter_mut().zip(tile).zip(t0) {
                    *ub += p * tv;
                }
            }
        }
        add_column_sums(self.sums, u0);
    }
}

/// K_L with its columns scaled by w, `[m, m]` row-major like K_L: as the transposed operand it
/// is diag(w) K_Lᵀ, so that (T_L ⊙ w) K_Lᵀ = T_L (diag(w) K_Lᵀ).
fn columns_scaled(k: &[f32], w: &[f32], m: usize) -> Vec<f32> {
    let mut out = buffers::take(m * m);
    for (orow, krow) in out.chunks_exact_mut(m).zip(k.chunks_exact(m)) {
        for ((o, kv), wv) in orow.iter_mut().zip(krow).zip(w) {
            *o = kv * wv;
        }
    }
    out
}

/// out `[rows, len]` += x, x either `[rows, len]` or one row `[len]` added to every row.
fn add_into(out: &mut [f32], x: &[f32]) {
    if x.len() == out.len() {
        for (o, v) in out.iter_mut().zip(x) {
            *o += v;
        }
    } else {
        for orow in out.chunks_exact_mut(x.len()) {
            for (o, v) in orow.iter_mut().zip(x) {
                *o += v;
            }
        }
    }
}

/// acc `[len]` += scale · Σ_rows x `[rows, len]`.
#[inline(always)]
fn add_scaled_column_sums(acc: &mut [f32], x: &[f32], scale: f32) {
    let mut sums = vec![0.0f32; acc.len()];
    add_column_sums(&mut sums, x);
    for (a, v) in acc.iter_mut().zip(&sums) {
        *a += scale * v;
    }
}

/// acc `[len]` += Σ_rows x `[rows, len]`: the rows in blocks of four, each block summed
/// pairwise before it is added, so that the additions into `acc` (a chain through memory, one
/// per row before) are a quarter as many. The order is fixed, so the sums do not depend on
/// anything but `x`.
#[inline(always)]
fn add_column_sums(acc: &mut [f32], x: &[f32]) {
    let len = acc.len();
    let mut blocks = x.chunks_exact(4 * len);
    for block in &mut blocks {
        let (r01, r23) = block.split_at(2 * len);
        let (r0, r1) = r01.split_at(len);
        let (r2, r3) = r23.split_at(len);
        let rows = r0.iter().zip(r1).zip(r2.iter().zip(r3));
        for (a, ((v0, v1), (v2, v3))) in acc.iter_mut().zip(rows) {
            *a += (v0 + v1) + (v2 + v3);
        }
    }
    for row in blocks.remainder().chunks_exact(len) {
        for (a, v) in acc.iter_mut().zip(row) {
            *a += v;
        }
    }
}

/// x ⊙ y for y `[rows, m]` and x either `[rows, m]` or one row `[m]` broadcast.
fn product_into(out: &mut [f32], x: &[f32], y: &[f32]) {
    if x.len() == y.len() {
        for ((o, a), b) in out.iter_mut().zip(x).zip(y) {
            *o = a * b;
        }
    } else {
        for (orow, yrow) in out.chunks_exact_mut(x.len()).zip(y.chunks_exact(x.len())) {
            for ((o, a), b) in orow.iter_mut().zip(x).zip(yrow) {
                *o = a * b;
            }
        }
    }
}

/// Z_i as a slice usable against `[rows, m]` buffers: Z_L = w is one row.
fn z_at<'a>(zs: &'a [Vec<f32>], w: &'a [f32], i: usize) -> &'a [f32] {
    if i < zs.len() { &zs[i] } else { w }
}

// ---------------------------------------------------------------------------------------------
// The batch kernel
// ---------------------------------------------------------------------------------------------

/// Rows below which a batch is not split over threads.
const MIN_ROWS_PER_THREAD: usize = 32;

fn rows_per_chunk(n: usize) -> usize {
    n.div_ceil(pool::threads()).max(MIN_ROWS_PER_THREAD).max(1)
}

/// `f(0) … f(chunks − 1)` over the cores, results in order.
fn map_chunks<T: Send>(chunks: usize, f: impl Fn(usize) -> T + Sync) -> Vec<T> {
    let results: Vec<Mutex<Option<T>>> = (0..chunks).map(|_| Mutex::new(None)).collect();
    pool::run(chunks, &|i| {
        let value = f(i);
        *results[i].lock().unwrap_or_else(|e| e.into_inner()) = Some(value);
    });
    results
        .into_iter()
        .map(|r| {
            r.into_inner()
                .unwrap_or_else(|e| e.into_inner())
                .expect("every chunk ran")
        })
        .collect()
}

/// `data` cut into pieces of `len` values, each behind its own lock so that the chunks of a
/// parallel job can each take theirs.
fn pieces(data: &mut [f32], len: usize) -> Vec<Mutex<&mut [f32]>> {
    data.chunks_mut(len.max(1)).map(Mutex::new).collect()
}

/// What the forward pass keeps of one chunk of rows for the backward pass.
#[derive(Debug)]
struct ChunkTape {
    rows: usize,
    /// The whole batch's states (shared by the chunks, not copied) and this chunk's range of
    /// them, `[rows, d]`, with the time t of the points S = (z, t).
    z: Arc<Vec<f32>>,
    z_range: Range<usize>,
    t: f32,
    /// T_0 … T_L, each `[rows, m]`.
    tanh: Vec<Vec<f32>>,
    /// A_0 … A_{L−1}, each `[rows, m]`.
    act: Vec<Vec<f32>>,
    /// Z_0 … Z_{L−1}, each `[rows, m]` (Z_L = w).
    zs: Vec<Vec<f32>>,
    /// S A, `[rows, r]`.
    sa: Vec<f32>,
}

impl Drop for ChunkTape {
    fn drop(&mut self) {
        let vectors = self
            .tanh
            .drain(..)
            .chain(self.act.drain(..))
            .chain(self.zs.drain(..));
        for v in vectors.chain([std::mem::take(&mut self.sa)]) {
            buffers::give(v);
        }
    }
}

/// What [`forward_chunk`] computes besides ∇Φ: the fields of [`ChunkTape`] that it owns.
struct ChunkParts {
    tanh: Vec<Vec<f32>>,
    act: Vec<Vec<f32>>,
    zs: Vec<Vec<f32>>,
    sa: Vec<f32>,
}

/// A forward pass of [`gradient`], kept for [`gradient_backward`].
#[derive(Debug)]
pub struct Tape {
    layout: Layout,
    theta: Arc<[f32]>,
    chunks: Vec<ChunkTape>,
}

impl Tape {
    /// The packing of θ the tape was recorded with.
    pub fn layout(&self) -> &Layout {
        &self.layout
    }

    /// The number of rows of the batch.
    pub fn rows(&self) -> usize {
        self.chunks.iter().map(|c| c.rows).sum()
    }
}

by_target_features! {
    /// ∇ₛΦ at the points (z, t) of one chunk of rows; writes `out` `[rows, d+1]`.
    fn forward_chunk(
        lay: &Layout,
        theta: &Arc<[f32]>,
        z: &[f32],
        t: f32,
        out: &mut [f32],
    ) -> ChunkParts
        = forward_chunk_body::<MulAdd>
}

#[inline(always)]
fn forward_chunk_body<M: MulAdd>(
    lay: &Layout,
    theta: &Arc<[f32]>,
    z: &[f32],
    t: f32,
    out: &mut [f32],
) -> ChunkParts {
    let (d, d1, m, r, l) = (lay.d, lay.d1(), lay.m, lay.r, lay.n_th - 1);
    let h = lay.h();
    let rows = out.len() / d1;
    let k0 = &theta[lay.k(0)];
    let a_t = &theta[lay.a()];

    // S K₀ + b₀ = z K₀ₓ + (t k₀ₜ + b₀): the time row of K₀ folds into the bias, so the
    // space-time points are never assembled. Each layer's σ and tanh are taken on the product's
    // tiles as they come (the `Activate` and `TanhOnly` epilogues).
    let bias0: Vec<f32> = theta[lay.bias(0)]
        .iter()
        .zip(&k0[d * m..])
        .map(|(b, k)| b + t * k)
        .collect();
    let mut tanhs: Vec<Vec<f32>> = Vec::with_capacity(l + 1);
    let mut act: Vec<Vec<f32>> = Vec::with_capacity(l);
    for i in 0..=l {
        let bias: &[f32] = if i == 0 { &bias0 } else { &theta[lay.bias(i)] };
        let input = if i == 0 {
            (mat(z, rows, d), mat(&k0[..d * m], d, m).weights(theta))
        } else {
            (
                mat(&act[i - 1], rows, m),
                mat(&theta[lay.k(i)], m, m).weights(theta),
            )
        };
        let mut th = buffers::take(rows * m);
        if i < l {
            let mut a = buffers::take(rows * m);
            let mut step = Activate::<M> {
                bias,
                th: &mut th,
                act: &mut a,
                prev: (i > 0).then(|| act[i - 1].as_slice()),
                h,
                m,
                how: PhantomData,
            };
            product_then(1.0, input.0, input.1, &mut step);
            act.push(a);
        } else {
            let mut step = TanhOnly::<M> {
                bias,
                th: &mut th,
                m,
                how: PhantomData,
            };
            product_then(1.0, input.0, input.1, &mut step);
        }
        tanhs.push(th);
    }

    // Backwards through the ResNet: Z_{i−1} = Z_i + h (T_i ⊙ Z_i) K_iᵀ, the first step (Z_L = w,
    // one row) as T_L (diag(w) K_Lᵀ); the last also gives V₀ = T₀ ⊙ Z₀.
    let w = &theta[lay.w()];
    let mut zs: Vec<Vec<f32>> = vec![Vec::new(); l];
    let mut v0 = buffers::take(rows * m);
    let mut y = if l > 1 {
        buffers::take(rows * m)
    } else {
        Vec::new()
    };
    for i in (1..=l).rev() {
        let mut next = buffers::take(rows * m);
        let (t0, rest) = tanhs.split_at(1);
        let mut step = BackStep {
            z: z_at(&zs, w, i),
            next: &mut next,
            v0: (i == 1).then(|| (t0[0].as_slice(), v0.as_mut_slice())),
            m,
        };
        let ti = &rest[i - 1];
        if i == l {
            let kw = columns_scaled(&theta[lay.k(i)], w, m);
            product_then(h, mat(ti, rows, m), tr(&kw, m, m).weights(theta), &mut step);
            buffers::give(kw);
        } else {
            product_into(&mut y, &zs[i], ti);
            let k_i = tr(&theta[lay.k(i)], m, m).weights(theta);
            product_then(h, mat(&y, rows, m), k_i, &mut step);
        }
        zs[i - 1] = next;
    }

    // S A = z Aₓ + t aₜ.
    let mut sa = buffers::take(rows * r);
    gemm(1.0, mat(z, rows, d), mat(&a_t[..d * r], d, r), 0.0, &mut sa);
    let a_time: Vec<f32> = a_t[d * r..].iter().map(|a| t * a).collect();
    add_into(&mut sa, &a_time);
    gemm(
        1.0,
        mat(&v0, rows, m),
        tr(k0, d1, m).weights(theta),
        0.0,
        out,
    );
    gemm(1.0, mat(&sa, rows, r), tr(a_t, d1, r), 1.0, out);
    add_into(out, &theta[lay.b()]);
    buffers::give(v0);
    buffers::give(y);

    ChunkParts {
        tanh: tanhs,
        act,
        zs,
        sa,
    }
}

by_target_features! {
    /// The backward pass of one chunk: writes z̄ `[rows, d]` and adds θ̄ into `theta_bar`.
    fn backward_chunk(
        lay: &Layout,
        theta: &Arc<[f32]>,
        tape: &ChunkTape,
        g_bar: &[f32],
        z_bar: &mut [f32],
        theta_bar: &mut [f32],
    ) = backward_chunk_body
}

#[inline(always)]
fn backward_chunk_body(
    lay: &Layout,
    theta: &Arc<[f32]>,
    tape: &ChunkTape,
    g_bar: &[f32],
    z_bar: &mut [f32],
    theta_bar: &mut [f32],
) {
    let (d, d1, m, r, l) = (lay.d, lay.d1(), lay.m, lay.r, lay.n_th - 1);
    let h = lay.h();
    let (rows, z, t) = (tape.rows, &tape.z[tape.z_range.clone()], tape.t);
    let w = &theta[lay.w()];
    let k0 = &theta[lay.k(0)];
    let a_t = &theta[lay.a()];

    // Linear and quadratic terms; S = (z, t), so Sᵀ X = (zᵀX, t Σ_rows X) and z̄ = (S̄)ₓ.
    add_column_sums(&mut theta_bar[lay.b()], g_bar);
    let mut ga = buffers::take(rows * r);
    gemm(1.0, mat(g_bar, rows, d1), mat(a_t, d1, r), 0.0, &mut ga);
    {
        let a_bar = &mut theta_bar[lay.a()];
        gemm(1.0, tr(g_bar, rows, d1), mat(&tape.sa, rows, r), 1.0, a_bar);
        let (a_bar_x, a_bar_t) = a_bar.split_at_mut(d * r);
        gemm(1.0, tr(z, rows, d), mat(&ga, rows, r), 1.0, a_bar_x);
        add_scaled_column_sums(a_bar_t, &ga, t);
    }
    gemm(1.0, mat(&ga, rows, r), tr(&a_t[..d * r], d, r), 0.0, z_bar);

    // G = (T₀ ⊙ Z₀) K₀ᵀ; V̄ = Ḡ K₀ goes through the `BackTanh` epilogue as it is formed.
    let mut scratch = buffers::take(rows * m);
    product_into(&mut scratch, z_at(&tape.zs, w, 0), &tape.tanh[0]);
    gemm(
        1.0,
        tr(g_bar, rows, d1),
        mat(&scratch, rows, m),
        1.0,
        &mut theta_bar[lay.k(0)],
    );
    let mut u_bar: Vec<Vec<f32>> = Vec::with_capacity(l + 1);
    let mut z_bar_cur = buffers::take(rows * m);
    let mut u0 = buffers::take(rows * m);
    let mut first = BackTanh {
        z_bar_prev: None,
        t: &tape.tanh[0],
        z: z_at(&tape.zs, w, 0),
        u_bar: &mut u0,
        z_bar: &mut z_bar_cur,
        sums: None,
        m,
    };
    product_then(
        1.0,
        mat(g_bar, rows, d1),
        mat(k0, d1, m).weights(theta),
        &mut first,
    );
    u_bar.push(u0);

    // Z_{i−1} = Z_i + h (T_i ⊙ Z_i) K_iᵀ, i = 1 … L; at i = L, Z_L = w is one row, so
    // h Z̄ᵀ(T_L ⊙ w) = h (Z̄ᵀ T_L) diag(w), and w̄ and b̄_L are summed in the epilogue.
    let mut z_bar_next = buffers::take(rows * m);
    let (mut w_bar, mut b_bar_last) = (vec![0.0f32; m], vec![0.0f32; m]);
    for i in 1..=l {
        let zi = z_at(&tape.zs, w, i);
        let ti = &tape.tanh[i];
        if i == l {
            let mut p = buffers::take(m * m);
            gemm(h, tr(&z_bar_cur, rows, m), mat(ti, rows, m), 0.0, &mut p);
            let k_bar = theta_bar[lay.k(i)].chunks_exact_mut(m);
            for (k_row, p_row) in k_bar.zip(p.chunks_exact(m)) {
                for ((kv, pv), wv) in k_row.iter_mut().zip(p_row).zip(w) {
                    *kv += pv * wv;
                }
            }
            buffers::give(p);
        } else {
            product_into(&mut scratch, zi, ti);
            gemm(
                h,
                tr(&z_bar_cur, rows, m),
                mat(&scratch, rows, m),
                1.0,
                &mut theta_bar[lay.k(i)],
            );
        }
        let mut ui = buffers::take(rows * m);
        let mut step = BackTanh {
            z_bar_prev: Some(&z_bar_cur),
            t: ti,
            z: zi,
            u_bar: &mut ui,
            z_bar: &mut z_bar_next,
            sums: (i == l).then_some((w_bar.as_mut_slice(), b_bar_last.as_mut_slice())),
            m,
        };
        let k_i = mat(&theta[lay.k(i)], m, m).weights(theta);
        product_then(h, mat(&z_bar_cur, rows, m), k_i, &mut step);
        std::mem::swap(&mut z_bar_cur, &mut z_bar_next);
        u_bar.push(ui);
    }
    add_into(&mut theta_bar[lay.w()], &w_bar);
    add_into(&mut theta_bar[lay.bias(l)], &b_bar_last);

    // Back through the ResNet's forward pass; the last step (to the first layer) in the
    // `BackInput` epilogue, which also sums b̄₀.
    let mut a_bar: Option<Vec<f32>> = None;
    let mut sums0 = vec![0.0f32; m];
    for i in (1..=l).rev() {
        if i < l {
            if let Some(ab) = &a_bar {
                for ((ub, av), tv) in u_bar[i].iter_mut().zip(ab).zip(&tape.tanh[i]) {
                    *ub += h * av * tv;
                }
            }
            add_column_sums(&mut theta_bar[lay.bias(i)], &u_bar[i]);
        }
        gemm(
            1.0,
            tr(&tape.act[i - 1], rows, m),
            mat(&u_bar[i], rows, m),
            1.0,
            &mut theta_bar[lay.k(i)],
        );
        let k_i_t = tr(&theta[lay.k(i)], m, m).weights(theta);
        if i > 1 {
            // Ā_{i−1} = Ā_i + Ū_i K_iᵀ, with Ā_L = 0 written over a buffer instead of added to.
            let (mut prev, beta) = match a_bar.take() {
                Some(ab) => (ab, 1.0),
                None => (buffers::take(rows * m), 0.0),
            };
            gemm(1.0, mat(&u_bar[i], rows, m), k_i_t, beta, &mut prev);
            a_bar = Some(prev);
        } else {
            let (u_first, u_rest) = u_bar.split_at_mut(1);
            let mut step = BackInput {
                a_bar: a_bar.as_deref(),
                t0: &tape.tanh[0],
                u0: &mut u_first[0],
                sums: &mut sums0,
                m,
            };
            product_then(1.0, mat(&u_rest[0], rows, m), k_i_t, &mut step);
        }
    }
    add_into(&mut theta_bar[lay.bias(0)], &sums0);
    {
        let (k0_bar_x, k0_bar_t) = theta_bar[lay.k(0)].split_at_mut(d * m);
        gemm(1.0, tr(z, rows, d), mat(&u_bar[0], rows, m), 1.0, k0_bar_x);
        for (acc, v) in k0_bar_t.iter_mut().zip(&sums0) {
            *acc += t * v;
        }
    }
    gemm(
        1.0,
        mat(&u_bar[0], rows, m),
        tr(&k0[..d * m], d, m).weights(theta),
        1.0,
        z_bar,
    );
    for v in u_bar
        .into_iter()
        .chain([ga, scratch, z_bar_cur, z_bar_next])
        .chain(a_bar)
    {
        buffers::give(v);
    }
}

/// ∇ₛΦ(z, t) for a batch: returns G `[n, d+1]` (∇ₓΦ then ∂ₜΦ) and, when `record`, the tape
/// for [`gradient_backward`].
///
/// # Shapes
/// - `theta`: `[layout.len()]`, packed as [`Layout`] says
/// - `z`: `[n, d]`, row-major
pub fn gradient(
    layout: &Layout,
    theta: Arc<[f32]>,
    z: Arc<Vec<f32>>,
    t: f32,
    record: bool,
) -> (Vec<f32>, Option<Tape>) {
    assert_eq!(theta.len(), layout.len(), "θ has the wrong length");
    assert!(
        layout.d > 0 && layout.n_th >= 2,
        "Φ needs d ≥ 1 and n_th ≥ 2"
    );
    let (d, d1) = (layout.d, layout.d1());
    assert_eq!(z.len() % d, 0, "z is not [n, d]");
    let n = z.len() / d;
    let mut out = vec![0.0f32; n * d1];
    if n == 0 {
        let tape = record.then(|| Tape {
            layout: *layout,
            theta,
            chunks: Vec::new(),
        });
        return (out, tape);
    }
    let rows = rows_per_chunk(n);
    let count = n.div_ceil(rows);
    let outs = pieces(&mut out, rows * d1);
    let chunks: Vec<ChunkTape> = map_chunks(count, |i| {
        let mut o = outs[i].lock().unwrap_or_else(|e| e.into_inner());
        let z_range = i * rows * d..((i + 1) * rows).min(n) * d;
        let parts = forward_chunk(layout, &theta, &z[z_range.clone()], t, &mut o);
        ChunkTape {
            rows: z_range.len() / d,
            z: z.clone(),
            z_range,
            t,
            tanh: parts.tanh,
            act: parts.act,
            zs: parts.zs,
            sa: parts.sa,
        }
    });
    drop(outs);
    let tape = record.then_some(Tape {
        layout: *layout,
        theta,
        chunks,
    });
    (out, tape)
}

/// The reverse pass of [`gradient`]: from Ḡ = ∂J/∂G `[n, d+1]`, returns (z̄ `[n, d]`,
/// θ̄ `[layout.len()]`). Partial sums over the chunks are added in a fixed order, so the result
/// does not depend on thread scheduling.
pub fn gradient_backward(tape: &Tape, g_bar: &[f32]) -> (Vec<f32>, Vec<f32>) {
    let lay = &tape.layout;
    let (d, d1) = (lay.d, lay.d1());
    let n = tape.rows();
    assert_eq!(g_bar.len(), n * d1, "Ḡ has the wrong shape");
    let mut z_bar = vec![0.0f32; n * d];
    let mut theta_bar = vec![0.0f32; lay.len()];
    if n == 0 {
        return (z_bar, theta_bar);
    }
    let rows = tape.chunks[0].rows;
    let z_bars = pieces(&mut z_bar, rows * d);
    let partials: Vec<Vec<f32>> = map_chunks(tape.chunks.len(), |i| {
        let mut zb = z_bars[i].lock().unwrap_or_else(|e| e.into_inner());
        let gb = &g_bar[i * rows * d1..((i + 1) * rows).min(n) * d1];
        let mut part = buffers::zeroed(lay.len());
        backward_chunk(lay, &tape.theta, &tape.chunks[i], gb, &mut zb, &mut part);
        part
    });
    drop(z_bars);
    for part in partials {
        for (acc, v) in theta_bar.iter_mut().zip(&part) {
            *acc += v;
        }
        buffers::give(part);
    }
    (z_bar, theta_bar)
}

#[cfg(test)]
#[path = "kernel_tests.rs"]
mod tests;
