//! Speed work must not change the numbers (issue 7).
//!
//! Two kinds of pins:
//! - a few training iterations of a small corridor config, whose losses and resulting
//!   parameters were recorded on the straightforward implementation before any speed work
//!   (commit 3bc79c9) and are hard-coded here;
//! - the library's rollout (value, gradient, costs, loss and the loss's gradient with respect
//!   to every parameter) against a plain re-implementation kept in this module, written from
//!   SPEC §1–§3 and §5.1 with one tensor operation per formula term (Φ, ∇Φ, the corridor's Q
//!   and W, RK4), on the corridor and on an LQ problem with a deeper ResNet.

use burn::tensor::{Device, Tensor};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::*;
use crate::config::RunConfig;
use crate::problem::{LinearQuadratic, Mode, Problem};
use crate::tensor_io::{matrix, values};
use crate::train::Trainer;
use crate::value_fn::{ValueFn, ValueFnConfig, perturbed, sigma};

fn device() -> Device {
    #[allow(deprecated)]
    Device::ndarray()
}

fn rel_close(got: f64, want: f64, rel: f64) -> bool {
    (got - want).abs() <= rel * want.abs().max(1e-30)
}

// ---------------------------------------------------------------------------------------------
// The plain implementation: SPEC §1–§3 term by term, as the crate first wrote it.
// ---------------------------------------------------------------------------------------------

mod plain {
    use super::*;

    /// The ResNet pre-activations u_i and the last state a_{n_th−1}. `s`: `[n, d+1]`.
    fn forward(f: &ValueFn, s: Tensor<2>) -> (Vec<Tensor<2>>, Tensor<2>) {
        let h = 1.0 / (f.n_th as f32 - 1.0);
        let u0 = s.matmul(f.k[0].val()) + f.k_bias[0].val();
        let mut a = sigma(u0.clone());
        let mut pre = vec![u0];
        for i in 1..f.n_th {
            let u = a.clone().matmul(f.k[i].val()) + f.k_bias[i].val();
            a = a + sigma(u.clone()).mul_scalar(h);
            pre.push(u);
        }
        (pre, a)
    }

    /// Φ(s), `[n, d+1]` → `[n, 1]`.
    pub fn value(f: &ValueFn, s: Tensor<2>) -> Tensor<2> {
        let (_, a) = forward(f, s.clone());
        let net = (a * f.w.val()).sum_dim(1);
        let sa = s.clone().matmul(f.a.val());
        let quad = (sa.clone() * sa).sum_dim(1).mul_scalar(0.5);
        let lin = (s * f.b.val()).sum_dim(1);
        net + quad + lin + f.c.val()
    }

    /// ∇ₛΦ(s), `[n, d+1]` → `[n, d+1]` (SPEC §1, backwards through the ResNet).
    pub fn gradient(f: &ValueFn, s: Tensor<2>) -> Tensor<2> {
        let h = 1.0 / (f.n_th as f32 - 1.0);
        let (pre, _) = forward(f, s.clone());
        let mut z = f.w.val();
        for i in (1..f.n_th).rev() {
            let back = (pre[i].clone().tanh() * z.clone()).matmul(f.k[i].val().transpose());
            z = z + back.mul_scalar(h);
        }
        let net = (pre[0].clone().tanh() * z).matmul(f.k[0].val().transpose());
        let quad = s.matmul(f.a.val()).matmul(f.a.val().transpose());
        net + quad + f.b.val()
    }

    fn st(z: Tensor<2>, t: f32) -> Tensor<2> {
        let n = z.dims()[0];
        let tcol = Tensor::full([n, 1], t, &z.device());
        Tensor::cat(vec![z, tcol], 1)
    }

    /// The corridor's Q(z) as first written: a broadcast over [n, agents, centres, 2].
    fn corridor_obstacle(z: Tensor<2>) -> Tensor<2> {
        // SPEC §5.1: centres (±2.5, 0), (±1.5, 0), variance 0.2.
        const OBSTACLE_VARIANCE: f32 = 0.2;
        let n = z.dims()[0];
        let centres = [-2.5f32, 0.0, 2.5, 0.0, -1.5, 0.0, 1.5, 0.0];
        let mu = Tensor::<1>::from_floats(centres.as_slice(), &z.device()).reshape([1, 1, 4, 2]);
        let diff = z.reshape([n, 2, 1, 2]) - mu;
        let sq = (diff.clone() * diff).sum_dim(3);
        let density = sq.mul_scalar(-0.5 / OBSTACLE_VARIANCE).exp();
        let norm = 1.0 / (2.0 * std::f32::consts::PI * OBSTACLE_VARIANCE);
        density.reshape([n, 8]).sum_dim(1).mul_scalar(norm)
    }

