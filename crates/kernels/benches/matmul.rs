//! Microbenchmarks of the product routes on the shapes of the paper's problems: the median of
//! repeated calls, per route that runs the shape on this CPU.
//!
//! `cargo bench -p neural-oc-kernels` (add a filter word to time only shapes whose name has it).

use std::hint::black_box;
use std::time::Instant;

use neural_oc_kernels::matmul::{Accum, MatMut, MatRef, Route, Weights, matmul_on};

/// (name, m, k, n, A transposed, B transposed).
const SHAPES: &[(&str, usize, usize, usize, bool, bool)] = &[
    (
        "corridor: A_{i-1} K_i (1024 x 32 x 32)",
        1024,
        32,
        32,
        false,
        false,
    ),
    (
        "corridor: Z K_i^T (1024 x 32 x 32, B^T)",
        1024,
        32,
        32,
        false,
        true,
    ),
    (
        "corridor: A^T U (32 x 1024 x 32)",
        32,
        1024,
        32,
        true,
        false,
    ),
    (
        "corridor: z K_0x (1024 x 4 x 32)",
        1024,
        4,
        32,
        false,
        false,
    ),
    (
        "corridor: V K_0^T (1024 x 32 x 5, B^T)",
        1024,
        32,
        5,
        false,
        true,
    ),
    ("corridor: S^T X (5 x 1024 x 5)", 5, 1024, 5, true, false),
    (
        "swarm: A K_i (256 x 512 x 512)",
        256,
        512,
        512,
        false,
        false,
    ),
    ("swarm: A^T U (512 x 256 x 512)", 512, 256, 512, true, false),
];

fn median_seconds(mut f: impl FnMut(), repeats: usize) -> f64 {
    f();
    let mut times: Vec<f64> = (0..repeats)
        .map(|_| {
            let start = Instant::now();
            f();
            start.elapsed().as_secs_f64()
        })
        .collect();
    times.sort_by(f64::total_cmp);
    times[repeats / 2]
}

fn main() {
    let filter = std::env::args().skip(1).find(|a| !a.starts_with('-'));
    for &(name, m, k, n, ta, tb) in SHAPES {
        if filter.as_ref().is_some_and(|f| !name.contains(f.as_str())) {
            continue;
        }
        let a: Vec<f32> = (0..m * k)
            .map(|i| ((i * 7 % 13) as f32 - 6.0) * 0.1)
            .collect();
        let b: Vec<f32> = (0..k * n)
            .map(|i| ((i * 5 % 11) as f32 - 5.0) * 0.1)
            .collect();
        let lhs = if ta {
            MatRef::new(&a, k, m).t()
        } else {
            MatRef::new(&a, m, k)
        };
        let rhs = if tb {
            MatRef::new(&b, n, k).t()
        } else {
            MatRef::new(&b, k, n)
        };
        let weights = Weights::new(rhs);
        let mut c = vec![0.0f32; m * n];
        let repeats = (2e8 / (m * k * n) as f64).clamp(5.0, 2000.0) as usize;
        println!("{name}");
        for route in Route::ALL {
            if !route.runs(&lhs, &rhs) {
                continue;
            }
            for (label, packed) in [("", false), (" (Weights)", true)] {
                if packed && route != Route::Amx {
                    continue;
                }
                let t = median_seconds(
                    || {
                        let dst = MatMut::new(&mut c, m, n);
                        let ran = if packed {
                            matmul_on(route, dst, Accum::Replace, 1.0, lhs, &weights)
                        } else {
                            matmul_on(route, dst, Accum::Replace, 1.0, lhs, rhs)
                        };
                        black_box(ran);
                    },
                    repeats,
                );
                let gflops = 2.0 * (m * k * n) as f64 / t * 1e-9;
                println!(
                    "  {:<16} {:>10.2} µs  {:>7.1} GFLOP/s",
                    format!("{route:?}{label}"),
                    t * 1e6,
                    gflops
                );
            }
        }
        black_box(&c);
    }
}
