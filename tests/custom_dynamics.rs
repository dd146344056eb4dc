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
certify = false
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

/// Two double integrators with drag k and R = diag(1, 2), without interaction (α₃ = 0): a
/// linear-quadratic problem, each axis of each agent on its own.
const DOUBLE_INTEGRATORS: &str = r#"
[problem]
name = "lq-double-integrators"
agent_dim = 2
radius = 0.1
initial_std = 0.2
alpha = [10.0, 0.0, 0.0]
beta = [0.1, 0.1, 0.1]

[problem.agents]
starts = [[-1.0, 0.0, 0.5, -0.5], [1.0, 0.5, 0.0, 0.8]]
targets = [[1.0, 0.0], [-1.0, -0.5]]

[problem.dynamics]
state = ["px", "py", "vx", "vy"]
control = ["ax", "ay"]
parameters = { k = 0.5 }
drift = ["vx", "vy", "-k*vx", "-k*vy"]
input = [[0, 0], [0, 0], [1, 0], [0, 1]]
control_weight = [1.0, 2.0]

[model]
width = 16
depth = 2

[train]
iters = 600
n_train = 128
nt = 10
nt_val = 10
lr = 0.02
lr_decay = 0.1
lr_freq = 400
sample_freq = 50
val_freq = 25
seed = 1
"#;

/// The optimal cost of ½∫uᵀRu + (α/2)|x(1) − y|² for one axis (p, v) of a double integrator
/// with drag k (ṗ = v, v̇ = −kv + u) and weight r: ½ eᵀ(W + I/α)⁻¹e with e = y − e^{A}x₀ and
/// the controllability Gramian W = (1/r)∫₀¹ b(τ)b(τ)ᵀ dτ, b(τ) = e^{Aτ}B = ((1 − e^{−kτ})/k,
/// e^{−kτ}), by Simpson's rule on 2000 intervals.
fn axis_optimum(k: f64, r: f64, alpha: f64, x0: [f64; 2], y: [f64; 2]) -> f64 {
    let b = |tau: f64| [(1.0 - (-k * tau).exp()) / k, (-k * tau).exp()];
    let n = 2000;
    let mut w = [[0.0; 2]; 2];
    for i in 0..=n {
        let tau = i as f64 / n as f64;
        let weight = if i == 0 || i == n {
            1.0
        } else if i % 2 == 1 {
            4.0
        } else {
            2.0
        } / (3.0 * n as f64);
        let bt = b(tau);
        for p in 0..2 {
            for q in 0..2 {
                w[p][q] += weight * bt[p] * bt[q] / r;
            }
        }
    }
    let free = [x0[0] + x0[1] * (1.0 - (-k).exp()) / k, x0[1] * (-k).exp()];
    let e = [y[0] - free[0], y[1] - free[1]];
    let m = [
        [w[0][0] + 1.0 / alpha, w[0][1]],
        [w[1][0], w[1][1] + 1.0 / alpha],
    ];
    let det = m[0][0] * m[1][1] - m[0][1] * m[1][0];
    let inv = [
        [m[1][1] / det, -m[0][1] / det],
        [-m[1][0] / det, m[0][0] / det],
    ];
    let quad =
        e[0] * (inv[0][0] * e[0] + inv[0][1] * e[1]) + e[1] * (inv[1][0] * e[0] + inv[1][1] * e[1]);
    0.5 * quad
}

