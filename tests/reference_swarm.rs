//! The reference check of the swarm (issue 5, SPEC §5.2): the authors' published `swarm50`
//! weights, imported and evaluated from x₀ with n_t = 80 in evaluation mode, give
//! ℓ + G = 1596.8814 (within 1e-6 relative: ours is 1596.88174, 2e-7 off) with ∫Q = ∫W = 0, and the collision certificate of
//! that rollout finds no agents closer than 2r and no agent inside an obstacle.
//!
//! 1596.88 is not a number printed in the paper: it is what the reference implementation
//! computes for these weights (its own evaluation of the published model), so this checks
//! that our import and rollout agree with the reference code, not with a published table.
//!
//! Tests that read `../shared/reference/neuraloc-pretrained/` skip (and say where they looked)
//! when it is absent, as in a fresh clone, except under `CI=true`, where absence fails them.

mod common;
use common::{import_weights, neural_oc_ok, path_str, reference_file, temp_dir};

/// ℓ + G of the published swarm weights from x₀, n_t = 80, as the reference implementation
/// evaluates them (not a value from the paper).
const REFERENCE_CODE_L_PLUS_G: f64 = 1596.8814;

fn number(report: &serde_json::Value, key: &str) -> f64 {
    report[key]
        .as_f64()
        .unwrap_or_else(|| panic!("no number `{key}` in {report}"))
}

#[test]
fn imported_swarm_reproduces_the_reference_codes_cost_without_collisions() {
    let Some(weights) = reference_file("swarm50.safetensors") else {
        return;
    };
    let dir = temp_dir("accept");
    let run = dir.join("ref-swarm");
    import_weights(&weights, &run);
    let stdout = neural_oc_ok(&[
        "eval",
        "--checkpoint",
        path_str(&run),
        "--nt",
        "80",
        "--json",
    ]);
    let report: serde_json::Value =
        serde_json::from_str(stdout.trim()).expect("eval --json prints one JSON object");

    let lg = number(&report, "l_plus_G");
    let rel = (lg - REFERENCE_CODE_L_PLUS_G).abs() / REFERENCE_CODE_L_PLUS_G;
    assert!(
        rel <= 1e-6,
        "ℓ + G = {lg}, the reference code gives {REFERENCE_CODE_L_PLUS_G} (relative gap {rel:e})"
    );
    let (l, g) = (number(&report, "l"), number(&report, "G"));
    assert!((lg - (l + g)).abs() <= 1e-6 * lg, "ℓ + G ≠ ℓ + G: {report}");
    // The paper's claim: no agent in an obstacle and no two agents within 2r at any evaluated
    // time (every RK4 stage), exactly.
    assert_eq!(number(&report, "Q"), 0.0, "∫Q: {report}");
    assert_eq!(number(&report, "W"), 0.0, "∫W: {report}");
    // Between the grid points too (the certificate's fine grid).
    let closest = number(&report, "min_pair_distance_over_2r");
    assert!(
        (1.0..10.0).contains(&closest),
        "min pair distance / 2r = {closest}"
    );
    assert_eq!(number(&report, "max_obstacle_penetration"), 0.0, "{report}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn imported_swarm_has_the_reference_settings() {
    let Some(weights) = reference_file("swarm50.safetensors") else {
        return;
    };
    let dir = temp_dir("settings");
    let run = dir.join("ref-swarm");
    import_weights(&weights, &run);
    let run = neural_oc::train::RunDir::open(&run).expect("the imported run opens");
    let c = &run.config;
    assert_eq!(c.problem.name, "swarm50");
    // The fine-tuned model's multipliers (SPEC §4), from the file's metadata.
    assert_eq!(c.problem.alpha, Some([900.0, 1e7, 25_000.0]));
    assert_eq!(c.problem.beta, Some([0.0, 0.0, 0.0]));
    assert_eq!((c.model.width, c.model.depth), (512, 2));
    std::fs::remove_dir_all(&dir).ok();
}
