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

/// Both searches find the pairs of a double loop, in its order, for counts around the
/// register width and up to the most, in the plane and in space, with a NaN and an infinite
/// coordinate (the cut-off is chosen far from every distance, so f32 and f64 agree).
#[test]
fn both_searches_find_the_pairs_inside_in_order() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let mut vector_ran = false;
    for count in [0, 1, 2, 15, 16, 17, 31, 33, 50, 255, 256] {
        for (dims, case) in [(2, 0), (3, 0), (3, 1), (2, 2)] {
            let mut pts: Vec<[f32; 3]> = (0..count)
                .map(|_| {
                    let mut p = [0.0f32; 3];
                    for v in p.iter_mut().take(dims) {
                        *v = rng.random_range(-2.0..2.0);
                    }
                    p
                })
                .collect();
            if count > 7 {
                match case {
                    1 => pts[5][1] = f32::NAN,
                    2 => pts[7][0] = f32::INFINITY,
                    _ => {}
                }
            }
            let c2 = 0.3f32;
            let want = naive(&pts, c2);
            let mut points = Points::new(count).expect("at most MAX_POINTS");
            for (i, p) in pts.iter().enumerate() {
                points.set(i, &p[..dims]);
            }
            for vector in [false, true] {
                let mut got = Vec::new();
                if pairs_within_on(vector, &points, c2, |i, j| got.push((i, j))) {
                    vector_ran |= vector;
                    assert_eq!(
                        got, want,
                        "{count} points in {dims}-d, case {case}, vector {vector}"
                    );
                }
            }
            let mut got = Vec::new();
            pairs_within(&points, c2, |i, j| got.push((i, j)));
            assert_eq!(got, want, "pairs_within, {count} points");
        }
    }
    if !vector_ran {
        eprintln!("skipped: this CPU has no AVX-512F; the vector search was not tested");
    }
}

#[test]
fn too_many_points_are_refused() {
    assert!(Points::new(MAX_POINTS + 1).is_none());
    assert!(Points::new(MAX_POINTS).is_some());
}
