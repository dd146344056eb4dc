use std::sync::Arc;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::*;

/// The pairs found by every route of the search (all pairs one at a time, 16 at a time where
/// the CPU has AVX-512, the cell grid) give what the pairs one by one give, bit for bit, in
/// the plane with velocities between the positions and in space, from 16 to 300 agents, with
/// pairs inside and outside the cut-off, and with a NaN and an infinite coordinate.
#[test]
fn pairs_found_are_the_pairs_one_by_one() {
    let vector = neural_oc_kernels::simd::Isa::Avx512.available();
    if !vector {
        eprintln!("skipped (vector route): this CPU has no AVX-512F");
    }
    let routes = [Route::Scalar, Route::Avx512, Route::Grid];
    for route in routes.into_iter().filter(|&r| r != Route::Avx512 || vector) {
        check_route(route);
    }
}

fn check_route(route: Route) {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let layouts = [
        (50, 3, 3),
        (21, 2, 4),
        (16, 2, 2),
        (33, 3, 6),
        (300, 3, 3),
        (120, 2, 2),
    ];
    for (count, dim, stride) in layouts {
        let lay = AgentLayout { count, dim, stride };
        let pen = PairInteraction {
            layout: lay,
            radius: 0.4,
            cutoff: 0.88,
        };
        // About 10 agents within a cut-off of each agent.
        let half = 1.5 * (count as f32 / 50.0).powf(1.0 / dim as f32);
        let mut points = pen.points();
        for case in 0..6 {
            let mut x: Vec<f32> = (0..lay.state_dim())
                .map(|_| rng.random_range(-half..half))
                .collect();
            match case {
                4 => x[lay.offset(7)] = f32::NAN,
                5 => x[lay.offset(3) + 1] = f32::INFINITY,
                _ => {}
            }
            let mut g_lanes = vec![0.25f32; x.len()];
            let mut g_pairs = g_lanes.clone();
            let lanes = pairs_found(&pen, &mut points, &x, Some(&mut g_lanes), Some(route));
            let pairs = pairs_one_by_one(&pen, &x, Some(&mut g_pairs));
            let what = format!("{count} agents in {dim} dimensions, case {case}, {route:?}");
            assert!(pairs > 0.0 || pairs.is_nan(), "{what}: no pair inside");
            assert_eq!(
                lanes.to_bits(),
                pairs.to_bits(),
                "{what}: W {lanes} vs {pairs}"
            );
            let values_only = pairs_found(&pen, &mut points, &x, None, Some(route));
            assert_eq!(values_only.to_bits(), pairs.to_bits(), "{what}: W alone");
            let bits = |v: &[f32]| v.iter().map(|g| g.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&g_lanes), bits(&g_pairs), "{what}: ∂W");
        }
    }
}

/// With α₃ = 0 a training stage does no pair work: its W column is 0 and, without obstacles,
/// the states do not enter it at all, while L, |∂ₜΦ − H| and the derivative with respect to
/// ∇ₛΦ are bit for bit those of the stage that searches the pairs and weighs W by 0 (what
/// training did before). Evaluation mode still searches the pairs and reports W.
#[test]
fn training_with_alpha_3_zero_searches_no_pairs() {
    use burn::tensor::{Device, Tensor};

    use crate::problem::point_stage::{PointStage, point_stage_integrands};
    use crate::problem::{Mode, Problem};
    use crate::tensor_io::{matrix, values};

    #[allow(deprecated)]
    let dev = Device::ndarray().autodiff();
    let mut problem = crate::problem::tests::named("midcross20");
    let mut multipliers = problem.multipliers();
    multipliers.alpha[2] = 0.0;
    problem.set_multipliers(multipliers);
    let lay = problem.layout();
    let (n, d) = (6, lay.state_dim());
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    // The starts squeezed together: many pairs inside both cut-offs.
    let zs: Vec<f32> = (0..n)
        .flat_map(|_| problem.initial_state().to_vec())
        .map(|v| 0.05 * v + rng.random_range(-0.05..0.05f32))
        .collect();
    let gs: Vec<f32> = (0..n * (d + 1))
        .map(|_| rng.random_range(-2.0..2.0f32))
        .collect();
    let spec = problem.scenario().interaction.expect("W");
    let radius = problem.scenario().radius;
    // The weights of a loss that, like training's, reads L and |∂ₜΦ − H| but not ∫W.
    let weights: Vec<f32> = (0..n).flat_map(|_| [1.5, -0.7, 0.0, 0.0]).collect();
    let run = |stage: &dyn Fn(Tensor<2>, Tensor<2>) -> Tensor<2>| {
        let z = matrix(zs.clone(), n, d, &dev).require_grad();
        let g = matrix(gs.clone(), n, d + 1, &dev).require_grad();
        let out = stage(z.clone(), g.clone());
        let grads = (out.clone() * matrix(weights.clone(), n, 4, &dev))
            .sum()
            .backward();
        let z_bar = z.grad(&grads).map(|t| values(Tensor::from_inner(t)));
        let g_bar = values(Tensor::from_inner(g.grad(&grads).expect("∂/∂∇ₛΦ")));
        (values(out), z_bar, g_bar)
    };
    let skipped = run(&|z, g| problem.rollout_stage(0.3, z, g, Mode::Train).integrands);
    let searched = run(&|z, g| {
        let stage = PointStage {
            obstacle: None,
            interaction: Some(Arc::new(PairInteraction {
                layout: lay,
                radius,
                cutoff: spec.cutoff(Mode::Train, radius),
            })),
            alpha_obstacle: multipliers.alpha[1],
            alpha_interaction: 0.0,
        };
        point_stage_integrands(z, g, stage)
    });
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    let columns = |v: &[f32], c: usize| v.iter().skip(c).step_by(4).copied().collect::<Vec<_>>();
    for c in 0..2 {
        assert_eq!(
            bits(&columns(&skipped.0, c)),
            bits(&columns(&searched.0, c))
        );
    }
    assert!(
        columns(&searched.0, 3).iter().all(|&w| w > 0.0),
        "pairs inside"
    );
    assert!(
        columns(&skipped.0, 3).iter().all(|&w| w == 0.0),
        "W searched"
    );
    assert!(skipped.1.is_none(), "the states entered the skipped stage");
    let z_bar = searched.1.expect("the states enter the searched stage");
    assert!(z_bar.iter().all(|&v| v == 0.0), "W weighed by 0 moved z");
    assert_eq!(bits(&skipped.2), bits(&searched.2), "∂/∂∇ₛΦ");
    let eval = run(&|z, g| problem.rollout_stage(0.3, z, g, Mode::Eval).integrands);
    assert!(
        columns(&eval.0, 3).iter().all(|&w| w > 0.0),
        "W reported in evaluation"
    );
}
