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

/// A temp path as `&str` for the command line.
pub fn path_str(path: &Path) -> &str {
    path.to_str().expect("a UTF-8 temp path")
}
