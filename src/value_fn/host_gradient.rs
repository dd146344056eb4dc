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
use std::sync::{Arc, Mutex};

use neural_oc_kernels::buffers;
use neural_oc_kernels::math::{MulAdd, tanh_sigma_with, tanh_with};
use neural_oc_kernels::matmul::{Accum, Epilogue, MatMut, MatRef, Rhs, matmul, matmul_then};
use neural_oc_kernels::pool::{self, Parallelism};
use neural_oc_kernels::simd::{Isa, Vectorised, dispatch_on};

use super::layout::{Layout, PackedTheta};

/// `data` as a row-major `[rows, cols]` matrix.
fn mat(data: &[f32], rows: usize, cols: usize) -> MatRef<'_> {
    MatRef::new(data, rows, cols)
}

/// The transpose of `data` as a row-major `[rows, cols]` matrix.
fn tr(data: &[f32], rows: usize, cols: usize) -> MatRef<'_> {
    MatRef::new(data, rows, cols).t()
}

/// c `[m, n]` ← α op(A) op(B) (+ c with [`Accum::Add`]).
fn gemm<'b>(alpha: f32, a: MatRef, b: impl Into<Rhs<'b>>, accum: Accum, c: &mut [f32]) {
    let b = b.into();
    matmul(
        MatMut::new(c, a.nrows(), b.mat().ncols()),
        accum,
        alpha,
        a,
        b,
    );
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

fn rows_per_chunk(n: usize, par: Parallelism) -> usize {
    n.div_ceil(par.threads()).max(MIN_ROWS_PER_THREAD).max(1)
}

/// `f(0) … f(chunks − 1)` spread as `par` says, results in order.
fn map_chunks<T: Send>(par: Parallelism, chunks: usize, f: impl Fn(usize) -> T + Sync) -> Vec<T> {
    let results: Vec<Mutex<Option<T>>> = (0..chunks).map(|_| Mutex::new(None)).collect();
    pool::run(par, chunks, &|i| {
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
    theta: Arc<PackedTheta>,
    par: Parallelism,
    isa: Isa,
    chunks: Vec<ChunkTape>,
}

impl Tape {
    /// The packing of θ the tape was recorded with.
    pub fn layout(&self) -> &Layout {
        self.theta.layout()
    }

    /// The number of rows of the batch.
    pub fn rows(&self) -> usize {
        self.chunks.iter().map(|c| c.rows).sum()
    }
}

/// ∇ₛΦ at the points (z, t) of one chunk of rows; writes `out` `[rows, d+1]`.
struct ForwardChunk<'a> {
    packed: &'a PackedTheta,
    z: &'a [f32],
    t: f32,
    out: &'a mut [f32],
}

impl Vectorised for ForwardChunk<'_> {
    type Output = ChunkParts;

    #[inline(always)]
    fn run<M: MulAdd>(self) -> ChunkParts {
        forward_chunk_body::<M>(self.packed, self.z, self.t, self.out)
    }
}

#[inline(always)]
fn forward_chunk_body<M: MulAdd>(
    packed: &PackedTheta,
    z: &[f32],
    t: f32,
    out: &mut [f32],
) -> ChunkParts {
    let (lay, theta) = (packed.layout(), packed.values());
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
            (mat(z, rows, d), &packed.k0x)
        } else {
            (mat(&act[i - 1], rows, m), &packed.k[i - 1])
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
            matmul_then(1.0, input.0, input.1, &mut step);
            act.push(a);
        } else {
            let mut step = TanhOnly::<M> {
                bias,
                th: &mut th,
                m,
                how: PhantomData,
            };
            matmul_then(1.0, input.0, input.1, &mut step);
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
            matmul_then(h, mat(ti, rows, m), &packed.kw_t, &mut step);
        } else {
            product_into(&mut y, &zs[i], ti);
            matmul_then(h, mat(&y, rows, m), &packed.k_t[i - 1], &mut step);
        }
        zs[i - 1] = next;
    }

    // S A = z Aₓ + t aₜ.
    let mut sa = buffers::take(rows * r);
    gemm(
        1.0,
        mat(z, rows, d),
        mat(&a_t[..d * r], d, r),
        Accum::Replace,
        &mut sa,
    );
    let a_time: Vec<f32> = a_t[d * r..].iter().map(|a| t * a).collect();
    add_into(&mut sa, &a_time);
    gemm(1.0, mat(&v0, rows, m), &packed.k0_t, Accum::Replace, out);
    gemm(1.0, mat(&sa, rows, r), tr(a_t, d1, r), Accum::Add, out);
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

