//! Device parity (issue 14): every compiled-in device other than ndarray computes what ndarray
//! computes. On ndarray (and flex) ∇Φ and the swarm's penalties run as host kernels; on wgpu and
//! cuda they are the tensor formulas, so these checks are what says the GPU path computes the
//! same method.
//!
//! Per device under test (flex, wgpu, cuda):
//! - the reference corridor and swarm50 weights evaluate to the published numbers (the
//!   tolerances of `reference_corridor.rs` and `reference_swarm.rs`), and the shipped corridor
//!   model to ndarray's columns within 1e-4 relative;
//! - ∇Φ, the training rollout's loss and its parameter gradients on a fixed batch agree with
//!   ndarray's within the float32 tolerances below;
//! - 20 training iterations of a small corridor config log the losses ndarray logs, within
//!   [`TRAIN_REL`];
//! - a run trained on one device loads bit-identical parameters on the other and evaluates to
//!   the same columns there.
//!
//! A device that is not compiled in, or has no adapter, is skipped with a notice, except under
//! `CI=true` for the devices `NEURAL_OC_CI_DEVICES` (comma-separated) names: CI cannot pass
//! without them. `.ci/run` builds this test with `--features flex` and names flex; with
//! `NEURAL_OC_CI_WGPU=1`, with `--features flex,wgpu` and names both.

mod common;
use common::{import_weights, neural_oc_ok, path_str, reference_file, temp_dir};

use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::tensor::{Device, Tensor};
use neural_oc::device::{DEVICE_NAMES, available_devices, device_by_name};
use neural_oc::interop::ReferenceModel;
use neural_oc::problem::{Mode, Problem};
use neural_oc::rollout::{RolloutOptions, rollout};
use neural_oc::tensor_io::{matrix, values};
use neural_oc::train::{RunDir, training_batch};
use neural_oc::value_fn::{GradientAt, ValueFn};

/// The devices checked against ndarray.
const UNDER_TEST: [&str; 3] = ["flex", "wgpu", "cuda"];

/// ∇ₛΦ: the largest deviation relative to the largest |∇ₛΦ| of the batch.
const GRADIENT_REL: f32 = 1e-5;
/// The loss J of the fixed batch, relative.
const LOSS_REL: f64 = 1e-5;
/// Each parameter gradient: the largest deviation relative to that gradient's largest entry.
const PARAM_GRAD_REL: f32 = 1e-4;
/// The training losses of 20 iterations, relative, iteration by iteration.
const TRAIN_REL: f64 = 1e-4;
/// Evaluation columns of the same parameters on two devices: relative, plus an absolute floor
/// for the columns that are (nearly) zero.
const EVAL_REL: f64 = 1e-4;
const EVAL_ABS: f64 = 1e-6;

/// The shipped corridor model.
fn shipped_corridor() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("checkpoints/corridor")
}

/// Whether CI requires `name`: `CI=true` and `NEURAL_OC_CI_DEVICES` lists it.
fn required_by_ci(name: &str) -> bool {
    let listed = std::env::var("NEURAL_OC_CI_DEVICES").unwrap_or_default();
    let listed: Vec<&str> = listed
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .collect();
    for entry in &listed {
        assert!(
            DEVICE_NAMES.contains(entry),
            "NEURAL_OC_CI_DEVICES names `{entry}`, not a device ({})",
            DEVICE_NAMES.join(", ")
        );
    }
    std::env::var("CI").as_deref() == Ok("true") && listed.contains(&name)
}

/// The devices under test that are compiled in and can run here, each with its name; the others
/// are skipped with a notice (or fail, where CI requires them).
fn devices(test: &str) -> Vec<(&'static str, Device)> {
    if !available_devices().contains(&"ndarray") {
        eprintln!("{test}: skipped: ndarray, the reference device, is not compiled in");
        return Vec::new();
    }
    let mut out = Vec::new();
    for name in UNDER_TEST {
        let why = if !available_devices().contains(&name) {
            format!("not compiled in (build with --features {name})")
        } else {
            match device_by_name(name) {
                Ok(device) => {
                    out.push((name, device));
                    continue;
                }
                Err(e) => e.to_string(),
            }
        };
        assert!(
            !required_by_ci(name),
            "{test}: CI=true and NEURAL_OC_CI_DEVICES names `{name}`, but it cannot run: {why}"
        );
        eprintln!("{test}: skipped on {name}: {why}");
    }
    out
}

