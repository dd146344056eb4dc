//! `neural-oc export --onnx` (issue 26): the exported feedback law evaluated by an independent
//! runtime (tract) agrees with the Controller on every shipped model and on the reference's
//! pretrained weights, closes the loop where `eval`'s rollout ends, and bad input is refused
//! with nothing written.
//!
//! For each model: 1,000 states drawn around its rollout from x₀ (a grid point t_k of the
//! n_t = 50 path plus ρ₀'s spread of noise); u, Φ and ∇ₛΦ of the ONNX model against the
//! Controller's u and ∇ₛΦ and the tensor Φ, to 1e-5 relative (1e-4 for the swarm) in the
//! max norm per state; then the closed loop ż = f(t, z, u_onnx(t, z)) with RK4, n_t = 50, from
//! x₀ against the tensor rollout's final state to 1e-4 relative.
//!
//! The reference weights are read from `../shared/reference/neuraloc-pretrained/` (skipped
//! with a message when absent, failing under `CI=true`). With `NEURAL_OC_ONNX_FIXTURES=DIR`
//! the models and Controller samples for the Python check (`scripts/onnx_check.py`) are
//! written there.

mod common;

use std::path::Path;
use std::sync::Arc;

use common::{neural_oc_err, neural_oc_ok, path_str, reference_file, temp_dir};
use neural_oc::controller::Controller;
use neural_oc::deploy::{OnnxOutput, onnx_model};
use neural_oc::device::device_by_name;
use neural_oc::interop::{ImportOptions, import_run, read_safetensors};
use neural_oc::problem::dynamics::HostClosedLoop;
use neural_oc::problem::{Mode, Problem};
use neural_oc::rollout::{RolloutOptions, rollout};
use neural_oc::tensor_io::{matrix, values};
use neural_oc::train::RunDir;
use neural_oc::value_fn::ValueFn;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use tract_onnx::prelude::*;

const SAMPLES: usize = 1000;
const NT: usize = 50;

type Plan = Arc<TypedRunnableModel>;

/// The model in tract, with the batch left symbolic as the file declares it.
fn load(bytes: &[u8]) -> Plan {
    tract_onnx::onnx()
        .model_for_read(&mut &bytes[..])
        .expect("tract reads the model")
        .into_optimized()
        .expect("tract optimises the model")
        .into_runnable()
        .expect("tract plans the model")
}

/// The model's outputs at `n` points (`t` `[n]`, `x` `[n, d]`), each row-major.
fn run(plan: &Plan, t: &[f32], x: &[f32]) -> Vec<Vec<f32>> {
    let n = t.len();
    let t = Tensor::from_shape(&[n, 1], t).unwrap();
    let x = Tensor::from_shape(&[n, x.len() / n], x).unwrap();
    plan.run(tvec!(t.into_tvalue(), x.into_tvalue()))
        .expect("tract runs the model")
        .iter()
        .map(|v| {
            v.to_plain_array_view::<f32>()
                .unwrap()
                .iter()
                .copied()
                .collect()
        })
        .collect()
}

/// max ‖a − b‖∞ / ‖b‖∞ over the rows of width `w`.
fn max_relative(a: &[f32], b: &[f32], w: usize) -> f64 {
    assert_eq!(a.len(), b.len());
    a.chunks(w)
        .zip(b.chunks(w))
        .map(|(a, b)| {
            let diff = a
                .iter()
                .zip(b)
                .map(|(p, q)| (p - q).abs() as f64)
                .fold(0.0, f64::max);
            let scale = b.iter().map(|q| q.abs() as f64).fold(0.0, f64::max);
            diff / scale.max(f64::MIN_POSITIVE)
        })
        .fold(0.0, f64::max)
}

/// States around the Controller's closed loop from x₀: (t `[n]`, x `[n, d]`).
fn states_around_rollout(
    ctl: &mut Controller,
    problem: &dyn Problem,
    n: usize,
) -> (Vec<f32>, Vec<f32>) {
    let mut z = problem.initial_state().to_vec();
    let mut path = vec![z.clone()];
    let h = 1.0 / NT as f32;
    for k in 0..NT {
        ctl.step(k as f32 * h, &mut z, h);
        path.push(z.clone());
    }
    let std = problem.initial_std();
    let mut rng = ChaCha8Rng::seed_from_u64(26);
    let (mut t, mut x) = (Vec::with_capacity(n), Vec::with_capacity(n * z.len()));
    for _ in 0..n {
        let k = rng.random_range(0..=NT);
        t.push(k as f32 * h);
        for &v in &path[k] {
            let e: f32 = rng.sample(StandardNormal);
            x.push(v + std * e);
        }
    }
    (t, x)
}

