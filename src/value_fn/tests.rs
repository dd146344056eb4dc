//! Tests of Φ and ∇Φ against independent truths: finite differences of Φ, burn's first-order
//! autodiff with respect to the input, an f64 re-implementation of SPEC §1 written here, a
//! hand-computed tiny network, and a stable f64 σ.

use super::*;

use burn::tensor::{Device, TensorData};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::tensor_io::{matrix, scalar, values, vector};

/// The (d, n_th) grid of the gradient tests; m is kept moderate so that the tests stay fast.
const GRID: [(usize, usize); 4] = [(4, 2), (4, 3), (150, 2), (150, 3)];
const WIDTH: usize = 32;

fn device() -> Device {
    #[allow(deprecated)]
    Device::ndarray()
}

fn uniform(rng: &mut ChaCha8Rng, len: usize, lo: f32, hi: f32) -> Vec<f32> {
    (0..len).map(|_| rng.random_range(lo..hi)).collect()
}

/// `n` random points s, row-major `[n, d+1]`.
fn points(d: usize, n: usize, seed: u64) -> Vec<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    uniform(&mut rng, n * (d + 1), -1.5, 1.5)
}

fn max_abs(v: &[f32]) -> f32 {
    v.iter().fold(0.0f32, |m, x| m.max(x.abs()))
}

// ---------------------------------------------------------------------------------------------
// An f64 re-implementation of SPEC §1, written from the formula, not from the library.
// ---------------------------------------------------------------------------------------------

/// σ(x) = log(eˣ + e⁻ˣ) in f64, stably.
fn sigma64(x: f64) -> f64 {
    x.abs() + (-2.0 * x.abs()).exp().ln_1p()
}

/// The parameters of Φ in the SPEC's (mathematical) orientation, f64.
struct Net64 {
    d1: usize,
    m: usize,
    /// K₀ `m×(d+1)`, K_i `m×m`, row-major: `k[i][row * cols + col]`.
    k: Vec<Vec<f64>>,
    bias: Vec<Vec<f64>>,
    w: Vec<f64>,
    /// A `r×(d+1)`, row-major.
    a: Vec<f64>,
    r: usize,
    b: Vec<f64>,
    c: f64,
}

impl Net64 {
    /// Reads the parameters of `f`. The library stores each weight `[in, out]` (the transpose
    /// of the SPEC's K_i) and A as Aᵀ `[d+1, r]`, as documented on [`ValueFn`].
    fn from_value_fn(f: &ValueFn) -> Self {
        let d1 = f.d + 1;
        let m = f.m;
        let transpose = |v: Vec<f32>, rows: usize, cols: usize| -> Vec<f64> {
            // v is [rows, cols] row-major; return [cols, rows] row-major.
            let mut out = vec![0.0; rows * cols];
            for i in 0..rows {
                for j in 0..cols {
                    out[j * rows + i] = v[i * cols + j] as f64;
                }
            }
            out
        };
        let k = (0..f.n_th)
            .map(|i| {
                let fan_in = if i == 0 { d1 } else { m };
                transpose(values(f.k[i].val()), fan_in, m)
            })
            .collect();
        let to64 = |v: Vec<f32>| v.into_iter().map(|x| x as f64).collect::<Vec<f64>>();
        let bias = f.k_bias.iter().map(|b| to64(values(b.val()))).collect();
        let r = f.a.dims()[1];
        Net64 {
            d1,
            m,
            k,
            bias,
            w: to64(values(f.w.val())),
            a: transpose(values(f.a.val()), d1, r),
            r,
            b: to64(values(f.b.val())),
            c: values(f.c.val())[0] as f64,
        }
    }

    /// Φ(s) = wᵀN(s) + ½|As|² + bᵀs + c, with a₀ = σ(K₀s + b₀),
    /// a_i = a_{i−1} + h σ(K_i a_{i−1} + b_i), h = 1/(n_th − 1).
    fn phi(&self, s: &[f64]) -> f64 {
        let n_th = self.k.len();
        let h = 1.0 / (n_th as f64 - 1.0);
        let mut a: Vec<f64> = (0..self.m)
            .map(|j| {
                let u: f64 = (0..self.d1)
                    .map(|i| self.k[0][j * self.d1 + i] * s[i])
                    .sum();
                sigma64(u + self.bias[0][j])
            })
            .collect();
        for layer in 1..n_th {
            let next: Vec<f64> = (0..self.m)
                .map(|j| {
                    let u: f64 = (0..self.m)
                        .map(|i| self.k[layer][j * self.m + i] * a[i])
                        .sum();
                    a[j] + h * sigma64(u + self.bias[layer][j])
                })
                .collect();
            a = next;
        }
        let net: f64 = (0..self.m).map(|j| self.w[j] * a[j]).sum();
        let quad: f64 = (0..self.r)
            .map(|q| {
                let v: f64 = (0..self.d1).map(|i| self.a[q * self.d1 + i] * s[i]).sum();
                v * v
            })
            .sum::<f64>()
            * 0.5;
        let lin: f64 = (0..self.d1).map(|i| self.b[i] * s[i]).sum();
        net + quad + lin + self.c
    }

