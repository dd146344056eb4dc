use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::*;

fn random(n: usize, seed: u64) -> Vec<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n).map(|_| rng.random_range(-1.0..1.0)).collect()
}

/// op(A) `[m, k]` and op(B) `[k, n]` stored as the flags say, with their values.
struct Case {
    m: usize,
    k: usize,
    n: usize,
    ta: bool,
    tb: bool,
    a: Vec<f32>,
    b: Vec<f32>,
}

impl Case {
    fn new((m, k, n, ta, tb): (usize, usize, usize, bool, bool), seed: u64) -> Case {
        Case {
            m,
            k,
            n,
            ta,
            tb,
            a: random(m * k, seed),
            b: random(k * n, seed + 1),
        }
    }

    fn lhs(&self) -> MatRef<'_> {
        if self.ta {
            MatRef::new(&self.a, self.k, self.m).t()
        } else {
            MatRef::new(&self.a, self.m, self.k)
        }
    }

    fn rhs(&self) -> MatRef<'_> {
        if self.tb {
            MatRef::new(&self.b, self.n, self.k).t()
        } else {
            MatRef::new(&self.b, self.k, self.n)
        }
    }

    /// α op(A) op(B) + β C₀ in f64, row-major `[m, n]`.
    fn reference(&self, alpha: f32, accum: Accum, c0: &[f32]) -> Vec<f64> {
        let (m, k, n) = (self.m, self.k, self.n);
        let at = |i: usize, kk: usize| {
            if self.ta {
                self.a[kk * m + i]
            } else {
                self.a[i * k + kk]
            }
        };
        let bt = |kk: usize, j: usize| {
            if self.tb {
                self.b[j * k + kk]
            } else {
                self.b[kk * n + j]
            }
        };
        let mut out = vec![0.0f64; m * n];
        for i in 0..m {
            for j in 0..n {
                let dot: f64 = (0..k).map(|kk| at(i, kk) as f64 * bt(kk, j) as f64).sum();
                let before = if accum == Accum::Add {
                    c0[i * n + j] as f64
                } else {
                    0.0
                };
                out[i * n + j] = alpha as f64 * dot + before;
            }
        }
        out
    }

    fn check(&self, got: &[f32], want: &[f64], what: &str) {
        let tol_k = 1e-5 * (self.k.max(1) as f64).sqrt();
        for (i, (&g, &w)) in got.iter().zip(want).enumerate() {
            assert!(
                (g as f64 - w).abs() <= tol_k * (1.0 + w.abs()),
                "{what}: c[{}, {}] = {g}, want {w}",
                i / self.n.max(1),
                i % self.n.max(1)
            );
        }
    }
}

/// Edge shapes for every route: empty sides, a side of 1, odd sides, the register tiles'
/// widths ± 1 (16 … 64), the short side's limit 8 ± 1, the tile unit's blocks and k-steps
/// (32, 64) ± 1, and the shapes of the paper's problems (1024 rows, d + 1 = 5, m = 32).
fn shapes() -> Vec<(usize, usize, usize, bool, bool)> {
    let mut out = Vec::new();
    let sides = [
        (0, 3, 4),
        (3, 0, 4),
        (3, 4, 0),
        (1, 1, 1),
        (1, 7, 1),
        (7, 1, 9),
    ];
    let tiles = [
        (37, 8, 8),
        (37, 9, 7),
        (29, 3, 16),
        (33, 17, 15),
        (13, 70, 48),
        (11, 64, 64),
        (19, 37, 16),
        (7, 33, 63),
        (5, 9, 65),
        (1037, 32, 32),
        (1024, 5, 5),
        (1024, 4, 32),
        (1024, 32, 5),
        (5, 1024, 5),
        (32, 1037, 32),
        (64, 64, 64),
        (63, 65, 33),
        (151, 97, 83),
        (70, 151, 512),
        (65, 31, 96),
    ];
    for (m, k, n) in sides.into_iter().chain(tiles) {
        for (ta, tb) in [(false, false), (false, true), (true, false), (true, true)] {
            out.push((m, k, n, ta, tb));
        }
    }
    out
}

