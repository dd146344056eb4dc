use std::cmp::Ordering;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::*;

/// The pairs inside the cut-off, by a double loop in f64 (NaN distances count).
fn naive(points: &[[f32; 3]], c2: f32) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    for i in 0..points.len() {
        for j in i + 1..points.len() {
            let d2: f64 = (0..3)
                .map(|k| (points[i][k] as f64 - points[j][k] as f64).powi(2))
                .sum();
            if d2.is_nan() || d2 < c2 as f64 {
                out.push((i, j));
            }
        }
    }
    out
}

/// The pairs whose f32 squared distance, summed x, y, z from 0, is not ≥ c² (the contract at
/// the cut-off itself, where f64 and f32 may disagree).
fn naive_f32(points: &[[f32; 3]], c2: f32) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    for i in 0..points.len() {
        for j in i + 1..points.len() {
            let mut d2 = 0.0f32;
            for (a, b) in points[i].iter().zip(&points[j]) {
                let d = a - b;
                d2 += d * d;
            }
            if !matches!(
                d2.partial_cmp(&c2),
                Some(Ordering::Greater | Ordering::Equal)
            ) {
                out.push((i, j));
            }
        }
    }
    out
}

const ROUTES: [Route; 3] = [Route::Scalar, Route::Avx512, Route::Grid];

/// Every route the CPU runs, and the default choice, against `want`; returns the routes run.
fn check(
    pts: &[[f32; 3]],
    dims: usize,
    c2: f32,
    want: &[(usize, usize)],
    what: &str,
) -> Vec<Route> {
    let mut points = Points::new(pts.len());
    for (i, p) in pts.iter().enumerate() {
        points.set(i, &p[..dims]);
    }
    let mut ran = Vec::new();
    for route in ROUTES {
        let mut got = Vec::new();
        if points.pairs_within_on(route, c2, |i, j| got.push((i, j))) {
            ran.push(route);
            assert_eq!(
                got,
                want,
                "{what}, {} points in {dims}-d, {route:?}",
                pts.len()
            );
        }
    }
    let mut got = Vec::new();
    points.pairs_within(c2, |i, j| got.push((i, j)));
    assert_eq!(got, want, "{what}: pairs_within, {} points", pts.len());
    ran
}

fn random(count: usize, dims: usize, half_width: f32, rng: &mut ChaCha8Rng) -> Vec<[f32; 3]> {
    (0..count)
        .map(|_| {
            let mut p = [0.0f32; 3];
            for v in p.iter_mut().take(dims) {
                *v = rng.random_range(-half_width..half_width);
            }
            p
        })
        .collect()
}

/// Every route finds the pairs of a double loop, in its order, for counts around the
/// register width, the grid's threshold and up to 2000, in the plane and in space, dense and
/// sparse, with a NaN and an infinite coordinate (the cut-off is chosen far from every
/// distance, so f32 and f64 agree).
#[test]
fn every_route_finds_the_pairs_inside_in_order() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let mut vector_ran = false;
    for count in [
        0, 1, 2, 15, 16, 17, 31, 33, 50, 95, 96, 97, 255, 256, 257, 600, 2000,
    ] {
        for (dims, case) in [(2, 0), (3, 0), (3, 1), (2, 2), (3, 3)] {
            // Dense: many pairs inside; sparse (case 3): agents about 1 apart, few.
            let half = if case == 3 {
                (count as f32).cbrt()
            } else {
                2.0
            };
            let mut pts = random(count, dims, half, &mut rng);
            if count > 7 {
                match case {
                    1 => pts[5][1] = f32::NAN,
                    2 => pts[7][0] = f32::INFINITY,
                    _ => {}
                }
            }
            let c2 = 0.3f32;
            let want = naive(&pts, c2);
            let ran = check(&pts, dims, c2, &want, &format!("case {case}"));
            vector_ran |= ran.contains(&Route::Avx512);
        }
    }
    if !vector_ran {
        eprintln!("skipped: this CPU has no AVX-512F; the vector search was not tested");
    }
}

