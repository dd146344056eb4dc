//! The controller against the tensor path: the feedback control of
//! [`crate::rollout::feedback_control`] and the tensor formula of ∇Φ on random states, and the
//! final state of [`crate::rollout::rollout`], for the corridor's network and the swarm's size.

use super::*;

use burn::tensor::{Device, Tensor};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::interop::read_safetensors;
use crate::problem::{ControlAffine, LinearQuadratic, Mode, Multipliers};
use crate::rollout::{RolloutOptions, feedback_control, rollout};
use crate::tensor_io::matrix;
use crate::value_fn::{ValueFnConfig, perturbed};

fn device() -> Device {
    #[allow(deprecated)]
    Device::ndarray()
}

/// `n` states around `center` (spread `spread`) and times in [0, 1].
fn states(center: &[f32], spread: f32, n: usize, seed: u64) -> (Vec<Vec<f32>>, Vec<f32>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let xs = (0..n)
        .map(|_| {
            center
                .iter()
                .map(|c| c + spread * rng.random_range(-1.0f32..1.0))
                .collect()
        })
        .collect();
    let ts = (0..n).map(|_| rng.random_range(0.0f32..1.0)).collect();
    (xs, ts)
}

/// |a − b| ≤ rel · max|b| entry-wise.
fn assert_close(got: &[f32], want: &[f32], rel: f32, what: &str) {
    let scale = want.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1e-6);
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert!(
            (g - w).abs() <= rel * scale,
            "{what}[{i}]: controller {g} vs tensor path {w} (scale {scale})"
        );
    }
}

/// The controller's u and ∇ₛΦ at random (t, x) against the tensor path, state by state.
fn check_control(value_fn: &ValueFn, problem: &dyn Problem, spread: f32, what: &str) {
    let device = device();
    let d = problem.state_dim();
    let mut ctl = Controller::new(value_fn, problem).expect("a control-affine problem");
    let (xs, ts) = states(problem.initial_state(), spread, 12, 3);
    let mut u = vec![0.0; problem.control_dim()];
    let mut grad = vec![0.0; d + 1];
    for (x, &t) in xs.iter().zip(&ts) {
        ctl.control(t, x, &mut u);
        let z = matrix(x.clone(), 1, d, &device);
        let want = values(feedback_control(value_fn, problem, t, z.clone()));
        assert_close(&u, &want, 1e-5, &format!("{what} u(t = {t})"));

        // The tensor formula of SPEC §1 itself, not the fused CPU kernel the rollout uses.
        ctl.gradient(t, x, &mut grad);
        let s = Tensor::cat(vec![z, Tensor::full([1, 1], t, &device)], 1);
        let want = values(value_fn.gradient(s));
        assert_close(&grad, &want, 1e-5, &format!("{what} ∇Φ(t = {t})"));
    }
}

#[test]
fn corridor_control_matches_tensor_path() {
    let cfg = ValueFnConfig {
        d: 4,
        m: 32,
        n_th: 2,
    };
    let f = perturbed(cfg, 1, &device());
    check_control(
        &f,
        &crate::problem::tests::named("corridor"),
        2.0,
        "corridor",
    );
}

#[test]
fn swarm_sized_control_matches_tensor_path() {
    // d = 150, m = 512 as the swarm; ż = u like the swarm (the LQ problem in that dimension).
    let cfg = ValueFnConfig {
        d: 150,
        m: 512,
        n_th: 2,
    };
    let f = perturbed(cfg, 2, &device());
    let problem = LinearQuadratic::new(150, LinearQuadratic::default_multipliers());
    check_control(&f, &problem, 1.0, "d=150 m=512");
}

#[test]
fn deeper_network_control_matches_tensor_path() {
    let cfg = ValueFnConfig {
        d: 6,
        m: 16,
        n_th: 4,
    };
    let f = perturbed(cfg, 3, &device());
    let problem = LinearQuadratic::new(6, LinearQuadratic::default_multipliers());
    check_control(&f, &problem, 1.0, "n_th=4");
}

