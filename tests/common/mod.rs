//! What the integration tests share: the reference material's location with its skip/CI rule,
//! temporary directories, and running the built binary.
#![allow(dead_code)] // each test crate uses a different subset

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The path of a file in `../shared/reference/neuraloc-pretrained/`, or `None` (after saying so)
/// when it is absent, as in a user's fresh clone. Under `CI=true` absence is a failure, so CI can
/// never pass without the reference checks.
pub fn reference_file(name: &str) -> Option<PathBuf> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/reference/neuraloc-pretrained")
        .join(name);
    if path.is_file() {
        return Some(path);
    }
    if std::env::var("CI").as_deref() == Ok("true") {
        panic!(
            "CI=true but the reference file {} is absent; the reference check cannot be skipped",
            path.display()
        );
    }
    eprintln!(
        "skipped: the reference file is absent (looked for {})",
        path.display()
    );
    None
}

/// A fresh, empty temporary directory for one test of this test crate.
pub fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!(
        "neural-oc-{}-{}-{name}",
        env!("CARGO_CRATE_NAME"),
        std::process::id()
    ));
    if dir.exists() {
        std::fs::remove_dir_all(&dir).expect("clear the old temp dir");
    }
    std::fs::create_dir_all(&dir).expect("create the temp dir");
    dir
}

/// Runs the built `neural-oc` with `args`.
pub fn neural_oc(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_neural-oc"))
        .args(args)
        .output()
        .expect("run neural-oc")
}

/// Runs `neural-oc` and returns its stdout, failing with its stderr.
pub fn neural_oc_ok(args: &[&str]) -> String {
    let out = neural_oc(args);
    assert!(
        out.status.success(),
        "neural-oc {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).expect("utf-8 output")
}

/// Runs `neural-oc`, expects it to fail, and returns its stderr.
pub fn neural_oc_err(args: &[&str]) -> String {
    let out = neural_oc(args);
    assert!(
        !out.status.success(),
        "neural-oc {args:?} should have failed; stdout: {}",
        String::from_utf8_lossy(&out.stdout)
    );
    String::from_utf8(out.stderr).expect("utf-8 output")
}

/// `neural-oc import --weights WEIGHTS --out RUN`, which must succeed.
pub fn import_weights(weights: &Path, run: &Path) {
    neural_oc_ok(&[
        "import",
        "--weights",
        path_str(weights),
        "--out",
        path_str(run),
    ]);
}

/// A temp path as `&str` for the command line.
pub fn path_str(path: &Path) -> &str {
    path.to_str().expect("a UTF-8 temp path")
}

/// A small corridor config as TOML (width 8, 64 samples, 4 RK4 steps, a row in `metrics.jsonl`
/// every iteration, validation every 3 and a checkpoint every `checkpoint_freq`): the real code
/// path, small enough for a test to train it for many iterations (see `docs/performance.md`,
/// "Figures that were in code comments").
pub fn small_config_toml(iters: usize, checkpoint_freq: usize) -> String {
    let mut c = neural_oc::config::RunConfig::default_corridor();
    c.model.width = 8;
    c.train.iters = iters;
    c.train.n_train = 64;
    c.train.nt = 4;
    c.train.nt_val = 4;
    c.train.lr_freq = 12;
    c.train.sample_freq = 4;
    c.train.val_freq = 3;
    c.train.log_freq = 1;
    c.train.checkpoint_freq = checkpoint_freq;
    c.train.seed = 11;
    // These runs test the schedule, checkpoints and resume; four RK4 steps of a barely trained
    // Φ do not pass the certificate, and the certify rounds would add iterations and rows.
    c.train.certify = neural_oc::config::Certify::Off;
    c.to_toml()
}

/// Writes [`small_config_toml`] to `dir/name` and returns its path.
pub fn write_small_config(dir: &Path, name: &str, iters: usize, checkpoint_freq: usize) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, small_config_toml(iters, checkpoint_freq)).expect("write the config");
    path
}

/// The last and the best parameters of the run in `dir`, as f32 bit patterns by reference key.
pub fn run_parameters(dir: &Path) -> Vec<(String, Vec<u32>)> {
    let device = neural_oc::device::device_by_name("ndarray").expect("ndarray");
    let run = neural_oc::train::RunDir::open(dir).expect("the run opens");
    let mut out = Vec::new();
    for (which, model) in [
        ("last", run.last_model(&device).expect("last model")),
        ("best", run.best_model(&device).expect("best model")),
    ] {
        for (key, t) in neural_oc::interop::ReferenceModel::from_value_fn(&model) {
            out.push((
                format!("{which}/{key}"),
                t.values.iter().map(|v| v.to_bits()).collect(),
            ));
        }
    }
    out
}

/// The `iteration` of each row of `dir/metrics.jsonl`.
pub fn metrics_iterations(dir: &Path) -> Vec<u64> {
    let text = std::fs::read_to_string(dir.join("metrics.jsonl")).unwrap_or_default();
    text.lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter_map(|v| v["iteration"].as_u64())
        .collect()
}

/// The `iteration` of `dir/state.json`, if it is there.
pub fn committed_iteration(dir: &Path) -> Option<u64> {
    let text = std::fs::read_to_string(dir.join("state.json")).ok()?;
    serde_json::from_str::<serde_json::Value>(&text).ok()?["iteration"].as_u64()
}