/// The edge clouds of the grid: points exactly at the cut-off and one f32 step inside it,
/// on a cell boundary and across one; coincident points; one point; clusters far apart with
/// empty cells between; huge coordinates (1e30, the largest f32, ±∞ and NaN, mixed with
/// ordinary ones); and cut-offs of 0, below every distance and infinite.
#[test]
fn the_grid_finds_the_pairs_of_edge_clouds() {
    let c = 0.5f32;
    let c2 = c * c;
    let below = f32::from_bits(c.to_bits() - 1);
    let mut clouds: Vec<(&str, Vec<[f32; 3]>)> = vec![
        (
            "at the cut-off",
            vec![[0.0, 0.0, 0.0], [c, 0.0, 0.0], [c, c, 0.0], [2.0 * c, c, c]],
        ),
        (
            "one step inside",
            vec![[0.0, 0.0, 0.0], [below, 0.0, 0.0], [0.0, below, below]],
        ),
        (
            "across a cell",
            vec![
                [-1e-7, 0.0, 0.0],
                [below - 1e-7, 0.0, 0.0],
                [0.49, 0.49, 0.0],
            ],
        ),
        ("coincident", vec![[1.25, -3.0, 2.0]; 40]),
        ("one", vec![[1.0, 2.0, 3.0]]),
        (
            "huge",
            vec![
                [1e30, 0.0, 0.0],
                [1e30, 0.0, 0.0],
                [f32::MAX, 1.0, 0.0],
                [f32::MAX, 1.0, 0.2],
                [-f32::MAX, -f32::MAX, 0.0],
                [0.0, 0.0, 0.0],
                [0.1, 0.0, 0.0],
                [f32::INFINITY, 0.0, 0.0],
                [f32::INFINITY, 0.0, 0.0],
                [f32::NEG_INFINITY, 5.0, 0.0],
                [0.0, f32::NAN, 0.0],
                [3e38, 3e38, 3e38],
            ],
        ),
    ];
    // Ten clusters of 30 points, 0.2 wide, 1000 apart: empty cells everywhere between.
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let clusters = (0..300)
        .map(|i| {
            let centre = 1000.0 * (i / 30) as f32;
            [
                centre + rng.random_range(0.0..0.2f32),
                rng.random_range(0.0..0.2f32),
                -centre,
            ]
        })
        .collect();
    clouds.push(("clusters", clusters));
    // A lattice of spacing c: every neighbour exactly at the cut-off, on cell boundaries.
    let lattice = (0..343)
        .map(|i| {
            [
                (i % 7) as f32 * c,
                (i / 7 % 7) as f32 * c,
                (i / 49) as f32 * c,
            ]
        })
        .collect();
    clouds.push(("lattice at the cut-off", lattice));
    for (what, pts) in &clouds {
        for cut2 in [c2, 0.0, 1e-30, f32::INFINITY] {
            let want = naive_f32(pts, cut2);
            if *what == "coincident" && cut2 > 0.0 {
                assert_eq!(want.len(), 40 * 39 / 2, "all coincident pairs inside");
            }
            check(pts, 3, cut2, &want, &format!("{what}, c² = {cut2}"));
        }
    }
}

/// The cell routes (⌊·⌋ by truncation, and AVX2's rounding) sort the same points into the same
/// cells: at and beside integers of cells, at ±0, below the smallest normal, beyond ±2⁶³ cells
/// (saturated), at ±∞ and NaN, and in a random cloud. Skipped (said) where the CPU lacks AVX2:
/// then only the baseline route runs anywhere.
#[test]
fn the_cell_routes_sort_into_the_same_cells() {
    if !crate::simd::Isa::Avx2.available() {
        eprintln!("skipped: this CPU has no AVX2, the baseline cell route is the only one");
        return;
    }
    let side = 0.25f64;
    let mut values = vec![
        0.0,
        -0.0,
        1e-310,
        -1e-310,
        f64::MIN_POSITIVE,
        -f64::MIN_POSITIVE,
        0.25,
        -0.25,
        0.25f64.next_up(),
        -(0.25f64.next_up()),
        0.25f64.next_down(),
        -(0.25f64.next_down()),
        1.0e15,
        -1.0e15 - 0.5,
        4503599627370495.5 * side,
        -4503599627370495.5 * side,
        9.2e18 * side,
        -9.2e18 * side,
        9.3e18 * side,
        -9.3e18 * side,
        -(2f64.powi(63)) * side,
        1e300,
        -1e300,
        f64::MAX,
        -f64::MAX,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NAN,
    ];
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    values.extend((0..200).map(|_| rng.random_range(-30.0..30.0f64)));
    let count = values.len();
    // Each value on each axis, beside the others.
    let position = |i: usize| {
        [
            values[i],
            values[(i + 7) % count],
            values[(i * 3 + 1) % count],
        ]
    };
    let mut base = CellGrid::new();
    let mut avx2 = CellGrid::new();
    assert!(base.build_on(crate::simd::Isa::Baseline, count, side, position));
    assert!(avx2.build_on(crate::simd::Isa::Avx2, count, side, position));
    assert_eq!(base.sorted(), avx2.sorted());
    // Finite values only, so that the cells (not the wild points) decide everything.
    let finite: Vec<f64> = values.iter().copied().filter(|v| v.is_finite()).collect();
    let count = finite.len();
    let position = |i: usize| {
        [
            finite[i],
            finite[(i + 5) % count],
            finite[(i * 7 + 2) % count],
        ]
    };
    assert!(base.build_on(crate::simd::Isa::Baseline, count, side, position));
    assert!(avx2.build_on(crate::simd::Isa::Avx2, count, side, position));
    assert_eq!(base.sorted(), avx2.sorted());
    assert!(base.sorted().1.is_empty());
}

/// Grid candidates cover every pair closer than the side and list no pair twice.
#[test]
fn grid_candidates_cover_close_pairs_once() {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let pts = random(500, 3, 3.0, &mut rng);
    let side = 0.4;
    let mut grid = CellGrid::new();
    grid.build(pts.len(), side, |i| pts[i].map(f64::from));
    let mut seen = Vec::new();
    grid.candidates(|i, j| {
        assert!(i < j, "({i}, {j})");
        seen.push((i, j));
    });
    let count = seen.len();
    seen.sort_unstable();
    seen.dedup();
    assert_eq!(seen.len(), count, "a pair listed twice");
    for (i, j) in naive(&pts, (side * side) as f32 * 0.999) {
        assert!(seen.binary_search(&(i, j)).is_ok(), "({i}, {j}) missed");
    }
    assert!(count < 500 * 499 / 20, "{count} candidates: no grid");
}
