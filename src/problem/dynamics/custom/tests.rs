//! The custom dynamics against independent truths: the shipped quadcopter written as
//! expressions (`configs/quadcopter-expr.toml`) against the built-in [`Quadcopter`], in every
//! tensor and host form, and the tensor forms of a time-dependent system against its host forms.

use std::path::Path;

use burn::tensor::Device;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::*;
use crate::config::RunConfig;
use crate::problem::dynamics::{HostClosedLoop, Quadcopter, optimal_control};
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

fn quadcopter_spec() -> DynamicsSpec {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/quadcopter-expr.toml");
    let c = RunConfig::from_file(&path).expect("configs/quadcopter-expr.toml");
    c.problem.dynamics.expect("[problem.dynamics]")
}

/// Every form of `a` against the same form of `b` at random (t, x, u, p), n states.
fn assert_same_system(a: &dyn ControlAffine, b: &dyn ControlAffine, what: &str) {
    let dev = device();
    let mut rng = ChaCha8Rng::seed_from_u64(17);
    let (n, d, c) = (5, a.state_dim(), a.control_dim());
    assert_eq!(
        (d, c),
        (b.state_dim(), b.control_dim()),
        "{what}: dimensions"
    );
    assert_eq!(a.control_weights(), b.control_weights(), "{what}: R");
    assert_eq!(a.is_autonomous(), b.is_autonomous(), "{what}: autonomy");
    let (x, u, p) = (
        random(n * d, &mut rng),
        random(n * c, &mut rng),
        random(n * d, &mut rng),
    );
    let t = 0.3;
    let (xt, ut, pt) = (
        matrix(x.clone(), n, d, &dev),
        matrix(u.clone(), n, c, &dev),
        matrix(p.clone(), n, d, &dev),
    );
    let drift = |s: &dyn ControlAffine| s.drift(t, xt.clone()).map_or(vec![0.0; n * d], values);
    assert_close(&drift(a), &drift(b), &format!("{what}: a"));
    let bu = |s: &dyn ControlAffine| values(s.input(t, xt.clone(), ut.clone()));
    assert_close(&bu(a), &bu(b), &format!("{what}: B u"));
    let btp = |s: &dyn ControlAffine| values(s.input_transpose(t, xt.clone(), pt.clone()));
    assert_close(&btp(a), &btp(b), &format!("{what}: Bᵀp"));
    let ell = |s: &dyn ControlAffine| s.state_cost(t, xt.clone()).map_or(vec![0.0; n], values);
    assert_close(&ell(a), &ell(b), &format!("{what}: ℓ"));
    for i in 0..n {
        let (xi, ui, pi) = (&x[i * d..][..d], &u[i * c..][..c], &p[i * d..][..d]);
        let host = |s: &dyn ControlAffine| {
            let mut f = vec![0.0; d];
            s.drift_host(t, xi, &mut f);
            s.add_input_host(t, xi, ui, &mut f);
            let mut btp = vec![0.0; c];
            s.input_transpose_host(t, xi, pi, &mut btp);
            (f, btp)
        };
        let ((fa, ba), (fb, bb)) = (host(a), host(b));
        assert_close(&fa, &fb, &format!("{what}: host f, state {i}"));
        assert_close(&ba, &bb, &format!("{what}: host Bᵀp, state {i}"));
        for (sys, truth) in [(a, b), (b, a)] {
            assert_sparse_transpose(sys, truth, t, xi, pi, &format!("{what}, state {i}"));
        }
    }
}

