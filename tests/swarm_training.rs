//! A tiny swarm trains end to end through the binary (the 60-minute recipe does not run in CI),
//! and the swarm's host kernels train exactly what the tensor formulas train.

mod common;

use std::path::Path;
use std::process::Command;

use common::{neural_oc_ok, path_str, temp_dir};

const TINY_SWARM: &str = r#"
[problem]
name = "swarm50"

[model]
width = 16
depth = 2

[train]
iters = 4
n_train = 12
nt = 4
nt_val = 6
lr = 0.001
lr_decay = 0.5
lr_freq = 2
sample_freq = 2
val_freq = 2
log_freq = 1
checkpoint_freq = 2
seed = 1
certify = false
"#;

/// The training loss of every iteration, from a run's metrics file.
fn train_losses(run: &Path) -> Vec<f64> {
    let text = std::fs::read_to_string(run.join("metrics.jsonl")).expect("metrics file");
    text.lines()
        .filter_map(|line| {
            let row: serde_json::Value = serde_json::from_str(line).expect("a JSON line");
            row["train"]["loss"].as_f64()
        })
        .collect()
}

#[test]
fn a_tiny_swarm_trains_and_evaluates_with_its_certificate() {
    let dir = temp_dir("tiny");
    let config = dir.join("tiny.toml");
    std::fs::write(&config, TINY_SWARM).unwrap();
    let run = dir.join("run");
    neural_oc_ok(&[
        "train",
        "--config",
        path_str(&config),
        "--out",
        path_str(&run),
    ]);
    let losses = train_losses(&run);
    assert_eq!(losses.len(), 4, "one logged loss per iteration");
    assert!(
        losses.iter().all(|l| l.is_finite() && *l > 0.0),
        "{losses:?}"
    );

    let json = neural_oc_ok(&[
        "eval",
        "--checkpoint",
        path_str(&run),
        "--nt",
        "8",
        "--json",
    ]);
    let report: serde_json::Value = serde_json::from_str(json.trim()).expect("one JSON object");
    for key in [
        "l_plus_G",
        "Q",
        "W",
        "min_pair_distance_over_2r",
        "max_obstacle_penetration",
    ] {
        let v = report[key].as_f64().unwrap_or(f64::NAN);
        assert!(v.is_finite() && v >= 0.0, "{key} = {v} in {json}");
    }
}

#[test]
fn host_kernels_train_what_the_tensor_formulas_train() {
    let dir = temp_dir("paths");
    let config = dir.join("tiny.toml");
    std::fs::write(&config, TINY_SWARM).unwrap();
    let losses = |tensor_path: bool| {
        let run = dir.join(if tensor_path { "tensor" } else { "kernel" });
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_neural-oc"));
        cmd.args([
            "train",
            "--config",
            path_str(&config),
            "--out",
            path_str(&run),
        ]);
        cmd.env("NEURAL_OC_TENSOR_PATH", if tensor_path { "1" } else { "0" });
        let out = cmd.output().expect("run neural-oc");
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        train_losses(&run)
    };
    let (kernel, tensor) = (losses(false), losses(true));
    assert_eq!(kernel.len(), tensor.len());
    for (i, (k, t)) in kernel.iter().zip(&tensor).enumerate() {
        assert!(
            (k - t).abs() <= 1e-4 * t.abs(),
            "iteration {}: loss {k} with the host kernels, {t} with the tensor formulas",
            i + 1
        );
    }
}