    /// ∇Φ(s) by central differences in f64 (step 1e-5: truncation ~1e-10·|Φ'''|, roundoff
    /// ~1e-16·|Φ|/1e-5 ~ 1e-10, far below the f32 tolerances it is compared with).
    fn gradient_fd(&self, s: &[f64]) -> Vec<f64> {
        let h = 1e-5;
        (0..self.d1)
            .map(|j| {
                let mut sp = s.to_vec();
                let mut sm = s.to_vec();
                sp[j] += h;
                sm[j] -= h;
                (self.phi(&sp) - self.phi(&sm)) / (2.0 * h)
            })
            .collect()
    }
}

// ---------------------------------------------------------------------------------------------
// σ
// ---------------------------------------------------------------------------------------------

#[test]
fn sigma_is_finite_and_exact_up_to_100() {
    let device = device();
    let mut xs: Vec<f32> = vec![
        0.0, 1e-6, 1e-3, 0.1, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 44.0, 45.0, 88.0, 89.0, 99.0, 100.0,
    ];
    xs.extend((0..=200).map(|i| -100.0 + i as f32)); // every integer in [−100, 100]
    xs.extend((0..400).map(|i| -10.0 + 0.05 * i as f32 + 0.013));
    let negated: Vec<f32> = xs.iter().map(|x| -x).collect();
    xs.extend(negated);
    let out = values(sigma(vector(xs.clone(), &device)));
    for (&x, &y) in xs.iter().zip(&out) {
        assert!(y.is_finite(), "σ({x}) = {y} is not finite");
        let exact = sigma64(x as f64);
        // σ ≥ ln 2 > 0, so a relative bound is meaningful everywhere. The f32 evaluation has
        // a handful of roundings (exp, log1p, one add), each ≤ ε/2 = 6e-8 relative.
        let rel = ((y as f64) - exact).abs() / exact;
        assert!(
            rel <= 4.0 * f32::EPSILON as f64,
            "σ({x}) = {y}, exact {exact}, rel {rel:e}"
        );
        // The naive formula, in f64, where e^{|x|} does not overflow (it does at ~709, so all
        // |x| ≤ 100 are fine in f64, while e^{89} already overflows f32).
        let naive = ((x as f64).exp() + (-(x as f64)).exp()).ln();
        let rel_naive = ((y as f64) - naive).abs() / naive;
        assert!(
            rel_naive <= 4.0 * f32::EPSILON as f64,
            "σ({x}) = {y}, naive {naive}"
        );
    }
}

/// The host operation σ against the formula: values to a few ulp, and its gradient (tanh,
/// from the operation's own reverse pass) against burn's autodiff of the formula.
#[test]
fn fused_sigma_matches_the_formula_in_values_and_gradients() {
    let device = device().autodiff();
    let mut xs: Vec<f32> = (0..590).map(|i| -30.0 + 0.1 * i as f32 + 0.0137).collect();
    xs.extend([
        0.0, 1e-6, -1e-6, 0.624, 0.625, 0.626, 44.0, -45.0, 89.0, -100.0,
    ]);
    let weights: Vec<f32> = (0..600).map(|i| 1.0 + (i % 7) as f32).collect();
    let x1 = matrix(xs.clone(), 20, 30, &device).require_grad();
    let x2 = matrix(xs.clone(), 20, 30, &device).require_grad();
    let w = matrix(weights, 20, 30, &device);
    let (a, b) = (activation::sigma_fused(x1.clone()), sigma(x2.clone()));
    let (va, vb) = (values(a.clone()), values(b.clone()));
    for ((&x, &got), &want) in xs.iter().zip(&va).zip(&vb) {
        let rel = (got - want).abs() / want;
        assert!(
            rel <= 4.0 * f32::EPSILON,
            "σ({x}): {got} against the formula's {want}"
        );
    }
    let ga = (a * w.clone()).sum().backward();
    let gb = (b * w).sum().backward();
    let ga = values(Tensor::from_inner(x1.grad(&ga).expect("grad")));
    let gb = values(Tensor::from_inner(x2.grad(&gb).expect("grad")));
    for ((&x, &got), &want) in xs.iter().zip(&ga).zip(&gb) {
        assert!(
            (got - want).abs() <= 4.0 * f32::EPSILON * want.abs().max(1.0),
            "dσ/dx at {x}: {got} against autodiff's {want}"
        );
    }
}

