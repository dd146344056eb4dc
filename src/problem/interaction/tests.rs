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

/// Up to 256 agents W's tensor formula is one block (the same operations as before the
/// blocks); beyond, no block holds more than 2¹⁶ pairs of a sample.
#[test]
fn one_block_up_to_256_agents() {
    for agents in [1, 2, 50, 255, 256] {
        assert_eq!(block_rows(agents), agents, "{agents} agents");
    }
    for agents in [257, 300, 700, 1000, 2000, 100_000] {
        let rows = block_rows(agents);
        assert!(rows >= 1 && rows < agents, "{agents} agents: {rows} rows");
        assert!(
            rows * agents <= PAIRS_PER_BLOCK || rows == 1,
            "{agents} agents: {rows} rows"
        );
    }
}

/// W of each sample and ∂W/∂p in f64, pair after pair (an independent double loop): with
/// d_ij² < c² in f64, and `slack`, the weights of the pairs within 1e-5 (relative) of the
/// cut-off, which f32 may put on either side.
fn w_in_f64(p: &[f32], agents: usize, k: usize, radius: f64, cutoff: f64) -> (f64, Vec<f64>, f64) {
    let (mut w, mut grad, mut slack) = (0.0, vec![0.0; agents * k], 0.0);
    for i in 0..agents {
        for j in i + 1..agents {
            let diff: Vec<f64> = (0..k)
                .map(|a| p[i * k + a] as f64 - p[j * k + a] as f64)
                .collect();
            let d2: f64 = diff.iter().map(|v| v * v).sum();
            let e = (-d2 / (2.0 * radius * radius)).exp();
            if (d2 - cutoff * cutoff).abs() <= 1e-5 * cutoff * cutoff {
                slack += e;
            }
            if d2 < cutoff * cutoff {
                w += e;
                for a in 0..k {
                    grad[i * k + a] -= e * diff[a] / (radius * radius);
                    grad[j * k + a] += e * diff[a] / (radius * radius);
                }
            }
        }
    }
    (w, grad, slack)
}

/// `n` samples of `agents` uniform in a cube of side so that about 10 agents lie within
/// `cutoff` of each, in `k` dimensions.
fn cloud(n: usize, agents: usize, k: usize, cutoff: f32, seed: u64) -> Vec<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let pi = std::f32::consts::PI;
    let ball = if k == 3 { 4.0 / 3.0 * pi } else { pi } * cutoff.powi(k as i32);
    let half = 0.5 * (agents as f32 * ball / 10.0).powf(1.0 / k as f32);
    (0..n * agents * k)
        .map(|_| rng.random_range(-half..half))
        .collect()
}

/// W and ∂W/∂p (burn's autodiff of the formula, weighed by `weights` per sample) of
/// [`pair_interaction_in_blocks`] with `rows` agent rows per block.
fn blocked(
    p: &[f32],
    [n, agents, k]: [usize; 3],
    (radius, cutoff): (f32, f32),
    rows: usize,
) -> (Vec<f32>, Vec<f32>) {
    use burn::tensor::Device;

    use crate::tensor_io::{matrix, values};

    #[allow(deprecated)]
    let dev = Device::ndarray().autodiff();
    let x = matrix(p.to_vec(), n, agents * k, &dev).require_grad();
    let w = pair_interaction_in_blocks(x.clone().reshape([n, agents, k]), radius, cutoff, rows);
    let grads = w.clone().sum().backward();
    let g = values(Tensor::from_inner(x.grad(&grads).expect("∂W/∂p")));
    (values(w), g)
}

/// W's tensor formula in blocks of agent rows against the f64 double loop over the pairs, for
/// agent counts across the one-block limit of 256 (300 and 700 agents: 2 and 8 blocks) and
/// small counts cut into blocks of 1 and 3 rows: the values to 1e-6 relative, the derivative
/// to 1e-5 of its largest entry, in the plane and in space.
#[test]
fn blocks_of_rows_are_the_pairs_in_f64() {
    let (radius, cutoff) = (0.1f32, 0.25f32);
    let cases = [
        (300, 3, None),
        (700, 3, None),
        (300, 2, None),
        (2, 3, Some(1)),
        (7, 3, Some(3)),
        (40, 2, Some(3)),
        (40, 3, Some(1)),
    ];
    for (seed, (agents, k, rows)) in cases.into_iter().enumerate() {
        let n = 2;
        let rows = rows.unwrap_or(block_rows(agents));
        let p = cloud(n, agents, k, cutoff, seed as u64);
        let (w, g) = blocked(&p, [n, agents, k], (radius, cutoff), rows);
        let what = format!("{agents} agents in {k} dimensions, {rows} rows per block");
        for s in 0..n {
            let ps = &p[s * agents * k..(s + 1) * agents * k];
            let (want, want_g, slack) = w_in_f64(ps, agents, k, radius as f64, cutoff as f64);
            assert!(want > 0.0, "{what}: no pair inside");
            let got = w[s] as f64;
            assert!(
                (got - want).abs() <= 1e-6 * want + slack,
                "{what}, sample {s}: W {got} vs {want} (slack {slack})"
            );
            let top = want_g.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            let tol = 1e-5 * top + slack * 2.0 * cutoff as f64 / (radius * radius) as f64;
            for (a, (&got, &want)) in g[s * agents * k..].iter().zip(&want_g).enumerate() {
                assert!(
                    (got as f64 - want).abs() <= tol,
                    "{what}, sample {s}: ∂W/∂p[{a}] {got} vs {want}"
                );
            }
        }
    }
}