    /// The corridor's W(z) as first written: two slices and a mask.
    fn corridor_interaction(z: Tensor<2>, mode: Mode) -> Tensor<2> {
        const RADIUS: f32 = 0.5; // SPEC §5.1
        let diff = z.clone().narrow(1, 0, 2) - z.narrow(1, 2, 2);
        let d2 = (diff.clone() * diff).sum_dim(1);
        let cutoff = match mode {
            Mode::Train => 2.2 * RADIUS,
            Mode::Eval => 2.0 * RADIUS,
        };
        let far = d2.clone().greater_equal_elem(cutoff * cutoff);
        let w = d2.mul_scalar(-0.5 / (RADIUS * RADIUS)).exp();
        w.mask_fill(far, 0.0)
    }

    /// The integrands [L, |∂ₜΦ − H|, Q?, W?] and ż at one stage of an f = u problem (the
    /// corridor or LQ): u = −p, L = ½|u|² + α₂Q + α₃W, H = −p·u − L.
    fn stage(
        f: &ValueFn,
        problem: &dyn Problem,
        t: f32,
        z: Tensor<2>,
        mode: Mode,
    ) -> (Tensor<2>, Vec<Tensor<2>>) {
        let d = problem.state_dim();
        let g = gradient(f, st(z.clone(), t));
        let p = g.clone().narrow(1, 0, d);
        let dt_phi = g.narrow(1, d, 1);
        let u = -p.clone();
        let alpha = problem.multipliers().alpha;
        let mut l = (u.clone() * u.clone()).sum_dim(1).mul_scalar(0.5);
        let mut extra = Vec::new();
        if problem.name() == "corridor" {
            let q = corridor_obstacle(z.clone());
            let w = corridor_interaction(z, mode);
            l = l + q.clone().mul_scalar(alpha[1]) + w.clone().mul_scalar(alpha[2]);
            extra = vec![q, w];
        }
        let hamiltonian = -(p * u.clone()).sum_dim(1) - l.clone();
        let mut ints = vec![l, (dt_phi - hamiltonian).abs()];
        ints.extend(extra);
        (u, ints)
    }

    /// The cost columns (ℓ, G, HJt, HJfin, HJgrad, Q, W), each `[n, 1]`, of an RK4 rollout of
    /// `nt` steps over [0, 1] from `x` `[n, d]`, written out stage by stage.
    pub fn rollout(
        f: &ValueFn,
        problem: &dyn Problem,
        x: Tensor<2>,
        nt: usize,
        mode: Mode,
    ) -> Vec<Tensor<2>> {
        let d = problem.state_dim();
        let h = 1.0 / nt as f32;
        let n = x.dims()[0];
        let mut z = x;
        let mut acc: Vec<Tensor<2>> = Vec::new();
        for k in 0..nt {
            let t = k as f32 * h;
            let (v1, i1) = stage(f, problem, t, z.clone(), mode);
            let (v2, i2) = stage(
                f,
                problem,
                t + h / 2.0,
                z.clone() + v1.clone().mul_scalar(h / 2.0),
                mode,
            );
            let (v3, i3) = stage(
                f,
                problem,
                t + h / 2.0,
                z.clone() + v2.clone().mul_scalar(h / 2.0),
                mode,
            );
            let (v4, i4) = stage(
                f,
                problem,
                t + h,
                z.clone() + v3.clone().mul_scalar(h),
                mode,
            );
            z = z + (v1 + v2.mul_scalar(2.0) + v3.mul_scalar(2.0) + v4).mul_scalar(h / 6.0);
            for (j, (((a, b), c), e)) in i1.into_iter().zip(i2).zip(i3).zip(i4).enumerate() {
                let inc = (a + b.mul_scalar(2.0) + c.mul_scalar(2.0) + e).mul_scalar(h / 6.0);
                if acc.len() <= j {
                    acc.push(inc);
                } else {
                    acc[j] = acc[j].clone() + inc;
                }
            }
        }
        let s = st(z.clone(), 1.0);
        let phi = value(f, s.clone());
        let p = gradient(f, s).narrow(1, 0, d);
        let alpha1 = problem.multipliers().alpha[0];
        let y = crate::tensor_io::row(problem.target(), &z.device());
        let r = z - y;
        let g = (r.clone() * r.clone()).sum_dim(1).mul_scalar(alpha1 / 2.0);
        let hjfin = (phi - g.clone()).abs();
        let hjgrad = (p - r.mul_scalar(alpha1)).abs().sum_dim(1);
        let zeros = Tensor::<2>::zeros([n, 1], &g.device());
        let mut it = acc.into_iter();
        let l = it.next().unwrap_or_else(|| zeros.clone());
        let hjt = it.next().unwrap_or_else(|| zeros.clone());
        let (q, w) = if problem.name() == "corridor" {
            (it.next().expect("Q"), it.next().expect("W"))
        } else {
            (zeros.clone(), zeros)
        };
        vec![l, g, hjt, hjfin, hjgrad, q, w]
    }
}

