//! RK4 against exact solutions of linear ODEs, its fourth-order convergence, Simpson-exact
//! quadrature of cubic integrands, and an f64 RK4 written here from the Butcher tableau.

use super::*;

use burn::tensor::Device;

use crate::tensor_io::{matrix, values};

fn device() -> Device {
    #[allow(deprecated)]
    Device::ndarray()
}

/// Damping a and angular speed ω of ż = A z, A = [[−a, −ω], [ω, −a]], whose exact solution is
/// z(t) = e^{−at} R(ωt) z(0) with R the rotation by ωt: A = −aI + ωJ with J the rotation by
/// π/2, which commutes with R, and d/dt R(ωt) = ω J R(ωt).
const DAMPING: f64 = 0.25;
const OMEGA: f64 = 1.5;
/// A long enough span that the error at nt = 32 (≈ 2.5e-5 · |z₀|) is far above f32 roundoff.
const T_END: f64 = 4.0;

/// Initial states, one per row.
const Z0: [[f64; 2]; 3] = [[1.0, 0.0], [-0.6, 1.3], [2.0, -1.5]];

fn exact_rotation(z0: [f64; 2], t: f64) -> [f64; 2] {
    let (c, s) = ((OMEGA * t).cos(), (OMEGA * t).sin());
    let decay = (-DAMPING * t).exp();
    [
        decay * (c * z0[0] - s * z0[1]),
        decay * (s * z0[0] + c * z0[1]),
    ]
}

/// ż = A z for row samples: ż_row = z_row Aᵀ.
fn rotation_field(device: &Device) -> impl FnMut(f32, Tensor<2>) -> Tensor<2> {
    let (a, w) = (DAMPING as f32, OMEGA as f32);
    // Aᵀ = [[−a, ω], [−ω, −a]]
    let at = matrix(vec![-a, w, -w, -a], 2, 2, device);
    move |_t, z| z.matmul(at.clone())
}

fn z0_tensor(device: &Device) -> Tensor<2> {
    matrix(
        Z0.iter().flatten().map(|&v| v as f32).collect(),
        Z0.len(),
        2,
        device,
    )
}

/// The largest Euclidean error over the rows at t = T_END after `nt` steps.
fn rotation_error(nt: usize, device: &Device) -> f64 {
    let z = values(rk4(
        rotation_field(device),
        z0_tensor(device),
        0.0,
        T_END as f32,
        nt,
    ));
    Z0.iter()
        .enumerate()
        .map(|(i, &z0)| {
            let e = exact_rotation(z0, T_END);
            let dx = z[2 * i] as f64 - e[0];
            let dy = z[2 * i + 1] as f64 - e[1];
            (dx * dx + dy * dy).sqrt()
        })
        .fold(0.0, f64::max)
}

