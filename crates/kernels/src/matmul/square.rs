//! Matrix products whose output rows are 16, 32, 48 or 64 values wide (one to four AVX-512
//! registers): the ∇Φ kernel's m × m products for the widths the paper's problems use below
//! the swarm (m = 32 for the corridor).
//!
//! Timed per shape inside a corridor iteration (docs/performance.md, round five), `gemm` ran
//! the 1024 × 32 × 32 products at about half a core's peak: at these sizes its packing and
//! dispatch are a large part of each call. Here the output's row width is
//! a compile-time number of registers, so a tile of rows × width accumulates in registers
//! while one operand streams from L1:
//!
//! - [`rows_times`]: C = α A op(B) + β C with A `[rows, k]`, op(B) `[k, n]`: for each k, n/16
//!   loads of B's row and one broadcast multiply-add per row of the tile (B stored
//!   transposed is copied to `[k, n]` first, a few KiB);
//! - [`rows_times_then`]: α A op(B) the same way, each finished tile handed to the kernel's
//!   `Epilogue` (σ and tanh of a layer, a step of the reverse pass) while it is in L1, instead
//!   of stored;
//! - [`transposed_times`]: C = α Aᵀ B + β C with A `[rows, p]`, B `[rows, n]`, the inner
//!   dimension the long one: a tile of C's rows accumulates the rows' outer products, asking
//!   for A's and B's rows ahead (one of them is often the tape, far out of cache).
//!
//! They need AVX-512F (checked at run time, [`usable`]); elsewhere the kernel keeps `gemm`.
//! The kernel's tests compare every shape routed here with a triple loop in f64.

use std::arch::x86_64::*;
use std::borrow::Cow;

use super::epilogue::Epilogue;

/// Whether this CPU runs the loops here (AVX-512F, with FMA), and `NEURAL_OC_ISA` allows it.
pub fn usable() -> bool {
    crate::simd::Isa::Avx512.available()
}

/// Whether a row width is one of those handled here.
pub fn fits(n: usize) -> bool {
    n.is_multiple_of(16) && (16..=64).contains(&n)
}

/// `$f::<NV, R>` for NV = n / 16 registers per row and R rows per tile, the four R (for NV = 1
/// … 4) given: R·NV accumulators and NV operands must fit the 32 registers.
macro_rules! by_width {
    ($n:expr, $f:ident, [$r1:literal, $r2:literal, $r3:literal, $r4:literal], ($($arg:expr),*)) => {
        match $n / 16 {
            1 => $f::<1, $r1>($($arg),*),
            2 => $f::<2, $r2>($($arg),*),
            3 => $f::<3, $r3>($($arg),*),
            4 => $f::<4, $r4>($($arg),*),
            other => unreachable!("a width of 16 … 64, got {}", 16 * other),
        }
    };
}

/// C `[rows, n]` ← α A op(B) + β C for A `[rows, k]` row-major; op(B) is `[k, n]`, stored as
/// B `[k, n]` or, when `b_transposed`, as B `[n, k]`; n passes [`fits`]. C is not read when
/// β = 0. Needs [`usable`].
#[allow(clippy::too_many_arguments)]
pub fn rows_times(
    alpha: f32,
    a: &[f32],
    k: usize,
    b: &[f32],
    n: usize,
    b_transposed: bool,
    beta: f32,
    c: &mut [f32],
) {
    assert!(usable() && fits(n) && k > 0 && b.len() >= k * n);
    assert!(c.len().is_multiple_of(n) && a.len() >= c.len() / n * k);
    let b_rows = as_rows(b, k, n, b_transposed);
    // SAFETY: `usable` checked AVX-512F; the asserts bound every index.
    unsafe {
        by_width!(
            n,
            rows_tiles,
            [12, 12, 6, 5],
            (alpha, a, k, &b_rows, beta, c)
        )
    }
}

/// α A op(B) as in [`rows_times`], each tile of rows given to `epilogue` instead of stored.
/// Needs [`usable`].
#[allow(clippy::too_many_arguments)]
pub fn rows_times_then<E: Epilogue>(
    alpha: f32,
    a: &[f32],
    k: usize,
    b: &[f32],
    n: usize,
    b_transposed: bool,
    rows: usize,
    epilogue: &mut E,
) {
    assert!(usable() && fits(n) && k > 0 && b.len() >= k * n && a.len() >= rows * k);
    let b_rows = as_rows(b, k, n, b_transposed);
    // SAFETY: `usable` checked AVX-512F; the asserts bound every index.
    unsafe {
        by_width!(
            n,
            rows_tiles_then,
            [12, 12, 6, 5],
            (alpha, a, k, &b_rows, rows, epilogue)
        )
    }
}

