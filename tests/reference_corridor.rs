//! Interop with the reference implementation (issue 3): its published corridor weights, imported
//! from safetensors and from its own `.pth` checkpoint, evaluate to the numbers it reports
//! (`../shared/reference/README.md`); export then import gives back identical parameters; bad
//! files are errors that say what is wrong.
//!
//! Tests that read `../shared/reference/neuraloc-pretrained/` skip (and say where they looked)
//! when it is absent, as in a fresh clone, except under `CI=true`, where absence fails them.

mod common;
use common::{import_weights, neural_oc_err, neural_oc_ok, path_str, reference_file, temp_dir};

use std::collections::BTreeMap;
use std::path::Path;

use burn::tensor::Device;
use neural_oc::device::device_by_name;
use neural_oc::eval::{EvalReport, evaluate};
use neural_oc::interop::{
    ImportOptions, ReferenceModel, ReferenceTensor, SETTING_KEYS, export_run, import_run,
    imported_config, read_pth, read_safetensors, write_safetensors,
};
use neural_oc::problem::scenario::canonical_name;
use neural_oc::problem::{Multipliers, problem_names};
use neural_oc::tensor_io::matrix;
use neural_oc::train::RunDir;
use neural_oc::value_fn::ValueFnConfig;

/// ℓ + G, ℓ and G of the reference's corridor weights from x₀ with n_t = 50 (its README).
const PUBLISHED: [(&str, f64); 3] = [("l_plus_G", 62.1864), ("l", 61.9812), ("G", 0.2052)];

/// The corridor's multipliers in the reference's metadata.
const CORRIDOR_ALPH: [f32; 6] = [100.0, 10_000.0, 300.0, 0.02, 0.02, 0.02];

fn device() -> Device {
    device_by_name("ndarray").expect("ndarray is compiled in")
}

/// `neural-oc eval --checkpoint run --nt 50 --json`, parsed.
fn eval_json(run: &Path) -> serde_json::Value {
    let stdout = neural_oc_ok(&[
        "eval",
        "--checkpoint",
        path_str(run),
        "--nt",
        "50",
        "--json",
    ]);
    serde_json::from_str(stdout.trim()).expect("eval --json prints one JSON object")
}

/// Checks ℓ + G, ℓ and G against the published values: within 1e-4 relative, plus half a unit
/// of the fourth decimal they are published with (G = 0.2052 is itself rounded by up to 2.4e-4
/// relative).
fn assert_published(report: &serde_json::Value, what: &str) {
    for (key, published) in PUBLISHED {
        let found = report[key]
            .as_f64()
            .unwrap_or_else(|| panic!("{what}: no number `{key}` in {report}"));
        let tolerance = 1e-4 * published.abs() + 0.5e-4;
        assert!(
            (found - published).abs() <= tolerance,
            "{what}: {key} = {found}, published {published} (tolerance {tolerance:e})"
        );
    }
    let (lg, l, g) = (
        report["l_plus_G"].as_f64().unwrap_or(f64::NAN),
        report["l"].as_f64().unwrap_or(f64::NAN),
        report["G"].as_f64().unwrap_or(f64::NAN),
    );
    assert!(
        (lg - (l + g)).abs() <= 1e-4 * lg.abs(),
        "{what}: ℓ + G ≠ ℓ + G"
    );
}

/// Evaluates the best Φ of `run` from the problem's x₀ with n_t = 50, through the library.
fn eval_library(run: &RunDir, device: &Device) -> EvalReport {
    let problem = run.problem().expect("the run's problem");
    let d = problem.state_dim();
    let value_fn = run.best_model(device).expect("the run's best model");
    let x0 = matrix(problem.initial_state().to_vec(), 1, d, device);
    evaluate(&value_fn, problem.as_ref(), x0, 50, 0.0)
}

/// Asserts that two sets of tensors have the same keys, shapes and bit-identical values.
fn assert_bit_identical(
    a: &BTreeMap<String, ReferenceTensor>,
    b: &BTreeMap<String, ReferenceTensor>,
    what: &str,
) {
    assert_eq!(
        a.keys().collect::<Vec<_>>(),
        b.keys().collect::<Vec<_>>(),
        "{what}: keys"
    );
    for (key, ta) in a {
        let tb = &b[key];
        assert_eq!(ta.shape, tb.shape, "{what}: shape of `{key}`");
        let bits = |t: &ReferenceTensor| t.values.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(ta), bits(tb), "{what}: values of `{key}`");
    }
}