/// The backward pass of one chunk: writes z̄ `[rows, d]` and adds θ̄ into `theta_bar`.
struct BackwardChunk<'a> {
    packed: &'a PackedTheta,
    tape: &'a ChunkTape,
    g_bar: &'a [f32],
    z_bar: &'a mut [f32],
    theta_bar: &'a mut [f32],
}

impl Vectorised for BackwardChunk<'_> {
    type Output = ();

    #[inline(always)]
    fn run<M: MulAdd>(self) {
        backward_chunk_body(
            self.packed,
            self.tape,
            self.g_bar,
            self.z_bar,
            self.theta_bar,
        )
    }
}

#[inline(always)]
fn backward_chunk_body(
    packed: &PackedTheta,
    tape: &ChunkTape,
    g_bar: &[f32],
    z_bar: &mut [f32],
    theta_bar: &mut [f32],
) {
    let (lay, theta) = (packed.layout(), packed.values());
    let (d, d1, m, r, l) = (lay.d, lay.d1(), lay.m, lay.r, lay.n_th - 1);
    let h = lay.h();
    let (rows, z, t) = (tape.rows, &tape.z[tape.z_range.clone()], tape.t);
    let w = &theta[lay.w()];
    let a_t = &theta[lay.a()];

    // Linear and quadratic terms; S = (z, t), so Sᵀ X = (zᵀX, t Σ_rows X) and z̄ = (S̄)ₓ.
    add_column_sums(&mut theta_bar[lay.b()], g_bar);
    let mut ga = buffers::take(rows * r);
    gemm(
        1.0,
        mat(g_bar, rows, d1),
        mat(a_t, d1, r),
        Accum::Replace,
        &mut ga,
    );
    {
        let a_bar = &mut theta_bar[lay.a()];
        gemm(
            1.0,
            tr(g_bar, rows, d1),
            mat(&tape.sa, rows, r),
            Accum::Add,
            a_bar,
        );
        let (a_bar_x, a_bar_t) = a_bar.split_at_mut(d * r);
        gemm(1.0, tr(z, rows, d), mat(&ga, rows, r), Accum::Add, a_bar_x);
        add_scaled_column_sums(a_bar_t, &ga, t);
    }
    gemm(
        1.0,
        mat(&ga, rows, r),
        tr(&a_t[..d * r], d, r),
        Accum::Replace,
        z_bar,
    );

    // G = (T₀ ⊙ Z₀) K₀ᵀ; V̄ = Ḡ K₀ goes through the `BackTanh` epilogue as it is formed.
    let mut scratch = buffers::take(rows * m);
    product_into(&mut scratch, z_at(&tape.zs, w, 0), &tape.tanh[0]);
    gemm(
        1.0,
        tr(g_bar, rows, d1),
        mat(&scratch, rows, m),
        Accum::Add,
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
    matmul_then(1.0, mat(g_bar, rows, d1), &packed.k0, &mut first);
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
            gemm(
                h,
                tr(&z_bar_cur, rows, m),
                mat(ti, rows, m),
                Accum::Replace,
                &mut p,
            );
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
                Accum::Add,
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
        matmul_then(h, mat(&z_bar_cur, rows, m), &packed.k[i - 1], &mut step);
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
            Accum::Add,
            &mut theta_bar[lay.k(i)],
        );
        let k_i_t = &packed.k_t[i - 1];
        if i > 1 {
            // Ā_{i−1} = Ā_i + Ū_i K_iᵀ, with Ā_L = 0 written over a buffer instead of added to.
            let (mut prev, accum) = match a_bar.take() {
                Some(ab) => (ab, Accum::Add),
                None => (buffers::take(rows * m), Accum::Replace),
            };
            gemm(1.0, mat(&u_bar[i], rows, m), k_i_t, accum, &mut prev);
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
            matmul_then(1.0, mat(&u_rest[0], rows, m), k_i_t, &mut step);
        }
    }
    add_into(&mut theta_bar[lay.bias(0)], &sums0);
    {
        let (k0_bar_x, k0_bar_t) = theta_bar[lay.k(0)].split_at_mut(d * m);
        gemm(
            1.0,
            tr(z, rows, d),
            mat(&u_bar[0], rows, m),
            Accum::Add,
            k0_bar_x,
        );
        for (acc, v) in k0_bar_t.iter_mut().zip(&sums0) {
            *acc += t * v;
        }
    }
    gemm(
        1.0,
        mat(&u_bar[0], rows, m),
        &packed.k0x_t,
        Accum::Add,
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
/// for [`gradient_backward`]. The rows are split into chunks spread as `par` says; the tape's
/// reverse pass is spread the same way.
///
/// # Shapes
/// - `theta`: packed as its [`Layout`] says
/// - `z`: `[n, d]`, row-major
///
/// # Panics
/// If `z` is not `[n, d]`.
pub fn gradient(
    theta: Arc<PackedTheta>,
    z: Arc<Vec<f32>>,
    t: f32,
    record: bool,
    par: Parallelism,
) -> (Vec<f32>, Option<Tape>) {
    gradient_on(Isa::best(), theta, z, t, record, par)
}

/// [`gradient`] with its loops (and those of its reverse pass) compiled for `isa`, which the
/// CPU runs: for the tests, which check every copy.
pub(crate) fn gradient_on(
    isa: Isa,
    theta: Arc<PackedTheta>,
    z: Arc<Vec<f32>>,
    t: f32,
    record: bool,
    par: Parallelism,
) -> (Vec<f32>, Option<Tape>) {
    assert!(isa.available(), "this CPU does not run {isa:?}");
    let layout = *theta.layout();
    let (d, d1) = (layout.d, layout.d1());
    assert_eq!(z.len() % d, 0, "z is not [n, d]");
    let n = z.len() / d;
    let mut out = vec![0.0f32; n * d1];
    if n == 0 {
        let tape = record.then(|| Tape {
            theta,
            par,
            isa,
            chunks: Vec::new(),
        });
        return (out, tape);
    }
    let rows = rows_per_chunk(n, par);
    let count = n.div_ceil(rows);
    let outs = pieces(&mut out, rows * d1);
    let chunks: Vec<ChunkTape> = map_chunks(par, count, |i| {
        let mut o = outs[i].lock().unwrap_or_else(|e| e.into_inner());
        let z_range = i * rows * d..((i + 1) * rows).min(n) * d;
        let chunk = ForwardChunk {
            packed: &theta,
            z: &z[z_range.clone()],
            t,
            out: &mut o,
        };
        let parts = dispatch_on(isa, chunk).expect("the CPU runs the copy");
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
        theta,
        par,
        isa,
        chunks,
    });
    (out, tape)
}

/// The reverse pass of [`gradient`]: from Ḡ = ∂J/∂G `[n, d+1]`, returns (z̄ `[n, d]`,
/// θ̄ `[layout.len()]`). Partial sums over the chunks are added in a fixed order, so the result
/// does not depend on thread scheduling.
///
/// # Panics
/// If Ḡ is not `[n, d+1]` for the tape's n.
pub fn gradient_backward(tape: &Tape, g_bar: &[f32]) -> (Vec<f32>, Vec<f32>) {
    let lay = *tape.layout();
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
    let partials: Vec<Vec<f32>> = map_chunks(tape.par, tape.chunks.len(), |i| {
        let mut zb = z_bars[i].lock().unwrap_or_else(|e| e.into_inner());
        let gb = &g_bar[i * rows * d1..((i + 1) * rows).min(n) * d1];
        let mut part = buffers::zeroed(lay.len());
        let chunk = BackwardChunk {
            packed: &tape.theta,
            tape: &tape.chunks[i],
            g_bar: gb,
            z_bar: &mut zb,
            theta_bar: &mut part,
        };
        dispatch_on(tape.isa, chunk).expect("the CPU runs the copy");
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
mod tests;