/// The ONNX closed loop: RK4 with n_t steps on [0, 1] from x₀, the control from `plan`.
fn onnx_closed_loop(plan: &Plan, problem: &dyn Problem) -> Vec<f32> {
    let sys = problem.system();
    let d = problem.state_dim();
    let mut x = problem.initial_state().to_vec();
    let h = 1.0 / NT as f32;
    let velocity = |t: f32, z: &[f32]| -> Vec<f32> {
        let u = run(plan, &[t], z).swap_remove(0);
        let mut f = vec![0.0; d];
        HostClosedLoop::velocity(sys, t, z, &u, &mut f);
        f
    };
    let axpy = |x: &[f32], a: f32, k: &[f32]| -> Vec<f32> {
        x.iter().zip(k).map(|(x, k)| x + a * k).collect()
    };
    for step in 0..NT {
        let t = step as f32 * h;
        let k1 = velocity(t, &x);
        let k2 = velocity(t + 0.5 * h, &axpy(&x, 0.5 * h, &k1));
        let k3 = velocity(t + 0.5 * h, &axpy(&x, 0.5 * h, &k2));
        let k4 = velocity(t + h, &axpy(&x, h, &k3));
        for i in 0..d {
            x[i] += (k1[i] + (k2[i] + k3[i]) * 2.0 + k4[i]) * (h / 6.0);
        }
    }
    x
}

/// The errors of one model's export against the Controller.
#[derive(Debug)]
struct Agreement {
    control: f64,
    value: f64,
    gradient: f64,
    closed_loop: f64,
}

fn agreement(value_fn: &ValueFn, problem: &dyn Problem) -> Agreement {
    let device = device_by_name("ndarray").unwrap();
    let (d, c) = (problem.state_dim(), problem.control_dim());
    let bytes = onnx_model(value_fn, problem, &OnnxOutput::ALL).expect("the export");
    let plan = load(&bytes);
    let mut ctl = Controller::new(value_fn, problem).unwrap();
    let (t, x) = states_around_rollout(&mut ctl, problem, SAMPLES);
    let out = run(&plan, &t, &x);
    assert_eq!(out.len(), 3, "control, value, gradient");

    let (mut u_ref, mut g_ref) = (vec![0.0; SAMPLES * c], vec![0.0; SAMPLES * (d + 1)]);
    for (i, &ti) in t.iter().enumerate() {
        let xi = &x[i * d..(i + 1) * d];
        ctl.control(ti, xi, &mut u_ref[i * c..(i + 1) * c]);
        ctl.gradient(ti, xi, &mut g_ref[i * (d + 1)..(i + 1) * (d + 1)]);
    }
    let s: Vec<f32> = x
        .chunks(d)
        .zip(&t)
        .flat_map(|(xi, &ti)| xi.iter().copied().chain([ti]))
        .collect();
    let v_ref = values(value_fn.value(matrix(s, SAMPLES, d + 1, &device)));

    let x0 = problem.initial_state().to_vec();
    let eval = rollout(
        value_fn,
        problem,
        matrix(x0.clone(), 1, d, &device),
        RolloutOptions::new(NT, Mode::Eval),
    );
    let end = values(eval.final_state);
    Agreement {
        control: max_relative(&out[0], &u_ref, c),
        value: max_relative(&out[1], &v_ref, 1),
        gradient: max_relative(&out[2], &g_ref, d + 1),
        closed_loop: max_relative(&onnx_closed_loop(&plan, problem), &end, d),
    }
}

fn check(label: &str, value_fn: &ValueFn, problem: &dyn Problem, tol: f64) {
    let a = agreement(value_fn, problem);
    eprintln!(
        "{label}: max relative error control {:.2e}, value {:.2e}, gradient {:.2e}, \
         closed-loop end {:.2e}",
        a.control, a.value, a.gradient, a.closed_loop
    );
    assert!(a.control <= tol, "{label}: control {a:?}");
    assert!(a.value <= tol, "{label}: value {a:?}");
    assert!(a.gradient <= tol, "{label}: gradient {a:?}");
    assert!(a.closed_loop <= 1e-4, "{label}: closed loop {a:?}");
}

/// The best model and problem of `checkpoints/NAME`.
fn shipped(name: &str) -> (ValueFn, Box<dyn Problem>) {
    let device = device_by_name("ndarray").unwrap();
    let run = RunDir::open(Path::new(&format!("checkpoints/{name}"))).unwrap();
    (run.best_model(&device).unwrap(), run.problem().unwrap())
}

/// The reference's `NAME.safetensors` imported as `neural-oc import` does, or `None` when the
/// reference material is absent (outside CI).
fn imported(name: &str) -> Option<(ValueFn, Box<dyn Problem>)> {
    let device = device_by_name("ndarray").unwrap();
    let weights = reference_file(&format!("{name}.safetensors"))?;
    // One folder per call: two tests may import the same file at once.
    static CALLS: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    let call = CALLS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let dir = temp_dir(&format!("import-{name}-{call}"));
    let model = read_safetensors(&weights).unwrap();
    let run = import_run(&model, &ImportOptions::default(), &dir.join("run"), &device).unwrap();
    let out = (run.best_model(&device).unwrap(), run.problem().unwrap());
    std::fs::remove_dir_all(&dir).ok();
    Some(out)
}