// ---------------------------------------------------------------------------------------------
// The library against the plain implementation.
// ---------------------------------------------------------------------------------------------

/// Every parameter tensor of Φ, flattened, in a fixed order.
fn params(f: &ValueFn) -> Vec<(String, Tensor<2>)> {
    let mut out = Vec::new();
    for (i, k) in f.k.iter().enumerate() {
        out.push((format!("K{i}"), k.val()));
    }
    for (i, b) in f.k_bias.iter().enumerate() {
        out.push((format!("b{i}"), b.val()));
    }
    out.push(("w".into(), f.w.val()));
    out.push(("A".into(), f.a.val()));
    out.push(("b".into(), f.b.val()));
    out.push(("c".into(), f.c.val()));
    out
}

/// Compares the library's and the plain rollout's columns, losses and parameter gradients.
fn check_against_plain(problem: &dyn Problem, cfg: ValueFnConfig, n: usize, nt: usize, mode: Mode) {
    let ad = device().autodiff();
    let f = perturbed(cfg, 3, &ad);
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let xs = problem.sample_initial_states(n, &mut rng, false);
    let x = matrix(xs, n, cfg.d, &ad);
    let mults = problem.multipliers();

    let out = rollout(&f, problem, x.clone(), RolloutOptions::new(nt, mode));
    let c = &out.costs;
    let lib_cols = [&c.l, &c.g, &c.hjt, &c.hjfin, &c.hjgrad, &c.q, &c.w];
    let plain_cols = plain::rollout(&f, problem, x, nt, mode);
    let names = ["l", "G", "HJt", "HJfin", "HJgrad", "Q", "W"];
    for ((name, lib), want) in names.iter().zip(lib_cols).zip(&plain_cols) {
        let (got, want) = (values(lib.clone()), values(want.clone()));
        let scale = want.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1e-6);
        for (i, (g, w)) in got.iter().zip(&want).enumerate() {
            assert!(
                (g - w).abs() <= 2e-5 * scale + 1e-5 * w.abs(),
                "{} {mode:?} column {name} sample {i}: library {g} vs plain {w}",
                problem.name()
            );
        }
    }

    let lib_loss = c.loss(&mults);
    let [b1, b2, b3] = mults.beta;
    let pc = &plain_cols;
    let plain_loss = (pc[0].clone()
        + pc[1].clone()
        + pc[2].clone().mul_scalar(b1)
        + pc[3].clone().mul_scalar(b2)
        + pc[4].clone().mul_scalar(b3))
    .mean();
    let (l1, l2) = (values(lib_loss.clone())[0], values(plain_loss.clone())[0]);
    assert!(
        rel_close(l1 as f64, l2 as f64, 1e-5),
        "{} loss: library {l1} vs plain {l2}",
        problem.name()
    );

    let g_lib = lib_loss.backward();
    let g_plain = plain_loss.backward();
    for (name, p) in params(&f) {
        let a = values(p.grad(&g_lib).expect("library gradient"));
        let b = values(p.grad(&g_plain).expect("plain gradient"));
        let scale = b.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1e-6);
        for (i, (x, y)) in a.iter().zip(&b).enumerate() {
            assert!(
                (x - y).abs() <= 1e-4 * scale + 1e-4 * y.abs(),
                "{} {mode:?} ∂J/∂{name}[{i}]: library {x} vs plain {y} (scale {scale})",
                problem.name()
            );
        }
    }
}

