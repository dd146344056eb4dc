//! The paper's baseline, shocks and Table I from the command line (issue 4): `baseline`,
//! `eval --shock` and `compare`.
//!
//! Tests that read `../shared/reference/neuraloc-pretrained/` skip (and say where they looked)
//! when it is absent, as in a fresh clone, except under `CI=true`, where absence fails them.

mod common;
use common::{neural_oc_err, neural_oc_ok, temp_dir};

use std::path::{Path, PathBuf};

use serde_json::Value;

/// The paper's baseline value for the corridor from x₀ (Table I).
const PAPER_BASELINE: f64 = 61.33;
/// ℓ + G of the reference's corridor weights from x₀ with n_t = 50 (its README).
const REFERENCE_NN: f64 = 62.1864;
const MINOR: &str = "0.1:-0.2,-0.7,0,-0.6";

fn json(args: &[&str]) -> Value {
    let stdout = neural_oc_ok(args);
    serde_json::from_str(stdout.trim()).expect("one JSON object")
}

fn corridor_config() -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("configs/corridor.toml")
        .to_string_lossy()
        .into_owned()
}

/// The reference's corridor weights imported into a fresh run directory, or `None` (after
/// saying so) when the file is absent outside CI.
fn reference_run(name: &str) -> Option<PathBuf> {
    let weights = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/reference/neuraloc-pretrained/softcorridor.safetensors");
    if !weights.is_file() {
        if std::env::var("CI").as_deref() == Ok("true") {
            panic!(
                "CI=true but the reference file {} is absent",
                weights.display()
            );
        }
        eprintln!(
            "skipped: the reference file is absent (looked for {})",
            weights.display()
        );
        return None;
    }
    let run = temp_dir(name).join("run");
    let (w, r) = (weights.to_string_lossy(), run.to_string_lossy());
    neural_oc_ok(&["import", "--weights", &w, "--out", &r]);
    Some(run)
}

fn number(v: &Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("`{key}` is not a number in {v}"))
}

#[test]
fn baseline_json_reaches_the_papers_value_from_x0() {
    let v = json(&["baseline", "--config", &corridor_config(), "--json"]);
    for key in ["l_plus_G", "l", "G", "iterations", "seconds", "status"] {
        assert!(v.get(key).is_some(), "missing `{key}` in {v}");
    }
    let value = number(&v, "l_plus_G");
    assert!(value <= PAPER_BASELINE, "ℓ + G = {value}");
    assert!((number(&v, "l") + number(&v, "G") - value).abs() < 1e-9);
    assert_eq!(v["status"], "converged", "{v}");
    assert!(number(&v, "iterations") >= 1.0);
}

