//! The reference's further scenarios (SPEC §5.3), imported from the authors' pretrained weights
//! and evaluated from x₀ with n_t = 50 in evaluation mode with the files' multipliers.
//!
//! - `swap2`: ℓ + G = 470.9802, ℓ 470.9368, G 0.0434 (the reference code's own evaluation,
//!   given in `../shared/reference/README.md`), ∫Q = ∫W = 0.
//! - `swap12`: no number is given. Ours, 1116.7138 (ℓ 1116.0363, G 0.6775), is pinned here: the
//!   scenario has no obstacle (Q ≡ 0) and the certificate keeps every pair above 2r along the
//!   whole path, so the reference's W (whose only difference from ours, dropping terms that
//!   round to exactly 1, needs two coincident agents) is 0 too, and ℓ + G is ∫½|∇ₓΦ|² + G along
//!   the same RK4 path that reproduces the corridor (62.1864), the swarm (1596.8814) and swap2
//!   (470.9802) to 1e-6 relative; the scenario data are the reference's `initProb.py` lists.
//! - `singlequad` (the quadcopter, d = 12): ℓ + G = 2184.9154 is given (the reference code's own
//!   evaluation). The other columns are pinned to ours, and they are the reference's for these
//!   reasons, read off its `OCflow.py` and `Quadcopter.py`: the RK4 of the augmented state
//!   (z, ℓ, c_HJt, ∫Q, ∫W) is the one that reproduces the corridor, the swarm and swap2, and
//!   here reproduces ℓ + G to 4e-7; G is α₁·½|z(T) − y|² (the reference's `cG` times `alph[0]`,
//!   as in the ℓ + G it reports); HJfin = |Φ(T) − α₁ cG| and HJgrad = Σ|∇ₓΦ(T) − α₁(z − y)| are
//!   the same final-time formulas as for every other problem; HJt integrates |∂ₜΦ − H| with the
//!   reference's H = −L − p·f (its `calcLHQW` for one quadcopter, L including the constant 2),
//!   which the unit test `singlequad_hamiltonian_is_the_reference_formula` checks against that
//!   formula written out; and ∫Q = ∫W = 0 because its `calcQ` (no obstacle) and `calcW` (one
//!   agent) return zeros. ℓ alone then follows from ℓ + G − G.
//!
//! Tests that read `../shared/reference/neuraloc-pretrained/` skip (and say where they looked)
//! when it is absent, as in a fresh clone, except under `CI=true`, where absence fails them.

mod common;
use common::{import_weights, neural_oc_ok, path_str, reference_file, temp_dir};

fn number(report: &serde_json::Value, key: &str) -> f64 {
    report[key]
        .as_f64()
        .unwrap_or_else(|| panic!("no number `{key}` in {report}"))
}

/// Imports `name`'s reference weights and evaluates them from x₀ with n_t = 50.
fn evaluate(name: &str) -> Option<serde_json::Value> {
    evaluate_file(name, "safetensors")
}

/// Imports `name.ext` and evaluates it from x₀ with n_t = 50.
fn evaluate_file(name: &str, ext: &str) -> Option<serde_json::Value> {
    let weights = reference_file(&format!("{name}.{ext}"))?;
    let dir = temp_dir(&format!("{name}-{ext}"));
    let run = dir.join("run");
    import_weights(&weights, &run);
    let stdout = neural_oc_ok(&[
        "eval",
        "--checkpoint",
        path_str(&run),
        "--nt",
        "50",
        "--json",
    ]);
    let config = std::fs::read_to_string(run.join("config.toml")).expect("config.toml");
    assert!(config.contains(&format!("name = \"{name}\"")), "{config}");
    std::fs::remove_dir_all(&dir).ok();
    Some(serde_json::from_str(stdout.trim()).expect("eval --json prints one JSON object"))
}

fn assert_rel(report: &serde_json::Value, key: &str, want: f64, rel: f64) {
    let got = number(report, key);
    assert!(
        (got - want).abs() <= rel * want.abs(),
        "{key} = {got}, want {want} (±{rel} relative): {report}"
    );
}

#[test]
fn swap2_reproduces_the_reference_evaluation() {
    let Some(r) = evaluate("swap2") else {
        return;
    };
    assert_rel(&r, "l_plus_G", 470.9802, 1e-4);
    assert_rel(&r, "l", 470.9368, 1e-4);
    assert!((number(&r, "G") - 0.0434).abs() < 1e-4, "{r}");
    assert_eq!(number(&r, "Q"), 0.0, "∫Q: {r}");
    assert_eq!(number(&r, "W"), 0.0, "∫W: {r}");
    // The hard discs: no agent centre inside them, no pair closer than 2r, on the fine grid.
    assert_eq!(number(&r, "max_obstacle_penetration"), 0.0, "{r}");
    assert!(number(&r, "min_pair_distance_over_2r") > 1.0, "{r}");
}

#[test]
fn swap12_reproduces_its_pinned_evaluation() {
    let Some(r) = evaluate("swap12") else {
        return;
    };
    assert_rel(&r, "l_plus_G", 1116.7138, 1e-4);
    assert_rel(&r, "l", 1116.0363, 1e-4);
    assert_rel(&r, "G", 0.6775, 1e-3);
    assert_rel(&r, "HJt", 662.2635, 1e-4);
    assert_rel(&r, "HJfin", 450.1127, 1e-4);
    assert_rel(&r, "HJgrad", 22.9556, 1e-4);
    assert_eq!(number(&r, "Q"), 0.0, "∫Q: {r}");
    assert_eq!(number(&r, "W"), 0.0, "∫W: {r}");
    assert!(number(&r, "min_pair_distance_over_2r") > 1.0, "{r}");
}

#[test]
fn singlequad_reproduces_the_reference_evaluation() {
    for ext in ["safetensors", "pth"] {
        let Some(r) = evaluate_file("singlequad", ext) else {
            return;
        };
        assert_rel(&r, "l_plus_G", 2184.9154, 1e-5);
        assert_rel(&r, "l", 2122.0181, 1e-5);
        assert_rel(&r, "G", 62.8964, 1e-4);
        assert_rel(&r, "HJt", 650.6106, 1e-4);
        assert_rel(&r, "HJfin", 730.9971, 1e-4);
        assert_rel(&r, "HJgrad", 2202.6711, 1e-4);
        assert_eq!(number(&r, "Q"), 0.0, "∫Q: {r}");
        assert_eq!(number(&r, "W"), 0.0, "∫W: {r}");
    }
}
