//! c ← α aᵀ b + β c when aᵀ has few rows: the kernel's parameter gradients of the input layer
//! (zᵀ Ū₀ `[d, m]`, Ḡᵀ(T₀ ⊙ Z₀) `[d+1, m]`, and the quadratic term's `[d+1, r]`), sums over
//! the batch's rows of outer products. matrixmultiply packs both operands for them and spends
//! 5–8 µs on a 512-row product that is 1–2 µs of arithmetic (measured: 7.6 µs against 0.9 µs for
//! `[4, 512]·[512, 32]`). Here the product is register-blocked directly: four rows of aᵀ by
//! thirty-two columns of b accumulate in registers while the batch streams through once.
//! Inlined into the kernel's per-target copies, so it is compiled for AVX-512 there.

/// Rows of aᵀ accumulated together.
const MR: usize = 4;
/// Columns of b accumulated together.
const NR: usize = 32;

/// The most rows of aᵀ this path takes; more go to matrixmultiply.
const MAX_ROWS: usize = 8;

/// The block of rows i0 … i0+R of c, columns j0 … j0+NR: returns Σ_r a[r, i0..] ⊗ b[r, j0..].
#[inline(always)]
fn block<const R: usize>(
    a: &[f32],
    m: usize,
    b: &[f32],
    n: usize,
    k: usize,
    i0: usize,
    j0: usize,
) -> [[f32; NR]; R] {
    assert!(i0 + R <= m && j0 + NR <= n && a.len() >= k * m && b.len() >= k * n);
    let mut acc = [[0.0f32; NR]; R];
    for r in 0..k {
        // SAFETY: r < k, i0 + R ≤ m and j0 + NR ≤ n (asserted above), so both reads lie inside
        // a[..k·m] and b[..k·n].
        let (av, bv) = unsafe {
            (
                &*(a.as_ptr().add(r * m + i0) as *const [f32; R]),
                &*(b.as_ptr().add(r * n + j0) as *const [f32; NR]),
            )
        };
        for i in 0..R {
            for j in 0..NR {
                acc[i][j] = av[i].mul_add(bv[j], acc[i][j]);
            }
        }
    }
    acc
}

/// c ← α acc + β c on the block's rows `i0 …` and columns `j0 … j0+NR`.
#[inline(always)]
fn store<const R: usize>(
    acc: &[[f32; NR]; R],
    alpha: f32,
    beta: f32,
    c: &mut [f32],
    n: usize,
    i0: usize,
    j0: usize,
) {
    for (i, acc_i) in acc.iter().enumerate() {
        let crow = &mut c[(i0 + i) * n + j0..][..NR];
        if beta == 0.0 {
            for (o, &s) in crow.iter_mut().zip(acc_i) {
                *o = alpha * s;
            }
        } else {
            for (o, &s) in crow.iter_mut().zip(acc_i) {
                *o = alpha * s + beta * *o;
            }
        }
    }
}

/// Whether [`gemm_tn_short`] takes aᵀ `[m, k]` times b `[k, n]`.
pub fn takes(m: usize, n: usize) -> bool {
    m <= MAX_ROWS && n > 0 && n.is_multiple_of(NR)
}

/// c `[m, n]` ← α aᵀ b + β c, with a `[k, m]` and b `[k, n]` row-major; m ≤ [`MAX_ROWS`] and
/// n a multiple of 32 ([`takes`]).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub fn gemm_tn_short(
    alpha: f32,
    a: &[f32],
    m: usize,
    b: &[f32],
    n: usize,
    k: usize,
    beta: f32,
    c: &mut [f32],
) {
    assert!(takes(m, n) && c.len() == m * n);
    for j0 in (0..n).step_by(NR) {
        let mut i0 = 0;
        while i0 < m {
            match m - i0 {
                1 => store(
                    &block::<1>(a, m, b, n, k, i0, j0),
                    alpha,
                    beta,
                    c,
                    n,
                    i0,
                    j0,
                ),
                2 => store(
                    &block::<2>(a, m, b, n, k, i0, j0),
                    alpha,
                    beta,
                    c,
                    n,
                    i0,
                    j0,
                ),
                3 => store(
                    &block::<3>(a, m, b, n, k, i0, j0),
                    alpha,
                    beta,
                    c,
                    n,
                    i0,
                    j0,
                ),
                _ => store(
                    &block::<MR>(a, m, b, n, k, i0, j0),
                    alpha,
                    beta,
                    c,
                    n,
                    i0,
                    j0,
                ),
            }
            i0 += MR;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Against a plain triple loop, for shapes with and without remainders.
    #[test]
    fn short_products_match_a_triple_loop() {
        for &(m, n, k) in &[
            (4, 32, 50),
            (5, 32, 33),
            (1, 64, 9),
            (8, 96, 64),
            (3, 32, 1),
            (7, 32, 0),
        ] {
            let a: Vec<f32> = (0..k * m)
                .map(|i| ((i * 37) % 11) as f32 * 0.1 - 0.5)
                .collect();
            let b: Vec<f32> = (0..k * n)
                .map(|i| ((i * 53) % 13) as f32 * 0.1 - 0.6)
                .collect();
            for beta in [0.0f32, 1.0, 0.5] {
                let mut c: Vec<f32> = (0..m * n).map(|i| i as f32 * 0.01).collect();
                let mut want = c.clone();
                for i in 0..m {
                    for j in 0..n {
                        let s: f64 = (0..k).map(|r| (a[r * m + i] * b[r * n + j]) as f64).sum();
                        want[i * n + j] = 1.5 * s as f32 + beta * want[i * n + j];
                    }
                }
                gemm_tn_short(1.5, &a, m, &b, n, k, beta, &mut c);
                for (g, w) in c.iter().zip(&want) {
                    assert!(
                        (g - w).abs() <= 1e-4 * (1.0 + w.abs()),
                        "{m}x{n}x{k}: {g} vs {w}"
                    );
                }
            }
        }
    }
}
