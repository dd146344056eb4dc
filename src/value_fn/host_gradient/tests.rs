//! The host kernel against independent truths: ∇ₛΦ against the tensor formula (itself tested
//! against finite differences of an f64 Φ in `value_fn/tests.rs`), and the hand-derived reverse
//! pass against burn's autodiff of the tensor formula, in every copy of its loops the CPU runs
//! (AVX-512, AVX2, the baseline) and with its chunks on the pool and serial. The products it
//! calls are tested route by route in the kernels crate.

use super::*;

use neural_oc_kernels::Parallelism;
use neural_oc_kernels::simd::Isa;

use burn::tensor::{Device, Tensor};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::tensor_io::{matrix, values};
use crate::value_fn::{ValueFnConfig, perturbed};

/// The copies of the kernel's loops this CPU runs, saying which it skips.
fn copies() -> Vec<Isa> {
    Isa::ALL
        .into_iter()
        .filter(|isa| {
            let runs = isa.available();
            if !runs {
                eprintln!("skipped: this CPU does not run the {isa:?} copy");
            }
            runs
        })
        .collect()
}

/// θ of `f` packed for the kernel.
fn packed(f: &crate::value_fn::ValueFn) -> Arc<PackedTheta> {
    Arc::new(PackedTheta::new(f.layout(), values(f.packed())))
}

fn device() -> Device {
    #[allow(deprecated)]
    Device::ndarray()
}

fn random(n: usize, seed: u64, scale: f32) -> Vec<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| scale * rng.random_range(-1.0..1.0))
        .collect()
}

/// The configurations (d, m, n_th): the corridor's, deeper ResNets, the swarm's dimension, and
/// widths that the square loops take (16–64, with their epilogues) and that they do not (8, 5).
const CONFIGS: [(usize, usize, usize); 7] = [
    (4, 32, 2),
    (3, 8, 4),
    (150, 48, 2),
    (1, 5, 3),
    (2, 16, 3),
    (4, 64, 4),
    (6, 96, 2),
];

/// Rows for the kernel tests of a width: wider than 64 (the tile unit's products, where the
/// CPU has it, in strips of 128 rows), enough rows for chunks of more than one strip.
fn test_rows(m: usize, narrow: usize) -> usize {
    if m > 64 { 600 } else { narrow }
}

fn max_abs(v: &[f32]) -> f32 {
    v.iter().fold(0.0f32, |m, x| m.max(x.abs()))
}

fn assert_close(got: &[f32], want: &[f32], rel: f32, what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: lengths");
    let scale = max_abs(want).max(1e-6);
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert!(
            (g - w).abs() <= rel * scale,
            "{what}[{i}]: kernel {g} vs tensor formula {w} (scale {scale})"
        );
    }
}

#[test]
fn kernel_gradient_matches_tensor_formula() {
    let device = device();
    for (ci, &(d, m, n_th)) in CONFIGS.iter().enumerate() {
        let cfg = ValueFnConfig { d, m, n_th };
        let f = perturbed(cfg, ci as u64, &device);
        // 100 rows: more than one chunk on two threads; 1 row: the controller's case.
        for n in [test_rows(m, 100), 1] {
            let z = random(n * d, 7 + ci as u64, 2.0);
            let t = 0.37;
            let zt = matrix(z.clone(), n, d, &device);
            let s = Tensor::cat(vec![zt, Tensor::full([n, 1], t, &device)], 1);
            let want = values(f.gradient(s));
            for isa in copies() {
                for par in [Parallelism::Pool, Parallelism::Serial] {
                    let z = Arc::new(z.clone());
                    let (got, _) = gradient_on(isa, packed(&f), z, t, false, par);
                    let what = format!("∇Φ d={d} m={m} n_th={n_th} n={n} {isa:?} {par:?}");
                    assert_close(&got, &want, 2e-6, &what);
                }
            }
        }
    }
}