fn reference() -> Device {
    device_by_name("ndarray").expect("ndarray is compiled in")
}

fn number(report: &serde_json::Value, key: &str) -> f64 {
    report[key]
        .as_f64()
        .unwrap_or_else(|| panic!("no number `{key}` in {report}"))
}

/// `neural-oc eval --checkpoint run --nt nt --json --device device`, parsed.
fn eval_json(run: &Path, nt: usize, device: &str) -> serde_json::Value {
    let nt = nt.to_string();
    let stdout = neural_oc_ok(&[
        "eval",
        "--checkpoint",
        path_str(run),
        "--nt",
        &nt,
        "--json",
        "--device",
        device,
    ]);
    serde_json::from_str(stdout.trim()).expect("eval --json prints one JSON object")
}

/// Every number of `got` within [`EVAL_REL`] (plus [`EVAL_ABS`]) of the same key of `want`.
fn assert_same_columns(got: &serde_json::Value, want: &serde_json::Value, what: &str) {
    let keys: Vec<&String> = want
        .as_object()
        .expect("a JSON object")
        .iter()
        .filter(|(_, v)| v.is_number())
        .map(|(k, _)| k)
        .collect();
    assert!(keys.contains(&&"l_plus_G".to_string()), "{what}: {want}");
    for key in keys {
        let (g, w) = (number(got, key), number(want, key));
        let rel = (g - w).abs() / w.abs().max(1e-300);
        eprintln!("{what}: {key} {g} vs ndarray {w} (relative {rel:.1e})");
        assert!(
            (g - w).abs() <= EVAL_REL * w.abs() + EVAL_ABS,
            "{what}: {key} = {g}, ndarray {w} (relative gap {rel:e})"
        );
    }
}

/// The largest |got − want| over the largest |want|.
fn relative_gap(got: &[f32], want: &[f32]) -> f32 {
    assert_eq!(got.len(), want.len(), "lengths");
    let scale = want.iter().fold(0.0f32, |m, x| m.max(x.abs())).max(1e-30);
    let gap = got
        .iter()
        .zip(want)
        .fold(0.0f32, |m, (g, w)| m.max((g - w).abs()));
    gap / scale
}

/// Imports a reference model from `../shared` into `dir` (on ndarray), or `None` when absent.
fn import_reference(file: &str, dir: &Path) -> Option<PathBuf> {
    let weights = reference_file(file)?;
    let run = dir.join(file.trim_end_matches(".safetensors"));
    import_weights(&weights, &run);
    Some(run)
}

// ---- the reference numbers ---------------------------------------------------------------------