#[test]
fn sigma_special_values() {
    let device = device();
    let out = values(sigma(vector(vec![100.0, -100.0, 0.0, 1e4, -1e4], &device)));
    // σ(±100) = 100 + ln(1 + e^{−200}) = 100 + 1.4e−87, which is exactly 100 in f32.
    assert_eq!(out[0], 100.0);
    assert_eq!(out[1], 100.0);
    // σ(0) = ln 2.
    assert!(
        (out[2] - std::f32::consts::LN_2).abs() <= f32::EPSILON,
        "σ(0) = {}",
        out[2]
    );
    // Far beyond any overflow of the naive formula.
    assert_eq!(out[3], 1e4);
    assert_eq!(out[4], 1e4);
}

#[test]
fn sigma_prime_is_derivative_of_sigma() {
    let device = device();
    let xs: Vec<f32> = (0..81).map(|i| -20.0 + 0.5 * i as f32 + 0.01).collect();
    let out = values(sigma_prime(vector(xs.clone(), &device)));
    for (&x, &y) in xs.iter().zip(&out) {
        let h = 1e-5;
        let fd = (sigma64(x as f64 + h) - sigma64(x as f64 - h)) / (2.0 * h);
        assert!(((y as f64) - fd).abs() <= 1e-6, "σ′({x}) = {y}, FD {fd}");
    }
}

// ---------------------------------------------------------------------------------------------
// Φ against independent values
// ---------------------------------------------------------------------------------------------

/// d = 1, m = 2, n_th = 2 with constants set by hand; Φ is written out scalar by scalar.
#[test]
fn phi_of_a_tiny_network_by_hand() {
    let device = device();
    let mut f = ValueFnConfig {
        d: 1,
        m: 2,
        n_th: 2,
    }
    .init(0, &device);
    // SPEC orientation: K₀ = [[0.5, −1.0], [1.5, 0.25]] (m × (d+1)), K₁ = [[0.3, −0.7],
    // [0.9, 0.4]], A = [[1.0, 0.5], [−0.3, 2.0]] (r × (d+1), r = min(10, 2) = 2).
    // The library stores the transposes ([in, out] and Aᵀ).
    f.k[0] = Param::from_tensor(matrix(vec![0.5, 1.5, -1.0, 0.25], 2, 2, &device));
    f.k_bias[0] = Param::from_tensor(matrix(vec![0.1, -0.2], 1, 2, &device));
    f.k[1] = Param::from_tensor(matrix(vec![0.3, 0.9, -0.7, 0.4], 2, 2, &device));
    f.k_bias[1] = Param::from_tensor(matrix(vec![0.05, 0.6], 1, 2, &device));
    f.w = Param::from_tensor(matrix(vec![2.0, -0.5], 1, 2, &device));
    f.a = Param::from_tensor(matrix(vec![1.0, -0.3, 0.5, 2.0], 2, 2, &device));
    f.b = Param::from_tensor(matrix(vec![0.4, -1.2], 1, 2, &device));
    f.c = Param::from_tensor(matrix(vec![0.75], 1, 1, &device));
    assert_eq!(f.rank(), 2);

    let (x, t) = (0.7f64, 0.3f64);
    let ln_cosh2 = |u: f64| (u.exp() + (-u).exp()).ln(); // σ, naive: fine for these |u| < 3
    let u0 = [0.5 * x - 1.0 * t + 0.1, 1.5 * x + 0.25 * t - 0.2]; // = [0.15, 0.925]
    let a0 = [ln_cosh2(u0[0]), ln_cosh2(u0[1])];
    let u1 = [
        0.3 * a0[0] - 0.7 * a0[1] + 0.05,
        0.9 * a0[0] + 0.4 * a0[1] + 0.6,
    ];
    let a1 = [a0[0] + ln_cosh2(u1[0]), a0[1] + ln_cosh2(u1[1])]; // h = 1
    let as_ = [1.0 * x + 0.5 * t, -0.3 * x + 2.0 * t]; // = [0.85, 0.39]
    let phi = 2.0 * a1[0] - 0.5 * a1[1]
        + 0.5 * (as_[0] * as_[0] + as_[1] * as_[1])
        + (0.4 * x - 1.2 * t)
        + 0.75;
    // Computed once more, independently, in Python (double precision).
    assert!(
        (phi - 2.7475747228085714).abs() < 1e-12,
        "hand formula {phi}"
    );

    let s = matrix(vec![0.7, 0.3], 1, 2, &device);
    let got = scalar(f.value(s.clone())) as f64;
    assert!(
        (got - phi).abs() <= 1e-6 * phi.abs(),
        "Φ = {got}, by hand {phi}"
    );

    // The gradient of the same tiny network against an f64 FD of the hand formula's generic
    // version.
    let net = Net64::from_value_fn(&f);
    // Net64 reads the f32-rounded constants, hence agreement only to ~1e-7.
    assert!((net.phi(&[x, t]) - phi).abs() < 1e-6);
    let fd = net.gradient_fd(&[x, t]);
    let g = values(f.gradient(s));
    for j in 0..2 {
        assert!(
            ((g[j] as f64) - fd[j]).abs() <= 1e-5 * (1.0 + fd[j].abs()),
            "∇Φ {g:?} vs {fd:?}"
        );
    }
}

