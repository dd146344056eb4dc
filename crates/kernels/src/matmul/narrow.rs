//! Matrix products with a short side (at most 8: the corridor's d + 1 = 5 and rank r = 5), for
//! the ∇Φ kernel of low-dimensional problems.
//!
//! Timed per shape inside a corridor iteration (docs/performance.md, round four), the ten such
//! products of an RK4 stage ran far below a core's peak in `gemm` and matrixmultiply, almost
//! half of all the products' time: both pack the operands for tiles made for square products. Here the short side is one 8-lane AVX register (zero-padded), with the length a
//! compile-time constant so that the accumulators stay in registers:
//!
//! - [`short_inner`]: C = α A op(B) + β C with A `[rows, k]`, k ≤ 8: each row k broadcast
//!   multiply-adds of B's rows;
//! - [`short_outer`]: C = α A op(B) + β C with op(B) `[k, n]`, n ≤ 8: n dot products per row;
//! - [`short_sides`]: C = α Aᵀ B + β C with A `[rows, m]`, B `[rows, n]`, m, n ≤ 8: the rows'
//!   outer products summed.
//!
//! They need AVX2 and FMA (checked at run time, [`usable`]); on other CPUs, and other
//! architectures (where this module is not compiled), the kernel keeps `gemm` and
//! matrixmultiply. The kernel's tests compare every shape routed here with a triple loop in
//! f64.

/// The longest side that counts as short.
pub const SHORT: usize = 8;

/// Whether this CPU runs the loops here (AVX2 and FMA), and `NEURAL_OC_ISA` allows it.
pub fn usable() -> bool {
    crate::simd::Isa::Avx2.available()
}

/// c ← α·v + β·c, without reading c when β = 0 (it may hold anything).
#[inline(always)]
fn blend(c: &mut f32, v: f32, alpha: f32, beta: f32) {
    *c = if beta == 0.0 {
        alpha * v
    } else {
        alpha * v + beta * *c
    };
}

/// `$f::<1>` … `$f::<8>` by the runtime length `$n`.
macro_rules! by_length {
    ($n:expr, $f:ident, ($($arg:expr),*)) => {
        match $n {
            1 => $f::<1>($($arg),*),
            2 => $f::<2>($($arg),*),
            3 => $f::<3>($($arg),*),
            4 => $f::<4>($($arg),*),
            5 => $f::<5>($($arg),*),
            6 => $f::<6>($($arg),*),
            7 => $f::<7>($($arg),*),
            8 => $f::<8>($($arg),*),
            other => unreachable!("a short side is 1 … 8, got {other}"),
        }
    };
}

/// C `[rows, n]` ← α A op(B) + β C for A `[rows, k]` row-major with 1 ≤ k ≤ [`SHORT`]; op(B)
/// is `[k, n]`, stored as B `[k, n]` or, when `b_transposed`, as B `[n, k]`. Needs [`usable`].
#[allow(clippy::too_many_arguments)]
pub fn short_inner(
    alpha: f32,
    a: &[f32],
    k: usize,
    b: &[f32],
    n: usize,
    b_transposed: bool,
    beta: f32,
    c: &mut [f32],
) {
    assert!(usable() && (1..=SHORT).contains(&k) && n > 0 && b.len() >= k * n);
    assert!(c.len().is_multiple_of(n) && a.len() >= c.len() / n * k);
    // B as k rows of n padded to a multiple of 8 lanes.
    let width = n.div_ceil(8) * 8;
    let mut padded = vec![0.0f32; k * width];
    for kk in 0..k {
        for j in 0..n {
            padded[kk * width + j] = if b_transposed {
                b[j * k + kk]
            } else {
                b[kk * n + j]
            };
        }
    }
    // SAFETY: `usable` checked AVX2 and FMA; the asserts bound every index.
    unsafe { by_length!(k, inner_rows, (alpha, a, &padded, width, n, beta, c)) }
}

#[target_feature(enable = "avx2,fma")]
fn inner_rows<const K: usize>(
    alpha: f32,
    a: &[f32],
    padded: &[f32],
    width: usize,
    n: usize,
    beta: f32,
    c: &mut [f32],
) {
    use std::arch::x86_64::*;
    let (va, vb) = (_mm256_set1_ps(alpha), _mm256_set1_ps(beta));
    let full = n - n % 8;
    for (arow, crow) in a.chunks_exact(K).zip(c.chunks_exact_mut(n)) {
        let mut s = [_mm256_setzero_ps(); K];
        for (sk, &v) in s.iter_mut().zip(arow) {
            *sk = _mm256_set1_ps(v);
        }
        let block_sum = |start: usize| {
            let mut acc = _mm256_setzero_ps();
            for (kk, &sk) in s.iter().enumerate() {
                // SAFETY: start + 8 ≤ width, the length of each padded row of B.
                let bv = unsafe { _mm256_loadu_ps(padded.as_ptr().add(kk * width + start)) };
                acc = _mm256_fmadd_ps(sk, bv, acc);
            }
            acc
        };
        for start in (0..full).step_by(8) {
            let acc = block_sum(start);
            // SAFETY: start + 8 ≤ full ≤ n, the length of `crow`.
            unsafe {
                let out = crow.as_mut_ptr().add(start);
                let v = if beta == 0.0 {
                    _mm256_mul_ps(va, acc)
                } else {
                    _mm256_fmadd_ps(va, acc, _mm256_mul_ps(vb, _mm256_loadu_ps(out)))
                };
                _mm256_storeu_ps(out, v);
            }
        }
        if full < n {
            let mut lanes = [0.0f32; 8];
            // SAFETY: `lanes` has 8 values.
            unsafe { _mm256_storeu_ps(lanes.as_mut_ptr(), block_sum(full)) };
            for (cv, &v) in crow[full..].iter_mut().zip(&lanes) {
                blend(cv, v, alpha, beta);
            }
        }
    }
}