/// The most values a tile holds (12 rows of 32): the size of the stack buffer an epilogue reads.
const TILE_MAX: usize = 12 * 32;

#[target_feature(enable = "avx512f,fma")]
fn rows_tiles_then<const NV: usize, const R: usize>(
    alpha: f32,
    a: &[f32],
    k: usize,
    b: &[f32],
    rows: usize,
    epilogue: &mut impl Epilogue,
) {
    let n = 16 * NV;
    assert!(R * n <= TILE_MAX);
    let mut tile = [0.0f32; TILE_MAX];
    let full = rows - rows % R;
    for r0 in (0..full).step_by(R) {
        rows_tile::<NV, R>(alpha, &a[r0 * k..(r0 + R) * k], k, b, 0.0, &mut tile);
        epilogue.finish(r0, &tile[..R * n]);
    }
    for r0 in full..rows {
        rows_tile::<NV, 1>(alpha, &a[r0 * k..(r0 + 1) * k], k, b, 0.0, &mut tile);
        epilogue.finish(r0, &tile[..n]);
    }
}

/// op(B) `[k, n]` row-major: B itself, or B `[n, k]` transposed into a copy.
fn as_rows(b: &[f32], k: usize, n: usize, b_transposed: bool) -> Cow<'_, [f32]> {
    if !b_transposed {
        return Cow::Borrowed(&b[..k * n]);
    }
    let mut rows = vec![0.0f32; k * n];
    for (j, b_row) in b.chunks_exact(k).take(n).enumerate() {
        for (kk, &v) in b_row.iter().enumerate() {
            rows[kk * n + j] = v;
        }
    }
    Cow::Owned(rows)
}

#[target_feature(enable = "avx512f")]
fn rows_tiles<const NV: usize, const R: usize>(
    alpha: f32,
    a: &[f32],
    k: usize,
    b: &[f32],
    beta: f32,
    c: &mut [f32],
) {
    let n = 16 * NV;
    let rows = c.len() / n;
    let full = rows - rows % R;
    for r0 in (0..full).step_by(R) {
        rows_tile::<NV, R>(
            alpha,
            &a[r0 * k..(r0 + R) * k],
            k,
            b,
            beta,
            &mut c[r0 * n..],
        );
    }
    for r0 in full..rows {
        rows_tile::<NV, 1>(
            alpha,
            &a[r0 * k..(r0 + 1) * k],
            k,
            b,
            beta,
            &mut c[r0 * n..],
        );
    }
}

/// The first R rows of C from A's R rows `a` `[R, k]`.
#[inline(always)]
fn rows_tile<const NV: usize, const R: usize>(
    alpha: f32,
    a: &[f32],
    k: usize,
    b: &[f32],
    beta: f32,
    c: &mut [f32],
) {
    let n = 16 * NV;
    assert!(a.len() >= R * k && b.len() >= k * n && c.len() >= R * n);
    // SAFETY: all loads and stores: r < R, kk < k and j < NV keep a at < R·k, b at < k·n and
    // c at < R·n, the lengths asserted above; the callers compile this with AVX-512F.
    unsafe {
        let mut acc = [[_mm512_setzero_ps(); NV]; R];
        for kk in 0..k {
            let mut bv = [_mm512_setzero_ps(); NV];
            for (j, v) in bv.iter_mut().enumerate() {
                *v = _mm512_loadu_ps(b.as_ptr().add(kk * n + 16 * j));
            }
            for (r, acc_r) in acc.iter_mut().enumerate() {
                let av = _mm512_set1_ps(*a.get_unchecked(r * k + kk));
                for (acc_rj, &bj) in acc_r.iter_mut().zip(&bv) {
                    *acc_rj = _mm512_fmadd_ps(av, bj, *acc_rj);
                }
            }
        }
        store(alpha, beta, &acc, c.as_mut_ptr(), n);
    }
}

/// C `[p, n]` ← α Aᵀ B + β C for A `[rows, p]` and B `[rows, n]` row-major, n passing
/// [`fits`]. C is not read when β = 0. Needs [`usable`].
pub fn transposed_times(
    alpha: f32,
    a: &[f32],
    p: usize,
    b: &[f32],
    n: usize,
    beta: f32,
    c: &mut [f32],
) {
    assert!(usable() && fits(n) && p > 0 && c.len() == p * n);
    assert!(a.len().is_multiple_of(p) && b.len() == a.len() / p * n);
    // SAFETY: `usable` checked AVX-512F; the asserts bound every index.
    unsafe { by_width!(n, transposed_tiles, [8, 8, 6, 5], (alpha, a, p, b, beta, c)) }
}