/// The closed-form optimal cost against a trained network's ℓ + G from x₀ (n_t = 50): within 1 %
/// above it, and never below it by more than the integration error. It trains 600 short
/// iterations (under 40 s with the rest of this file on a loaded two-core machine).
#[test]
fn double_integrators_with_drag_reach_the_closed_form_optimum() {
    use neural_oc::device::device_by_name;
    use neural_oc::eval::evaluate;
    use neural_oc::tensor_io::matrix;
    use neural_oc::train::Trainer;

    let device = device_by_name("ndarray").unwrap();
    let config = RunConfig::from_toml(DOUBLE_INTEGRATORS, "double integrators").unwrap();
    let problem = build_problem(&config.problem_spec()).unwrap();
    let (x0, y) = (problem.initial_state().to_vec(), problem.target().to_vec());
    let (k, alpha) = (0.5, 10.0);
    let r = [1.0, 2.0];
    let mut optimum = 0.0;
    for agent in 0..2 {
        for (axis, &weight) in r.iter().enumerate() {
            let at = |v: &[f32], j: usize| v[4 * agent + j] as f64;
            optimum += axis_optimum(
                k,
                weight,
                alpha,
                [at(&x0, axis), at(&x0, 2 + axis)],
                [at(&y, axis), at(&y, 2 + axis)],
            );
        }
    }
    let mut trainer = Trainer::new(config.clone(), &device).unwrap();
    trainer.run(&mut []).unwrap();
    let report = evaluate(
        trainer.best_model(),
        problem.as_ref(),
        matrix(x0.clone(), 1, x0.len(), &device),
        50,
        0.0,
    );
    let gap = (report.l_plus_g - optimum) / optimum;
    eprintln!(
        "double integrators: ℓ + G = {} against the closed-form optimum {optimum} ({:+.3} %)",
        report.l_plus_g,
        100.0 * gap
    );
    assert!(
        gap < 0.01,
        "{} is more than 1 % above {optimum}",
        report.l_plus_g
    );
    assert!(
        gap > -1e-3,
        "{} is below the optimum {optimum}: impossible",
        report.l_plus_g
    );
}

/// Every entry of `u` (rows of the stacked controls) within the bounds of its control.
fn assert_within(u: &[f32], bounds: &[[f32; 2]], what: &str) -> usize {
    let c = bounds.len();
    let mut on_bound = 0;
    for (i, &v) in u.iter().enumerate() {
        let [lo, hi] = bounds[i % c];
        assert!(
            v >= lo && v <= hi,
            "{what}: u[{i}] = {v} outside [{lo}, {hi}]"
        );
        if v == lo || v == hi {
            on_bound += 1;
        }
    }
    on_bound
}

#[test]
fn rollouts_the_controller_and_the_baseline_keep_the_bounds() {
    use neural_oc::baseline::{Baseline, DiscreteProblem};
    use neural_oc::controller::Controller;
    use neural_oc::device::device_by_name;
    use neural_oc::problem::Mode;
    use neural_oc::rollout::{RolloutOptions, rollout};
    use neural_oc::tensor_io::{matrix, values};
    use neural_oc::train::Trainer;

    let device = device_by_name("ndarray").unwrap();
    let config = RunConfig::from_toml(UNICYCLES, "configs/mine.toml").unwrap();
    let problem = build_problem(&config.problem_spec()).unwrap();
    let bounds = problem.system().control_bounds().expect("bounded").to_vec();
    let mut trainer = Trainer::new(config, &device).unwrap();
    trainer.run(&mut []).unwrap();
    let model = trainer.best_model();
    // From x₀ scaled up, so that the feedback law asks for more than the bounds allow.
    let x0: Vec<f32> = problem.initial_state().iter().map(|v| 3.0 * v).collect();
    let d = x0.len();
    let starts: Vec<f32> = (0..4)
        .flat_map(|k| x0.iter().map(move |v| v + k as f32))
        .collect();
    let out = rollout(
        model,
        problem.as_ref(),
        matrix(starts, 4, d, &device),
        RolloutOptions::new(20, Mode::Eval).recording(),
    );
    let mut on_bound = 0;
    for u in out.trajectory.expect("recorded").controls {
        on_bound += assert_within(&values(u), &bounds, "rollout");
    }
    let mut controller = Controller::new(model, problem.as_ref()).unwrap();
    let mut u = vec![0.0; problem.control_dim()];
    for k in 0..10 {
        let x: Vec<f32> = x0.iter().map(|v| v * (1.0 + k as f32)).collect();
        controller.control(0.1 * k as f32, &x, &mut u);
        on_bound += assert_within(&u, &bounds, "controller");
    }
    let discrete = DiscreteProblem::new(problem.as_ref(), &x0, 0.0, 20, &device).unwrap();
    let report = Baseline::new().solve(&discrete, None).unwrap();
    for u in &report.controls {
        on_bound += assert_within(u, &bounds, "baseline");
    }
    assert!(
        on_bound > 0,
        "no control reached a bound: the test tests nothing"
    );
}

