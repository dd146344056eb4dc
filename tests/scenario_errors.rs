//! Bad scenario input is a clear error that names the file and the key, and nothing starts
//! (issue "pose your own problem", item 7).

mod common;
use common::{neural_oc_err, path_str, temp_dir};

use neural_oc::config::RunConfig;

/// A valid user scenario: three agents in the plane and one box; `{problem}` is replaced.
const BASE: &str = r#"
[problem]
name = "three"
agent_dim = 2
radius = 0.2
initial_std = 0.1
alpha = [100.0, 1000.0, 300.0]
beta = [0.1, 0.1, 0.1]
{extra}

[problem.agents]
starts = [[-2.0, 0.0], [0.0, -2.0], [2.0, 0.0]]
targets = [[2.0, 0.0], [0.0, 2.0], [-2.0, 0.0]]
{agents}

[[problem.obstacles]]
kind = "boxes"
boxes = [{ lo = [-0.5, -0.5], hi = [0.5, 0.5] }]
plateau = 10.0
bumps = [{ mean = [0.0, 0.0], variance = [0.3, 0.3] }]
{obstacle}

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
"#;

fn config(extra: &str, agents: &str, obstacle: &str) -> String {
    BASE.replace("{extra}", extra)
        .replace("{agents}", agents)
        .replace("{obstacle}", obstacle)
}

/// The error of a config text, as a user sees it (file named `bad.toml`).
fn error(text: &str) -> String {
    RunConfig::from_toml(text, "bad.toml")
        .expect_err("the config must be refused")
        .to_string()
}

fn assert_names(err: &str, key: &str, words: &[&str]) {
    assert!(err.contains("bad.toml"), "no file in: {err}");
    assert!(err.contains(key), "no key `{key}` in: {err}");
    for w in words {
        assert!(err.contains(w), "no `{w}` in: {err}");
    }
}

#[test]
fn the_base_scenario_is_valid() {
    RunConfig::from_toml(&config("", "", ""), "ok.toml").expect("valid");
}

#[test]
fn starts_and_targets_of_different_lengths() {
    let text = config("", "", "").replace(
        "targets = [[2.0, 0.0], [0.0, 2.0], [-2.0, 0.0]]",
        "targets = [[2.0, 0.0], [0.0, 2.0]]",
    );
    assert_names(
        &error(&text),
        "problem.agents.targets",
        &["2 targets for 3 starts"],
    );
}

#[test]
fn a_start_of_the_wrong_dimension() {
    let text = config("", "", "").replace("[0.0, -2.0], [2.0", "[0.0, -2.0, 1.0], [2.0");
    assert_names(
        &error(&text),
        "problem.agents.starts[1]",
        &["3 coordinates", "agent_dim is 2"],
    );
}

#[test]
fn a_start_or_target_inside_a_hard_obstacle() {
    let text = config("", "", "").replace("[0.0, -2.0], [2.0, 0.0]]", "[0.1, 0.2], [2.0, 0.0]]");
    assert_names(
        &error(&text),
        "problem.agents.starts[1]",
        &["inside obstacles[0]", "boxes"],
    );
    let text = config("", "", "").replace("[0.0, 2.0], [-2.0", "[0.0, 0.0], [-2.0");
    assert_names(
        &error(&text),
        "problem.agents.targets[1]",
        &["inside obstacles[0]"],
    );
}

#[test]
fn two_starts_closer_than_two_radii() {
    let text = config("", "", "").replace("[0.0, -2.0], [2.0, 0.0]]", "[0.0, -2.0], [0.1, -1.8]]");
    assert_names(
        &error(&text),
        "problem.agents.starts[2]",
        &["closer than 2r"],
    );
}

#[test]
fn non_positive_radius_variance_and_spread() {
    let text = config("", "", "").replace("radius = 0.2", "radius = 0.0");
    assert_names(&error(&text), "problem.radius", &["> 0"]);
    let text = config("", "", "").replace("radius = 0.2", "radius = -1.0");
    assert_names(&error(&text), "problem.radius", &["> 0"]);
    let text = config("", "", "").replace("initial_std = 0.1", "initial_std = 0.0");
    assert_names(&error(&text), "problem.initial_std", &["> 0"]);
    let text = config("", "", "").replace("variance = [0.3, 0.3]", "variance = [0.3, -0.3]");
    assert_names(
        &error(&text),
        "problem.obstacles[0].bumps[0].variance",
        &["> 0"],
    );
}

#[test]
fn nan_and_infinite_numbers() {
    let text = config("", "", "").replace("[2.0, 0.0], [0.0, 2.0]", "[nan, 0.0], [0.0, 2.0]");
    assert_names(&error(&text), "problem.agents.targets[0]", &["finite"]);
    let text = config("", "", "").replace("[-2.0, 0.0], [0.0, -2.0]", "[-inf, 0.0], [0.0, -2.0]");
    assert_names(&error(&text), "problem.agents.starts[0]", &["finite"]);
    let text = config("", "", "").replace("radius = 0.2", "radius = inf");
    assert_names(&error(&text), "problem.radius", &["finite"]);
    let text = config("", "", "").replace("initial_std = 0.1", "initial_std = nan");
    assert_names(&error(&text), "problem.initial_std", &["finite"]);
}

#[test]
fn an_unknown_obstacle_kind_lists_the_known_ones() {
    let text = config("", "", "").replace("kind = \"boxes\"", "kind = \"cylinder\"");
    let err = error(&text);
    assert!(
        err.contains("bad.toml") && err.contains("cylinder"),
        "{err}"
    );
    for kind in neural_oc::problem::obstacles::OBSTACLE_KINDS {
        assert!(err.contains(kind), "no `{kind}` in: {err}");
    }
}

#[test]
fn an_unknown_key_and_a_missing_generator() {
    let err = error(&config("colour = \"red\"", "", ""));
    assert!(err.contains("bad.toml") && err.contains("colour"), "{err}");
    let text = config("", "", "")
        .replace("starts = [[-2.0, 0.0], [0.0, -2.0], [2.0, 0.0]]\n", "")
        .replace("targets = [[2.0, 0.0], [0.0, 2.0], [-2.0, 0.0]]\n", "");
    assert_names(&error(&text), "problem.agents", &["exactly one of"]);
    let text = config("", "[problem.agents.ring]\ncount = 3\nradius = 1.0", "");
    assert_names(
        &error(&text),
        "problem.agents",
        &["exactly one of", "2 given"],
    );
}

#[test]
fn an_unknown_problem_name_says_how_to_describe_one() {
    let text = "[problem]\nname = \"nowhere\"\n[model]\nwidth = 8\n[train]\niters = 1\nn_train = 4\nnt = 2\nnt_val = 2\nlr = 0.01\nlr_freq = 10\nsample_freq = 10\nval_freq = 10\n";
    assert_names(
        &error(text),
        "problem.name",
        &["corridor", "swarm50", "swap2", "agents"],
    );
}

#[test]
fn nothing_starts_on_a_bad_scenario() {
    let dir = temp_dir("bad-scenario");
    let file = dir.join("bad.toml");
    std::fs::write(
        &file,
        config("", "", "").replace("radius = 0.2", "radius = 0.0"),
    )
    .expect("write");
    let out = dir.join("run");
    let err = neural_oc_err(&[
        "train",
        "--config",
        path_str(&file),
        "--out",
        path_str(&out),
    ]);
    assert!(
        err.contains("bad.toml") && err.contains("problem.radius"),
        "{err}"
    );
    assert!(
        !out.exists(),
        "a run directory was created for a bad config"
    );
    std::fs::remove_dir_all(&dir).ok();
}