/// The reference corridor settings as its metadata spells them.
fn corridor_settings() -> BTreeMap<String, String> {
    [
        ("data", "softcorridor"),
        ("m", "8"),
        ("nTh", "3"),
        ("alph", "[100.0, 10000.0, 300.0, 0.02, 0.02, 0.02]"),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v.to_string()))
    .collect()
}

/// A freshly initialised corridor Φ (d = 4, m = 8, n_th = 3) in the reference's layout, so that
/// the tests of this file that need no reference file run everywhere.
fn fresh_corridor_tensors(seed: u64) -> BTreeMap<String, ReferenceTensor> {
    let config = ValueFnConfig {
        d: 4,
        m: 8,
        n_th: 3,
    };
    ReferenceModel::from_value_fn(&config.init(seed, &device()))
}

/// The message of the error `import_run` gives for these tensors and settings.
fn import_error(
    name: &str,
    tensors: BTreeMap<String, ReferenceTensor>,
    settings: BTreeMap<String, String>,
    options: &ImportOptions,
) -> String {
    let dir = temp_dir(name);
    let file = dir.join("weights.safetensors");
    write_safetensors(&file, &tensors, &settings).expect("write the test file");
    let model = read_safetensors(&file).expect("read the test file back");
    let err = import_run(&model, options, &dir.join("run"), &device())
        .map(|_| ())
        .expect_err("the import must fail")
        .to_string();
    std::fs::remove_dir_all(&dir).ok();
    err
}

// ---- acceptance ------------------------------------------------------------------------------

