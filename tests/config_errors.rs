//! Bad configs are errors that name the file, the key and what is allowed; nothing starts.

use neural_oc::config::{DEFAULT_CONFIG, RunConfig};

fn error_of(text: &str) -> String {
    RunConfig::from_toml(text, "configs/test.toml")
        .expect_err("the config must be rejected")
        .to_string()
}

fn with(old: &str, new: &str) -> String {
    assert!(
        DEFAULT_CONFIG.contains(old),
        "the default config has `{old}`"
    );
    DEFAULT_CONFIG.replacen(old, new, 1)
}

#[test]
fn the_shipped_default_is_valid_and_has_the_reference_schedule() {
    let c = RunConfig::default_corridor();
    assert_eq!(c.problem.name, "corridor");
    assert_eq!(c.problem.alpha, Some([100.0, 10_000.0, 300.0]));
    assert_eq!(c.problem.beta, Some([0.02, 0.02, 0.02]));
    assert_eq!((c.model.width, c.model.depth), (32, 2));
    let t = &c.train;
    assert_eq!((t.iters, t.n_train, t.nt, t.nt_val), (1800, 1024, 20, 32));
    assert_eq!((t.lr, t.lr_decay, t.lr_freq), (0.01, 0.1, 600));
    assert_eq!((t.sample_freq, t.val_freq), (100, 25));
    // The config in configs/ is the one embedded.
    let on_disk = std::fs::read_to_string("configs/corridor.toml").unwrap();
    assert_eq!(on_disk, DEFAULT_CONFIG);
}

#[test]
fn an_unknown_key_names_the_file_the_key_and_the_allowed_keys() {
    let err = error_of(&with("iters = 1800", "itres = 1800"));
    assert!(err.contains("configs/test.toml"), "{err}");
    assert!(err.contains("itres"), "{err}");
    assert!(err.contains("iters") && err.contains("n_train"), "{err}");
}

#[test]
fn an_unknown_section_is_rejected() {
    let err = error_of(&format!("{DEFAULT_CONFIG}\n[optimizer]\nname = \"sgd\"\n"));
    assert!(
        err.contains("optimizer") && err.contains("configs/test.toml"),
        "{err}"
    );
}

#[test]
fn a_wrong_type_names_the_key() {
    let err = error_of(&with("lr = 0.01", "lr = \"fast\""));
    assert!(
        err.contains("configs/test.toml") && err.contains("lr"),
        "{err}"
    );
}

#[test]
fn out_of_range_values_name_the_key_and_the_range() {
    for (old, new, key) in [
        ("lr = 0.01", "lr = -1.0", "train.lr"),
        ("lr_decay = 0.1", "lr_decay = 1.5", "train.lr_decay"),
        ("n_train = 1024", "n_train = 0", "train.n_train"),
        ("depth = 2", "depth = 1", "model.depth"),
        ("nt = 20", "nt = 0", "train.nt"),
        (
            "weight_decay = 0.0",
            "weight_decay = -0.1",
            "train.weight_decay",
        ),
        (
            "alpha = [100.0, 10000.0, 300.0]",
            "alpha = [100.0, -1.0, 300.0]",
            "problem.alpha",
        ),
    ] {
        let err = error_of(&with(old, new));
        assert!(
            err.contains("configs/test.toml") && err.contains(key),
            "{new}: {err}"
        );
    }
}

#[test]
fn an_unknown_problem_lists_the_implemented_ones() {
    let err = error_of(&with("name = \"corridor\"", "name = \"corridoor\""));
    assert!(
        err.contains("problem.name") && err.contains("corridoor"),
        "{err}"
    );
    assert!(err.contains("corridor") && err.contains("lq"), "{err}");
}

#[test]
fn a_missing_key_is_named() {
    let err = error_of(&with("nt_val = 32\n", ""));
    assert!(err.contains("nt_val"), "{err}");
}

#[test]
fn the_reference_name_is_accepted_and_canonicalised() {
    let c = RunConfig::from_toml(&with("\"corridor\"", "\"softcorridor\""), "x").unwrap();
    assert_eq!(c.problem.name, "corridor");
}

#[test]
fn every_shipped_config_is_valid() {
    let mut seen = 0;
    for entry in std::fs::read_dir("configs").unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml") {
            RunConfig::from_file(&path).unwrap_or_else(|e| panic!("{e}"));
            seen += 1;
        }
    }
    assert!(
        seen >= 2,
        "configs/ holds the corridor and the swarm configs"
    );
}