/// Every route that runs a shape on this CPU gives the product of a triple loop in f64, for
/// replacing (C starts as NaN, which must not be read) and adding, and several α. A route this
/// CPU lacks is reported as skipped, never compared with another route in its place.
#[test]
fn every_route_matches_a_triple_loop_over_edge_shapes() {
    let mut ran = [0usize; Route::ALL.len()];
    for (case, shape) in shapes().into_iter().enumerate() {
        let c = Case::new(shape, 100 + 2 * case as u64);
        let (m, n) = (c.m, c.n);
        for (r, route) in Route::ALL.into_iter().enumerate() {
            for (alpha, accum) in [
                (1.0f32, Accum::Replace),
                (1.0, Accum::Add),
                (-0.5, Accum::Add),
                (2.0, Accum::Replace),
            ] {
                let c0 = random(m * n, 7 + case as u64);
                let mut dst = if accum == Accum::Replace {
                    vec![f32::NAN; m * n]
                } else {
                    c0.clone()
                };
                let did = matmul_on(
                    route,
                    MatMut::new(&mut dst, m, n),
                    accum,
                    alpha,
                    c.lhs(),
                    c.rhs(),
                );
                if !did {
                    continue;
                }
                ran[r] += 1;
                let what = format!("{route:?} {shape:?} α {alpha} {accum:?}");
                c.check(&dst, &c.reference(alpha, accum, &c0), &what);
            }
        }
    }
    for (route, count) in Route::ALL.into_iter().zip(ran) {
        if route.available() {
            assert!(count > 0, "{route:?} is available but ran no shape");
        } else {
            eprintln!("skipped: this CPU does not run {route:?}");
        }
    }
    assert!(
        ran[Route::ALL
            .iter()
            .position(|&r| r == Route::Gemm)
            .expect("gemm")]
            > 0
    );
}

/// [`matmul`] picks a route that runs the shape, and gives that route's numbers.
#[test]
fn matmul_takes_a_route_that_runs_the_shape() {
    for (case, shape) in shapes().into_iter().enumerate() {
        let c = Case::new(shape, 900 + case as u64);
        let (m, n) = (c.m, c.n);
        let picked = route(&c.lhs(), &c.rhs());
        assert!(picked.runs(&c.lhs(), &c.rhs()), "{picked:?} for {shape:?}");
        let (mut auto, mut named) = (vec![0.0; m * n], vec![0.0; m * n]);
        matmul(
            MatMut::new(&mut auto, m, n),
            Accum::Replace,
            1.0,
            c.lhs(),
            c.rhs(),
        );
        matmul_on(
            picked,
            MatMut::new(&mut named, m, n),
            Accum::Replace,
            1.0,
            c.lhs(),
            c.rhs(),
        );
        assert_eq!(auto, named, "{shape:?} on {picked:?}");
    }
}

/// A right operand as [`Weights`] gives the product of its values on every route, used once
/// and again (the tile unit's packing, made on first use, is reused), from several threads.
#[test]
fn weights_give_the_product_of_their_values() {
    for (m, k, n, ta, tb) in [
        (96, 130, 70, false, true),
        (70, 64, 96, true, false),
        (200, 64, 64, false, false),
        (37, 5, 32, false, false),
    ] {
        let c = Case::new((m, k, n, ta, tb), 31);
        let weights = Weights::new(c.rhs());
        for route in Route::ALL {
            let mut plain = vec![0.0; m * n];
            if !matmul_on(
                route,
                MatMut::new(&mut plain, m, n),
                Accum::Replace,
                1.0,
                c.lhs(),
                c.rhs(),
            ) {
                continue;
            }
            std::thread::scope(|s| {
                for _ in 0..2 {
                    s.spawn(|| {
                        for round in 0..2 {
                            let mut packed = vec![f32::NAN; m * n];
                            let dst = MatMut::new(&mut packed, m, n);
                            assert!(matmul_on(
                                route,
                                dst,
                                Accum::Replace,
                                1.0,
                                c.lhs(),
                                &weights
                            ));
                            assert_eq!(packed, plain, "{route:?} [{m}, {k}, {n}], round {round}");
                        }
                    });
                }
            });
        }
    }
}

