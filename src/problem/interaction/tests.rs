use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::*;

/// The pairs found by either route of the search (the vector one where the CPU has it)
/// give what the pairs one by one give, bit for bit, in the plane with velocities between
/// the positions and in space, with pairs inside and outside the cut-off, and with a NaN
/// and an infinite coordinate.
#[test]
fn pairs_found_are_the_pairs_one_by_one() {
    let vector = neural_oc_kernels::simd::Isa::Avx512.available();
    if !vector {
        eprintln!("skipped (vector route): this CPU has no AVX-512F");
    }
    for route in [false, true].into_iter().filter(|&v| !v || vector) {
        check_route(route);
    }
}

fn check_route(route: bool) {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let layouts = [(50, 3, 3), (21, 2, 4), (16, 2, 2), (33, 3, 6)];
    for (count, dim, stride) in layouts {
        let lay = AgentLayout { count, dim, stride };
        let pen = PairInteraction {
            layout: lay,
            radius: 0.4,
            cutoff: 0.88,
        };
        for case in 0..6 {
            let mut x: Vec<f32> = (0..lay.state_dim())
                .map(|_| rng.random_range(-1.5..1.5f32))
                .collect();
            match case {
                4 => x[lay.offset(7)] = f32::NAN,
                5 => x[lay.offset(3) + 1] = f32::INFINITY,
                _ => {}
            }
            let mut g_lanes = vec![0.25f32; x.len()];
            let mut g_pairs = g_lanes.clone();
            let lanes = pairs_found(&pen, &x, Some(&mut g_lanes), Some(route));
            let pairs = pairs_one_by_one(&pen, &x, Some(&mut g_pairs));
            let what = format!("{count} agents in {dim} dimensions, case {case}, vector {route}");
            assert!(pairs > 0.0 || pairs.is_nan(), "{what}: no pair inside");
            assert_eq!(
                lanes.to_bits(),
                pairs.to_bits(),
                "{what}: W {lanes} vs {pairs}"
            );
            let values_only = pairs_found(&pen, &x, None, Some(route));
            assert_eq!(values_only.to_bits(), pairs.to_bits(), "{what}: W alone");
            let bits = |v: &[f32]| v.iter().map(|g| g.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&g_lanes), bits(&g_pairs), "{what}: ∂W");
        }
    }
}