/// The `compare --json` rows and the `eval --json` report of a shipped example at `nt` steps.
fn compare_and_eval(name: &str, nt: &str, out: &std::path::Path) -> (Vec<serde_json::Value>, f64) {
    let checkpoint = format!("checkpoints/{name}");
    let stdout = neural_oc_ok(&[
        "compare",
        "--checkpoint",
        &checkpoint,
        "--nt",
        nt,
        "--json",
        "--out",
        path_str(out),
    ]);
    let v: serde_json::Value = serde_json::from_str(stdout.trim()).expect("one JSON object");
    let rows = v["rows"].as_array().expect("rows").clone();
    let eval = neural_oc_ok(&["eval", "--checkpoint", &checkpoint, "--nt", nt, "--json"]);
    let eval: serde_json::Value = serde_json::from_str(eval.trim()).expect("one JSON object");
    (rows, number(&eval, "l_plus_G"))
}

#[test]
fn compare_plot_and_bench_work_on_the_shipped_custom_examples() {
    let dir = temp_dir("shipped-commands");
    // compare on the double integrators at n_t = 10: its network row is eval's (another code
    // path, the same rollout), and the baseline, a local optimiser of the same costs, lies below
    // the network, as at n_t = 50 (README, "Your own dynamics"); its line search stops at the
    // jump of the evaluation-mode W there ("stalled"), which is no error.
    let table = dir.join("table");
    let (rows, eval) = compare_and_eval("double-integrators", "10", &table);
    assert_eq!(rows.len(), 2, "no shocks: one NN and one baseline row");
    assert_eq!(rows[0]["method"], "NN");
    let nn = number(&rows[0], "l_plus_G");
    assert!(
        (nn - eval).abs() <= 1e-6 * eval,
        "compare {nn} against eval {eval}"
    );
    assert_eq!(rows[1]["method"], "baseline");
    let baseline = number(&rows[1], "l_plus_G");
    assert!(
        baseline < nn,
        "baseline {baseline} against the network's {nn}"
    );
    // Fig. 2 from what compare wrote, and one rollout of the bounded unicycles.
    let figures = dir.join("figures");
    neural_oc_ok(&[
        "plot",
        "--from-compare",
        path_str(&table),
        "--out",
        path_str(&figures),
    ]);
    let drawn = std::fs::read_dir(&figures).unwrap().count();
    assert!(drawn > 0, "plot --from-compare drew nothing");
    let png = dir.join("unicycles.png");
    neural_oc_ok(&[
        "plot",
        "--checkpoint",
        "checkpoints/unicycles",
        "--out",
        path_str(&png),
    ]);
    let bytes = std::fs::read(&png).unwrap();
    assert!(bytes.starts_with(b"\x89PNG"), "a PNG");
    // The controller of each example, timed by bench on its shipped Φ.
    for name in ["double-integrators", "unicycles"] {
        let checkpoint = format!("checkpoints/{name}");
        let stdout = neural_oc_ok(&[
            "bench",
            "--workload",
            "corridor-control",
            "--checkpoint",
            &checkpoint,
            "--repeats",
            "2",
            "--json",
        ]);
        assert!(stdout.contains("median_s"), "{name}: {stdout}");
    }
}