/// C `[rows, n]` ← α A op(B) + β C for A `[rows, k]` row-major with 1 ≤ n ≤ [`SHORT`]; op(B)
/// is `[k, n]`, stored as B `[n, k]` when `b_transposed` (the dot products' own layout), else
/// as B `[k, n]`. Needs [`usable`].
#[allow(clippy::too_many_arguments)]
pub fn short_outer(
    alpha: f32,
    a: &[f32],
    k: usize,
    b: &[f32],
    n: usize,
    b_transposed: bool,
    beta: f32,
    c: &mut [f32],
) {
    assert!(usable() && (1..=SHORT).contains(&n) && k > 0 && b.len() >= k * n);
    assert!(c.len().is_multiple_of(n) && a.len() >= c.len() / n * k);
    // Bᵀ's rows as they are when B is stored transposed (the kernel's case), else a copy.
    let copied: Vec<f32>;
    let rows_of_bt: &[f32] = if b_transposed {
        &b[..k * n]
    } else {
        copied = (0..k * n).map(|i| b[(i % k) * n + i / k]).collect();
        &copied
    };
    // SAFETY: `usable` checked AVX2 and FMA; the asserts bound every index.
    unsafe { by_length!(n, dot_rows, (alpha, a, k, rows_of_bt, beta, c)) }
}

#[target_feature(enable = "avx2,fma")]
fn dot_rows<const N: usize>(alpha: f32, a: &[f32], k: usize, bt: &[f32], beta: f32, c: &mut [f32]) {
    use std::arch::x86_64::*;
    let full = k - k % 8;
    for (arow, crow) in a.chunks_exact(k).zip(c.chunks_exact_mut(N)) {
        let mut acc = [_mm256_setzero_ps(); N];
        for start in (0..full).step_by(8) {
            // SAFETY: start + 8 ≤ full ≤ k, the length of `arow` and of each row of `bt`.
            let x = unsafe { _mm256_loadu_ps(arow.as_ptr().add(start)) };
            for (j, acc_j) in acc.iter_mut().enumerate() {
                // SAFETY: j < N rows of `bt`, each k long, and start + 8 ≤ k.
                let y = unsafe { _mm256_loadu_ps(bt.as_ptr().add(j * k + start)) };
                *acc_j = _mm256_fmadd_ps(x, y, *acc_j);
            }
        }
        for (j, cv) in crow.iter_mut().enumerate() {
            let mut lanes = [0.0f32; 8];
            // SAFETY: `lanes` has 8 values.
            unsafe { _mm256_storeu_ps(lanes.as_mut_ptr(), acc[j]) };
            let mut s = ((lanes[0] + lanes[4]) + (lanes[2] + lanes[6]))
                + ((lanes[1] + lanes[5]) + (lanes[3] + lanes[7]));
            for kk in full..k {
                s += arow[kk] * bt[j * k + kk];
            }
            blend(cv, s, alpha, beta);
        }
    }
}

/// C `[m, n]` ← α Aᵀ B + β C for A `[rows, m]` and B `[rows, n]` row-major with 1 ≤ m, n ≤
/// [`SHORT`] (the inner dimension is the long one). Needs [`usable`].
pub fn short_sides(alpha: f32, a: &[f32], m: usize, b: &[f32], n: usize, beta: f32, c: &mut [f32]) {
    assert!(usable() && (1..=SHORT).contains(&m) && (1..=SHORT).contains(&n));
    assert!(c.len() == m * n && a.len() / m == b.len() / n);
    // SAFETY: `usable` checked AVX2 and FMA; the asserts bound every index.
    let sums = unsafe { by_length!(m, outer_sums, (a, b, n)) };
    for i in 0..m {
        for j in 0..n {
            blend(&mut c[i * n + j], sums[i * 8 + j], alpha, beta);
        }
    }
}

/// Σ_rows a_row ⊗ b_row as `[M, 8]` (lanes ≥ n are not meaningful).
#[target_feature(enable = "avx2,fma")]
fn outer_sums<const M: usize>(a: &[f32], b: &[f32], n: usize) -> Vec<f32> {
    use std::arch::x86_64::*;
    let rows = a.len() / M;
    let mut acc = [_mm256_setzero_ps(); M];
    // Rows whose 8 lanes read from b stay inside it: the row's n values and the next row's.
    let direct = if b.len() >= 8 {
        (b.len() - 8) / n + 1
    } else {
        0
    }
    .min(rows);
    for r in 0..rows {
        let bv = if r < direct {
            // SAFETY: r·n + 8 ≤ b.len() for r < direct.
            unsafe { _mm256_loadu_ps(b.as_ptr().add(r * n)) }
        } else {
            let mut tail = [0.0f32; 8];
            tail[..n].copy_from_slice(&b[r * n..(r + 1) * n]);
            // SAFETY: `tail` has 8 values.
            unsafe { _mm256_loadu_ps(tail.as_ptr()) }
        };
        let arow = &a[r * M..(r + 1) * M];
        for (acc_i, &s) in acc.iter_mut().zip(arow) {
            *acc_i = _mm256_fmadd_ps(_mm256_set1_ps(s), bv, *acc_i);
        }
    }
    let mut out = vec![0.0f32; M * 8];
    for (i, acc_i) in acc.iter().enumerate() {
        // SAFETY: out[i·8 .. i·8 + 8] exists.
        unsafe { _mm256_storeu_ps(out.as_mut_ptr().add(i * 8), *acc_i) };
    }
    out
}
