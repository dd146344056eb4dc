//! The host kernel against independent truths: σ and tanh against f64, ∇ₛΦ against the tensor
//! formula (itself tested against finite differences of an f64 Φ in `tests.rs`), and the
//! hand-derived reverse pass against burn's autodiff of the tensor formula.

use super::*;

use crate::fast_math::{Fused, Plain};

use burn::tensor::{Device, Tensor};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::tensor_io::{matrix, values};
use crate::value_fn::{ValueFnConfig, perturbed};

fn device() -> Device {
    #[allow(deprecated)]
    Device::ndarray()
}

fn sigma64(x: f64) -> f64 {
    x.abs() + (-2.0 * x.abs()).exp().ln_1p()
}

#[test]
fn tanh_and_sigma_match_f64_to_a_few_ulp() {
    let mut xs: Vec<f32> = vec![0.0, 1e-30, 1e-8, 1e-4, 0.1, 0.5, 0.624, 0.625, 0.626, 1.0];
    xs.extend([
        2.0, 5.0, 9.0, 10.0, 20.0, 43.0, 44.0, 50.0, 88.0, 100.0, 1e6, 1e30,
    ]);
    xs.extend((0..20_000).map(|i| -12.0 + 24.0 * i as f32 / 20_000.0 + 1.3e-4));
    let neg: Vec<f32> = xs.iter().map(|x| -x).collect();
    xs.extend(neg);
    let eps = f32::EPSILON as f64;
    // Both ways of evaluating the polynomials (`Fused` here through the library's fmaf), and
    // tanh alone as the forward pass's last layer computes it.
    type Way = (&'static str, fn(f32) -> (f32, f32));
    let ways: [Way; 4] = [
        ("plain", tanh_sigma_with::<Plain>),
        ("fused", tanh_sigma_with::<Fused>),
        ("plain tanh", |x| (tanh_with::<Plain>(x), tanh_sigma(x).1)),
        ("fused tanh", |x| (tanh_with::<Fused>(x), tanh_sigma(x).1)),
    ];
    for (&x, (way, f)) in xs.iter().flat_map(|x| ways.iter().map(move |w| (x, *w))) {
        let (th, sg) = f(x);
        let (th64, sg64) = ((x as f64).tanh(), sigma64(x as f64));
        let rel_s = ((sg as f64) - sg64).abs() / sg64;
        assert!(
            rel_s <= 3.0 * eps,
            "{way}: σ({x}) = {sg}, f64 {sg64}, rel {rel_s:e}"
        );
        let err_t = ((th as f64) - th64).abs();
        assert!(
            err_t <= 3.0 * eps * th64.abs().max(1e-38),
            "{way}: tanh({x}) = {th}, f64 {th64}, err {err_t:e}"
        );
        assert_eq!(
            th.is_sign_negative(),
            x.is_sign_negative(),
            "{way}: tanh({x}) sign"
        );
    }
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
            let theta = values(f.packed());
            let (got, _) = gradient(&f.layout(), theta.into(), Arc::new(z.clone()), t, false);
            let zt = matrix(z.clone(), n, d, &device);
            let s = Tensor::cat(vec![zt, Tensor::full([n, 1], t, &device)], 1);
            let want = values(f.gradient(s));
            assert_close(
                &got,
                &want,
                2e-6,
                &format!("∇Φ d={d} m={m} n_th={n_th} n={n}"),
            );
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
        let (_, tape) = gradient(
            &lay,
            values(f.packed()).into(),
            Arc::new(z.clone()),
            t,
            true,
        );
        let (z_bar, theta_bar) = gradient_backward(&tape.expect("tape"), &weights);
        let tag = format!("d={d} m={m} n_th={n_th}");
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
                let theta = f.packed();
                let host = values(theta.clone().detach()).into();
                super::super::fused::value_fn_gradient(&f.layout(), theta, host, z, t)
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

/// Every route of the kernel's products (the short-side loops of `narrow` and `gemm`) against a
/// triple loop in f64: short inner dimensions with B as itself or transposed and outputs
/// narrower and wider than the 8-lane block, dot products with tails, Aᵀ B with short sides,
/// and square products; β = 0 must ignore what C held (NaN here), β ≠ 0 must keep it.
#[test]
fn products_match_a_triple_loop_on_every_route() {
    let shapes: &[(usize, usize, usize, bool, bool)] = &[
        // (m, k, n, a transposed, b transposed)
        (1024, 4, 32, false, false),
        (1024, 5, 5, false, false),
        (1024, 5, 5, false, true),
        (1024, 5, 4, false, true),
        (37, 1, 3, false, false),
        (37, 8, 8, false, true),
        (37, 7, 19, false, true),
        (1024, 32, 5, false, true),
        (1024, 32, 4, false, false),
        (37, 45, 1, false, true),
        (37, 9, 8, false, false),
        (5, 1024, 5, true, false),
        (4, 1024, 5, true, false),
        (8, 37, 1, true, false),
        (5, 1024, 32, true, false),
        (32, 1024, 32, true, false),
        (1024, 32, 32, false, false),
        (1024, 32, 32, false, true),
        (3, 9, 4, true, true),
        // Output rows of 16 … 64 (value_fn/square.rs): row and tile remainders, every width.
        (1037, 32, 32, false, false),
        (1037, 32, 32, false, true),
        (29, 3, 16, false, false),
        (13, 70, 48, false, true),
        (11, 64, 64, false, false),
        (32, 1037, 32, true, false),
        (5, 1024, 32, true, false),
        (19, 37, 16, true, false),
        (13, 40, 48, true, false),
        (7, 33, 64, true, false),
        // Every side at least 64 (value_fn/amx.rs where the CPU has the tile unit): block and
        // k-step remainders, each operand as itself and transposed.
        (64, 64, 64, false, false),
        (151, 97, 83, false, true),
        (70, 151, 512, false, false),
        (83, 130, 151, true, false),
        (96, 65, 70, true, true),
        (64, 300, 64, true, false),
    ];
    for (case, &(m, k, n, ta, tb)) in shapes.iter().enumerate() {
        let a = random(m * k, 100 + case as u64, 1.0);
        let b = random(k * n, 200 + case as u64, 1.0);
        let at = |i: usize, kk: usize| if ta { a[kk * m + i] } else { a[i * k + kk] };
        let bt = |kk: usize, j: usize| if tb { b[j * k + kk] } else { b[kk * n + j] };
        let opa = if ta { tr(&a, k, m) } else { mat(&a, m, k) };
        let opb = if tb { tr(&b, n, k) } else { mat(&b, k, n) };
        for (alpha, beta) in [(1.0f32, 0.0f32), (1.0, 1.0), (0.5, 1.0), (-2.0, 0.25)] {
            let c0 = random(m * n, 300 + case as u64, 1.0);
            let mut c = if beta == 0.0 {
                vec![f32::NAN; m * n]
            } else {
                c0.clone()
            };
            gemm(alpha, opa, opb, beta, &mut c);
            for i in 0..m {
                for j in 0..n {
                    let dot: f64 = (0..k).map(|kk| at(i, kk) as f64 * bt(kk, j) as f64).sum();
                    let before = if beta == 0.0 {
                        0.0
                    } else {
                        beta as f64 * c0[i * n + j] as f64
                    };
                    let want = alpha as f64 * dot + before;
                    let got = c[i * n + j] as f64;
                    let tol = 1e-5 * (k as f64).sqrt() * (1.0 + want.abs());
                    assert!(
                        (got - want).abs() <= tol,
                        "{m}×{k}×{n} (aᵀ {ta}, bᵀ {tb}), α {alpha}, β {beta}: c[{i},{j}] = {got}, want {want}"
                    );
                }
            }
        }
    }
}

/// An operand marked as weights of a θ gives the product of that θ's values: when the same
/// θ comes back (its packing kept by the tile unit, value_fn/amx.rs; elsewhere the mark changes
/// nothing), when a new θ takes the place of a dropped one, and past the store of kept
/// packings.
#[test]
fn weight_operands_give_the_product_of_their_theta() {
    let (m, k, n) = (96, 130, 70);
    let a = random(m * k, 1, 1.0);
    let product = |theta: &Arc<[f32]>, weights: bool| {
        let mut c = vec![f32::NAN; m * n];
        let b = tr(&theta[k..k + k * n], n, k);
        let b = if weights { b.weights(theta) } else { b };
        gemm(1.0, mat(&a, m, k), b, 0.0, &mut c);
        c
    };
    let mut thetas: Vec<Arc<[f32]>> = (0..12)
        .map(|i| random(k * n + 2 * k, 10 + i, 1.0).into())
        .collect();
    for round in 0..3u64 {
        for (i, theta) in thetas.iter_mut().enumerate() {
            if round == 1 && i % 3 == 0 {
                // A new θ, likely where the dropped one was.
                let values = random(k * n + 2 * k, 100 * round + i as u64, 1.0);
                *theta = Arc::from(values);
            }
            let fresh = product(theta, false);
            assert_eq!(product(theta, true), fresh, "round {round}, θ {i}");
            assert_eq!(product(theta, true), fresh, "round {round}, θ {i} again");
        }
    }
}

/// Products large enough for the tile unit (value_fn/amx.rs, where the CPU has one; else
/// `gemm`) are as accurate as f32 arithmetic: their largest error against f64 is at most
/// twice that of a dot product summed in f32 one term at a time (a product that left out one of
/// the six part products, or rounded the parts, would be far off).
#[test]
fn large_products_are_as_accurate_as_f32_sums() {
    for (case, &(m, k, n, ta)) in [(64, 512, 96, false), (96, 300, 64, true)]
        .iter()
        .enumerate()
    {
        let a = random(m * k, 500 + case as u64, 1.0);
        let b = random(k * n, 600 + case as u64, 1.0);
        let at = |i: usize, kk: usize| if ta { a[kk * m + i] } else { a[i * k + kk] };
        let opa = if ta { tr(&a, k, m) } else { mat(&a, m, k) };
        let mut c = vec![0.0f32; m * n];
        gemm(1.0, opa, mat(&b, k, n), 0.0, &mut c);
        let (mut err, mut err_f32) = (0.0f64, 0.0f64);
        for i in 0..m {
            for j in 0..n {
                let exact: f64 = (0..k)
                    .map(|kk| at(i, kk) as f64 * b[kk * n + j] as f64)
                    .sum();
                let f32_sum = (0..k).fold(0.0f32, |s, kk| s + at(i, kk) * b[kk * n + j]);
                err = err.max((c[i * n + j] as f64 - exact).abs());
                err_f32 = err_f32.max((f32_sum as f64 - exact).abs());
            }
        }
        assert!(
            err <= 2.0 * err_f32,
            "{m}×{k}×{n}: largest error {err:e}, an f32 sum's {err_f32:e}"
        );
    }
}