/// n_th = 3 on a tiny network: the residual step must be h = 1/(n_th − 1) = ½. FD and autodiff
/// tests cannot see a wrong h (value and gradient would agree with each other), this can.
#[test]
fn phi_with_three_layers_uses_half_steps() {
    let device = device();
    let mut f = ValueFnConfig {
        d: 1,
        m: 1,
        n_th: 3,
    }
    .init(0, &device);
    f.k[0] = Param::from_tensor(matrix(vec![1.0, 0.0], 2, 1, &device)); // u₀ = x
    f.k_bias[0] = Param::from_tensor(matrix(vec![0.0], 1, 1, &device));
    f.k[1] = Param::from_tensor(matrix(vec![0.0], 1, 1, &device)); // u₁ = 0
    f.k_bias[1] = Param::from_tensor(matrix(vec![0.0], 1, 1, &device));
    f.k[2] = Param::from_tensor(matrix(vec![0.0], 1, 1, &device)); // u₂ = 2
    f.k_bias[2] = Param::from_tensor(matrix(vec![2.0], 1, 1, &device));
    f.w = Param::from_tensor(matrix(vec![1.0], 1, 1, &device));
    f.a = Param::from_tensor(matrix(vec![0.0; 4], 2, 2, &device)); // r = min(10, 2) = 2
    f.b = Param::from_tensor(matrix(vec![0.0, 0.0], 1, 2, &device));
    f.c = Param::from_tensor(matrix(vec![0.0], 1, 1, &device));
    let x = 0.4f64;
    // a₀ = σ(x), a₁ = a₀ + ½σ(0) = a₀ + ½ln2, a₂ = a₁ + ½σ(2); Φ = a₂.
    let expected = sigma64(x) + 0.5 * std::f64::consts::LN_2 + 0.5 * sigma64(2.0);
    let got = scalar(f.value(matrix(vec![x as f32, 0.9], 1, 2, &device))) as f64;
    assert!(
        (got - expected).abs() <= 1e-6,
        "Φ = {got}, expected {expected}"
    );
}

