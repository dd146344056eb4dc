//! The safety filter at work (issue 30): an under-trained swap2 model collides, and with the
//! filter it does not — from x₀ and from 100 validation starts; with no barrier near, the
//! filtered rollout is the plain one.

mod common;

use common::{neural_oc_err, neural_oc_ok, path_str, temp_dir};
use neural_oc::controller::Controller;
use neural_oc::device::device_by_name;
use neural_oc::eval::evaluate;
use neural_oc::experiments::certificate::certify;
use neural_oc::experiments::filtered::{evaluate_filtered, evaluate_filtered_shocked};
use neural_oc::experiments::shock::Shock;
use neural_oc::safety::{FilterOptions, SafetyFilter};
use neural_oc::tensor_io::matrix;
use neural_oc::train::RunDir;
use rand::SeedableRng;
use serde_json::Value;

/// `eval --json` of `run` from `states` (a CSV file, or x₀), with or without the filter:
/// (min pair distance / 2r, max obstacle penetration).
fn certificate(run: &str, states: Option<&str>, filtered: bool) -> (f64, f64) {
    let mut args = vec!["eval", "--checkpoint", run, "--nt", "50", "--json"];
    if let Some(s) = states {
        args.extend(["--states", s]);
    }
    if filtered {
        args.push("--safety-filter");
    }
    let out: Value = serde_json::from_str(neural_oc_ok(&args).trim()).expect("json");
    (
        out["min_pair_distance_over_2r"]
            .as_f64()
            .expect("pair distance"),
        out["max_obstacle_penetration"]
            .as_f64()
            .expect("penetration"),
    )
}

#[test]
fn an_under_trained_swap2_collides_and_the_filter_prevents_it() {
    let dir = temp_dir("safety-filter-swap2");
    let run = dir.join("run");
    neural_oc_ok(&[
        "train",
        "--config",
        "configs/swap2.toml",
        "--iters",
        "60",
        // Under-trained on purpose: no certify rounds after the 60 iterations.
        "--no-certify",
        "--out",
        path_str(&run),
    ]);
    // 100 validation starts: x₀ + initial_std · N(0, I), as training samples them.
    let states = validation_starts(&run, &dir);
    let states = path_str(&states);
    let run = path_str(&run);

    let plain = [
        certificate(run, None, false),
        certificate(run, Some(states), false),
    ];
    assert!(
        plain.iter().any(|&(pair, depth)| pair < 1.0 || depth > 0.0),
        "the under-trained model must collide somewhere without the filter: {plain:?}"
    );
    let figure = dir.join("filtered.svg");
    let out = neural_oc_ok(&[
        "plot",
        "--checkpoint",
        run,
        "--safety-filter",
        "--out",
        path_str(&figure),
    ]);
    assert!(out.contains("NN + safety filter"), "{out}");
    let svg = std::fs::read_to_string(&figure).unwrap();
    assert!(
        svg.contains("safety filter on"),
        "the figure says the filter was on"
    );
    for (what, states) in [("x₀", None), ("100 starts", Some(states))] {
        let (pair, depth) = certificate(run, states, true);
        assert!(
            pair > 1.0 && depth == 0.0,
            "filtered, from {what}: min pair distance / 2r {pair}, penetration {depth}"
        );
    }
}