#[test]
fn controller_rollout_matches_tensor_rollout() {
    let device = device();
    let cfg = ValueFnConfig {
        d: 4,
        m: 32,
        n_th: 2,
    };
    let f = perturbed(cfg, 4, &device);
    let problem = crate::problem::tests::named("corridor");
    let mut ctl = Controller::new(&f, &problem).expect("corridor");
    let (xs, _) = states(problem.initial_state(), 1.0, 5, 9);
    for (t0, nt) in [(0.0f32, 50usize), (0.1, 46)] {
        for x in &xs {
            let mut z = x.clone();
            ctl.rollout(&mut z, t0, 1.0, nt);
            let opts = RolloutOptions::new(nt, Mode::Eval).span(t0, 1.0);
            let out = rollout(&f, &problem, matrix(x.clone(), 1, 4, &device), opts);
            let want = values(out.final_state);
            assert_close(&z, &want, 1e-5, &format!("z(1) from t0 = {t0}"));
        }
    }
}

#[test]
fn reference_corridor_rollout_matches_tensor_rollout() {
    let path =
        std::path::Path::new("../shared/reference/neuraloc-pretrained/softcorridor.safetensors");
    if !path.is_file() {
        if std::env::var("CI").is_ok_and(|v| v == "true") {
            panic!("missing {}", path.display());
        }
        eprintln!("skipped: no reference weights at {}", path.display());
        return;
    }
    let device = device();
    let model = read_safetensors(path).expect("reference weights");
    let f = model
        .to_value_fn(model.value_fn_config().expect("shape"), &device)
        .expect("Φ");
    let problem = crate::problem::tests::named("corridor");
    let mut ctl = Controller::new(&f, &problem).expect("corridor");
    let mut z = problem.initial_state().to_vec();
    ctl.rollout(&mut z, 0.0, 1.0, 50);
    let out = rollout(
        &f,
        &problem,
        matrix(problem.initial_state().to_vec(), 1, 4, &device),
        RolloutOptions::new(50, Mode::Eval),
    );
    assert_close(&z, &values(out.final_state), 1e-5, "reference z(1)");
    // The trained agents end near their targets.
    for (zi, yi) in z.iter().zip(problem.target()) {
        assert!((zi - yi).abs() < 0.2, "z(1) = {z:?}");
    }
}

/// A control-affine system that is not ż = u: ẋ = a + B u with a drift a(x) = −0.3 x, B the
/// state-dependent diagonal diag(2 + sin x) (so Bᵀp differs from p), and R = 3I, ℓ = 0.
#[derive(Debug, Clone)]
struct Steered {
    weights: Vec<f32>,
}

impl ControlAffine for Steered {
    fn clone_box(&self) -> Box<dyn ControlAffine> {
        Box::new(self.clone())
    }
    fn state_dim(&self) -> usize {
        self.weights.len()
    }
    fn control_dim(&self) -> usize {
        self.weights.len()
    }
    fn control_weights(&self) -> &[f32] {
        &self.weights
    }
    fn drift(&self, _t: f32, x: Tensor<2>) -> Option<Tensor<2>> {
        Some(x.mul_scalar(-0.3))
    }
    fn input(&self, _t: f32, x: Tensor<2>, u: Tensor<2>) -> Tensor<2> {
        x.sin().add_scalar(2.0) * u
    }
    fn input_transpose(&self, _t: f32, x: Tensor<2>, p: Tensor<2>) -> Tensor<2> {
        x.sin().add_scalar(2.0) * p
    }
    fn drift_host(&self, _t: f32, x: &[f32], out: &mut [f32]) {
        out.iter_mut().zip(x).for_each(|(o, &v)| *o = -0.3 * v);
    }
    fn add_input_host(&self, _t: f32, x: &[f32], u: &[f32], out: &mut [f32]) {
        for ((o, &v), &c) in out.iter_mut().zip(x).zip(u) {
            *o += (v.sin() + 2.0) * c;
        }
    }
    fn input_transpose_host(&self, _t: f32, x: &[f32], p: &[f32], out: &mut [f32]) {
        for ((o, &v), &c) in out.iter_mut().zip(x).zip(p) {
            *o = (v.sin() + 2.0) * c;
        }
    }
}

/// The LQ oracle's costs on the [`Steered`] system.
#[derive(Debug)]
struct SteeredProblem(LinearQuadratic, Steered);