#[test]
fn corridor_rollout_matches_plain_implementation() {
    let cfg = ValueFnConfig {
        d: 4,
        m: 32,
        n_th: 2,
    };
    for mode in [Mode::Train, Mode::Eval] {
        check_against_plain(&crate::problem::tests::named("corridor"), cfg, 64, 5, mode);
    }
}

#[test]
fn deep_lq_rollout_matches_plain_implementation() {
    let cfg = ValueFnConfig {
        d: 7,
        m: 16,
        n_th: 3,
    };
    let problem = LinearQuadratic::new(7, LinearQuadratic::default_multipliers());
    check_against_plain(&problem, cfg, 32, 4, Mode::Train);
}

// ---------------------------------------------------------------------------------------------
// Training iterations pinned to the numbers of the straightforward implementation.
// ---------------------------------------------------------------------------------------------

/// A small corridor run: 256 samples, 6 RK4 steps, a redraw every 2 iterations and a
/// validation every 2 (8 steps, evaluation mode). Every setting is written out, so that a change
/// of the shipped config does not move the pins.
fn small_corridor() -> RunConfig {
    let toml = r#"
        [problem]
        name = "corridor"
        alpha = [100.0, 10000.0, 300.0]
        beta = [0.02, 0.02, 0.02]
        [model]
        width = 32
        depth = 2
        [train]
        iters = 4
        n_train = 256
        nt = 6
        nt_val = 8
        lr = 0.01
        lr_decay = 0.1
        lr_freq = 600
        reset_to_best = true
        sample_freq = 2
        val_freq = 2
        weight_decay = 0.0
        seed = 5
    "#;
    RunConfig::from_toml(toml, "<pinning test>").expect("a valid config")
}

/// Training loss of iterations 1–4 and validation loss at 2 and 4, recorded on 3bc79c9.
const PINNED_TRAIN_LOSS: [f64; 4] = [
    1590.064292158754,
    1445.638349228093,
    1387.6026601791446,
    1259.0170438037146,
];
const PINNED_VAL_LOSS: [f64; 2] = [1326.9033944591474, 1105.2969785889989];
/// |θ|₂ of K₀, K₁, b₀, b₁, w, A, b, c after the four iterations, recorded on 3bc79c9.
const PINNED_NORMS: [f64; 8] = [
    3.396424512733452,
    3.5070081445409227,
    1.435203371791206,
    0.6529692845056185,
    5.813443203519151,
    2.2571245619793516,
    0.06558246936120922,
    0.03999984636902809,
];

#[test]
fn training_losses_and_parameters_are_pinned() {
    let mut trainer = Trainer::new(small_corridor(), &device()).expect("trainer");
    let mut train = Vec::new();
    let mut val = Vec::new();
    for _ in 0..4 {
        let r = trainer.step().expect("step");
        train.push(r.train.loss);
        if let Some(v) = r.val {
            val.push(v.loss);
        }
    }
    let model = trainer.model();
    let norms: Vec<f64> = params(&model)
        .into_iter()
        .map(|(_, p)| {
            values(p)
                .iter()
                .map(|&v| (v as f64) * (v as f64))
                .sum::<f64>()
                .sqrt()
        })
        .collect();
    eprintln!("train {train:?}\nval {val:?}\nnorms {norms:?}");
    for (i, (&got, &want)) in train.iter().zip(&PINNED_TRAIN_LOSS).enumerate() {
        assert!(
            rel_close(got, want, 1e-5),
            "iteration {}: loss {got} vs pinned {want}",
            i + 1
        );
    }
    assert_eq!(val.len(), 2);
    for (i, (&got, &want)) in val.iter().zip(&PINNED_VAL_LOSS).enumerate() {
        assert!(
            rel_close(got, want, 1e-5),
            "validation {}: loss {got} vs pinned {want}",
            i + 1
        );
    }
    let names = ["K0", "K1", "b0", "b1", "w", "A", "b", "c"];
    for ((name, &got), &want) in names.iter().zip(&norms).zip(&PINNED_NORMS) {
        assert!(
            rel_close(got, want, 1e-5),
            "|{name}| {got} vs pinned {want}"
        );
    }
}