/// `sys`'s [`ControlAffine::input_transpose_host_sparse`] against `truth`'s dense Bᵀp, for p
/// the entries of `p` on supports of the first two entries, of those and the last two (the
/// first and last agents', a safety filter's pair row) and of every entry from the third:
/// the entries it writes are the truth's there, ascending, and the truth is zero at those it
/// leaves.
fn assert_sparse_transpose(
    sys: &dyn ControlAffine,
    truth: &dyn ControlAffine,
    t: f32,
    x: &[f32],
    p: &[f32],
    what: &str,
) {
    let (d, c) = (sys.state_dim(), sys.control_dim());
    assert!(d >= 4, "{what}: a state of 4 entries or more");
    for support in [vec![0, 1], vec![0, 1, d - 2, d - 1], (2..d).collect()] {
        let mut support: Vec<usize> = support;
        support.dedup();
        let mut ps = vec![0.0; d];
        for &k in &support {
            ps[k] = p[k];
        }
        let mut want = vec![0.0; c];
        truth.input_transpose_host(t, x, &ps, &mut want);
        let mut got = vec![f32::NAN; c];
        let mut written = vec![7];
        sys.input_transpose_host_sparse(t, x, &ps, &support, &mut got, &mut written);
        assert!(
            written.windows(2).all(|w| w[0] < w[1]) && written.iter().all(|&e| e < c),
            "{what}: written {written:?} ascends below c = {c}"
        );
        let picked: Vec<f32> = written.iter().map(|&e| got[e]).collect();
        let truth_there: Vec<f32> = written.iter().map(|&e| want[e]).collect();
        assert_close(
            &picked,
            &truth_there,
            &format!("{what}: sparse Bᵀp on {support:?}"),
        );
        for (e, &w) in want.iter().enumerate() {
            assert!(
                written.contains(&e) || w == 0.0,
                "{what}: Bᵀp[{e}] = {w} on {support:?} is not among those written"
            );
        }
    }
}

/// ẋ = u's sparse Bᵀp is p on the support: the truth written out.
#[test]
fn the_integrators_sparse_input_transpose_is_p_on_its_support() {
    let sys = crate::problem::dynamics::Integrator::new(6);
    let p = [0.5, -1.0, 2.0, 3.0, -4.0, 0.25];
    let mut out = [f32::NAN; 6];
    let mut written = vec![3];
    sys.input_transpose_host_sparse(0.0, &[0.0; 6], &p, &[1, 4, 5], &mut out, &mut written);
    assert_eq!(written, [1, 4, 5]);
    assert_eq!([out[1], out[4], out[5]], [-1.0, -4.0, 0.25]);
    assert!(
        out[0].is_nan() && out[2].is_nan() && out[3].is_nan(),
        "others untouched"
    );
}

#[test]
fn the_quadcopter_as_expressions_is_the_built_in_quadcopter() {
    let spec = quadcopter_spec();
    for count in [1, 3] {
        let custom = spec.build(count).expect("builds");
        assert_same_system(
            &custom,
            &Quadcopter::new(count),
            &format!("{count} quadcopters"),
        );
    }
}

/// A unicycle with a time-dependent drag, ℓ depending on the state, bounds on both controls.
fn unicycle() -> DynamicsSpec {
    let text = r#"
state = ["px", "py", "theta", "v"]
control = ["acc", "omega"]
parameters = { drag = 0.1 }
drift = ["v*cos(theta)", "v*sin(theta)", "0", "-drag*(1 + t)*v"]
input = [["0", "0"], ["0", "0"], [0, "1 + 0.1*v^2"], [1, 0.0]]
control_weight = [1.0, 0.5]
state_cost = "0.5*(px^2 + py^2) + min(v, 1)"
control_bounds = [[-2.0, 2.0], [-1.0, inf]]
"#;
    toml::from_str(text).expect("a dynamics table")
}

/// The unicycle's a, B and ℓ written out by hand, for one agent: the independent truth.
#[derive(Debug, Clone)]
struct HandUnicycle {
    count: usize,
    weights: Vec<f32>,
}