#[test]
fn with_no_barrier_near_the_filtered_rollout_is_the_plain_one() {
    // The shipped corridor with a filter that never acts (γ huge, barriers far inside): the
    // host loop's columns are the tensor rollout's.
    let device = device_by_name("ndarray").unwrap();
    let run = RunDir::open(std::path::Path::new("checkpoints/corridor")).unwrap();
    let problem = run.problem().unwrap();
    let model = run.best_model(&device).unwrap();
    let off = FilterOptions {
        gamma: 1e12,
        margin: -100.0,
        reach: -1e9,
        ..FilterOptions::default()
    };
    let mut controller = Controller::new(&model, problem.as_ref()).unwrap();
    controller.set_safety_filter(Some(SafetyFilter::new(problem.as_ref(), off).unwrap()));
    let x0 = problem.initial_state().to_vec();
    let (report, _) = evaluate_filtered(&mut controller, problem.as_ref(), &x0, 50, 0.0, &device);
    assert_eq!(report.safety_filter.corrected, 0);
    let plain = evaluate(
        &model,
        problem.as_ref(),
        matrix(x0.clone(), 1, x0.len(), &device),
        50,
        0.0,
    );
    for (name, a, b) in [
        ("l", report.l, plain.l),
        ("G", report.g, plain.g),
        ("Q", report.q, plain.q),
    ] {
        assert!(
            (a - b).abs() <= 1e-4 * (1.0 + b.abs()),
            "{name}: filtered loop {a}, rollout {b}"
        );
    }
    // The filtered loop's certificate looks between the grid states at RK4's dense output of
    // its stages, eval's at the Hermite interpolant of the grid: two interpolants of the same
    // smooth path, which agree to their O(h³) error.
    let fine = certify(
        &model,
        problem.as_ref(),
        matrix(x0.clone(), 1, x0.len(), &device),
        50,
        0.0,
    )
    .expect("the corridor has agents");
    let filtered = report.certificate.expect("the corridor has agents");
    let (a, b) = (
        filtered.min_pair_distance_over_2r.unwrap(),
        fine.min_pair_distance_over_2r.unwrap(),
    );
    assert!(
        (a - b).abs() <= 1e-3 * b,
        "min pair distance / 2r: dense output {a}, Hermite {b}"
    );
    let (a, b) = (
        filtered.max_target_distance_over_2r.unwrap(),
        fine.max_target_distance_over_2r.unwrap(),
    );
    assert!(
        (a - b).abs() <= 1e-4 * (1.0 + b),
        "distance to target / 2r: {a} against {b}"
    );
    // With a shock (the corridor's major one at t = 0.1, on the n_t = 50 grid, and one at
    // t = 0.55, off it, applied at 0.54), the filtered loop's two legs are the tensor
    // protocol's: the filtered loop and `eval --shock` agree on the leg [t_s, 1].
    for shock in ["0.1:-1.4,-1.0,-5.2,-2.8", "0.55:0.3,-0.2,0.1,0.4"] {
        let parsed = Shock::parse(shock, 4).unwrap();
        let (filtered, before, after) =
            evaluate_filtered_shocked(&mut controller, problem.as_ref(), &x0, 50, &parsed, &device);
        assert_eq!(filtered.safety_filter.corrected, 0);
        assert_eq!(before.times.len(), parsed.steps_before(50) + 1);
        assert_eq!(after.times.len(), parsed.steps_after(50) + 1);
        assert_eq!(after.times[0], parsed.start_time(50));
        let args = [
            "eval",
            "--checkpoint",
            "checkpoints/corridor",
            "--nt",
            "50",
            "--json",
        ];
        let plain: Value =
            serde_json::from_str(neural_oc_ok(&[&args[..], &["--shock", shock]].concat()).trim())
                .unwrap();
        for (name, a) in [("l", filtered.l), ("G", filtered.g), ("Q", filtered.q)] {
            let b = plain[name].as_f64().unwrap();
            assert!(
                (a - b).abs() <= 1e-4 * (1.0 + b.abs()),
                "shock {shock}, {name}: filtered loop {a}, eval {b}"
            );
        }
    }
}

#[test]
fn compare_adds_a_filtered_row_per_scenario() {
    let out = neural_oc_ok(&[
        "compare",
        "--checkpoint",
        "checkpoints/corridor",
        "--nt",
        "50",
        "--safety-filter",
        "--json",
    ]);
    let rows: Value = serde_json::from_str(out.trim()).unwrap();
    let rows = rows["rows"].as_array().unwrap();
    let method = |r: &Value| r["method"].as_str().unwrap().to_string();
    let methods: Vec<String> = rows.iter().map(method).collect();
    assert_eq!(
        methods,
        ["NN", "NN + safety filter", "baseline"].repeat(3),
        "one filtered row after each NN row"
    );
    for pair in rows.chunks(3) {
        let (nn, filtered) = (&pair[0], &pair[1]);
        assert_eq!(nn["interval"], filtered["interval"]);
        let (a, b) = (
            nn["l_plus_G"].as_f64().unwrap(),
            filtered["l_plus_G"].as_f64().unwrap(),
        );
        // The corridor's two agents keep their distance (min pair / 2r 1.11 from x₀): the
        // filter changes the cost by less than 1 %.
        assert!(
            b.is_finite() && (a - b).abs() <= 0.01 * a,
            "{}: NN {a}, filtered {b}",
            nn["scenario"]
        );
    }
}