/// The blocked formula's derivative is the host kernel's ([`pairs_one_by_one`], the CPU
/// route), to 1e-5 of its largest entry, across the one-block limit.
#[test]
fn blocked_derivative_is_the_host_kernels() {
    let (radius, cutoff) = (0.1f32, 0.25f32);
    for (agents, k) in [(300, 3), (700, 3), (257, 2)] {
        let n = 2;
        let p = cloud(n, agents, k, cutoff, agents as u64);
        let (w, g) = blocked(&p, [n, agents, k], (radius, cutoff), block_rows(agents));
        let pen = PairInteraction {
            layout: AgentLayout::points(agents, k),
            radius,
            cutoff,
        };
        for s in 0..n {
            let x = &p[s * agents * k..(s + 1) * agents * k];
            let mut want = vec![0.0f32; x.len()];
            let value = pairs_one_by_one(&pen, x, Some(&mut want));
            let what = format!("{agents} agents in {k} dimensions, sample {s}");
            assert!(
                (w[s] - value).abs() <= 1e-5 * value,
                "{what}: W {} vs {value}",
                w[s]
            );
            let top = want.iter().fold(0.0f32, |m, v| m.max(v.abs()));
            for (a, (got, want)) in g[s * x.len()..][..x.len()].iter().zip(&want).enumerate() {
                assert!(
                    (got - want).abs() <= 1e-5 * top,
                    "{what}: ∂W/∂p[{a}] {got} vs {want}"
                );
            }
        }
    }
}

/// The blocked formula's derivative (assembled by hand from the blocks) against central
/// differences of its own values, for agents no closer than 3h to the cut-off, blocks of 2
/// rows.
#[test]
fn blocked_derivative_is_central_differences() {
    let (radius, cutoff, h) = (0.5f32, 1.2f32, 1e-3f32);
    let (agents, k) = (6, 3);
    // A cluster of six with every pair inside or well outside the cut-off.
    let p: Vec<f32> = vec![
        0.0, 0.0, 0.0, 0.6, 0.1, -0.2, -0.3, 0.7, 0.2, 0.2, -0.5, 0.6, 3.0, 0.0, 0.0, 3.4, 0.5, 0.3,
    ];
    for i in 0..agents {
        for j in i + 1..agents {
            let d: f32 = (0..k)
                .map(|a| (p[i * k + a] - p[j * k + a]).powi(2))
                .sum::<f32>()
                .sqrt();
            assert!((d - cutoff).abs() > 3.0 * h, "pair ({i}, {j}) at {d}");
        }
    }
    let (_, g) = blocked(&p, [1, agents, k], (radius, cutoff), 2);
    for a in 0..p.len() {
        let at = |v: f32| {
            let mut q = p.clone();
            q[a] = v;
            blocked(&q, [1, agents, k], (radius, cutoff), 2).0[0]
        };
        let fd = (at(p[a] + h) - at(p[a] - h)) / (2.0 * h);
        assert!(
            (g[a] - fd).abs() <= 2e-3 * (1.0 + fd.abs()),
            "∂W/∂p[{a}]: {} vs central difference {fd}",
            g[a]
        );
    }
}

/// The cut-off's edge cases, with one block and with blocks of one row: a pair exactly at the
/// cut-off does not count (as in the host kernel), one just inside does; coincident agents count
/// once per pair with weight 1 and a zero derivative; one agent has no pair.
#[test]
fn blocks_at_the_cut_off_edges() {
    // radius 0.25, cut-off 0.5: 0.5² = 0.25 exactly in f32.
    let (radius, cutoff) = (0.25f32, 0.5f32);
    let inside = 0.5f32.next_down();
    let cases: [(&str, Vec<f32>, usize, f32); 4] = [
        ("at the cut-off", vec![0.0, 0.0, 0.0, 0.5, 0.0, 0.0], 2, 0.0),
        (
            "just inside",
            vec![0.0, 0.0, 0.0, inside, 0.0, 0.0],
            2,
            (-(inside * inside) / (2.0 * radius * radius)).exp(),
        ),
        ("three coincident", [1.5, -2.0, 0.25].repeat(3), 3, 3.0),
        ("one agent", vec![0.3, 0.1, -0.2], 1, 0.0),
    ];
    for (what, p, agents, want) in cases {
        for rows in [agents, 1] {
            let (w, g) = blocked(&p, [1, agents, 3], (radius, cutoff), rows);
            assert!(
                (w[0] - want).abs() <= 1e-6 * want.max(1.0),
                "{what}, {rows} rows: W {} vs {want}",
                w[0]
            );
            if what != "just inside" {
                assert!(
                    g.iter().all(|&v| v == 0.0),
                    "{what}, {rows} rows: ∂W/∂p {g:?}"
                );
            }
            let pen = PairInteraction {
                layout: AgentLayout::points(agents, 3),
                radius,
                cutoff,
            };
            let host = pairs_one_by_one(&pen, &p, None);
            assert!(
                (w[0] - host).abs() <= 1e-6 * host.max(1.0),
                "{what}: W {} vs the host kernel's {host}",
                w[0]
            );
        }
    }
}
