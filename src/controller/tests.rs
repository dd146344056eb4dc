//! The controller against the tensor path: the feedback control of
//! [`crate::rollout::feedback_control`] and the tensor formula of ∇Φ on random states, and the
//! final state of [`crate::rollout::rollout`], for the corridor's network and the swarm's size.

use super::*;

use burn::tensor::{Device, Tensor};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::interop::read_safetensors;
use crate::problem::{Corridor, LinearQuadratic, Mode, Multipliers};
use crate::rollout::{RolloutOptions, feedback_control, rollout};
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
    let mut ctl = Controller::new(value_fn, problem).expect("an f = u problem");
    let (xs, ts) = states(problem.initial_state(), spread, 12, 3);
    let mut u = vec![0.0; d];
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
    check_control(&f, &Corridor::default(), 2.0, "corridor");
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
    let problem = Corridor::default();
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
    let problem = Corridor::default();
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

/// A problem with ż = 2u: not one the controller covers.
#[derive(Debug)]
struct DoubledDynamics(LinearQuadratic);

impl Problem for DoubledDynamics {
    fn name(&self) -> &str {
        "doubled"
    }
    fn state_dim(&self) -> usize {
        self.0.state_dim()
    }
    fn control_dim(&self) -> usize {
        self.0.control_dim()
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
    fn dynamics(&self, _t: f32, _z: Tensor<2>, u: Tensor<2>) -> Tensor<2> {
        u.mul_scalar(2.0)
    }
    fn control_cost(&self, t: f32, z: Tensor<2>, u: Tensor<2>) -> Tensor<2> {
        self.0.control_cost(t, z, u)
    }
    fn feedback_control(&self, _t: f32, _z: Tensor<2>, p: Tensor<2>) -> Tensor<2> {
        p.mul_scalar(-2.0)
    }
}

#[test]
fn constructor_refuses_other_dynamics_and_wrong_dimension() {
    let device = device();
    let lq = LinearQuadratic::new(3, LinearQuadratic::default_multipliers());
    let f = ValueFnConfig {
        d: 3,
        m: 8,
        n_th: 2,
    }
    .init(0, &device);
    assert!(Controller::new(&f, &lq).is_ok());
    let err = Controller::new(&f, &DoubledDynamics(lq)).expect_err("ż = 2u is refused");
    assert!(err.to_string().contains("doubled"), "{err}");
    let err = Controller::new(&f, &Corridor::default()).expect_err("d = 3 vs 4");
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
        &Corridor::default(),
        0.25,
        matrix(x.to_vec(), 1, 4, &device),
    ));
    assert_close(&u, &want, 1e-5, "u from the run directory");
    let _ = std::fs::remove_dir_all(&dir);
}