#[test]
fn a_quadcopter_run_is_filtered_at_relative_degree_two() {
    // quad4's thrust moves its velocity, not its position: second-order barriers. The shipped
    // model keeps its distances; the filtered loop stays collision-free and finite.
    let (pair, depth) = certificate("checkpoints/quad4", None, true);
    assert!(
        pair >= 1.0 && depth == 0.0,
        "quad4 filtered: {pair}, {depth}"
    );
}

/// 100 validation starts of `run` (x₀ + initial_std · N(0, I), as training samples them) as a
/// CSV file in `dir`.
fn validation_starts(run: &std::path::Path, dir: &std::path::Path) -> std::path::PathBuf {
    let problem = RunDir::open(run).unwrap().problem().unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let starts = problem.sample_initial_states(100, &mut rng, false);
    let csv: String = starts
        .chunks(problem.state_dim())
        .map(|s| {
            s.iter()
                .map(|v| v.to_string())
                .collect::<Vec<_>>()
                .join(",")
                + "\n"
        })
        .collect();
    let states = dir.join("starts.csv");
    std::fs::write(&states, csv).unwrap();
    states
}

#[test]
fn an_under_trained_double_integrators_model_collides_and_the_filter_prevents_it() {
    // Relative degree two: the control is the acceleration.
    let dir = temp_dir("safety-filter-double-integrators");
    let run = dir.join("run");
    neural_oc_ok(&[
        "train",
        "--config",
        "configs/double-integrators.toml",
        "--iters",
        UNDER_TRAINED_DOUBLE_INTEGRATORS,
        "--no-certify",
        "--out",
        path_str(&run),
    ]);
    let states = validation_starts(&run, &dir);
    let (run, states) = (path_str(&run), path_str(&states));
    let plain = [
        certificate(run, None, false),
        certificate(run, Some(states), false),
    ];
    assert!(
        plain.iter().any(|&(pair, depth)| pair < 1.0 || depth > 0.0),
        "the under-trained model must collide somewhere without the filter: {plain:?}"
    );
    for (what, states) in [("x₀", None), ("100 starts", Some(states))] {
        let (pair, depth) = certificate(run, states, true);
        assert!(
            pair >= 1.0 && depth == 0.0,
            "filtered, from {what}: min pair distance / 2r {pair}, penetration {depth}"
        );
    }
}

/// Iterations that leave the double integrators colliding (W not learnt yet).
const UNDER_TRAINED_DOUBLE_INTEGRATORS: &str = "100";

#[test]
fn the_unicycles_are_filtered_and_stay_collision_free() {
    // Custom expressions (ṗ = v (cos θ, sin θ)), bounded acceleration and turn rate: relative
    // degree two through the heading and the speed.
    let problem = RunDir::open(std::path::Path::new("checkpoints/unicycles"))
        .unwrap()
        .problem()
        .unwrap();
    let filter = SafetyFilter::new(problem.as_ref(), FilterOptions::default()).unwrap();
    assert_eq!(filter.relative_degree(), 2);
    let (pair, depth) = certificate("checkpoints/unicycles", None, true);
    assert!(
        pair >= 1.0 && depth == 0.0,
        "unicycles filtered: {pair}, {depth}"
    );
}

/// A copy of the shipped corridor run in `dir` with `extra` appended to its config.toml.
fn corridor_with(dir: &std::path::Path, extra: &str) -> std::path::PathBuf {
    let from = std::path::Path::new("checkpoints/corridor");
    let to = dir.join("corridor");
    for entry in walk(from) {
        let rel = entry.strip_prefix(from).unwrap();
        let target = to.join(rel);
        std::fs::create_dir_all(target.parent().unwrap()).unwrap();
        std::fs::copy(&entry, &target).unwrap();
    }
    let config = to.join("config.toml");
    let text = std::fs::read_to_string(&config).unwrap();
    std::fs::write(&config, format!("{text}\n{extra}")).unwrap();
    to
}