/// Collects an epilogue's tiles into a matrix, checking that they come in order.
struct Collect {
    out: Vec<f32>,
    next_row: usize,
    n: usize,
}

impl Epilogue for Collect {
    fn finish(&mut self, row0: usize, tile: &[f32]) {
        assert_eq!(row0, self.next_row, "tiles in order");
        self.out[row0 * self.n..row0 * self.n + tile.len()].copy_from_slice(tile);
        self.next_row += tile.len() / self.n;
    }
}

/// The tiles handed to an epilogue make up the product, in order of rows: through the register
/// tiles (widths 16 … 64), the tile unit's strips (more than one strip of rows, B as
/// [`Weights`]), and a buffer.
#[test]
fn an_epilogue_sees_the_whole_product_in_order() {
    for (m, k, n, tb) in [
        (37, 9, 32, false),
        (29, 16, 48, true),
        (300, 96, 80, true),
        (600, 64, 64, false),
        (17, 5, 5, false),
        (1, 3, 16, false),
    ] {
        let c = Case::new((m, k, n, false, tb), 55);
        let want = c.reference(0.5, Accum::Replace, &[]);
        let weights = Weights::new(c.rhs());
        for as_weights in [false, true] {
            let mut e = Collect {
                out: vec![f32::NAN; m * n],
                next_row: 0,
                n,
            };
            if as_weights {
                matmul_then(0.5, c.lhs(), &weights, &mut e);
            } else {
                matmul_then(0.5, c.lhs(), c.rhs(), &mut e);
            }
            assert_eq!(e.next_row, m, "every row");
            c.check(
                &e.out,
                &want,
                &format!("epilogue [{m}, {k}, {n}], weights {as_weights}"),
            );
        }
    }
}

/// Products large enough for the tile unit are as accurate as f32 arithmetic on every route:
/// their largest error against f64 is at most twice that of a dot product summed in f32 one
/// term at a time (a tile-unit product that left out one of its six part products, or rounded
/// the parts, would be far off).
#[test]
fn large_products_are_as_accurate_as_f32_sums() {
    for (case, &(m, k, n, ta)) in [(64, 512, 96, false), (96, 300, 64, true)]
        .iter()
        .enumerate()
    {
        let c = Case::new((m, k, n, ta, false), 500 + case as u64);
        let at = |i: usize, kk: usize| if ta { c.a[kk * m + i] } else { c.a[i * k + kk] };
        for route in Route::ALL {
            let mut got = vec![0.0f32; m * n];
            if !matmul_on(
                route,
                MatMut::new(&mut got, m, n),
                Accum::Replace,
                1.0,
                c.lhs(),
                c.rhs(),
            ) {
                continue;
            }
            let (mut err, mut err_f32) = (0.0f64, 0.0f64);
            for i in 0..m {
                for j in 0..n {
                    let exact: f64 = (0..k)
                        .map(|kk| at(i, kk) as f64 * c.b[kk * n + j] as f64)
                        .sum();
                    let f32_sum = (0..k).fold(0.0f32, |s, kk| s + at(i, kk) * c.b[kk * n + j]);
                    err = err.max((got[i * n + j] as f64 - exact).abs());
                    err_f32 = err_f32.max((f32_sum as f64 - exact).abs());
                }
            }
            assert!(
                err <= 2.0 * err_f32,
                "{route:?} {m}×{k}×{n}: largest error {err:e}, an f32 sum's {err_f32:e}"
            );
        }
    }
}

#[test]
#[should_panic(expected = "matmul")]
fn mismatched_shapes_panic() {
    let (a, b) = ([0.0f32; 6], [0.0f32; 6]);
    let mut c = [0.0f32; 4];
    matmul(
        MatMut::new(&mut c, 2, 2),
        Accum::Replace,
        1.0,
        MatRef::new(&a, 2, 3),
        MatRef::new(&b, 2, 3),
    );
}