#[test]
fn a_bad_refinement_phase_names_its_key() {
    let cases = [
        (
            "[train.refine]\niter = 0\nn_train = 64\n",
            "train.refine.iter",
        ),
        (
            "[train.refine]\niter = 5\nn_train = 0\n",
            "train.refine.n_train",
        ),
        ("[train.refine]\niter = 5\nlr = -1e-4\n", "train.refine.lr"),
        ("[train.refine]\niter = 5\n", "train.refine"),
        ("[train.refine]\niter = 5\nbatch = 64\n", "batch"),
    ];
    for (section, key) in cases {
        let err = error_of(&format!("{DEFAULT_CONFIG}\n{section}"));
        assert!(
            err.contains("configs/test.toml") && err.contains(key),
            "{section}: {err}"
        );
    }
    let ok = format!("{DEFAULT_CONFIG}\n[train.refine]\niter = 1500\nn_train = 2048\nlr = 1e-4\n");
    let c = RunConfig::from_toml(&ok, "x").unwrap();
    let t = &c.train;
    assert_eq!((t.batch_size_at(1499), t.batch_size_at(1500)), (1024, 2048));
    assert_eq!(t.largest_batch(), 2048);
}

/// α and β are exactly three finite numbers ≥ 0, in `[problem]` and in `[train.switch]`: a
/// longer array is not cut to its first three (it was: six multipliers trained with the
/// shipped β), and a bad fourth entry is not dropped with it.
#[test]
fn multipliers_are_exactly_three_numbers() {
    let alpha = "alpha = [100.0, 10000.0, 300.0]";
    let beta = "beta = [0.02, 0.02, 0.02]";
    let switch = "\n[train.switch]\niter = 10\nalpha = [1.0, 1.0, 1.0]\nbeta = [1.0, 1.0, 1.0]\n";
    let cases = [
        (
            with(alpha, "alpha = [50.0, 10000.0, 300.0, 0.0, 0.0, 0.0]"),
            "alpha",
            "6",
        ),
        (
            with(beta, "beta = [0.1, 0.2, 0.3, \"x\"]"),
            "beta",
            "string",
        ),
        (with(beta, "beta = [0.1, 0.2, 0.3, nan]"), "beta", "4"),
        (with(beta, "beta = [0.1, 0.2]"), "beta", "2"),
        (with(beta, "beta = [0.1, nan, 0.3]"), "beta", "finite"),
        (
            format!(
                "{DEFAULT_CONFIG}{}",
                switch.replace("alpha = [1.0, 1.0, 1.0]", "alpha = [1.0, 1.0, 1.0, 5.0]")
            ),
            "alpha",
            "4",
        ),
        (
            format!(
                "{DEFAULT_CONFIG}{}",
                switch.replace("beta = [1.0, 1.0, 1.0]", "beta = [1.0, 1.0, \"x\"]")
            ),
            "beta",
            "string",
        ),
    ];
    for (text, key, what) in cases {
        let err = error_of(&text);
        assert!(
            err.contains("configs/test.toml") && err.contains(key) && err.contains(what),
            "{key}: {err}"
        );
    }
    let ok = format!("{DEFAULT_CONFIG}{switch}");
    RunConfig::from_toml(&ok, "configs/test.toml").expect("three numbers each are fine");
}

#[test]
fn the_safety_filter_section_is_checked_and_kept() {
    for (section, key, words) in [
        ("gamma = -2.0", "safety_filter.gamma", "> 0"),
        ("margin = 1.5", "safety_filter.margin", "[0, 1)"),
        ("reach = -0.1", "safety_filter.reach", "≥ 0"),
        ("max_splits = 40", "safety_filter.max_splits", "0..=12"),
    ] {
        let err = error_of(&format!("{DEFAULT_CONFIG}\n[safety_filter]\n{section}\n"));
        assert!(
            err.contains("configs/test.toml") && err.contains(key) && err.contains(words),
            "{section}: {err}"
        );
    }
    let err = error_of(&format!("{DEFAULT_CONFIG}\n[safety_filter]\ngama = 5.0\n"));
    assert!(err.contains("gama") && err.contains("max_splits"), "{err}");

    // The defaults are left out of the resolved config; other values are kept through it.
    let plain = RunConfig::from_toml(DEFAULT_CONFIG, "configs/test.toml").unwrap();
    assert!(!plain.to_toml().contains("safety_filter"));
    let text = format!("{DEFAULT_CONFIG}\n[safety_filter]\ngamma = 5\nmax_splits = 6\n");
    let set = RunConfig::from_toml(&text, "configs/test.toml").unwrap();
    assert_eq!(
        (set.safety_filter.gamma, set.safety_filter.max_splits),
        (5.0, 6)
    );
    assert_eq!(set.safety_filter.margin, plain.safety_filter.margin);
    let again = RunConfig::from_toml(&set.to_toml(), "resolved").unwrap();
    assert_eq!(again, set);
}