impl Problem for SteeredProblem {
    fn name(&self) -> &str {
        "steered"
    }
    fn system(&self) -> &dyn ControlAffine {
        &self.1
    }
    fn initial_state(&self) -> &[f32] {
        self.0.initial_state()
    }
    fn target(&self) -> &[f32] {
        self.0.target()
    }
    fn initial_std(&self) -> f32 {
        self.0.initial_std()
    }
    fn multipliers(&self) -> Multipliers {
        self.0.multipliers()
    }
    fn set_multipliers(&mut self, multipliers: Multipliers) {
        self.0.set_multipliers(multipliers)
    }
}

fn steered(d: usize) -> SteeredProblem {
    SteeredProblem(
        LinearQuadratic::new(d, LinearQuadratic::default_multipliers()),
        Steered {
            weights: vec![3.0; d],
        },
    )
}

#[test]
fn any_control_affine_system_matches_the_tensor_path() {
    let device = device();
    let problem = steered(3);
    let f = perturbed(
        ValueFnConfig {
            d: 3,
            m: 8,
            n_th: 2,
        },
        5,
        &device,
    );
    check_control(&f, &problem, 1.0, "steered");
    // The closed loop too: ten RK4 steps against the tensor rollout.
    let mut ctl = Controller::new(&f, &problem).expect("controller");
    let mut z = problem.initial_state().to_vec();
    ctl.rollout(&mut z, 0.0, 1.0, 10);
    let out = rollout(
        &f,
        &problem,
        matrix(problem.initial_state().to_vec(), 1, 3, &device),
        RolloutOptions::new(10, Mode::Eval),
    );
    assert_close(&z, &values(out.final_state), 1e-5, "steered z(1)");
}

#[test]
fn constructor_refuses_a_wrong_dimension() {
    let device = device();
    let lq = LinearQuadratic::new(3, LinearQuadratic::default_multipliers());
    let f = ValueFnConfig {
        d: 3,
        m: 8,
        n_th: 2,
    }
    .init(0, &device);
    assert!(Controller::new(&f, &lq).is_ok());
    assert!(Controller::new(&f, &steered(3)).is_ok());
    let err =
        Controller::new(&f, &crate::problem::tests::named("corridor")).expect_err("d = 3 vs 4");
    assert!(matches!(err, Error::Dimension { .. }), "{err}");
}