#[test]
fn shipped_corridor_onnx_agrees_with_the_controller() {
    let (f, p) = shipped("corridor");
    check("shipped corridor", &f, p.as_ref(), 1e-5);
}

#[test]
fn shipped_swarm_onnx_agrees_with_the_controller() {
    let (f, p) = shipped("swarm50");
    check("shipped swarm50", &f, p.as_ref(), 1e-4);
}

#[test]
fn shipped_singlequad_onnx_agrees_with_the_controller() {
    let (f, p) = shipped("singlequad");
    check("shipped singlequad", &f, p.as_ref(), 1e-5);
}

#[test]
fn shipped_quad4_onnx_agrees_with_the_controller() {
    let (f, p) = shipped("quad4");
    check("shipped quad4", &f, p.as_ref(), 1e-5);
}

#[test]
fn reference_corridor_onnx_agrees_with_the_controller() {
    if let Some((f, p)) = imported("softcorridor") {
        check("reference softcorridor", &f, p.as_ref(), 1e-5);
    }
}

#[test]
fn reference_swarm_onnx_agrees_with_the_controller() {
    if let Some((f, p)) = imported("swarm50") {
        check("reference swarm50", &f, p.as_ref(), 1e-4);
    }
}

#[test]
fn reference_swap2_onnx_agrees_with_the_controller() {
    if let Some((f, p)) = imported("swap2") {
        check("reference swap2", &f, p.as_ref(), 1e-5);
    }
}

#[test]
fn reference_swap12_onnx_agrees_with_the_controller() {
    if let Some((f, p)) = imported("swap12") {
        check("reference swap12", &f, p.as_ref(), 1e-5);
    }
}

#[test]
fn reference_singlequad_onnx_agrees_with_the_controller() {
    if let Some((f, p)) = imported("singlequad") {
        check("reference singlequad", &f, p.as_ref(), 1e-5);
    }
}

/// Your own dynamics (the custom systems in configs/, Φ freshly initialised): B lowered from its
/// expressions, and for the unicycles the clip of u* to the control bounds (Max and Min).
#[test]
fn custom_dynamics_onnx_agrees_with_the_controller() {
    let device = device_by_name("ndarray").unwrap();
    for name in ["unicycles", "double-integrators", "quadcopter-expr"] {
        let path = format!("configs/{name}.toml");
        let config = neural_oc::config::RunConfig::from_file(Path::new(&path)).unwrap();
        let problem = neural_oc::problem::build_problem(&config.problem_spec()).unwrap();
        let value_fn = config.value_fn_config(problem.state_dim()).init(1, &device);
        check(&path, &value_fn, problem.as_ref(), 1e-5);
    }
}

/// The output names of an ONNX file, as tract reads them.
fn output_names(path: &Path) -> Vec<String> {
    let model = tract_onnx::onnx().model_for_path(path).unwrap();
    model
        .output_outlets()
        .unwrap()
        .iter()
        .map(|o| model.node(o.node).name.clone())
        .collect()
}

/// The entries of `dir`, sorted.
fn entries(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    names
}