#[test]
fn kernel_backward_matches_autodiff_of_tensor_formula() {
    let ad = device().autodiff();
    for (ci, &(d, m, n_th)) in CONFIGS.iter().enumerate() {
        let cfg = ValueFnConfig { d, m, n_th };
        let f = perturbed(cfg, 10 + ci as u64, &ad);
        let n = test_rows(m, 77);
        let z = random(n * d, 20 + ci as u64, 2.0);
        let weights = random(n * (d + 1), 30 + ci as u64, 1.0);
        let t = 0.81;

        // Autodiff of J = Σ Ḡ ⊙ ∇ₛΦ through the tensor formula.
        let zt = matrix(z.clone(), n, d, &ad).require_grad();
        let s = Tensor::cat(vec![zt.clone(), Tensor::full([n, 1], t, &ad)], 1);
        let j = (f.gradient(s) * matrix(weights.clone(), n, d + 1, &ad)).sum();
        let grads = j.backward();
        let z_bar_auto = values(zt.grad(&grads).expect("z gradient"));

        let lay = f.layout();
        for isa in copies() {
            let z = Arc::new(z.clone());
            let (_, tape) = gradient_on(isa, packed(&f), z, t, true, Parallelism::Pool);
            let (z_bar, theta_bar) = gradient_backward(&tape.expect("tape"), &weights);
            let tag = format!("d={d} m={m} n_th={n_th} {isa:?}");
            assert_close(&z_bar, &z_bar_auto, 5e-5, &format!("z̄ {tag}"));

            let check = |range: std::ops::Range<usize>, p: Tensor<2>, name: String| {
                let auto = values(p.grad(&grads).expect("parameter gradient"));
                assert_close(&theta_bar[range], &auto, 5e-5, &format!("{name} {tag}"));
            };
            for i in 0..n_th {
                check(lay.k(i), f.k[i].val(), format!("K{i}"));
                check(lay.bias(i), f.k_bias[i].val(), format!("b{i}"));
            }
            check(lay.w(), f.w.val(), "w".into());
            check(lay.a(), f.a.val(), "A".into());
            check(lay.b(), f.b.val(), "b".into());
        }
    }
}

#[test]
fn fused_operation_matches_tensor_formula_through_autodiff() {
    // The fused operation inside a graph: values and gradients of a loss that uses ∇Φ twice.
    let ad = device().autodiff();
    let cfg = ValueFnConfig {
        d: 4,
        m: 16,
        n_th: 2,
    };
    let f = perturbed(cfg, 5, &ad);
    let n = 50;
    let z0 = random(n * 4, 3, 2.0);
    let loss = |fused: bool| {
        let z = matrix(z0.clone(), n, 4, &ad).require_grad();
        let g = |z: Tensor<2>, t: f32| {
            if fused {
                let host = packed(&f);
                let theta = f.packed().reshape([1, host.layout().len()]);
                super::super::fused::value_fn_gradient(theta, host, z, t, Parallelism::Pool)
            } else {
                let tcol = Tensor::full([n, 1], t, &ad);
                f.gradient(Tensor::cat(vec![z, tcol], 1))
            }
        };
        let g1 = g(z.clone(), 0.2);
        let z1 = z.clone() - g1.clone().narrow(1, 0, 4).mul_scalar(0.1);
        let g2 = g(z1, 0.3);
        let j = (g1.clone() * g1).sum() + g2.abs().sum();
        let grads = j.backward();
        let zb = values(z.grad(&grads).expect("z"));
        let kb = values(f.k[1].val().grad(&grads).expect("K1"));
        let wb = values(f.w.val().grad(&grads).expect("w"));
        (values(j), zb, kb, wb)
    };
    let (j1, z1, k1, w1) = loss(true);
    let (j2, z2, k2, w2) = loss(false);
    assert_close(&j1, &j2, 1e-6, "J");
    assert_close(&z1, &z2, 2e-5, "z̄");
    assert_close(&k1, &k2, 2e-5, "K̄1");
    assert_close(&w1, &w2, 2e-5, "w̄");
}