#[test]
fn built_from_a_run_directory() {
    let device = device();
    let dir = std::env::temp_dir().join(format!("noc-controller-{}", std::process::id()));
    let mut config = crate::config::RunConfig::default_corridor();
    config.train.n_train = 8;
    let trainer = crate::train::Trainer::new(config.clone(), &device).expect("trainer");
    crate::train::checkpoint::create_dir(&dir).expect("run directory");
    crate::train::checkpoint::save_config(&config, &dir).expect("config");
    trainer.save_checkpoint(&dir).expect("checkpoint");
    let mut ctl = Controller::from_checkpoint(&dir, &device).expect("controller");
    let f = trainer.best_model();
    let x = [-2.0f32, -2.0, 2.0, -2.0];
    let mut u = [0.0f32; 4];
    ctl.control(0.25, &x, &mut u);
    let want = values(feedback_control(
        f,
        &crate::problem::tests::named("corridor"),
        0.25,
        matrix(x.to_vec(), 1, 4, &device),
    ));
    assert_close(&u, &want, 1e-5, "u from the run directory");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The batched path against the one-state path row by row: ∇ₛΦ, u* (a system that is not
/// ż = u among them) and an RK4 step, for `n` states at one time.
fn check_batch(value_fn: &ValueFn, problem: &dyn Problem, n: usize, what: &str) {
    let (d, c) = (problem.state_dim(), problem.control_dim());
    let mut ctl = Controller::new(value_fn, problem).expect("a control-affine problem");
    let (xs, ts) = states(problem.initial_state(), 1.5, n, 21);
    let x: Vec<f32> = xs.concat();
    let t = ts[0];
    let grad = ctl.gradient_batch(t, &x);
    let u = ctl.control_batch(t, &x);
    let mut z = x.clone();
    ctl.step_batch(t, &mut z, 0.05);
    assert_eq!((grad.len(), u.len(), z.len()), (n * (d + 1), n * c, n * d));
    let (mut g1, mut u1) = (vec![0.0; d + 1], vec![0.0; c]);
    for (i, xi) in xs.iter().enumerate() {
        ctl.gradient(t, xi, &mut g1);
        assert_close(
            &grad[i * (d + 1)..][..d + 1],
            &g1,
            1e-6,
            &format!("{what} ∇Φ row {i}"),
        );
        ctl.control(t, xi, &mut u1);
        assert_close(&u[i * c..][..c], &u1, 1e-6, &format!("{what} u row {i}"));
        let mut zi = xi.clone();
        ctl.step(t, &mut zi, 0.05);
        assert_close(&z[i * d..][..d], &zi, 1e-6, &format!("{what} step row {i}"));
    }
}

#[test]
fn batches_match_one_state_at_a_time() {
    let device = device();
    let corridor = ValueFnConfig {
        d: 4,
        m: 32,
        n_th: 2,
    };
    // 37 rows: not a multiple of any tile or chunk size.
    let f = perturbed(corridor, 6, &device);
    check_batch(
        &f,
        &crate::problem::tests::named("corridor"),
        37,
        "corridor",
    );
    let deep = ValueFnConfig {
        d: 3,
        m: 16,
        n_th: 4,
    };
    check_batch(
        &perturbed(deep, 7, &device),
        &steered(3),
        37,
        "steered n_th=4",
    );
    // No rows: nothing to do.
    let mut ctl = Controller::new(&f, &crate::problem::tests::named("corridor")).expect("ctl");
    assert!(ctl.control_batch(0.5, &[]).is_empty());
}

#[test]
fn batched_gradient_is_the_finite_difference_of_the_value() {
    // An independent truth for the batched kernel: central differences of Φ (the tensor path,
    // float32, so the step is large and the tolerance carries Φ's rounding).
    let device = device();
    let cfg = ValueFnConfig {
        d: 4,
        m: 32,
        n_th: 3,
    };
    let f = perturbed(cfg, 8, &device);
    let problem = crate::problem::tests::named("corridor");
    let ctl = Controller::new(&f, &problem).expect("corridor");
    let (xs, _) = states(problem.initial_state(), 1.5, 6, 23);
    let t = 0.4f32;
    let grad = ctl.gradient_batch(t, &xs.concat());
    let h = 1e-2f32;
    // s = (x, t) rows: each state, then each state ± h e_j for j = 0 … d.
    let d1 = 5;
    let mut s = Vec::new();
    for x in &xs {
        for j in 0..d1 {
            for sign in [1.0f32, -1.0] {
                let mut p: Vec<f32> = x.iter().copied().chain([t]).collect();
                p[j] += sign * h;
                s.extend(p);
            }
        }
    }
    let rows = s.len() / d1;
    let phi = values(f.value(matrix(s, rows, d1, &device)));
    for (i, g) in grad.chunks_exact(d1).enumerate() {
        for j in 0..d1 {
            let (plus, minus) = (phi[(i * d1 + j) * 2], phi[(i * d1 + j) * 2 + 1]);
            let fd = (plus - minus) / (2.0 * h);
            let tol = 2e-3 * fd.abs().max(1.0) + 1e-6 * plus.abs() / h;
            assert!(
                (g[j] - fd).abs() <= tol,
                "∂Φ/∂s_{j} of state {i}: batch {} vs difference {fd}",
                g[j]
            );
        }
    }
}

/// Φ = bᵀs (w = 0, A = 0): u* = −b for ż = u, the same at every state.
fn constant_law(d: usize, b: &[f32]) -> ValueFn {
    let device = device();
    let mut f = ValueFnConfig { d, m: 4, n_th: 2 }
        .init(3, &device)
        .with_linear_term(b);
    f.w = burn::module::Param::from_tensor(matrix(vec![0.0; 4], 1, 4, &device));
    let r = f.rank();
    f.a = burn::module::Param::from_tensor(matrix(vec![0.0; (d + 1) * r], d + 1, r, &device));
    f
}

/// The smallest pair distance / 2r over the dense output of every step that `step_recorded`
/// took from `x`, its steps split or not.
fn filtered_step(
    problem: &dyn Problem,
    x: &mut [f32],
    dt: f32,
    max_splits: u32,
) -> (f64, crate::safety::FilterStats) {
    use crate::safety::{FilterOptions, SafetyFilter};
    // Agent 1 at 20 to the right, agent 2 at 20 to the left: head-on.
    let law = constant_law(4, &[-20.0, 0.0, 20.0, 0.0, 0.0]);
    let mut ctl = Controller::new(&law, problem).expect("controller");
    let opts = FilterOptions {
        max_splits,
        ..FilterOptions::default()
    };
    ctl.set_safety_filter(Some(SafetyFilter::new(problem, opts).expect("filter")));
    let two_r = 2.0 * problem.geometry().expect("agents").radius as f64;
    let mut stages: Vec<(Vec<f32>, Vec<f32>, f32)> = Vec::new();
    ctl.step_recorded(0.0, x, dt, |s| {
        stages.push((s.z.to_vec(), s.velocity.to_vec(), s.dt))
    });
    let mut worst = f64::INFINITY;
    let mut z = vec![0.0f32; 4];
    for part in stages.chunks(4) {
        let k = [&part[0].1[..], &part[1].1, &part[2].1, &part[3].1];
        for j in 1..=20 {
            rk4_dense_output(&part[0].0, k, part[0].2, j as f32 / 20.0, &mut z);
            let dist = ((z[0] - z[2]).powi(2) + (z[1] - z[3]).powi(2)).sqrt() as f64;
            worst = worst.min(dist / two_r);
        }
    }
    (worst, ctl.safety_stats().expect("a filter"))
}

#[test]
fn a_coarse_filtered_step_that_would_cross_a_barrier_is_split() {
    // swap2's two agents (r = 1) 1.5 · 2r apart and driven head-on at 40 relative: the filter's
    // barrier is at 2r (1 + 0.05), and one RK4 step of 0.25 of filtered stages steps over it.
    let p = crate::problem::named_problem("swap2").expect("swap2");
    let start = [-1.5f32, 0.1, 1.5, -0.1];
    let barrier = 1.0 + crate::safety::FilterOptions::default().margin;
    let mut x = start;
    let (worst, stats) = filtered_step(p.as_ref(), &mut x, 0.25, 0);
    assert!(
        worst < barrier - 0.02,
        "unsplit, the step must break the barrier: min distance / 2r {worst}"
    );
    assert_eq!(stats.split_steps, 0);
    let mut x = start;
    let (worst, stats) = filtered_step(p.as_ref(), &mut x, 0.25, 4);
    assert!(
        worst >= barrier - 1e-4,
        "split, the path keeps the barrier: min distance / 2r {worst} ({stats:?})"
    );
    assert!(
        stats.split_steps > 0 && stats.broken_steps == 0,
        "{stats:?}"
    );
    // With one halving the same step is split once and its parts still break the barrier:
    // they are kept, and counted.
    let mut x = start;
    let (worst, stats) = filtered_step(p.as_ref(), &mut x, 0.25, 1);
    assert!(worst < barrier - 1e-4, "one halving: {worst}");
    assert_eq!(stats.split_steps, 1, "{stats:?}");
    assert!(stats.broken_steps > 0, "{stats:?}");
    // Far apart the same law is not split, and the step is that of the unfiltered controller.
    let far = [-10.0f32, 0.1, 10.0, -0.1];
    let (mut x, mut plain) = (far, far);
    let (_, stats) = filtered_step(p.as_ref(), &mut x, 0.1, 4);
    let law = constant_law(4, &[-20.0, 0.0, 20.0, 0.0, 0.0]);
    Controller::new(&law, p.as_ref())
        .expect("controller")
        .step(0.0, &mut plain, 0.1);
    assert_eq!((stats.split_steps, stats.corrected), (0, 0));
    assert_eq!(x, plain);
}

#[test]
fn rk4_dense_output_is_exact_for_cubic_paths() {
    // ż = f(t) with f of degree ≤ 2: the stages are f(0), f(h/2), f(h/2), f(h), and the third
    // order continuous extension gives z(θh) = ∫₀^{θh} f exactly (here z = t, t², t³).
    let h = 0.3f32;
    let f = |t: f32| [1.0, 2.0 * t, 3.0 * t * t];
    let (k1, k2, k4) = (f(0.0), f(0.5 * h), f(h));
    let mut z = [0.0f32; 3];
    for j in 0..=10 {
        let theta = j as f32 / 10.0;
        rk4_dense_output(&[0.0; 3], [&k1, &k2, &k2, &k4], h, theta, &mut z);
        let t = theta * h;
        let want = [t, t * t, t * t * t];
        for (q, (&a, &b)) in z.iter().zip(&want).enumerate() {
            assert!(
                (a - b).abs() <= 1e-6,
                "θ {theta}, t^{}: {a} against {b}",
                q + 1
            );
        }
    }
}