#[test]
fn the_export_command_writes_the_control_by_default_and_the_outputs_asked_for() {
    let dir = temp_dir("cli");
    let path = dir.join("corridor.onnx");
    neural_oc_ok(&[
        "export",
        "--checkpoint",
        "checkpoints/corridor",
        "--onnx",
        path_str(&path),
    ]);
    assert_eq!(
        entries(&dir),
        vec!["corridor.onnx"],
        "no temporary file left"
    );
    assert_eq!(output_names(&path), vec!["control"]);
    let all = dir.join("all.onnx");
    neural_oc_ok(&[
        "export",
        "--checkpoint",
        "checkpoints/corridor",
        "--onnx",
        path_str(&all),
        "--outputs",
        "control,value,gradient",
    ]);
    assert_eq!(output_names(&all), vec!["control", "value", "gradient"]);
    let some = dir.join("some.onnx");
    neural_oc_ok(&[
        "export",
        "--checkpoint",
        "checkpoints/corridor",
        "--onnx",
        path_str(&some),
        "--outputs",
        "gradient,value",
    ]);
    assert_eq!(output_names(&some), vec!["value", "gradient"]);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn the_shipped_swarm_exports_below_two_megabytes() {
    let dir = temp_dir("size");
    let path = dir.join("swarm50.onnx");
    neural_oc_ok(&[
        "export",
        "--checkpoint",
        "checkpoints/swarm50",
        "--onnx",
        path_str(&path),
    ]);
    let bytes = std::fs::metadata(&path).unwrap().len();
    eprintln!("checkpoints/swarm50 as ONNX (control): {bytes} bytes");
    assert!(bytes < 2_000_000, "{bytes} bytes");
    std::fs::remove_dir_all(&dir).ok();
    // The reference's swarm is the paper's size (m = 512): every weight once keeps it small.
    if let Some((f, p)) = imported("swarm50") {
        let bytes = onnx_model(&f, p.as_ref(), &[OnnxOutput::Control])
            .unwrap()
            .len();
        eprintln!(
            "the reference swarm50 (m = {}) as ONNX (control): {bytes} bytes",
            f.m
        );
        assert!(bytes < 2_000_000, "{bytes} bytes");
    }
}

#[test]
fn the_export_command_refuses_bad_input_and_writes_nothing() {
    let dir = temp_dir("bad");
    let out = dir.join("policy.onnx");
    let missing_run = dir.join("no-such-run");
    let e = neural_oc_err(&[
        "export",
        "--checkpoint",
        path_str(&missing_run),
        "--onnx",
        path_str(&out),
    ]);
    assert!(e.contains(path_str(&missing_run)), "{e}");

    let e = neural_oc_err(&[
        "export",
        "--checkpoint",
        "checkpoints/corridor",
        "--onnx",
        path_str(&out),
        "--outputs",
        "control,speed",
    ]);
    assert!(
        e.contains("`speed`") && e.contains("allowed: control, value, gradient"),
        "{e}"
    );

    let missing_dir = dir.join("no-such-dir");
    let inside = missing_dir.join("policy.onnx");
    let e = neural_oc_err(&[
        "export",
        "--checkpoint",
        "checkpoints/corridor",
        "--onnx",
        path_str(&inside),
    ]);
    assert!(e.contains(path_str(&missing_dir)), "{e}");
    assert!(!missing_dir.exists());

    // One target at a time, and --outputs only with --onnx.
    let st = dir.join("weights.safetensors");
    neural_oc_err(&[
        "export",
        "--checkpoint",
        "checkpoints/corridor",
        "--onnx",
        path_str(&out),
        "--out",
        path_str(&st),
    ]);
    neural_oc_err(&[
        "export",
        "--checkpoint",
        "checkpoints/corridor",
        "--out",
        path_str(&st),
        "--outputs",
        "value",
    ]);
    neural_oc_err(&["export", "--checkpoint", "checkpoints/corridor"]);
    assert!(
        entries(&dir).is_empty(),
        "nothing written: {:?}",
        entries(&dir)
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// With `NEURAL_OC_ONNX_FIXTURES=DIR`: for the Python check, each shipped model's ONNX file
/// (all outputs) and `NAME.json` with 64 Controller samples (t, x, control, value, gradient)
/// and the closed loop's end from x₀.
#[test]
fn fixtures_for_the_python_check() {
    let Ok(out) = std::env::var("NEURAL_OC_ONNX_FIXTURES") else {
        return;
    };
    let out = Path::new(&out);
    std::fs::create_dir_all(out).unwrap();
    let device = device_by_name("ndarray").unwrap();
    for name in ["corridor", "swarm50", "singlequad", "quad4"] {
        let (value_fn, problem) = shipped(name);
        let (d, c) = (problem.state_dim(), problem.control_dim());
        let bytes = onnx_model(&value_fn, problem.as_ref(), &OnnxOutput::ALL).unwrap();
        std::fs::write(out.join(format!("{name}.onnx")), &bytes).unwrap();
        let mut ctl = Controller::new(&value_fn, problem.as_ref()).unwrap();
        let n = 64;
        let (t, x) = states_around_rollout(&mut ctl, problem.as_ref(), n);
        let mut samples = Vec::new();
        for (i, &ti) in t.iter().enumerate() {
            let xi = &x[i * d..(i + 1) * d];
            let (mut u, mut g) = (vec![0.0; c], vec![0.0; d + 1]);
            ctl.control(ti, xi, &mut u);
            ctl.gradient(ti, xi, &mut g);
            let s: Vec<f32> = xi.iter().copied().chain([ti]).collect();
            let v = values(value_fn.value(matrix(s, 1, d + 1, &device)))[0];
            samples.push(
                serde_json::json!({"t": ti, "x": xi, "control": u, "value": v, "gradient": g}),
            );
        }
        let mut end = problem.initial_state().to_vec();
        ctl.rollout(&mut end, 0.0, 1.0, NT);
        let json = serde_json::json!({
            "problem": problem.name(),
            "x0": problem.initial_state(),
            "nt": NT,
            "end": end,
            "samples": samples,
        });
        std::fs::write(out.join(format!("{name}.json")), json.to_string()).unwrap();
    }
}