impl ControlAffine for HandUnicycle {
    fn state_dim(&self) -> usize {
        4 * self.count
    }
    fn control_dim(&self) -> usize {
        2 * self.count
    }
    fn clone_box(&self) -> Box<dyn ControlAffine> {
        Box::new(self.clone())
    }
    fn control_weights(&self) -> &[f32] {
        &self.weights
    }
    fn is_autonomous(&self) -> bool {
        false
    }
    fn drift(&self, t: f32, x: Tensor<2>) -> Option<Tensor<2>> {
        let [n, d] = x.dims();
        let x = x.reshape([n * self.count, 4]);
        let (th, v) = (x.clone().narrow(1, 2, 1), x.narrow(1, 3, 1));
        let a = Tensor::cat(
            vec![
                v.clone() * th.clone().cos(),
                v.clone() * th.sin(),
                v.zeros_like(),
                v.mul_scalar(-0.1 * (1.0 + t)),
            ],
            1,
        );
        Some(a.reshape([n, d]))
    }
    fn input(&self, _t: f32, x: Tensor<2>, u: Tensor<2>) -> Tensor<2> {
        let [n, d] = x.dims();
        let x = x.reshape([n * self.count, 4]);
        let u = u.reshape([n * self.count, 2]);
        let v = x.narrow(1, 3, 1);
        let z = v.zeros_like();
        let turn = (v.clone() * v).mul_scalar(0.1).add_scalar(1.0) * u.clone().narrow(1, 1, 1);
        Tensor::cat(vec![z.clone(), z, turn, u.narrow(1, 0, 1)], 1).reshape([n, d])
    }
    fn input_transpose(&self, _t: f32, x: Tensor<2>, p: Tensor<2>) -> Tensor<2> {
        let n = x.dims()[0];
        let x = x.reshape([n * self.count, 4]);
        let p = p.reshape([n * self.count, 4]);
        let v = x.narrow(1, 3, 1);
        let turn = (v.clone() * v).mul_scalar(0.1).add_scalar(1.0) * p.clone().narrow(1, 2, 1);
        Tensor::cat(vec![p.narrow(1, 3, 1), turn], 1).reshape([n, 2 * self.count])
    }
    fn state_cost(&self, _t: f32, x: Tensor<2>) -> Option<Tensor<2>> {
        let n = x.dims()[0];
        let x = x.reshape([n * self.count, 4]);
        let pos = x.clone().narrow(1, 0, 2);
        let l = (pos.clone() * pos).sum_dim(1).mul_scalar(0.5) + x.narrow(1, 3, 1).clamp_max(1.0);
        Some(l.reshape([n, self.count]).sum_dim(1))
    }
    fn drift_host(&self, t: f32, x: &[f32], out: &mut [f32]) {
        for (x, o) in x.chunks_exact(4).zip(out.chunks_exact_mut(4)) {
            o.copy_from_slice(&[
                x[3] * x[2].cos(),
                x[3] * x[2].sin(),
                0.0,
                -0.1 * (1.0 + t) * x[3],
            ]);
        }
    }
    fn add_input_host(&self, _t: f32, x: &[f32], u: &[f32], out: &mut [f32]) {
        for ((x, u), o) in x
            .chunks_exact(4)
            .zip(u.chunks_exact(2))
            .zip(out.chunks_exact_mut(4))
        {
            o[2] += (1.0 + 0.1 * x[3] * x[3]) * u[1];
            o[3] += u[0];
        }
    }
    fn input_transpose_host(&self, _t: f32, x: &[f32], p: &[f32], out: &mut [f32]) {
        for ((x, p), o) in x
            .chunks_exact(4)
            .zip(p.chunks_exact(4))
            .zip(out.chunks_exact_mut(2))
        {
            o[0] = p[3];
            o[1] = (1.0 + 0.1 * x[3] * x[3]) * p[2];
        }
    }
}

#[test]
fn a_time_dependent_unicycle_is_its_formulas_written_out() {
    let spec = unicycle();
    for count in [1, 4] {
        let custom = spec.build(count).expect("builds");
        let hand = HandUnicycle {
            count,
            weights: [1.0, 0.5].repeat(count),
        };
        assert_same_system(&custom, &hand, &format!("{count} unicycles"));
        assert_eq!(custom.control_bounds().map(|b| b.len()), Some(2 * count));
    }
}