#[test]
fn reference_corridor_weights_give_the_published_costs_on_every_device() {
    let devices = devices("reference corridor");
    if devices.is_empty() {
        return;
    }
    let dir = temp_dir("ref-corridor");
    let Some(run) = import_reference("softcorridor.safetensors", &dir) else {
        return;
    };
    // ℓ + G, ℓ and G of the reference's README, as in reference_corridor.rs.
    const PUBLISHED: [(&str, f64); 3] = [("l_plus_G", 62.1864), ("l", 61.9812), ("G", 0.2052)];
    for (name, _) in &devices {
        let report = eval_json(&run, 50, name);
        for (key, published) in PUBLISHED {
            let found = number(&report, key);
            assert!(
                (found - published).abs() <= 1e-4 * published.abs() + 0.5e-4,
                "{name}: {key} = {found}, published {published}"
            );
        }
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn reference_swarm_weights_give_the_published_cost_on_every_device() {
    let devices = devices("reference swarm50");
    if devices.is_empty() {
        return;
    }
    let dir = temp_dir("ref-swarm");
    let Some(run) = import_reference("swarm50.safetensors", &dir) else {
        return;
    };
    // ℓ + G from x₀ with n_t = 80, and no collision, as in reference_swarm.rs.
    const PUBLISHED_L_PLUS_G: f64 = 1596.88;
    for (name, _) in &devices {
        let report = eval_json(&run, 80, name);
        let lg = number(&report, "l_plus_G");
        let rel = (lg - PUBLISHED_L_PLUS_G).abs() / PUBLISHED_L_PLUS_G;
        assert!(rel <= 1e-3, "{name}: ℓ + G = {lg} (relative gap {rel:e})");
        assert_eq!(number(&report, "Q"), 0.0, "{name}: ∫Q: {report}");
        assert_eq!(number(&report, "W"), 0.0, "{name}: ∫W: {report}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn the_shipped_corridor_model_evaluates_as_on_ndarray() {
    let devices = devices("shipped corridor");
    if devices.is_empty() {
        return;
    }
    let run = shipped_corridor();
    let want = eval_json(&run, 50, "ndarray");
    for (name, _) in &devices {
        assert_same_columns(&eval_json(&run, 50, name), &want, name);
    }
}

// ---- ∇Φ, the loss and its gradients on a fixed batch -----------------------------------------

/// ∇ₛΦ at the batch `x` and time `t` through the path the device takes, row-major.
fn gradient_values(model: &ValueFn, x: &[f32], d: usize, t: f32, device: &Device) -> Vec<f32> {
    let z = matrix(x.to_vec(), x.len() / d, d, device);
    values(GradientAt::new(model, device).eval(z, t))
}

/// The training loss J of the batch `x` (n_t steps, training mode) and the gradient of J with
/// respect to each parameter, by name.
fn loss_and_gradients(
    run: &RunDir,
    problem: &dyn Problem,
    x: &[f32],
    nt: usize,
    device: &Device,
) -> (f64, Vec<(String, Vec<f32>)>) {
    let ad = device.clone().autodiff();
    let model = run
        .best_model(device)
        .expect("load the model")
        .train()
        .fork(&ad);
    let d = problem.state_dim();
    let batch = matrix(x.to_vec(), x.len() / d, d, &ad);
    let out = rollout(&model, problem, batch, RolloutOptions::new(nt, Mode::Train));
    let loss = out.costs.loss(&problem.multipliers());
    let j = f64::from(values(loss.clone())[0]);
    let grads = loss.backward();
    let grad = |p: Tensor<2>| values(p.grad(&grads).expect("a parameter gradient"));
    let mut out = Vec::new();
    for i in 0..model.n_th {
        out.push((format!("K{i}"), grad(model.k[i].val())));
        out.push((format!("b{i}"), grad(model.k_bias[i].val())));
    }
    out.push(("w".into(), grad(model.w.val())));
    out.push(("A".into(), grad(model.a.val())));
    out.push(("b".into(), grad(model.b.val())));
    out.push(("c".into(), grad(model.c.val())));
    (j, out)
}

/// ∇Φ, J and ∂J/∂θ of `run` on a fixed batch of `n` states, on each device against ndarray.
fn check_fixed_batch(run: &RunDir, n: usize, nt: usize, devices: &[(&str, Device)], what: &str) {
    let problem = run.problem().expect("the run's problem");
    let d = problem.state_dim();
    let batch = training_batch(problem.as_ref(), n, 0, 1, &reference());
    let x = values(batch);
    let nd = reference();
    let model_nd = run.best_model(&nd).expect("load the model");
    let (j_nd, grads_nd) = loss_and_gradients(run, problem.as_ref(), &x, nt, &nd);
    for (name, device) in devices {
        let model = run.best_model(device).expect("load the model");
        for t in [0.0, 0.45, 1.0] {
            let want = gradient_values(&model_nd, &x, d, t, &nd);
            let got = gradient_values(&model, &x, d, t, device);
            let gap = relative_gap(&got, &want);
            eprintln!("{what} on {name}: ∇Φ at t = {t}: relative gap {gap:.1e}");
            assert!(
                gap <= GRADIENT_REL,
                "{what} on {name}: ∇Φ at t = {t}: {gap:e}"
            );
        }
        let (j, grads) = loss_and_gradients(run, problem.as_ref(), &x, nt, device);
        let rel = (j - j_nd).abs() / j_nd.abs();
        eprintln!("{what} on {name}: J = {j}, ndarray {j_nd} (relative {rel:.1e})");
        assert!(rel <= LOSS_REL, "{what} on {name}: J = {j}, ndarray {j_nd}");
        for ((key, got), (_, want)) in grads.iter().zip(&grads_nd) {
            let gap = relative_gap(got, want);
            eprintln!("{what} on {name}: ∂J/∂{key}: relative gap {gap:.1e}");
            assert!(
                gap <= PARAM_GRAD_REL,
                "{what} on {name}: ∂J/∂{key}: {gap:e}"
            );
        }
    }
}

#[test]
fn corridor_gradient_loss_and_parameter_gradients_match_ndarray() {
    let devices = devices("corridor fixed batch");
    if devices.is_empty() {
        return;
    }
    let run = RunDir::open(&shipped_corridor()).expect("the shipped model opens");
    // The training rollout of the shipped config: n_t = 20, on 256 states.
    check_fixed_batch(&run, 256, 20, &devices, "corridor");
}

#[test]
fn swarm_gradient_loss_and_parameter_gradients_match_ndarray() {
    let devices = devices("swarm fixed batch");
    if devices.is_empty() {
        return;
    }
    let dir = temp_dir("swarm-batch");
    let Some(run) = import_reference("swarm50.safetensors", &dir) else {
        return;
    };
    let run = RunDir::open(&run).expect("the imported swarm opens");
    // Few states, the training n_t: the point is the swarm's Q and W (host kernel against
    // tensor formula) along the rollout.
    check_fixed_batch(&run, 4, 26, &devices, "swarm50");
    std::fs::remove_dir_all(&dir).ok();
}

// ---- training, and checkpoints across devices --------------------------------------------------

/// A small corridor config: 20 iterations, a batch redraw and a validation on the way.
const SMALL_CORRIDOR: &str = r#"
[problem]
name = "corridor"
alpha = [100.0, 10000.0, 300.0]
beta = [0.02, 0.02, 0.02]

[model]
width = 16
depth = 2

[train]
iters = 20
n_train = 128
nt = 8
nt_val = 8
lr = 0.01
lr_decay = 0.1
lr_freq = 1000
reset_to_best = true
sample_freq = 10
val_freq = 10
log_freq = 1
checkpoint_freq = 20
weight_decay = 0.0
seed = 3
certify = false
"#;

/// The training loss of each logged iteration of the run in `dir`.
fn logged_losses(dir: &Path) -> Vec<f64> {
    let path = dir.join("metrics.jsonl");
    let text = std::fs::read_to_string(&path).expect("metrics.jsonl");
    text.lines()
        .map(|line| {
            let row: serde_json::Value = serde_json::from_str(line).expect("a JSON line");
            number(&row["train"], "loss")
        })
        .collect()
}

fn train(config: &Path, out: &Path, device: &str) {
    neural_oc_ok(&[
        "train",
        "--config",
        path_str(config),
        "--out",
        path_str(out),
        "--device",
        device,
        "--quiet",
    ]);
}

/// The parameters of the run in `dir` loaded on `device`, by reference key.
fn parameters(dir: &Path, device: &Device) -> Vec<(String, Vec<f32>)> {
    let run = RunDir::open(dir).expect("the run opens");
    ReferenceModel::from_value_fn(&run.best_model(device).expect("load"))
        .into_iter()
        .map(|(k, t)| (k, t.values))
        .collect()
}

#[test]
fn training_and_checkpoints_agree_across_devices() {
    let devices = devices("training");
    if devices.is_empty() {
        return;
    }
    let dir = temp_dir("training");
    let config = dir.join("small.toml");
    std::fs::write(&config, SMALL_CORRIDOR).expect("write the config");
    let on_nd = dir.join("ndarray");
    train(&config, &on_nd, "ndarray");
    let want = logged_losses(&on_nd);
    assert_eq!(want.len(), 20, "one logged loss per iteration");
    let nd = reference();
    for (name, device) in &devices {
        let run = dir.join(name);
        train(&config, &run, name);
        let got = logged_losses(&run);
        assert_eq!(got.len(), want.len(), "{name}: logged iterations");
        let worst = got
            .iter()
            .zip(&want)
            .map(|(g, w)| (g - w).abs() / w.abs())
            .fold(0.0f64, f64::max);
        eprintln!("training on {name}: worst relative loss gap over 20 iterations {worst:.1e}");
        for (i, (g, w)) in got.iter().zip(&want).enumerate() {
            assert!(
                (g - w).abs() <= TRAIN_REL * w.abs(),
                "{name}: iteration {}: loss {g}, ndarray {w}",
                i + 1
            );
        }
        // Written on one device, read on the other: the same parameters, bit for bit, and the
        // same evaluation.
        for written in [&run, &on_nd] {
            assert_eq!(
                parameters(written, device),
                parameters(written, &nd),
                "{}: parameters read on {name} and on ndarray",
                written.display()
            );
        }
        assert_same_columns(
            &eval_json(&run, 20, name),
            &eval_json(&run, 20, "ndarray"),
            &format!("{name}'s run, on {name} against ndarray"),
        );
        assert_same_columns(
            &eval_json(&on_nd, 20, name),
            &eval_json(&on_nd, 20, "ndarray"),
            &format!("ndarray's run, on {name} against ndarray"),
        );
    }
    std::fs::remove_dir_all(&dir).ok();
}

// ---- no adapter --------------------------------------------------------------------------------

/// With the Vulkan and EGL drivers hidden (the loaders' own variables), `--device wgpu` is an
/// error that names the device and what is missing, not a panic inside wgpu.
#[test]
fn wgpu_without_a_driver_is_a_clear_error() {
    if !available_devices().contains(&"wgpu") {
        eprintln!("no adapter: skipped: wgpu is not compiled in");
        return;
    }
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_neural-oc"))
        .args([
            "eval",
            "--checkpoint",
            path_str(&shipped_corridor()),
            "--nt",
            "2",
            "--json",
        ])
        .args(["--device", "wgpu"])
        .env("VK_ICD_FILENAMES", "/nonexistent/vulkan-icd.json")
        .env("VK_DRIVER_FILES", "/nonexistent/vulkan-icd.json")
        .env(
            "__EGL_VENDOR_LIBRARY_FILENAMES",
            "/nonexistent/egl-vendor.json",
        )
        .output()
        .expect("run neural-oc");
    let stderr = String::from_utf8_lossy(&out.stderr);
    if out.status.success() {
        // An adapter the loaders' variables do not hide (a driver found another way): the
        // error cannot be provoked here, so check what that adapter computes instead.
        let got: serde_json::Value =
            serde_json::from_str(String::from_utf8_lossy(&out.stdout).trim())
                .expect("eval --json prints one JSON object");
        assert_same_columns(
            &got,
            &eval_json(&shipped_corridor(), 2, "ndarray"),
            "wgpu with the drivers hidden",
        );
        eprintln!(
            "no adapter: SKIPPED the no-driver error: wgpu still found an adapter with the \
             drivers hidden (its columns were checked against ndarray's instead)"
        );
        return;
    }
    assert!(
        !stderr.contains("panicked"),
        "a panic, not an error: {stderr}"
    );
    assert!(
        stderr.contains("device `wgpu` is compiled in but cannot run here")
            && stderr.contains("Vulkan driver"),
        "{stderr}"
    );
}