/// Classical RK4 (tableau 0 | ½ ½ | ½ 0 ½ | 1 0 0 1; weights 1/6 1/3 1/3 1/6) in f64, scalar
/// components, written independently of the library.
fn rk4_f64(
    f: impl Fn(f64, &[f64]) -> Vec<f64>,
    z0: &[f64],
    t0: f64,
    t1: f64,
    nt: usize,
) -> Vec<f64> {
    let h = (t1 - t0) / nt as f64;
    let axpy = |z: &[f64], k: &[f64], c: f64| -> Vec<f64> {
        z.iter().zip(k).map(|(a, b)| a + c * b).collect()
    };
    let mut z = z0.to_vec();
    for step in 0..nt {
        let t = t0 + step as f64 * h;
        let k1 = f(t, &z);
        let k2 = f(t + h / 2.0, &axpy(&z, &k1, h / 2.0));
        let k3 = f(t + h / 2.0, &axpy(&z, &k2, h / 2.0));
        let k4 = f(t + h, &axpy(&z, &k3, h));
        for i in 0..z.len() {
            z[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
        }
    }
    z
}

#[test]
fn damped_rotation_converges_with_order_four() {
    let device = device();
    let nts = [4usize, 8, 16, 32];
    let errors: Vec<f64> = nts.iter().map(|&nt| rotation_error(nt, &device)).collect();
    // The matrix is normal (A = −aI + ωJ acts on R² ≅ C as λ = −a + iω), so the RK4 error of
    // each row is exactly |R(λh)^nt − e^{λT}| · |z₀|, R(x) = 1 + x + x²/2 + x³/6 + x⁴/24;
    // computed in f64 (Python) for |z₀| = 1. The largest |z₀| here is 2.5.
    let predicted = [
        0.1143198583185872,
        0.006891332397571586,
        0.0004099177710880588,
        2.4980481909180226e-05,
    ];
    for ((&nt, &e), &p) in nts.iter().zip(&errors).zip(&predicted) {
        // Well above f32 roundoff (~1e-6 after 32 steps) at every nt.
        assert!(
            e > 1e-5,
            "nt = {nt}: error {e:e} too close to roundoff for an order estimate"
        );
        let p = 2.5 * p;
        assert!(
            (e - p).abs() <= 0.03 * p,
            "nt = {nt}: error {e:e}, predicted {p:e}"
        );
    }
    for i in 0..nts.len() - 1 {
        let order = (errors[i] / errors[i + 1]).log2();
        assert!(
            (3.7..=4.3).contains(&order),
            "observed order {order:.3} between nt = {} and {} (errors {:e}, {:e})",
            nts[i],
            nts[i + 1],
            errors[i],
            errors[i + 1]
        );
    }
}

#[test]
fn damped_rotation_matches_f64_rk4_to_roundoff() {
    let device = device();
    let (a, w) = (DAMPING, OMEGA);
    let field = |_t: f64, z: &[f64]| vec![-a * z[0] - w * z[1], w * z[0] - a * z[1]];
    for &nt in &[3usize, 8, 20] {
        let z = values(rk4(
            rotation_field(&device),
            z0_tensor(&device),
            0.0,
            T_END as f32,
            nt,
        ));
        for (i, z0) in Z0.iter().enumerate() {
            let want = rk4_f64(field, z0, 0.0, T_END, nt);
            for k in 0..2 {
                let got = z[2 * i + k] as f64;
                assert!(
                    (got - want[k]).abs() <= 2e-6 * (1.0 + want[k].abs()),
                    "nt = {nt} row {i}: {got} vs f64 RK4 {}",
                    want[k]
                );
            }
        }
    }
}

/// A non-autonomous field, ż = cos(t) z with z(t) = z(t₀) e^{sin t − sin t₀}, on a span that
/// does not start at 0: checks the stage times t, t + h/2, t + h and the step h = (t₁ − t₀)/nt.
#[test]
fn time_dependent_field_matches_f64_rk4_and_exact() {
    let device = device();
    let (t0, t1) = (0.5f64, 3.5f64);
    let z0 = [1.0f64, -2.0];
    let f = |t: f32, z: Tensor<2>| z.mul_scalar(t.cos());
    for &nt in &[6usize, 12, 24] {
        let got = values(rk4(
            f,
            matrix(vec![1.0, -2.0], 1, 2, &device),
            t0 as f32,
            t1 as f32,
            nt,
        ));
        let want = rk4_f64(
            |t, z| z.iter().map(|v| t.cos() * v).collect(),
            &z0,
            t0,
            t1,
            nt,
        );
        let growth = (t1.sin() - t0.sin()).exp();
        for k in 0..2 {
            assert!(
                (got[k] as f64 - want[k]).abs() <= 2e-6 * (1.0 + want[k].abs()),
                "nt = {nt}: {} vs f64 RK4 {}",
                got[k],
                want[k]
            );
            // Fourth order: the error against the exact solution is C h⁴ |z|, with C ≈ 0.004–0.0055
            // for nt = 6 … 24 (computed in f64); allow 0.01 plus f32 roundoff.
            let exact = z0[k] * growth;
            let h = (t1 - t0) / nt as f64;
            let err = (got[k] as f64 - exact).abs();
            assert!(
                err <= 0.01 * h.powi(4) * exact.abs() + 1e-6,
                "nt = {nt}: error {err:e}"
            );
        }
    }
}

/// ż = q(t), a cubic: each RK4 step is Simpson's rule, exact for cubics.
#[test]
fn cubic_in_time_is_integrated_exactly() {
    let device = device();
    // q(t) = 4t³ − 3t² + 2t − 1, antiderivative t⁴ − t³ + t² − t.
    let antider = |t: f64| t.powi(4) - t.powi(3) + t * t - t;
    let (t0, t1) = (-0.5f64, 1.5f64);
    for &nt in &[1usize, 3, 8] {
        let f = |t: f32, z: Tensor<2>| {
            let q = 4.0 * t * t * t - 3.0 * t * t + 2.0 * t - 1.0;
            z.zeros_like().add_scalar(q)
        };
        let z = values(rk4(
            f,
            matrix(vec![0.25, -1.0], 1, 2, &device),
            t0 as f32,
            t1 as f32,
            nt,
        ));
        let exact = antider(t1) - antider(t0); // = 3.75 + 0.1875 = 3.9375 + …
        assert!(
            ((z[0] as f64) - (0.25 + exact)).abs() <= 1e-5,
            "nt = {nt}: {} vs {}",
            z[0],
            0.25 + exact
        );
        assert!(
            ((z[1] as f64) - (-1.0 + exact)).abs() <= 1e-5,
            "nt = {nt}: {} vs {}",
            z[1],
            -1.0 + exact
        );
    }
    // A quartic is not exact for one step: the test above has teeth (Simpson's error for t⁴
    // over one step of length H is H⁵/2880 · 24 = H⁵/120; H = 2 gives 0.267).
    let f = |t: f32, z: Tensor<2>| z.zeros_like().add_scalar(5.0 * t.powi(4));
    let z = values(rk4(
        f,
        matrix(vec![0.0, 0.0], 1, 2, &device),
        t0 as f32,
        t1 as f32,
        1,
    ));
    let exact = t1.powi(5) - t0.powi(5);
    assert!(
        (z[0] as f64 - exact).abs() > 0.1,
        "quartic came out exact: {}",
        z[0]
    );
}

/// `rk4_step`: quadrature of a cubic integrand in t is exact; an integrand equal to −ż
/// integrates to exactly z − z_next; the returned derivative is the one at (t, z).
#[test]
fn rk4_step_integrands() {
    let device = device();
    let (t, h) = (0.3f32, 0.7f32);
    let mut calls = Vec::new();
    let mut f = |s: f32, z: Tensor<2>| {
        calls.push(s);
        let n = z.dims()[0];
        let cubic = Tensor::<2>::full([n, 1], s * s * s - 2.0 * s, &z.device());
        Derivative {
            dz: -z.clone(),
            integrands: vec![cubic, z],
        }
    };
    let z0 = matrix(vec![1.0, -0.5, 2.0, 0.25], 2, 2, &device);
    let (z1, integrals, first) = rk4_step(&mut f, t, z0.clone(), h, None);
    assert_eq!(calls, vec![t, t + 0.5 * h, t + 0.5 * h, t + h]);

    // ∫ (s³ − 2s) ds over [t, t + h].
    let prim = |s: f64| s.powi(4) / 4.0 - s * s;
    let (t64, h64) = (t as f64, h as f64);
    let exact = prim(t64 + h64) - prim(t64);
    assert_eq!(integrals.len(), 2);
    assert_eq!(integrals[0].dims(), [2, 1]);
    for v in values(integrals[0].clone()) {
        assert!(
            ((v as f64) - exact).abs() <= 1e-6,
            "∫ cubic = {v}, exact {exact}"
        );
    }

    // The integrand z = −ż: RK4 weighs the stages alike, so ∫z = z0 − z1 to roundoff, and
    // both approximate z0 (1 − e^{−h}) to the local error h⁵/120 · |z0|.
    assert_eq!(integrals[1].dims(), [2, 2]);
    let iz = values(integrals[1].clone());
    let (zs0, zs1) = (values(z0.clone()), values(z1));
    for k in 0..4 {
        assert!(
            (iz[k] - (zs0[k] - zs1[k])).abs() <= 1e-6,
            "∫z {} vs z0 − z1 {}",
            iz[k],
            zs0[k] - zs1[k]
        );
        let want = zs0[k] as f64 * (1.0 - (-h64).exp());
        let bound = h64.powi(5) / 120.0 * (zs0[k] as f64).abs() + 1e-6;
        assert!(
            ((iz[k] as f64) - want).abs() <= bound,
            "∫z {} vs exact {want}",
            iz[k]
        );
        // z1 against the exact e^{−h} z0, same bound.
        let exact_z1 = zs0[k] as f64 * (-h64).exp();
        assert!(((zs1[k] as f64) - exact_z1).abs() <= bound);
    }

    // The first-stage derivative is f(t, z0).
    assert_eq!(values(first.dz), values(-z0.clone()));
    assert_eq!(values(first.integrands[1].clone()), values(z0));
    let c = t * t * t - 2.0 * t;
    assert_eq!(values(first.integrands[0].clone()), vec![c, c]);
}

/// Summing `rk4_step` quadratures over many steps integrates a z-dependent integrand:
/// ż = −z, q = z² has ∫₀ᵀ q = z0² (1 − e^{−2T}) / 2.
#[test]
fn rk4_step_quadrature_of_state_dependent_integrand_converges() {
    let device = device();
    let t_end = 2.0f32;
    let integrate = |nt: usize| -> Vec<f32> {
        let h = t_end / nt as f32;
        let mut f = |_s: f32, z: Tensor<2>| Derivative {
            dz: -z.clone(),
            integrands: vec![z.clone() * z],
        };
        let mut z = matrix(vec![1.5, -0.8], 1, 2, &device);
        let mut total = matrix(vec![0.0, 0.0], 1, 2, &device);
        for k in 0..nt {
            let (zn, ints, _) = rk4_step(&mut f, k as f32 * h, z, h, None);
            z = zn;
            total = total + ints[0].clone();
        }
        values(total)
    };
    let exact = |z0: f64| z0 * z0 * (1.0 - (-2.0 * t_end as f64).exp()) / 2.0;
    let (e1, e2) = (integrate(5), integrate(10));
    for (k, z0) in [1.5f64, -0.8].into_iter().enumerate() {
        let (a, b) = (
            (e1[k] as f64 - exact(z0)).abs(),
            (e2[k] as f64 - exact(z0)).abs(),
        );
        assert!(b < 1e-3 * exact(z0), "nt = 10: {} vs {}", e2[k], exact(z0));
        assert!(
            a > 1e-6 && b > 1e-7,
            "errors {a:e} {b:e} at roundoff: no order to see"
        );
        let order = (a / b).log2();
        assert!((3.5..=4.5).contains(&order), "quadrature order {order}");
    }
}

/// Compensated sums over many small steps: ż = −z with ∫z² over [0, 2] at n_t = 20000 agrees
/// with the closed forms z0 e^{−2} and z0² (1 − e^{−4}) / 2 to 1e-7 relative, which plain f32
/// running sums miss (each of the 20000 additions rounds).
#[test]
fn compensated_steps_do_not_drift_over_many_steps() {
    let device = device();
    let (t_end, nt) = (2.0f32, 20_000);
    let h = t_end / nt as f32;
    let mut f = |_s: f32, z: Tensor<2>| Derivative {
        dz: -z.clone(),
        integrands: vec![z.clone() * z],
    };
    let z0 = [1.5f64, -0.8];
    let mut z = CompensatedSum::new(matrix(z0.map(|v| v as f32).to_vec(), 1, 2, &device));
    let mut totals = None;
    for k in 0..nt {
        let (zn, ints) = rk4_step_compensated(&mut f, k as f32 * h, z, h, totals);
        z = zn;
        totals = Some(ints);
    }
    let (z_end, q) = (values(z.value()), values(totals.expect("steps")[0].value()));
    let t = t_end as f64;
    for (k, &x) in z0.iter().enumerate() {
        let (want_z, want_q) = (x * (-t).exp(), x * x * (1.0 - (-2.0 * t).exp()) / 2.0);
        let (ez, eq) = (
            (z_end[k] as f64 - want_z).abs() / want_z.abs(),
            (q[k] as f64 - want_q).abs() / want_q,
        );
        // Compensated: at most 5e-8 here; plain f32 sums: 2e-7 to 4e-7.
        assert!(
            ez <= 1e-7 && eq <= 1e-7,
            "z {ez:.1e}, ∫z² {eq:.1e} relative"
        );
    }
}