#[test]
fn a_non_finite_expression_is_found_with_its_key() {
    let mut spec = unicycle();
    spec.drift[0] = Entry::Text("log(px) * v".into());
    let sys = spec.build(1).expect("builds");
    let (key, value) = sys
        .first_non_finite(0.0, &[0.0, 1.0, 0.0, 1.0])
        .expect("log(0) is not finite");
    assert_eq!(key, "drift[0]");
    assert!(value.is_infinite(), "{value}");
    assert!(sys.first_non_finite(0.0, &[1.0, 1.0, 0.0, 1.0]).is_none());
}

/// −p·f(t, x, u) − ½uᵀRu for one state (ℓ does not depend on u).
fn pre_hamiltonian(sys: &dyn ControlAffine, t: f32, x: &[f32], p: &[f32], u: &[f32]) -> f64 {
    let mut f = vec![0.0; x.len()];
    sys.drift_host(t, x, &mut f);
    sys.add_input_host(t, x, u, &mut f);
    let pf: f64 = p.iter().zip(&f).map(|(&a, &b)| a as f64 * b as f64).sum();
    let uru: f64 = u
        .iter()
        .zip(sys.control_weights())
        .map(|(&v, &r)| 0.5 * r as f64 * v as f64 * v as f64)
        .sum();
    -pf - uru
}

#[test]
fn bounded_optimal_control_is_the_brute_force_maximiser_over_the_box() {
    let sys = unicycle().build(1).expect("builds");
    let bounds = sys.control_bounds().expect("bounded").to_vec();
    let dev = device();
    let mut rng = ChaCha8Rng::seed_from_u64(23);
    let mut clipped = 0;
    for _ in 0..12 {
        let x = random(4, &mut rng);
        let p: Vec<f32> = random(4, &mut rng).iter().map(|v| 3.0 * v).collect();
        let t = 0.4;
        let tensor = values(optimal_control(
            &sys,
            t,
            matrix(x.clone(), 1, 4, &dev),
            matrix(p.clone(), 1, 4, &dev),
        ));
        let mut host = vec![0.0; 2];
        HostClosedLoop::new(&sys).control(&sys, t, &x, &p, &mut host);
        assert_close(&host, &tensor, "host u* against tensor u*");
        // A grid over the box (an infinite side cut at ±50), then a finer one around its best.
        let side = |[lo, hi]: [f32; 2]| [lo.max(-50.0), hi.min(50.0)];
        let mut boxes = [side(bounds[0]), side(bounds[1])];
        let mut best = [0.0f32; 2];
        for _round in 0..4 {
            let mut best_value = f64::NEG_INFINITY;
            let steps = 200;
            for i in 0..=steps {
                for j in 0..=steps {
                    let u = [
                        boxes[0][0] + (boxes[0][1] - boxes[0][0]) * i as f32 / steps as f32,
                        boxes[1][0] + (boxes[1][1] - boxes[1][0]) * j as f32 / steps as f32,
                    ];
                    let v = pre_hamiltonian(&sys, t, &x, &p, &u);
                    if v > best_value {
                        (best_value, best) = (v, u);
                    }
                }
            }
            for k in 0..2 {
                let width = (boxes[k][1] - boxes[k][0]) / steps as f32;
                let b = side(bounds[k]);
                boxes[k] = [
                    (best[k] - 2.0 * width).max(b[0]),
                    (best[k] + 2.0 * width).min(b[1]),
                ];
            }
        }
        for k in 0..2 {
            assert!(
                (tensor[k] - best[k]).abs() <= 1e-3,
                "u*[{k}] = {} but the grid's maximiser is {} (x {x:?}, p {p:?})",
                tensor[k],
                best[k]
            );
            assert!(tensor[k] >= bounds[k][0] && tensor[k] <= bounds[k][1]);
            if tensor[k] == bounds[k][0] || tensor[k] == bounds[k][1] {
                clipped += 1;
            }
        }
    }
    assert!(
        clipped >= 3,
        "only {clipped} clipped entries: the bounds were not tested"
    );
}