#[test]
fn imported_safetensors_reproduce_the_published_corridor_costs() {
    let Some(weights) = reference_file("softcorridor.safetensors") else {
        return;
    };
    let dir = temp_dir("accept-safetensors");
    let run = dir.join("ref-corridor");
    import_weights(&weights, &run);
    assert_published(&eval_json(&run), "softcorridor.safetensors");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn imported_pth_reproduces_the_published_corridor_costs() {
    let Some(weights) = reference_file("softcorridor.pth") else {
        return;
    };
    let dir = temp_dir("accept-pth");
    // The settings come from the pickled `args`: no --problem or --alph needed.
    let run = dir.join("from-args");
    import_weights(&weights, &run);
    let from_args = eval_json(&run);
    assert_published(&from_args, "softcorridor.pth");
    // Given explicitly, the same settings give the same numbers.
    let run = dir.join("from-flags");
    neural_oc_ok(&[
        "import",
        "--weights",
        path_str(&weights),
        "--out",
        path_str(&run),
        "--problem",
        "softcorridor",
        "--alph",
        "100,10000,300,0.02,0.02,0.02",
    ]);
    assert_eq!(eval_json(&run), from_args);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn pth_and_safetensors_of_every_reference_model_agree() {
    for name in ["softcorridor", "swarm50", "swap2", "swap12", "singlequad"] {
        let (Some(pth), Some(st)) = (
            reference_file(&format!("{name}.pth")),
            reference_file(&format!("{name}.safetensors")),
        ) else {
            continue;
        };
        let from_pth = read_pth(&pth).expect("read the .pth");
        let from_st = read_safetensors(&st).expect("read the .safetensors");
        assert_bit_identical(&from_pth.tensors, &from_st.tensors, name);
        // The pickled args give the metadata the safetensors file carries.
        assert_eq!(from_pth.settings, from_st.settings, "{name}: settings");
        assert_eq!(
            from_pth
                .settings
                .keys()
                .map(String::as_str)
                .collect::<Vec<_>>(),
            {
                let mut keys = SETTING_KEYS.to_vec();
                keys.sort();
                keys
            },
            "{name}: every setting is read"
        );
        assert_eq!(from_pth.problem_name(), Some(name));
    }
}

// ---- round trip ------------------------------------------------------------------------------

#[test]
fn export_then_import_of_the_reference_corridor_is_identical() {
    let Some(weights) = reference_file("softcorridor.safetensors") else {
        return;
    };
    let device = device();
    let dir = temp_dir("roundtrip-reference");
    let original = read_safetensors(&weights).expect("read the reference");
    let first = import_run(
        &original,
        &ImportOptions::default(),
        &dir.join("a"),
        &device,
    )
    .expect("import the reference");
    let exported = dir.join("exported.safetensors");
    export_run(&first, &exported, &device).expect("export");

    let again = read_safetensors(&exported).expect("read the export");
    for key in ["data", "m", "nTh", "alph"] {
        assert_eq!(
            again.settings.get(key),
            original.settings.get(key),
            "exported metadata `{key}`"
        );
    }
    assert_eq!(
        again.multipliers().expect("readable alph"),
        Some(Multipliers::from_array(CORRIDOR_ALPH))
    );
    assert_bit_identical(&original.tensors, &again.tensors, "file → export");

    let second = import_run(&again, &ImportOptions::default(), &dir.join("b"), &device)
        .expect("import the export");
    let params =
        |run: &RunDir| ReferenceModel::from_value_fn(&run.best_model(&device).expect("best model"));
    assert_bit_identical(
        &params(&first),
        &params(&second),
        "import → export → import",
    );
    assert_bit_identical(&original.tensors, &params(&second), "file → run");
    assert_eq!(
        eval_library(&first, &device),
        eval_library(&second, &device)
    );
    // And from the command line, the re-imported run still gives the published numbers.
    assert_published(&eval_json(&dir.join("b")), "re-imported export");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn export_then_import_of_a_fresh_value_fn_is_identical() {
    let device = device();
    let dir = temp_dir("roundtrip-fresh");
    let tensors = fresh_corridor_tensors(7);
    let file = dir.join("fresh.safetensors");
    write_safetensors(&file, &tensors, &corridor_settings()).expect("write");
    let model = read_safetensors(&file).expect("read");
    let first =
        import_run(&model, &ImportOptions::default(), &dir.join("a"), &device).expect("import");
    let exported = dir.join("exported.safetensors");
    neural_oc_ok(&[
        "export",
        "--checkpoint",
        path_str(&dir.join("a")),
        "--out",
        path_str(&exported),
    ]);
    let again = read_safetensors(&exported).expect("read the export");
    assert_eq!(again.problem_name(), Some("softcorridor"));
    assert_eq!(again.settings.get("m").map(String::as_str), Some("8"));
    assert_eq!(again.settings.get("nTh").map(String::as_str), Some("3"));
    assert_eq!(
        again.multipliers().expect("readable alph"),
        Some(Multipliers::from_array(CORRIDOR_ALPH))
    );
    let second =
        import_run(&again, &ImportOptions::default(), &dir.join("b"), &device).expect("import");
    let best =
        |run: &RunDir| ReferenceModel::from_value_fn(&run.best_model(&device).expect("best model"));
    assert_bit_identical(&tensors, &best(&first), "tensors → run");
    assert_bit_identical(&best(&first), &best(&second), "import → export → import");
    assert_eq!(
        eval_library(&first, &device),
        eval_library(&second, &device)
    );
    std::fs::remove_dir_all(&dir).ok();
}

// ---- errors ----------------------------------------------------------------------------------

#[test]
fn a_text_file_is_not_a_safetensors_file() {
    let dir = temp_dir("not-safetensors");
    let file = dir.join("notes.safetensors");
    std::fs::write(&file, "these are not weights\n").expect("write");
    let err = neural_oc_err(&[
        "import",
        "--weights",
        path_str(&file),
        "--out",
        path_str(&dir.join("run")),
    ]);
    assert!(err.contains("not a safetensors file"), "{err}");
    assert!(err.contains("notes.safetensors"), "{err}");
    assert!(!dir.join("run").exists(), "nothing is written");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_text_file_is_not_a_pth_file() {
    let dir = temp_dir("not-pth");
    let file = dir.join("notes.pth");
    std::fs::write(&file, "these are not weights\n").expect("write");
    let err = read_pth(&file).expect_err("a text file").to_string();
    assert!(err.contains("not a PyTorch checkpoint"), "{err}");
    assert!(err.contains("notes.pth"), "{err}");
    let err = neural_oc_err(&[
        "import",
        "--weights",
        path_str(&dir.join("weights.npz")),
        "--out",
        path_str(&dir.join("run")),
    ]);
    assert!(
        err.contains("unsupported weights file; expected .safetensors, .pth or .pt"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_missing_key_is_named() {
    let mut tensors = fresh_corridor_tensors(1);
    tensors.remove("c.bias");
    let err = import_error(
        "missing-key",
        tensors,
        corridor_settings(),
        &ImportOptions::default(),
    );
    assert!(err.contains("missing key `c.bias`"), "{err}");
}

#[test]
fn a_wrong_shape_names_the_key_and_both_shapes() {
    let mut tensors = fresh_corridor_tensors(2);
    // A is [r, d+1] = [5, 5] for the corridor; give it one column too many.
    tensors.insert(
        "A".to_string(),
        ReferenceTensor {
            shape: vec![5, 6],
            values: vec![0.0; 30],
        },
    );
    let err = import_error(
        "wrong-shape",
        tensors,
        corridor_settings(),
        &ImportOptions::default(),
    );
    assert!(err.contains("key `A`"), "{err}");
    assert!(err.contains("[5, 6]"), "found shape: {err}");
    assert!(err.contains("expected [5, 5]"), "expected shape: {err}");
}

#[test]
fn a_problem_not_implemented_lists_the_implemented_ones() {
    let mut settings = corridor_settings();
    settings.insert("data".to_string(), "no_such_problem".to_string());
    let err = import_error(
        "unknown-problem",
        fresh_corridor_tensors(3),
        settings,
        &ImportOptions::default(),
    );
    assert!(err.contains("unknown problem `no_such_problem`"), "{err}");
    assert!(
        err.contains(&format!("implemented: {}", problem_names().join(", "))),
        "{err}"
    );
    // A real reference model whose problem is not implemented yet, from the command line.
    let Some(name) = ["swap2", "swap12", "singlequad", "swarm50"]
        .into_iter()
        .find(|name| canonical_name(name).is_none())
    else {
        eprintln!("every reference problem is implemented; the command-line case is moot");
        return;
    };
    let Some(weights) = reference_file(&format!("{name}.safetensors")) else {
        return;
    };
    let dir = temp_dir("unknown-problem-cli");
    let err = neural_oc_err(&[
        "import",
        "--weights",
        path_str(&weights),
        "--out",
        path_str(&dir.join("run")),
    ]);
    assert!(err.contains(&format!("unknown problem `{name}`")), "{err}");
    assert!(
        err.contains(&format!("implemented: {}", problem_names().join(", "))),
        "{err}"
    );
    assert!(!dir.join("run").exists(), "nothing is written");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn missing_metadata_says_what_to_pass() {
    let tensors = fresh_corridor_tensors(4);
    let no_problem = import_error(
        "no-metadata",
        tensors.clone(),
        BTreeMap::new(),
        &ImportOptions::default(),
    );
    assert!(no_problem.contains("pass --problem NAME"), "{no_problem}");
    assert!(no_problem.contains("corridor"), "{no_problem}");

    // With the problem given, the multipliers are still asked for.
    let with_problem = ImportOptions {
        problem: Some("corridor".to_string()),
        multipliers: None,
    };
    let no_alph = import_error("no-alph", tensors.clone(), BTreeMap::new(), &with_problem);
    assert!(
        no_alph.contains("pass --alph a1,a2,a3,b1,b2,b3"),
        "{no_alph}"
    );
    let mut only_data = BTreeMap::new();
    only_data.insert("data".to_string(), "softcorridor".to_string());
    let no_alph = import_error(
        "only-data",
        tensors.clone(),
        only_data,
        &ImportOptions::default(),
    );
    assert!(
        no_alph.contains("pass --alph a1,a2,a3,b1,b2,b3"),
        "{no_alph}"
    );

    // Both given: the import goes through, with what was given.
    let model = ReferenceModel {
        source: "test".to_string(),
        tensors,
        settings: BTreeMap::new(),
        unused: BTreeMap::new(),
    };
    let both = ImportOptions {
        problem: Some("softcorridor".to_string()),
        multipliers: Some(Multipliers::from_array(CORRIDOR_ALPH)),
    };
    let config = imported_config(&model, &both).expect("problem and multipliers given");
    assert_eq!(config.problem.name, "corridor");
    assert_eq!(config.problem.alpha, Some([100.0, 10_000.0, 300.0]));
    assert_eq!(config.problem.beta, Some([0.02, 0.02, 0.02]));
    assert_eq!((config.model.width, config.model.depth), (8, 3));
}
