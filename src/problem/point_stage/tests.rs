//! The point agents' host stage against the tensor formulas of [`stage_formula`] (the
//! definition): ż and the integrands [L, |∂ₜΦ − H|, Q, W] in value, and their derivatives with
//! respect to the states and ∇ₛΦ against burn's autodiff of the formulas, for scenarios with
//! obstacles and interaction in both modes, and for a stage without either.

use burn::tensor::{Device, Tensor};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use super::*;
use crate::problem::tests::named;
use crate::problem::{Mode, MultiAgent, Problem, stage_formula};
use crate::tensor_io::{matrix, values};

fn device() -> Device {
    #[allow(deprecated)]
    Device::ndarray().autodiff()
}

fn normal(n: usize, scale: f32, rng: &mut ChaCha8Rng) -> Vec<f32> {
    (0..n)
        .map(|_| scale * rng.sample::<f32, _>(StandardNormal))
        .collect()
}

/// Asserts `got` ≈ `want` to `rel` of the largest entry of `want`.
fn assert_close(got: &[f32], want: &[f32], rel: f32, what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: lengths");
    let scale = want.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1e-6);
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert!(
            (g - w).abs() <= rel * scale,
            "{what}[{i}]: host {g} vs formula {w} (scale {scale})"
        );
    }
}

/// Values and gradients of both paths for states `zs` and ∇ₛΦ `gs` of `n` samples. Returns
/// (ż, integrands, ∂/∂z, ∂/∂∇ₛΦ) of `path`.
fn evaluate(
    path: &dyn Fn(Tensor<2>, Tensor<2>) -> (Tensor<2>, Tensor<2>),
    zs: &[f32],
    gs: &[f32],
    n: usize,
    d: usize,
    weights: &[f32],
) -> [Vec<f32>; 4] {
    let dev = device();
    let z = matrix(zs.to_vec(), n, d, &dev).require_grad();
    let g = matrix(gs.to_vec(), n, d + 1, &dev).require_grad();
    let (velocity, integrands) = path(z.clone(), g.clone());
    let (wv, wi) = weights.split_at(n * d);
    let loss = (velocity.clone() * matrix(wv.to_vec(), n, d, &dev)).sum()
        + (integrands.clone() * matrix(wi.to_vec(), n, STAGE_INTEGRANDS, &dev)).sum();
    let grads = loss.backward();
    let z_bar = z.grad(&grads).map(|t| values(Tensor::from_inner(t)));
    let g_bar = values(Tensor::from_inner(g.grad(&grads).expect("∂/∂∇ₛΦ")));
    [
        values(velocity),
        values(integrands),
        z_bar.unwrap_or_else(|| vec![0.0; n * d]),
        g_bar,
    ]
}

/// The host stage of `problem` against `stage_formula` on `n` states spread over `region`.
fn check(problem: &MultiAgent, region: [f32; 2], n: usize, seed: u64) {
    let d = problem.state_dim();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let zs: Vec<f32> = (0..n * d)
        .map(|_| rng.random_range(region[0]..=region[1]))
        .collect();
    let gs = normal(n * (d + 1), 3.0, &mut rng);
    let weights = normal(n * (d + STAGE_INTEGRANDS), 1.0, &mut rng);
    for mode in [Mode::Train, Mode::Eval] {
        let host = |z, g| {
            let t = problem.rollout_stage(0.3, z, g, mode);
            (t.velocity, t.integrands)
        };
        let formula = |z, g| {
            let t = stage_formula(problem, 0.3, z, g, mode);
            (t.velocity, t.integrands)
        };
        let a = evaluate(&host, &zs, &gs, n, d, &weights);
        let b = evaluate(&formula, &zs, &gs, n, d, &weights);
        let name = problem.name();
        assert_close(&a[0], &b[0], 1e-6, &format!("{name} {mode:?} ż"));
        assert_close(&a[1], &b[1], 1e-5, &format!("{name} {mode:?} integrands"));
        assert_close(&a[2], &b[2], 1e-4, &format!("{name} {mode:?} ∂/∂z"));
        assert_close(&a[3], &b[3], 1e-5, &format!("{name} {mode:?} ∂/∂∇ₛΦ"));
        // The stage really has the penalties it should: Q and W are not all zero.
        let has = |k: usize| a[1].chunks(STAGE_INTEGRANDS).any(|r| r[k] != 0.0);
        assert!(
            has(2),
            "{name} {mode:?}: Q is zero everywhere; widen the region"
        );
        assert!(
            has(3),
            "{name} {mode:?}: W is zero everywhere; widen the region"
        );
    }
}

#[test]
fn host_stage_matches_the_formulas_in_values_and_gradients() {
    check(&named("corridor"), [-2.0, 2.0], 96, 1);
    check(&named("swap2"), [-3.0, 3.0], 64, 2);
    check(&named("swarm50"), [-1.0, 4.0], 32, 3);
}

/// Without Q and W: L = ½|p|², H = ½|p|², computed by hand, and z gets no gradient.
#[test]
fn host_stage_without_penalties_is_the_control_cost_and_the_hjb_residual() {
    let (n, d) = (5, 3);
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let zs = normal(n * d, 1.0, &mut rng);
    let gs = normal(n * (d + 1), 2.0, &mut rng);
    let weights = normal(n * (d + STAGE_INTEGRANDS), 1.0, &mut rng);
    let stage = PointStage {
        obstacle: None,
        interaction: None,
        alpha_obstacle: 7.0,
        alpha_interaction: 11.0,
    };
    let host = |z: Tensor<2>, g: Tensor<2>| {
        let v = crate::ops::scaled_columns(g.clone(), 0, d, -1.0);
        (v, point_stage_integrands(z, g, stage.clone()))
    };
    let hand = |_z: Tensor<2>, g: Tensor<2>| {
        let p = g.clone().narrow(1, 0, d);
        let half = (p.clone() * p.clone()).sum_dim(1).mul_scalar(0.5);
        let hjt = (g.narrow(1, d, 1) - half.clone()).abs();
        let zeros = Tensor::<2>::zeros([n, 2], &half.device());
        (-p, Tensor::cat(vec![half, hjt, zeros], 1))
    };
    let a = evaluate(&host, &zs, &gs, n, d, &weights);
    let b = evaluate(&hand, &zs, &gs, n, d, &weights);
    for (k, what) in ["ż", "integrands", "∂/∂z", "∂/∂∇ₛΦ"].iter().enumerate() {
        assert_close(&a[k], &b[k], 1e-6, what);
    }
    assert!(a[2].iter().all(|&v| v == 0.0), "z does not enter");
}
