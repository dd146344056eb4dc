//! Your own dynamics in the config (`[problem.dynamics]`): the shipped quadcopter written as
//! expressions evaluates the reference's `singlequad` weights exactly as the built-in kind, and
//! every bad input is an error naming the file, the key and (in an expression) the column,
//! before anything starts.

mod common;
use common::{neural_oc, neural_oc_ok, path_str, reference_file, temp_dir};
use neural_oc::config::RunConfig;
use neural_oc::problem::build_problem;

fn number(report: &serde_json::Value, key: &str) -> f64 {
    report[key]
        .as_f64()
        .unwrap_or_else(|| panic!("no number `{key}` in {report}"))
}

fn eval_json(run: &std::path::Path) -> serde_json::Value {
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

#[test]
fn the_quadcopter_as_expressions_evaluates_as_the_built_in_kind() {
    let Some(weights) = reference_file("singlequad.safetensors") else {
        return;
    };
    let dir = temp_dir("quad-expr");
    let (builtin, custom) = (dir.join("builtin"), dir.join("custom"));
    neural_oc_ok(&[
        "import",
        "--weights",
        path_str(&weights),
        "--out",
        path_str(&builtin),
    ]);
    let config = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/quadcopter-expr.toml");
    neural_oc_ok(&[
        "import",
        "--weights",
        path_str(&weights),
        "--config",
        config,
        "--out",
        path_str(&custom),
    ]);
    let saved = std::fs::read_to_string(custom.join("config.toml")).expect("config.toml");
    assert!(saved.contains("agent_kind = \"custom\""), "{saved}");
    let (want, got) = (eval_json(&builtin), eval_json(&custom));
    let l_plus_g = number(&got, "l_plus_G");
    assert!(
        (l_plus_g - 2184.915).abs() <= 1e-5 * 2184.915,
        "ℓ + G = {l_plus_g}, want 2184.915: {got}"
    );
    let columns = want.as_object().expect("an object");
    assert!(columns.len() >= 8, "{want}");
    for (key, w) in columns {
        let Some(w) = w.as_f64() else {
            continue;
        };
        let g = number(&got, key);
        assert!(
            (g - w).abs() <= 1e-5 * w.abs().max(1e-3),
            "{key}: {g} as expressions, {w} built in"
        );
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn import_with_a_config_of_another_dimension_is_a_clear_error() {
    let Some(weights) = reference_file("singlequad.safetensors") else {
        return;
    };
    let dir = temp_dir("wrong-d");
    let config = dir.join("unicycles.toml");
    std::fs::write(&config, format!("{}\n", problem_only(UNICYCLES))).unwrap();
    let out = neural_oc(&[
        "import",
        "--weights",
        path_str(&weights),
        "--config",
        path_str(&config),
        "--out",
        path_str(&dir.join("run")),
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("d = 12") && err.contains("d = 8"), "{err}");
    assert!(!dir.join("run").join("state.json").exists());
    std::fs::remove_dir_all(&dir).ok();
}

/// Two unicycles (state px, py, θ, v) through a gap, the issue's example.
const UNICYCLES: &str = r#"
[problem]
name = "unicycles-test"
agent_dim = 2
radius = 0.2
initial_std = 0.1
alpha = [100.0, 0.0, 10.0]
beta = [0.1, 0.1, 0.1]

[problem.agents]
starts = [[-2.0, 0.5], [-2.0, -0.5, 0.0, 0.3]]
targets = [[2.0, -0.5], [2.0, 0.5]]

[problem.dynamics]
state = ["px", "py", "theta", "v"]
control = ["acc", "omega"]
parameters = { drag = 0.1 }
drift = ["v*cos(theta)", "v*sin(theta)", "0", "-drag*v"]
input = [["0", "0"], ["0", "0"], ["0", "1"], ["1", "0"]]
control_weight = [1.0, 0.5]
state_cost = "0"
control_bounds = [[-2.0, 2.0], [-1.0, 1.0]]

[model]
width = 16

[train]
iters = 10
n_train = 8
nt = 4
nt_val = 4
lr = 0.01
lr_freq = 100
sample_freq = 10
val_freq = 5
"#;

fn problem_only(text: &str) -> &str {
    &text[..text.find("[model]").expect("a [model] section")]
}

fn error_of(text: &str) -> String {
    RunConfig::from_toml(text, "configs/mine.toml")
        .expect_err("the config must be rejected")
        .to_string()
}

fn with(old: &str, new: &str) -> String {
    assert!(UNICYCLES.contains(old), "the test config has `{old}`");
    UNICYCLES.replacen(old, new, 1)
}

fn assert_names(err: &str, words: &[&str]) {
    assert!(err.contains("configs/mine.toml"), "the file: {err}");
    for w in words {
        assert!(err.contains(w), "`{w}` in: {err}");
    }
}

#[test]
fn the_example_builds_with_positions_or_whole_states() {
    let c = RunConfig::from_toml(UNICYCLES, "configs/mine.toml").expect("valid");
    let p = build_problem(&c.problem_spec()).expect("builds");
    assert_eq!((p.state_dim(), p.control_dim()), (8, 4));
    assert_eq!(
        p.initial_state(),
        &[-2.0, 0.5, 0.0, 0.0, -2.0, -0.5, 0.0, 0.3]
    );
    assert_eq!(p.target(), &[2.0, -0.5, 0.0, 0.0, 2.0, 0.5, 0.0, 0.0]);
    assert_eq!(p.system().control_weights(), &[1.0, 0.5, 1.0, 0.5]);
    // The resolved config, as a run directory saves it, reads back to the same problem.
    let again = RunConfig::from_toml(&c.to_toml(), "saved").expect("round trip");
    assert_eq!(again, c);
}

#[test]
fn a_syntax_error_names_the_key_and_the_column() {
    let err = error_of(&with("\"v*sin(theta)\"", "\"v*sin(theta\""));
    assert_names(
        &err,
        &["problem.dynamics.drift[1]", "column 12", "expected `)`"],
    );
    let err = error_of(&with("[\"0\", \"1\"]", "[\"0\", \"1 +* v\"]"));
    assert_names(&err, &["problem.dynamics.input[2][1]", "column 4"]);
}

#[test]
fn an_unknown_name_lists_the_known_ones() {
    let err = error_of(&with("\"-drag*v\"", "\"-drg*v\""));
    assert_names(
        &err,
        &[
            "problem.dynamics.drift[3]",
            "column 2",
            "`drg`",
            "px, py, theta, v, drag, t",
        ],
    );
    let err = error_of(&with("state_cost = \"0\"", "state_cost = \"acc^2\""));
    assert_names(&err, &["problem.dynamics.state_cost", "unknown name `acc`"]);
}

#[test]
fn a_name_both_state_and_parameter_is_refused() {
    let err = error_of(&with("{ drag = 0.1 }", "{ drag = 0.1, v = 2.0 }"));
    assert_names(
        &err,
        &[
            "problem.dynamics.parameters.v",
            "both a state entry and a parameter",
        ],
    );
}

#[test]
fn wrong_row_and_column_counts_are_refused() {
    let err = error_of(&with("\"0\", \"-drag*v\"]", "\"0\"]"));
    assert_names(
        &err,
        &["problem.dynamics.drift", "has 3 expressions", "4 entries"],
    );
    let err = error_of(&with("[\"1\", \"0\"]]", "[\"1\", \"0\"], [\"0\", \"0\"]]"));
    assert_names(&err, &["problem.dynamics.input", "5 rows"]);
    let err = error_of(&with("[\"0\", \"1\"]", "[\"0\"]"));
    assert_names(
        &err,
        &["problem.dynamics.input[2]", "has 1 entries", "acc, omega"],
    );
    let err = error_of(&with("[1.0, 0.5]", "[1.0]"));
    assert_names(
        &err,
        &["problem.dynamics.control_weight", "one per control"],
    );
}

#[test]
fn a_non_positive_weight_and_empty_bounds_are_refused() {
    let err = error_of(&with("[1.0, 0.5]", "[1.0, 0.0]"));
    assert_names(&err, &["problem.dynamics.control_weight[1]", "> 0"]);
    let err = error_of(&with("[-1.0, 1.0]]", "[1.0, 1.0]]"));
    assert_names(&err, &["problem.dynamics.control_bounds[1]", "lo < hi"]);
    let err = error_of(&with("[-1.0, 1.0]]", "[-1.0, 1.0], [0.0, 1.0]]"));
    assert_names(&err, &["problem.dynamics.control_bounds", "3 pairs"]);
}

#[test]
fn a_start_of_the_wrong_length_is_refused() {
    let err = error_of(&with("[-2.0, -0.5, 0.0, 0.3]", "[-2.0, -0.5, 0.0]"));
    assert_names(
        &err,
        &[
            "problem.agents.starts[1]",
            "has 3 entries",
            "agent_dim = 2",
            "4 entries",
        ],
    );
    let err = error_of(&with("[2.0, 0.5]]", "[2.0, 0.5, 1.0, 1.0, 1.0]]"));
    assert_names(&err, &["problem.agents.targets[1]", "has 5 entries"]);
}

#[test]
fn an_expression_not_finite_at_x0_is_refused_before_training() {
    let err = error_of(&with("\"-drag*v\"", "\"-drag*log(v)\""));
    assert_names(
        &err,
        &["problem.dynamics.drift[3]", "agents.starts[0]", "finite"],
    );
    let err = error_of(&with("state_cost = \"0\"", "state_cost = \"1/theta\""));
    assert_names(&err, &["problem.dynamics.state_cost", "inf"]);
}

#[test]
fn unknown_keys_and_kinds_are_refused() {
    let err = error_of(&with("control_weight =", "control_weights ="));
    assert_names(&err, &["control_weights", "control_weight"]);
    let err = error_of(&with(
        "agent_dim = 2",
        "agent_dim = 2\nagent_kind = \"point\"",
    ));
    assert_names(&err, &["problem.agent_kind", "custom"]);
    let err = error_of(&with("state = [\"px\",", "state = [\"sin\","));
    assert_names(&err, &["problem.dynamics.state[0]", "reserved"]);
}

#[test]
fn a_bad_config_leaves_nothing_started() {
    let dir = temp_dir("bad");
    let config = dir.join("bad.toml");
    std::fs::write(&config, with("\"-drag*v\"", "\"-drag*w\"")).unwrap();
    let out = dir.join("run");
    let res = neural_oc(&[
        "train",
        "--config",
        path_str(&config),
        "--out",
        path_str(&out),
    ]);
    assert!(!res.status.success());
    let err = String::from_utf8_lossy(&res.stderr);
    assert!(
        err.contains("bad.toml") && err.contains("problem.dynamics.drift[3]"),
        "{err}"
    );
    assert!(!out.exists(), "a run directory was made");
    std::fs::remove_dir_all(&dir).ok();
}
