use super::*;
use crate::device::device_by_name;
use crate::problem::LinearQuadratic;
use crate::value_fn::ValueFnConfig;

fn network(d: usize) -> ValueFn {
    let device = device_by_name("ndarray").expect("ndarray is compiled in");
    ValueFnConfig { d, m: 8, n_th: 2 }.init(7, &device)
}

#[test]
fn the_corridor_keeps_the_papers_shocks_and_other_problems_their_own() {
    let corridor = table_scenarios(&crate::problem::tests::named("corridor"));
    let names: Vec<&str> = corridor.iter().map(|s| s.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "no shock",
            "minor shock |ξ| = 0.94",
            "major shock |ξ| = 6.2"
        ]
    );
    let major = corridor[2].shock.as_ref().expect("a shock");
    assert_eq!(
        (major.time, major.xi.as_slice()),
        (0.1, &[-1.4, -1.0, -5.2, -2.8][..])
    );
    let lq = LinearQuadratic::new(4, LinearQuadratic::default_multipliers());
    assert_eq!(table_scenarios(&lq).len(), 1);
}

#[test]
fn compare_runs_on_a_problem_without_shocks() {
    let problem = LinearQuadratic::new(2, LinearQuadratic::default_multipliers());
    let options = CompareOptions {
        nt: 6,
        baseline: Baseline::new().with_max_iterations(20),
        warm_start: false,
        safety_filter: None,
    };
    let c = compare(&network(2), &problem, &table_scenarios(&problem), &options).expect("ok");
    assert_eq!(c.rows.len(), 2);
}

#[test]
fn compare_fills_the_table_and_the_trajectories() {
    // An untrained Φ and a coarse grid: this checks the bookkeeping, not the numbers.
    let problem = crate::problem::tests::named("corridor");
    let nt = 10;
    let options = CompareOptions {
        nt,
        baseline: Baseline::new().with_max_iterations(30),
        warm_start: false,
        safety_filter: None,
    };
    let scenarios = table_scenarios(&problem);
    let out = compare(&network(4), &problem, &scenarios, &options).expect("runs");
    assert_eq!(out.rows.len(), 6);
    assert_eq!(out.trajectories.len(), 6);
    let methods: Vec<&str> = out.rows.iter().map(|r| r.method.as_str()).collect();
    assert_eq!(
        methods,
        ["NN", "baseline", "NN", "baseline", "NN", "baseline"]
    );
    for r in &out.rows {
        assert!(r.l_plus_g.is_finite() && r.seconds >= 0.0, "{r:?}");
        assert!((r.l + r.g - r.l_plus_g).abs() < 1e-9);
        assert_eq!(r.status.is_some(), r.method == "baseline");
    }
    assert_eq!(out.rows[0].interval, "[0, 1]");
    assert_eq!(out.rows[2].interval, "[0.1, 1]");

    // ⌊0.1 · 10⌋ = 1 step before the shock, 1 + 10 − 1 = 10 after it.
    let steps_after = 10;
    for t in &out.trajectories {
        assert_eq!(t.path.times.len(), t.path.states.len());
        assert!(t.path.states.iter().all(|z| z.len() == 4));
        let last = *t.path.times.last().expect("times");
        assert!((last - 1.0).abs() < 1e-5, "{}: ends at {last}", t.scenario);
        match &t.shock {
            None => {
                assert_eq!(t.path.times.len(), nt + 1);
                assert_eq!(t.path.states[0], problem.initial_state().to_vec());
                assert!(t.pre_shock.is_none());
            }
            Some(shock) => {
                assert_eq!(t.path.times.len(), steps_after + 1);
                assert!((t.path.times[0] - 0.1).abs() < 1e-6);
                if t.method == "NN" {
                    let pre = t.pre_shock.as_ref().expect("the NN's pre-shock leg");
                    assert_eq!(pre.times.len(), 2);
                    let before = pre.states.last().expect("states");
                    let after = &t.path.states[0];
                    for ((b, xi), a) in before.iter().zip(&shock.xi).zip(after) {
                        assert!((b + xi - a).abs() < 1e-6);
                    }
                } else {
                    assert!(t.pre_shock.is_none());
                }
            }
        }
    }
    // The baseline starts where the NN's reported leg starts.
    for pair in out.trajectories.chunks(2) {
        assert_eq!(pair[0].path.states[0], pair[1].path.states[0]);
        assert_eq!(pair[0].path.times.len(), pair[1].path.times.len());
    }

    // The Markdown table: a header, a rule and six rows of nine cells (the |ξ| escaped).
    let table = out.markdown();
    let lines: Vec<&str> = table.lines().collect();
    assert_eq!(lines.len(), 8, "{table}");
    for line in &lines {
        let cells = line.replace("\\|", "").matches('|').count();
        assert_eq!(cells, 9, "{line}");
    }
    assert!(table.contains("minor shock \\|ξ\\| = 0.94"));
    // The JSON of trajectories.json round-trips.
    let file = out.trajectory_file();
    let json = serde_json::to_string(&file).expect("serialises");
    let back: TrajectoryFile = serde_json::from_str(&json).expect("parses");
    assert_eq!(back, file);
    let value: serde_json::Value = serde_json::from_str(&json).expect("parses");
    let first = &value["trajectories"][0];
    for key in [
        "scenario",
        "method",
        "times",
        "states",
        "shock",
        "pre_shock",
    ] {
        assert!(first.get(key).is_some(), "missing key {key}");
    }
}