#[test]
fn baseline_writes_its_solution_from_an_explicit_start() {
    let dir = temp_dir("explicit");
    let out = dir.join("solution.json");
    let out_s = out.to_string_lossy();
    let args = [
        "baseline",
        "--config",
        &corridor_config(),
        "--t0",
        "0.1",
        "--x0",
        "-1.8,-2.7,1.3,-2.5",
        "--nt",
        "20",
        "--out",
        &out_s,
    ];
    let table = neural_oc_ok(&args);
    assert!(table.contains("[0.1, 1], 20 Euler steps"), "{table}");
    let solution: Value =
        serde_json::from_str(&std::fs::read_to_string(&out).expect("written")).expect("JSON");
    let times = solution["times"].as_array().expect("times");
    let states = solution["states"].as_array().expect("states");
    let controls = solution["controls"].as_array().expect("controls");
    assert_eq!((times.len(), states.len(), controls.len()), (21, 21, 20));
    assert!((times[0].as_f64().expect("t") - 0.1).abs() < 1e-6);
    assert_eq!(states[0], serde_json::json!([-1.8, -2.7, 1.3, -2.5]));
    assert!(solution["l_plus_G"].as_f64().is_some());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn baseline_options_that_need_a_network_say_so() {
    let config = corridor_config();
    let err = neural_oc_err(&["baseline", "--config", &config, "--shock", MINOR]);
    assert!(
        err.contains("--checkpoint") && err.contains("--t0"),
        "{err}"
    );
    let err = neural_oc_err(&["baseline", "--config", &config, "--warm-start"]);
    assert!(err.contains("--checkpoint"), "{err}");
    let err = neural_oc_err(&["baseline", "--config", &config, "--x0", "1,2,3"]);
    assert!(err.contains("--x0") && err.contains("expected 4"), "{err}");
    let err = neural_oc_err(&["baseline"]);
    assert!(
        err.contains("--config") || err.contains("--checkpoint"),
        "{err}"
    );
}

#[test]
fn compare_eval_shock_and_baseline_shock_agree_on_the_reference_model() {
    let Some(run) = reference_run("compare") else {
        return;
    };
    let run_s = run.to_string_lossy().into_owned();
    let out = run.parent().expect("temp dir").join("table");
    let out_s = out.to_string_lossy().into_owned();
    let v = json(&["compare", "--checkpoint", &run_s, "--json", "--out", &out_s]);
    let rows = v["rows"].as_array().expect("rows");
    assert_eq!(rows.len(), 6);
    let row = |scenario: &str, method: &str| {
        rows.iter()
            .find(|r| r["scenario"] == scenario && r["method"] == method)
            .unwrap_or_else(|| panic!("no row {scenario} / {method}"))
    };
    for r in rows {
        for key in ["scenario", "method", "l_plus_G", "l", "G", "seconds"] {
            assert!(r.get(key).is_some(), "missing `{key}` in {r}");
        }
    }
    // No shock: the NN is the reference's published number, the baseline beats the paper's.
    let nn = number(row("no shock", "NN"), "l_plus_G");
    assert!((nn - REFERENCE_NN).abs() < 1e-3, "NN {nn}");
    let baseline = number(row("no shock", "baseline"), "l_plus_G");
    assert!(baseline <= PAPER_BASELINE, "baseline {baseline}");
    // After either shock the re-solved baseline is no worse than the network.
    for scenario in ["minor shock |ξ| = 0.94", "major shock |ξ| = 6.2"] {
        let (nn, bl) = (row(scenario, "NN"), row(scenario, "baseline"));
        assert!(
            number(bl, "l_plus_G") <= number(nn, "l_plus_G"),
            "{scenario}"
        );
    }

    // `eval --shock` reports the NN row of the minor shock, `baseline --shock` its baseline row.
    let e = json(&["eval", "--checkpoint", &run_s, "--shock", MINOR, "--json"]);
    let nn = row("minor shock |ξ| = 0.94", "NN");
    for key in ["l_plus_G", "l", "G"] {
        assert!(
            (number(&e, key) - number(nn, key)).abs() < 1e-9,
            "{key}: {e} vs {nn}"
        );
    }
    for key in ["HJt", "HJfin", "HJgrad", "Q", "W"] {
        assert!(e.get(key).is_some(), "eval --shock lacks `{key}`");
    }
    let b = json(&[
        "baseline",
        "--checkpoint",
        &run_s,
        "--shock",
        MINOR,
        "--json",
    ]);
    let bl = row("minor shock |ξ| = 0.94", "baseline");
    for key in ["l_plus_G", "l", "G", "iterations"] {
        assert_eq!(b[key], bl[key], "{key}: {b} vs {bl}");
    }

    // The files for the table and the figures.
    let table = std::fs::read_to_string(out.join("table.md")).expect("table.md");
    assert_eq!(table.lines().count(), 8, "{table}");
    let results: Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("results.json")).expect("results.json"),
    )
    .expect("JSON");
    assert_eq!(results["rows"], v["rows"]);
    let file: Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("trajectories.json")).expect("trajectories.json"),
    )
    .expect("JSON");
    let trajectories = file["trajectories"].as_array().expect("trajectories");
    assert_eq!(trajectories.len(), 6);
    let first = &trajectories[0];
    assert_eq!(first["times"].as_array().expect("times").len(), 51);
    assert_eq!(first["shock"], Value::Null);
    let minor = &trajectories[2];
    assert_eq!(minor["method"], "NN");
    assert_eq!(minor["times"].as_array().expect("times").len(), 47);
    assert!((minor["shock"]["time"].as_f64().expect("time") - 0.1).abs() < 1e-6);
    let _ = std::fs::remove_dir_all(run.parent().expect("temp dir"));
}

#[test]
fn the_warm_start_also_reaches_the_papers_value() {
    let Some(run) = reference_run("warm") else {
        return;
    };
    let run_s = run.to_string_lossy();
    let v = json(&["baseline", "--checkpoint", &run_s, "--warm-start", "--json"]);
    let value = number(&v, "l_plus_G");
    assert!(value <= PAPER_BASELINE, "warm-started ℓ + G = {value}");
    let _ = std::fs::remove_dir_all(run.parent().expect("temp dir"));
}