/// Every file under `dir`.
fn walk(dir: &std::path::Path) -> Vec<std::path::PathBuf> {
    let mut files = Vec::new();
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            files.extend(walk(&path));
        } else {
            files.push(path);
        }
    }
    files
}

#[test]
fn the_run_configs_filter_settings_reach_eval_and_filter_replaces_them() {
    let dir = temp_dir("safety-filter-settings");
    let slow = corridor_with(&dir, "[safety_filter]\ngamma = 5.0\n");
    let eval = |run: &str, extra: &[&str]| -> Value {
        let args = [
            &["eval", "--checkpoint", run, "--json", "--safety-filter"][..],
            extra,
        ]
        .concat();
        serde_json::from_str(neural_oc_ok(&args).trim()).unwrap()
    };
    let shipped = eval("checkpoints/corridor", &[]);
    let from_config = eval(path_str(&slow), &[]);
    let from_flag = eval("checkpoints/corridor", &["--filter", "gamma=5"]);
    let back = eval(path_str(&slow), &["--filter", "gamma=20"]);
    assert_eq!(
        from_config, from_flag,
        "[safety_filter] gamma = 5 is --filter gamma=5"
    );
    assert_eq!(back, shipped, "--filter replaces the config's key");
    // A slower approach (γ 5 instead of 20) changes more of the corridor's controls.
    let corrected = |v: &Value| v["safety_filter"]["corrected"].as_u64().unwrap();
    assert!(
        corrected(&from_config) > corrected(&shipped),
        "γ = 5: {from_config}; γ = 20: {shipped}"
    );

    // Bad values name the file or flag and the key.
    let bad = corridor_with(&dir.join("bad"), "[safety_filter]\ngamma = 0.0\n");
    let err = neural_oc_err(&["eval", "--checkpoint", path_str(&bad), "--safety-filter"]);
    assert!(
        err.contains("config.toml") && err.contains("safety_filter.gamma") && err.contains("> 0"),
        "{err}"
    );
    for (flag, words) in [
        ("gama=5", "unknown field `gama`"),
        (
            "max_splits=99",
            "key `max_splits`: must be a whole number in 0..=12",
        ),
        ("margin", "not KEY=VALUE"),
    ] {
        let err = neural_oc_err(&[
            "eval",
            "--checkpoint",
            "checkpoints/corridor",
            "--safety-filter",
            "--filter",
            flag,
        ]);
        assert!(
            err.contains("--filter") && err.contains(words),
            "{flag}: {err}"
        );
    }
}

#[test]
fn eval_filters_the_leg_after_a_shock() {
    // `eval --safety-filter --shock`: the filtered leg [t_s, 1] from the shocked state, on the
    // corridor where the filter acts; its columns are finite and its certificate holds.
    let shock = ["--shock", "0.5:0.3,0,0,0"];
    let base = ["eval", "--checkpoint", "checkpoints/corridor", "--json"];
    let plain: Value =
        serde_json::from_str(neural_oc_ok(&[&base[..], &shock[..]].concat()).trim()).unwrap();
    let filtered: Value = serde_json::from_str(
        neural_oc_ok(&[&base[..], &shock[..], &["--safety-filter"][..]].concat()).trim(),
    )
    .unwrap();
    let (a, b) = (
        plain["l_plus_G"].as_f64().unwrap(),
        filtered["l_plus_G"].as_f64().unwrap(),
    );
    assert!(
        b.is_finite() && (a - b).abs() <= 0.01 * a,
        "plain {a}, filtered {b}"
    );
    assert!(filtered["safety_filter"]["calls"].as_u64().unwrap() > 0);
    assert!(filtered["min_pair_distance_over_2r"].as_f64().unwrap() >= 1.05 - 1e-3);
}
