//! The quadcopter's tensor forms against its host forms, and the generic u*, f and L against the
//! formulas of SPEC §5.3 (the reference's `Quadcopter.py` writes them out by hand).

use burn::tensor::Device;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::*;
use crate::problem::dynamics::{HostClosedLoop, control_cost, optimal_control, velocity};
use crate::tensor_io::{matrix, values};

fn device() -> Device {
    #[allow(deprecated)]
    Device::ndarray()
}

fn random(n: usize, rng: &mut ChaCha8Rng) -> Vec<f32> {
    (0..n).map(|_| rng.random_range(-2.0..2.0f32)).collect()
}

fn assert_close(got: &[f32], want: &[f32], what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: lengths");
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert!(
            (g - w).abs() <= 1e-5 * w.abs().max(1.0),
            "{what}[{i}]: {g}, want {w}"
        );
    }
}

#[test]
fn tensor_forms_match_the_host_forms() {
    let dev = device();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for count in [1, 3] {
        let sys = Quadcopter::new(count);
        let (n, d, c) = (4, sys.state_dim(), sys.control_dim());
        assert_eq!((d, c), (12 * count, 4 * count));
        let (x, p, u) = (
            random(n * d, &mut rng),
            random(n * d, &mut rng),
            random(n * c, &mut rng),
        );
        let xt = || matrix(x.clone(), n, d, &dev);
        let drift = values(sys.drift(0.3, xt()).expect("a drift"));
        let bu = values(sys.input(0.3, xt(), matrix(u.clone(), n, c, &dev)));
        let btp = values(sys.input_transpose(0.3, xt(), matrix(p.clone(), n, d, &dev)));
        for s in 0..n {
            let (xs, ps, us) = (&x[s * d..][..d], &p[s * d..][..d], &u[s * c..][..c]);
            let mut a = vec![1.0; d];
            sys.drift_host(0.3, xs, &mut a);
            assert_close(&drift[s * d..][..d], &a, "a(x)");
            let mut b = vec![0.0; d];
            sys.add_input_host(0.3, xs, us, &mut b);
            assert_close(&bu[s * d..][..d], &b, "B u");
            let mut bt = vec![0.0; c];
            sys.input_transpose_host(0.3, xs, ps, &mut bt);
            assert_close(&btp[s * c..][..c], &bt, "Bᵀp");
        }
        // Bᵀ is the transpose of B: p·(B u) = (Bᵀp)·u.
        for s in 0..n {
            let pbu: f32 = p[s * d..][..d]
                .iter()
                .zip(&bu[s * d..][..d])
                .map(|(a, b)| a * b)
                .sum();
            let btpu: f32 = btp[s * c..][..c]
                .iter()
                .zip(&u[s * c..][..c])
                .map(|(a, b)| a * b)
                .sum();
            assert!(
                (pbu - btpu).abs() <= 1e-4 * pbu.abs().max(1.0),
                "{pbu} vs {btpu}"
            );
        }
    }
}

/// u = −(f₇p₇ + f₈p₈ + f₉p₉)/(2m), τ = −p_ω/2, L = 2 + u² + |τ|², and the closed loop
/// ẋ = (v, ω, (u/m) f − g e_z, τ), written out as SPEC §5.3 has them.
#[test]
fn derived_control_and_cost_are_the_spec_formulas() {
    let dev = device();
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let sys = Quadcopter::new(1);
    let n = 5;
    let (x, p) = (random(n * 12, &mut rng), random(n * 12, &mut rng));
    let u = optimal_control(
        &sys,
        0.0,
        matrix(x.clone(), n, 12, &dev),
        matrix(p.clone(), n, 12, &dev),
    );
    let f = values(velocity(
        &sys,
        0.0,
        matrix(x.clone(), n, 12, &dev),
        u.clone(),
    ));
    let l = values(
        control_cost(&sys, u.clone())
            + sys
                .state_cost(0.0, matrix(x.clone(), n, 12, &dev))
                .expect("ℓ"),
    );
    let u = values(u);
    let mut host = HostClosedLoop::new(&sys);
    for s in 0..n {
        let (xs, ps) = (&x[s * 12..][..12], &p[s * 12..][..12]);
        let axis = Quadcopter::thrust_axis(&xs[3..6]);
        let thrust = -(axis[0] * ps[6] + axis[1] * ps[7] + axis[2] * ps[8]) / (2.0 * MASS);
        let want_u = [thrust, -ps[9] / 2.0, -ps[10] / 2.0, -ps[11] / 2.0];
        assert_close(&u[s * 4..][..4], &want_u, "u*");
        let mut host_u = [0.0; 4];
        host.control(&sys, 0.0, xs, ps, &mut host_u);
        assert_close(&host_u, &want_u, "host u*");
        let mut want_f = [0.0; 12];
        want_f[..6].copy_from_slice(&xs[6..]);
        for k in 0..3 {
            want_f[6 + k] = thrust / MASS * axis[k];
            want_f[9 + k] = want_u[1 + k];
        }
        want_f[8] -= GRAVITY;
        assert_close(&f[s * 12..][..12], &want_f, "f(x, u*)");
        let want_l = 2.0 + want_u.iter().map(|v| v * v).sum::<f32>();
        assert_close(&l[s..][..1], &[want_l], "L");
    }
}

/// Level, with thrust m g and no torque, the quadcopter hovers: f = (v, ω, 0, 0).
#[test]
fn level_thrust_mg_hovers() {
    let sys = Quadcopter::new(2);
    let mut x = [0.0f32; 24];
    x[6..9].copy_from_slice(&[0.5, -1.0, 0.25]);
    let u = [MASS * GRAVITY, 0.0, 0.0, 0.0, MASS * GRAVITY, 0.0, 0.0, 0.0];
    let mut f = [0.0; 24];
    HostClosedLoop::velocity(&sys, 0.0, &x, &u, &mut f);
    let mut want = [0.0; 24];
    want[..3].copy_from_slice(&[0.5, -1.0, 0.25]);
    assert_close(&f, &want, "hover");
    // The tilted axis: ψ = 0, θ = π/2, φ = 0 points the thrust along +x.
    let axis = Quadcopter::thrust_axis(&[0.0, std::f32::consts::FRAC_PI_2, 0.0]);
    assert_close(&axis, &[1.0, 0.0, 0.0], "axis");
}

/// The control that holds a quadcopter still is the hover thrust m g / f₉ along its axis.
#[test]
fn rest_control_is_the_hover_thrust() {
    let sys = Quadcopter::new(2);
    let mut x = [0.0f32; 24];
    x[12 + 4] = 0.3; // the second one pitched: θ = 0.3
    let u = crate::problem::dynamics::rest_control(&sys, 0.0, &x);
    let tilted = MASS * GRAVITY * 0.3f32.cos();
    assert_close(
        &u,
        &[MASS * GRAVITY, 0.0, 0.0, 0.0, tilted, 0.0, 0.0, 0.0],
        "rest",
    );
}
