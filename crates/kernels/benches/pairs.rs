//! Microbenchmarks of the pair search's routes on clouds like a swarm's training states: N
//! agents on a grid 0.5 apart in space, jittered by 0.1, cut-off 0.22 (2.2 r, r = 0.1): the
//! median of repeated searches per route the CPU runs, and the sort-and-sweep alternative to
//! the cell grid (sort by x, then each point against the points less than the cut-off further
//! along x), timed here to choose between them (docs/performance.md, "A thousand agents").
//!
//! `cargo bench -p neural-oc-kernels --bench pairs`

use std::hint::black_box;
use std::time::Instant;

use neural_oc_kernels::pairs::{Points, Route};

/// Median seconds of `f` over enough calls for about 0.2 s.
fn median_s(mut f: impl FnMut()) -> f64 {
    let start = Instant::now();
    f();
    let one = start.elapsed().as_secs_f64().max(1e-7);
    let calls = ((0.02 / one) as usize).clamp(1, 100_000);
    let mut times: Vec<f64> = (0..11)
        .map(|_| {
            let start = Instant::now();
            for _ in 0..calls {
                f();
            }
            start.elapsed().as_secs_f64() / calls as f64
        })
        .collect();
    times.sort_by(f64::total_cmp);
    times[times.len() / 2]
}

/// Sort-and-sweep along x: the count of pairs inside, for timing only.
fn sweep(pts: &[[f32; 3]], c2: f32, order: &mut Vec<(f32, u32)>) -> usize {
    order.clear();
    order.extend(pts.iter().enumerate().map(|(i, p)| (p[0], i as u32)));
    order.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
    let c = c2.sqrt();
    let mut found = 0;
    for (a, &(x, i)) in order.iter().enumerate() {
        for &(xj, j) in &order[a + 1..] {
            if xj - x >= c {
                break;
            }
            let (p, q) = (pts[i as usize], pts[j as usize]);
            let d2 = (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2);
            found += (d2 < c2) as usize;
        }
    }
    found
}

fn main() {
    let c2 = 0.22f32 * 0.22;
    for n in [32, 50, 64, 96, 128, 200, 256, 500, 1000, 2000] {
        let side = (n as f32).cbrt().round().max(1.0) as usize;
        let mut state = 1u32;
        let mut jitter = || {
            state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            (state >> 8) as f32 / (1u32 << 24) as f32 * 0.2 - 0.1
        };
        let pts: Vec<[f32; 3]> = (0..n)
            .map(|i| {
                let g = [i % side, i / side % side, i / (side * side)];
                g.map(|k| 0.5 * k as f32 + jitter())
            })
            .collect();
        let mut points = Points::new(n);
        for (i, p) in pts.iter().enumerate() {
            points.set(i, p);
        }
        let mut row = format!("N = {n:5}:");
        for route in [Route::Scalar, Route::Avx512, Route::Grid] {
            let mut count = 0usize;
            if !points.pairs_within_on(route, c2, |_, _| count += 1) {
                row.push_str(&format!("  {route:?} skipped (not on this CPU)"));
                continue;
            }
            let t = median_s(|| {
                let mut k = 0usize;
                points.pairs_within_on(route, c2, |i, j| k += i ^ j);
                black_box(k);
            });
            row.push_str(&format!("  {route:?} {:8.2} µs", t * 1e6));
        }
        let mut order = Vec::new();
        let t = median_s(|| {
            black_box(sweep(&pts, c2, &mut order));
        });
        row.push_str(&format!("  sweep {:8.2} µs", t * 1e6));
        println!("{row}");
    }
}