#[target_feature(enable = "avx512f")]
fn transposed_tiles<const NV: usize, const R: usize>(
    alpha: f32,
    a: &[f32],
    p: usize,
    b: &[f32],
    beta: f32,
    c: &mut [f32],
) {
    let n = 16 * NV;
    let full = p - p % R;
    for i0 in (0..full).step_by(R) {
        transposed_tile::<NV, R>(alpha, a, p, i0, b, beta, &mut c[i0 * n..]);
    }
    // The last p mod R rows of C as one tile of that many (each tile streams all of A and B).
    let c_rest = &mut c[full * n..];
    match p - full {
        0 => {}
        1 => transposed_tile::<NV, 1>(alpha, a, p, full, b, beta, c_rest),
        2 => transposed_tile::<NV, 2>(alpha, a, p, full, b, beta, c_rest),
        3 => transposed_tile::<NV, 3>(alpha, a, p, full, b, beta, c_rest),
        4 => transposed_tile::<NV, 4>(alpha, a, p, full, b, beta, c_rest),
        5 => transposed_tile::<NV, 5>(alpha, a, p, full, b, beta, c_rest),
        6 => transposed_tile::<NV, 6>(alpha, a, p, full, b, beta, c_rest),
        7 => transposed_tile::<NV, 7>(alpha, a, p, full, b, beta, c_rest),
        rest => {
            for i0 in full..full + rest {
                let c_row = &mut c[i0 * n..];
                transposed_tile::<NV, 1>(alpha, a, p, i0, b, beta, c_row);
            }
        }
    }
}

/// Rows ahead of the one being summed that [`transposed_tile`] asks the cache for.
const AHEAD: usize = 16;

/// Rows i0 … i0 + R − 1 of Aᵀ B into the first R rows of `c`.
#[inline(always)]
fn transposed_tile<const NV: usize, const R: usize>(
    alpha: f32,
    a: &[f32],
    p: usize,
    i0: usize,
    b: &[f32],
    beta: f32,
    c: &mut [f32],
) {
    let n = 16 * NV;
    let rows = a.len() / p;
    assert!(i0 + R <= p && b.len() >= rows * n && c.len() >= R * n);
    // SAFETY: all loads, prefetches and stores: s < rows (s + AHEAD < rows for the
    // prefetches), i0 + r < p and j < NV keep a at < rows·p, b at < rows·n and c at < R·n,
    // asserted above; the callers compile this with AVX-512F.
    unsafe {
        let mut acc = [[_mm512_setzero_ps(); NV]; R];
        for s in 0..rows {
            // A and B are read once per tile, row after row; in the backward pass one of them
            // is often the tape (A_{i-1}, T_L), far out of cache: ask for rows ahead.
            if s + AHEAD < rows {
                _mm_prefetch::<_MM_HINT_T0>(a.as_ptr().add((s + AHEAD) * p + i0) as *const i8);
                for j in 0..NV {
                    let ahead = b.as_ptr().add((s + AHEAD) * n + 16 * j);
                    _mm_prefetch::<_MM_HINT_T0>(ahead as *const i8);
                }
            }
            let mut bv = [_mm512_setzero_ps(); NV];
            for (j, v) in bv.iter_mut().enumerate() {
                *v = _mm512_loadu_ps(b.as_ptr().add(s * n + 16 * j));
            }
            for (r, acc_r) in acc.iter_mut().enumerate() {
                let av = _mm512_set1_ps(*a.get_unchecked(s * p + i0 + r));
                for (acc_rj, &bj) in acc_r.iter_mut().zip(&bv) {
                    *acc_rj = _mm512_fmadd_ps(av, bj, *acc_rj);
                }
            }
        }
        store(alpha, beta, &acc, c.as_mut_ptr(), n);
    }
}

/// Rows r of `c` (row length n = 16·NV) ← α·acc[r] + β·c, not reading c when β = 0.
///
/// # Safety
/// `c` points at R·n writable values; AVX-512F is available.
#[inline(always)]
unsafe fn store<const NV: usize, const R: usize>(
    alpha: f32,
    beta: f32,
    acc: &[[__m512; NV]; R],
    c: *mut f32,
    n: usize,
) {
    // SAFETY: the caller's promise of AVX-512F.
    let (va, vb) = unsafe { (_mm512_set1_ps(alpha), _mm512_set1_ps(beta)) };
    for (r, acc_r) in acc.iter().enumerate() {
        for (j, &v) in acc_r.iter().enumerate() {
            // SAFETY: r·n + 16·j + 16 ≤ R·n, the caller's bound.
            unsafe {
                let out = c.add(r * n + 16 * j);
                let v = if beta == 0.0 {
                    _mm512_mul_ps(va, v)
                } else {
                    _mm512_fmadd_ps(va, v, _mm512_mul_ps(vb, _mm512_loadu_ps(out)))
                };
                _mm512_storeu_ps(out, v);
            }
        }
    }
}
