//! The scenario format: generators, shipped files, overlays and round trips.

use super::named;
use crate::config::RunConfig;
use crate::problem::scenario::agents::{AgentsSpec, GridSpec, LineSpec, RingSpec};
use crate::problem::scenario::{ProblemSection, builtin};
use crate::problem::{Mode, Problem, build_problem};

/// The `[model]` and `[train]` sections of the configs below (only `[problem]` is tested).
const MODEL_AND_TRAIN: &str = "
[model]
width = 8

[train]
iters = 1
n_train = 4
nt = 2
nt_val = 2
lr = 0.01
lr_freq = 10
sample_freq = 10
val_freq = 10
";

#[test]
fn every_shipped_scenario_resolves_and_builds() {
    let names = builtin::names();
    for want in [
        "corridor",
        "swarm50",
        "swap2",
        "swap12",
        "midcross2",
        "midcross4",
        "midcross20",
        "midcross30",
    ] {
        assert!(names.contains(&want), "{want} missing from {names:?}");
    }
    for name in names {
        let p = named(name);
        assert_eq!(p.name(), name);
        assert_eq!(p.initial_state().len(), p.state_dim());
        assert_eq!(p.target().len(), p.state_dim());
        assert!(p.geometry().is_some());
    }
}

#[test]
fn the_reference_names_mean_the_shipped_scenarios() {
    let p = build_problem(&ProblemSection {
        name: "softcorridor".into(),
        ..Default::default()
    })
    .expect("softcorridor");
    assert_eq!(p.name(), "corridor");
}

#[test]
fn line_generator_gives_the_references_midcross4() {
    // The reference: xx = linspace(−2, 2, 4), starts (xx, −2), targets (flip(xx), 2).
    let p = named("midcross4");
    let xx = [-2.0f32, -2.0 / 3.0, 2.0 / 3.0, 2.0];
    for i in 0..4 {
        let (s, t) = (
            &p.initial_state()[2 * i..2 * i + 2],
            &p.target()[2 * i..2 * i + 2],
        );
        assert!(
            (s[0] - xx[i]).abs() < 1e-6 && s[1] == -2.0,
            "start {i}: {s:?}"
        );
        assert!(
            (t[0] - xx[3 - i]).abs() < 1e-6 && t[1] == 2.0,
            "target {i}: {t:?}"
        );
    }
    assert_eq!(p.scenario().radius, 0.4);
}

#[test]
fn midcross30_rows_cycle_and_mirror() {
    let p = named("midcross30");
    let (x0, y) = (p.initial_state(), p.target());
    for i in 0..30 {
        let c = [6.0, 4.0, 2.0][i % 3];
        assert_eq!(x0[2 * i + 1], -c);
        assert_eq!(y[2 * i + 1], c);
        assert!((y[2 * i] + x0[2 * i]).abs() < 1e-6);
    }
}

#[test]
fn ring_and_grid_generators() {
    let ring = AgentsSpec {
        ring: Some(RingSpec {
            count: 4,
            radius: 2.0,
            centre: Some(vec![1.0, 0.0]),
            phase: 0.0,
        }),
        ..Default::default()
    };
    let (s, t) = ring.expand(2).expect("ring");
    assert_eq!(s.len(), 4);
    assert!((s[0][0] - 3.0).abs() < 1e-6 && s[0][1].abs() < 1e-6);
    assert!(
        (t[0][0] + 1.0).abs() < 1e-6 && t[0][1].abs() < 1e-6,
        "antipode: {:?}",
        t[0]
    );
    assert!((s[1][1] - 2.0).abs() < 1e-6);
    let grid = AgentsSpec {
        grid: Some(GridSpec {
            counts: vec![2, 3, 1],
            spacing: 1.0,
            start_centre: vec![0.0, 0.0, 1.0],
            target_centre: vec![5.0, 0.0, 1.0],
        }),
        ..Default::default()
    };
    let (s, t) = grid.expand(3).expect("grid");
    assert_eq!(s.len(), 6);
    assert_eq!(s[0], vec![-0.5, -1.0, 1.0]);
    assert_eq!(t[5], vec![5.5, 1.0, 1.0]);
    let line = AgentsSpec {
        line: Some(LineSpec {
            count: 3,
            from: vec![-1.0, -4.0],
            to: vec![1.0, -4.0],
            centre: Some(vec![0.0, 1.0]),
        }),
        ..Default::default()
    };
    let (s, t) = line.expand(2).expect("line");
    assert_eq!(s[1], vec![0.0, -4.0]);
    assert_eq!(t[0], vec![1.0, 6.0]);
}