/// Random networks against the f64 re-implementation: Φ and ∇Φ.
#[test]
fn phi_and_gradient_match_f64_reference() {
    let device = device();
    for (seed, &(d, n_th)) in GRID.iter().enumerate() {
        let cfg = ValueFnConfig { d, m: WIDTH, n_th };
        let f = perturbed(cfg, 100 + seed as u64, &device);
        let net = Net64::from_value_fn(&f);
        let n = 3;
        let s = points(d, n, 200 + seed as u64);
        let (phi, grad) = f.value_and_gradient(matrix(s.clone(), n, d + 1, &device));
        let (phi, grad) = (values(phi), values(grad));
        for row in 0..n {
            let s64: Vec<f64> = s[row * (d + 1)..(row + 1) * (d + 1)]
                .iter()
                .map(|&v| v as f64)
                .collect();
            let want = net.phi(&s64);
            // f32 sums of up to 151 products of O(1) terms: a few 1e-6 relative is honest.
            assert!(
                ((phi[row] as f64) - want).abs() <= 1e-5 * (1.0 + want.abs()),
                "d={d} n_th={n_th}: Φ = {}, f64 {want}",
                phi[row]
            );
            let fd = net.gradient_fd(&s64);
            let scale = fd.iter().fold(1.0f64, |m, v| m.max(v.abs()));
            let g = &grad[row * (d + 1)..(row + 1) * (d + 1)];
            for j in 0..=d {
                assert!(
                    ((g[j] as f64) - fd[j]).abs() <= 2e-5 * scale,
                    "d={d} n_th={n_th} row {row} coord {j}: ∇Φ {} vs f64 FD {}",
                    g[j],
                    fd[j]
                );
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// ∇Φ against finite differences of the library's own f32 Φ
// ---------------------------------------------------------------------------------------------

#[test]
fn gradient_matches_central_differences_of_value() {
    let device = device();
    let step = 1e-2f32;
    for (seed, &(d, n_th)) in GRID.iter().enumerate() {
        let d1 = d + 1;
        let cfg = ValueFnConfig { d, m: WIDTH, n_th };
        let f = perturbed(cfg, 10 + seed as u64, &device);
        let n = 3;
        let s = points(d, n, 20 + seed as u64);
        let grad = values(f.gradient(matrix(s.clone(), n, d1, &device)));
        let phi0 = values(f.value(matrix(s.clone(), n, d1, &device)));
        // For each point and every coordinate j, the rows s + δe_j and s − δe_j, evaluated in
        // one batch (2 · d1 rows per point).
        let mut shifted = Vec::with_capacity(n * 2 * d1 * d1);
        let mut widths = Vec::with_capacity(n * d1);
        for row in 0..n {
            let base = &s[row * d1..(row + 1) * d1];
            for j in 0..d1 {
                let mut plus = base.to_vec();
                let mut minus = base.to_vec();
                plus[j] += step;
                minus[j] -= step;
                // The actual f32 spacing, not 2δ, divides the difference.
                widths.push(plus[j] as f64 - minus[j] as f64);
                shifted.extend(plus);
                shifted.extend(minus);
            }
        }
        let phis = values(f.value(matrix(shifted, n * 2 * d1, d1, &device)));
        for row in 0..n {
            let g = &grad[row * d1..(row + 1) * d1];
            let gmax = max_abs(g) as f64;
            // Error budget of the f32 central quotient with δ = 1e-2:
            // - roundoff: each f32 Φ is off by a few ulps of its largest term; |Φ| ≲ 25 here
            //   (the quadratic term dominates for d = 150), so ~2 · 6e-8 · 25 = 3e-6 per value,
            //   i.e. ~1.5e-4 in the quotient (divided by 2δ = 2e-2) — the dominant term;
            // - truncation: δ²/6 · |∂³Φ| ≲ 2e-5 · O(1) (σ‴ ≤ 0.77, K entries ≤ 1/√fan_in).
            // Observed worst errors are 0.3e-4 … 5e-4. The tolerance 2e-3 · max(1, |Φ|/10,
            // ‖∇Φ‖_∞) leaves a margin of ~5–10; any real error of the closed form (a missing b,
            // a wrong transpose or sign, a dropped residual step) is O(‖∇Φ‖) ≈ 1–3.
            let phi_scale = (phi0[row] as f64).abs() / 10.0;
            let tol = 2e-3 * gmax.max(1.0).max(phi_scale);
            let mut worst = 0.0f64;
            for j in 0..d1 {
                let k = (row * d1 + j) * 2;
                let fd = (phis[k] as f64 - phis[k + 1] as f64) / widths[row * d1 + j];
                let err = (fd - g[j] as f64).abs();
                worst = worst.max(err);
                assert!(
                    err <= tol,
                    "d={d} n_th={n_th} row {row} coord {j}: ∇Φ {} vs FD {fd} (tol {tol:e})",
                    g[j]
                );
            }
            // The gradient is far from zero, so the check has teeth: an error of O(‖∇Φ‖) in
            // the closed form is well above tol.
            assert!(gmax > 0.5 && worst < tol, "trivial gradient {gmax}");
        }
    }
}

// ---------------------------------------------------------------------------------------------
// ∇Φ against burn's autodiff with respect to the input
// ---------------------------------------------------------------------------------------------

#[test]
fn gradient_matches_autodiff_with_respect_to_input() {
    let plain = device();
    let ad = plain.clone().autodiff();
    for (seed, &(d, n_th)) in GRID.iter().enumerate() {
        let d1 = d + 1;
        let cfg = ValueFnConfig { d, m: WIDTH, n_th };
        let seed = 300 + seed as u64;
        let n = 4;
        let s = points(d, n, seed + 1);

        let f_ad = perturbed(cfg, seed, &ad);
        let s_ad: Tensor<2> =
            Tensor::from_data(TensorData::new(s.clone(), [n, d1]), &ad).require_grad();
        let grads = f_ad.value(s_ad.clone()).sum().backward();
        let auto = values(s_ad.grad(&grads).expect("s requires grad"));

        let f = perturbed(cfg, seed, &plain);
        let closed = values(f.gradient(matrix(s.clone(), n, d1, &plain)));
        assert_eq!(auto.len(), closed.len());
        for row in 0..n {
            let a = &auto[row * d1..(row + 1) * d1];
            let c = &closed[row * d1..(row + 1) * d1];
            // Both are f32 evaluations of the same chain rule in a different order: agreement
            // to a few ulps of the largest entry (sums over up to 151 and 32 terms).
            let scale = max_abs(a).max(1.0);
            for j in 0..d1 {
                assert!(
                    (a[j] - c[j]).abs() <= 1e-5 * scale,
                    "d={d} n_th={n_th} row {row} coord {j}: autodiff {} vs closed form {}",
                    a[j],
                    c[j]
                );
            }
        }

        // The closed form also on the autodiff device gives the same numbers.
        let closed_ad = values(f_ad.gradient(matrix(s.clone(), n, d1, &ad)));
        for (x, y) in closed_ad.iter().zip(&closed) {
            assert!((x - y).abs() <= 1e-6 * y.abs().max(1.0));
        }
    }
}

#[test]
fn value_and_gradient_equals_separate_calls() {
    let device = device();
    for (seed, &(d, n_th)) in GRID.iter().enumerate() {
        let d1 = d + 1;
        let f = perturbed(
            ValueFnConfig { d, m: WIDTH, n_th },
            400 + seed as u64,
            &device,
        );
        let n = 5;
        let s = points(d, n, 500 + seed as u64);
        let (phi, grad) = f.value_and_gradient(matrix(s.clone(), n, d1, &device));
        assert_eq!(phi.dims(), [n, 1]);
        assert_eq!(grad.dims(), [n, d1]);
        let phi2 = values(f.value(matrix(s.clone(), n, d1, &device)));
        let grad2 = values(f.gradient(matrix(s, n, d1, &device)));
        for (x, y) in values(phi).iter().zip(&phi2) {
            assert!((x - y).abs() <= 1e-6 * y.abs().max(1.0), "Φ {x} vs {y}");
        }
        for (x, y) in values(grad).iter().zip(&grad2) {
            assert!((x - y).abs() <= 1e-6 * y.abs().max(1.0), "∇Φ {x} vs {y}");
        }
    }
}

/// The initialisation of SPEC §1: w = 1, b = 0, c = 0, r = min(10, d+1), shapes, and bounds.
#[test]
fn init_shapes_and_constants() {
    let device = device();
    for &(d, m, n_th) in &[(4usize, 8usize, 2usize), (150, 16, 3), (3, 5, 4)] {
        let cfg = ValueFnConfig { d, m, n_th };
        let f = cfg.init(1, &device);
        let d1 = d + 1;
        let r = d1.min(10);
        assert_eq!(cfg.rank(), r);
        assert_eq!(f.rank(), r);
        assert_eq!(f.k.len(), n_th);
        assert_eq!(f.k_bias.len(), n_th);
        assert_eq!(f.k[0].dims(), [d1, m]);
        for i in 1..n_th {
            assert_eq!(f.k[i].dims(), [m, m]);
        }
        assert_eq!(f.a.dims(), [d1, r]);
        assert!(values(f.w.val()).iter().all(|&x| x == 1.0));
        assert!(values(f.b.val()).iter().all(|&x| x == 0.0));
        assert_eq!(values(f.c.val()), vec![0.0]);
        let b0 = 1.0 / (d1 as f32).sqrt();
        assert!(max_abs(&values(f.k[0].val())) <= b0);
        assert!(max_abs(&values(f.k_bias[0].val())) <= b0);
        let xavier = (6.0 / (r + d1) as f32).sqrt();
        assert!(max_abs(&values(f.a.val())) <= xavier);
        // Same seed, same parameters; different seed, different ones.
        let g = cfg.init(1, &device);
        assert_eq!(values(f.k[0].val()), values(g.k[0].val()));
        let h = cfg.init(2, &device);
        assert_ne!(values(f.k[0].val()), values(h.k[0].val()));
    }
}