#[test]
fn keys_given_with_a_shipped_name_replace_the_shipped_ones() {
    let text = r#"
[problem]
name = "corridor"
alpha = [50.0, 10000.0, 300.0]
radius = 0.4
"#;
    let c = RunConfig::from_toml(&format!("{text}{MODEL_AND_TRAIN}"), "test").expect("valid");
    let p = build_problem(&c.problem_spec()).expect("builds");
    assert_eq!(p.multipliers().alpha[0], 50.0);
    assert_eq!(p.geometry().expect("agents").radius, 0.4);
    // The rest is the shipped corridor's, and the resolved config says so in full.
    assert_eq!(p.initial_state(), &[-2.0, -2.0, 2.0, -2.0]);
    let saved = c.to_toml();
    assert!(
        saved.contains("gaussian_hills") && saved.contains("starts"),
        "{saved}"
    );
    let again = RunConfig::from_toml(&saved, "saved").expect("the saved config reads back");
    assert_eq!(again, c);
}

#[test]
fn a_new_scenario_round_trips_through_the_saved_config() {
    let text = r#"
[problem]
name = "three-in-a-box"
agent_dim = 2
radius = 0.2
initial_std = 0.1
alpha = [100.0, 1000.0, 300.0]
beta = [0.1, 0.1, 0.1]

[problem.agents]
starts = [[-2.0, 0.0], [0.0, -2.0], [2.0, 0.0]]
targets = [[2.0, 0.0], [0.0, 2.0], [-2.0, 0.0]]

[[problem.obstacles]]
kind = "boxes"
boxes = [{ lo = [-0.5, -0.5], hi = [0.5, 0.5] }]
plateau = 10.0
bumps = [{ mean = [0.0, 0.0], variance = [0.3, 0.3] }]
"#;
    let c = RunConfig::from_toml(&format!("{text}{MODEL_AND_TRAIN}"), "test").expect("valid");
    let p = build_problem(&c.problem_spec()).expect("builds");
    assert_eq!(p.name(), "three-in-a-box");
    assert_eq!(p.state_dim(), 6);
    let g = p.geometry().expect("agents");
    assert_eq!(g.hard.len(), 1);
    // An interaction term by default, with the reference's cut-offs.
    let i = c.problem.interaction.expect("default W");
    assert_eq!((i.train_cutoff, i.eval_cutoff), (2.2, 2.0));
    let again = RunConfig::from_toml(&c.to_toml(), "saved").expect("reads back");
    assert_eq!(again, c);
    // An agent at the box's centre pays the indicator in evaluation, the plateau plus the bump
    // in training.
    let dev = {
        #[allow(deprecated)]
        burn::tensor::Device::ndarray()
    };
    let z = crate::tensor_io::matrix(vec![0.0, 0.0, 0.0, -2.0, 2.0, 0.0], 1, 6, &dev);
    let q_eval = crate::tensor_io::scalar(p.obstacle(z.clone(), Mode::Eval).expect("Q"));
    let q_train = crate::tensor_io::scalar(p.obstacle(z, Mode::Train).expect("Q"));
    assert_eq!(q_eval, 1.0);
    let bump = 1.0 / (2.0 * std::f32::consts::PI * 0.3);
    assert!((q_train - (10.0 + bump)).abs() < 1e-4, "{q_train}");
}
