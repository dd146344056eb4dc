//! Training that ends certified (`[train] certify`): the config key, the rows and the final
//! line against `eval`'s certificate of the saved model, and resume inside the certify phase.

mod common;

use common::{neural_oc_ok, path_str, run_parameters, temp_dir};
use neural_oc::config::{Certify, RunConfig};
use neural_oc::error::Result;
use neural_oc::train::certify::round_lr;
use neural_oc::train::{
    CertifyReport, Checkpointer, Interrupt, IterationReport, MetricsFile, Observer, RunDir, Trainer,
};

/// Four agents on a ring of radius 2 swapping to their antipodes around a hard disc of radius
/// 0.6 at the centre (the issue's user scenario, shrunk): width 8, 32 samples, 8 RK4 steps.
/// `agents` replaces the ring, `certify` the `[train] certify` value.
fn ring_disc(agents: &str, certify: &str) -> String {
    format!(
        r#"
[problem]
name = "ring-disc-test"
agent_dim = 2
radius = 0.3
initial_std = 0.05
alpha = [100.0, 10000.0, 300.0]
beta = [0.02, 0.02, 0.02]

[problem.agents]
{agents}

[[problem.obstacles]]
kind = "truncated_gaussians"
centres = [[0.0, 0.0]]
variance = [0.5, 0.5]
radius = 0.6
train_margin = 1.0

[model]
width = 8

[train]
iters = 30
n_train = 32
nt = 8
nt_val = 8
lr = 0.05
lr_freq = 30
sample_freq = 10
val_freq = 5
log_freq = 5
checkpoint_freq = 10
seed = 3
certify = {certify}
"#
    )
}

const RING: &str = "ring = { count = 4, radius = 2.0 }";

/// `val_freq` of [`ring_disc`]'s runs.
const VAL_FREQ: usize = 5;

fn error_of(certify: &str) -> String {
    RunConfig::from_toml(&ring_disc(RING, certify), "configs/user.toml")
        .expect_err("rejected")
        .to_string()
}

#[test]
fn the_certify_key_is_on_by_default_off_with_false_and_checked() {
    let on = RunConfig::from_toml(&ring_disc(RING, "true"), "t").unwrap();
    assert_eq!(on.train.certify, Certify::default());
    let settings = on.train.certify.settings().unwrap();
    assert_eq!(
        (
            settings.rounds,
            settings.factor,
            settings.margin,
            settings.hard
        ),
        (6, 3.0, 0.01, 0.25)
    );
    assert_eq!((settings.nt, settings.lr), (None, None));
    // Rounds of ⌈30 / 12⌉ = 3: at most half the schedule in all; all 32 starts (< 100).
    assert_eq!(settings.round_iters(30), 3);
    assert_eq!(settings.starts_of(32), 32);
    let off = RunConfig::from_toml(&ring_disc(RING, "false"), "t").unwrap();
    assert_eq!(off.train.certify, Certify::Off);
    // Absent means on; the resolved config round-trips either way.
    let text = ring_disc(RING, "false").replace("certify = false", "");
    assert_eq!(
        RunConfig::from_toml(&text, "t").unwrap().train.certify,
        Certify::default()
    );
    for c in [&on, &off] {
        assert_eq!(&RunConfig::from_toml(&c.to_toml(), "t").unwrap(), c);
    }
    let table = RunConfig::from_toml(
        &ring_disc(RING, "{ rounds = 5, iters = 7, lr = 1e-3 }"),
        "t",
    )
    .unwrap();
    let s = table.train.certify.settings().unwrap();
    assert_eq!((s.rounds, s.iters, s.lr), (5, Some(7), Some(1e-3)));
    assert_eq!(RunConfig::from_toml(&table.to_toml(), "t").unwrap(), table);

    for (value, key, allowed) in [
        ("{ factor = 1.0 }", "train.certify.factor", "> 1"),
        ("{ margin = -0.1 }", "train.certify.margin", "[0, 1)"),
        ("{ margin = 1.5 }", "train.certify.margin", "[0, 1)"),
        ("{ iters = 0 }", "train.certify.iters", "≥ 1"),
        ("{ starts = 33 }", "train.certify.starts", "n_train = 32"),
        ("{ lr = 0.0 }", "train.certify.lr", "> 0"),
        ("{ nt = 0 }", "train.certify.nt", "≥ 1"),
        ("{ hard = 1.0 }", "train.certify.hard", "[0, 1)"),
        ("{ hard = -0.5 }", "train.certify.hard", "[0, 1)"),
    ] {
        let err = error_of(value);
        assert!(
            err.contains("configs/user.toml") && err.contains(key) && err.contains(allowed),
            "{value}: {err}"
        );
    }
    // The rounds' rate: one decay above the schedule's last (corridor: iteration 1800 of
    // lr_freq 600 trains at 1e-2 · 0.1² = 1e-4, so 1e-3), at most the first rate, refine's
    // fixed rate, or the config's.
    let corridor = RunConfig::default_corridor();
    let default = neural_oc::config::CertifySection::default();
    let rate = |c: &RunConfig| round_lr(&c.train, &default).unwrap();
    assert!(
        (rate(&corridor) - 1e-3).abs() < 1e-15,
        "{}",
        rate(&corridor)
    );
    let mut short = corridor.clone();
    short.train.iters = 601; // iteration 601 is the first at 1e-3: one decay above is 1e-2
    assert!((rate(&short) - 1e-2).abs() < 1e-15, "{}", rate(&short));
    short.train.iters = 600; // never decayed: the first rate, not above it
    assert!((rate(&short) - 1e-2).abs() < 1e-15, "{}", rate(&short));
    let mut refined = corridor.clone();
    refined.train.refine = Some(neural_oc::config::RefineSection {
        iter: 1000,
        n_train: None,
        lr: Some(3e-5),
    });
    assert_eq!(rate(&refined), 3e-5);
    let chosen = neural_oc::config::CertifySection {
        lr: Some(0.5),
        ..default.clone()
    };
    assert_eq!(round_lr(&corridor.train, &chosen).unwrap(), 0.5);

    let err = error_of("{ round = 2 }");
    assert!(
        err.contains("configs/user.toml") && err.contains("round") && err.contains("rounds"),
        "{err}"
    );
    let err = error_of("\"yes\"");
    assert!(
        err.contains("configs/user.toml") && err.contains("certify") && err.contains("true, false"),
        "{err}"
    );
}

/// The `certify` rows of `dir/metrics.jsonl`.
fn certify_rows(dir: &std::path::Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(dir.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .filter(|r| r["kind"] == "certify")
        .collect()
}

/// `text` (a [`ring_disc`] config) with α₂ = 10, α₃ = 1: too weak to keep the agents apart
/// and out of the disc in a few dozen iterations.
fn weak(text: String) -> String {
    text.replace(
        "alpha = [100.0, 10000.0, 300.0]",
        "alpha = [100.0, 10.0, 1.0]",
    )
}

/// Writes `text` to `dir/NAME.toml` and trains it into `dir/NAME` (`--quiet`, then `extra`);
/// the run directory and stdout.
fn train_quiet(
    dir: &std::path::Path,
    name: &str,
    text: &str,
    extra: &[&str],
) -> (std::path::PathBuf, String) {
    let config = dir.join(format!("{name}.toml"));
    std::fs::write(&config, text).unwrap();
    let run = dir.join(name);
    let mut args = vec![
        "train",
        "--config",
        path_str(&config),
        "--out",
        path_str(&run),
        "--quiet",
    ];
    args.extend_from_slice(extra);
    let stdout = neural_oc_ok(&args);
    (run, stdout)
}

/// Two agents crossing a wall through a gap of width 0.8 between two hard boxes, each to the
/// mirror image of the other's start (the issue's second user scenario, shrunk).
const GAP: &str = r#"starts = [[-0.6, -1.5], [0.6, -1.5]]
targets = [[0.6, 1.5], [-0.6, 1.5]]

[[problem.obstacles]]
kind = "boxes"
boxes = [{ lo = [-5.0, -0.2], hi = [-0.4, 0.2] }, { lo = [0.4, -0.2], hi = [5.0, 0.2] }]
plateau = 10.0
bumps = [{ mean = [-2.7, 0.0], variance = [2.0, 0.2] }, { mean = [2.7, 0.0], variance = [2.0, 0.2] }]
train_margin = 1.0
"#;

#[test]
fn weak_multipliers_collide_after_the_schedule_and_rounds_end_certified_as_eval_says() {
    // The ring around the disc and the gap, with α₂, α₃ too weak for their 100 iterations:
    // the agents collide (and the ring's enter the disc) after the schedule; rounds of 30
    // iterations with the violated α × 10 end certified, and eval of the saved model agrees.
    let ring = weak(ring_disc(RING, ""));
    let gap = ring_disc(GAP, "")
        .replace("radius = 0.3", "radius = 0.15")
        .replace(
            "alpha = [100.0, 10000.0, 300.0]",
            "alpha = [100.0, 100.0, 10.0]",
        );
    // The gap scenario's own obstacle replaces the disc.
    let gap = {
        let (a, b) = (
            gap.find("[[problem.obstacles]]\nkind = \"truncated")
                .unwrap(),
            gap.find("[model]").unwrap(),
        );
        format!("{}{}", &gap[..a], &gap[b..])
    };
    let dir = temp_dir("rounds");
    for (name, text) in [("ring", ring), ("gap", gap)] {
        let text = text
            .replace("iters = 30", "iters = 100")
            .replace("lr_freq = 30", "lr_freq = 100")
            .replace(
                "certify = ",
                "certify = { rounds = 3, iters = 30, factor = 10.0 }",
            );
        let (run, stdout) = train_quiet(&dir, name, &text, &[]);
        let rows = certify_rows(&run);
        let (first, last) = (&rows[0], rows.last().unwrap());
        assert_eq!(first["iteration"], 100, "{name}: {first}");
        assert_eq!(first["certified"], false, "{name}: {first}");
        assert_eq!(first["violated"]["pairs"], true, "{name}: {first}");
        assert!(rows.len() >= 2, "{name}: at least one round: {rows:?}");
        // Rounds 0, 1, … in order, each at the iteration its round ended: its last, or the
        // validation point whose parameters passed (then the run's last certificate).
        for (k, row) in rows.iter().enumerate() {
            assert_eq!(row["round"], k, "{name}: {row}");
            let iteration = row["iteration"].as_u64().unwrap() as usize;
            if row["early"] == true {
                assert_eq!(row["certified"], true, "{name}: {row}");
                assert!(k >= 1 && iteration > 100 + 30 * (k - 1) && iteration < 100 + 30 * k);
                assert_eq!(iteration % VAL_FREQ, 0, "{name}: {row}");
            } else {
                assert_eq!(iteration, 100 + 30 * k, "{name}: {row}");
            }
            assert_eq!(row["finished"], k + 1 == rows.len(), "{name}: {row}");
        }
        assert_eq!(last["certified"], true, "{name}: {last}");
        let final_line = stdout.lines().last().unwrap_or_default();
        assert!(
            final_line.starts_with("certified after"),
            "{name}: {stdout}"
        );
        let state = RunDir::open(&run).unwrap().state;
        assert_eq!(Some(state.iteration as u64), last["iteration"].as_u64());
        let phase = state.certify.unwrap();
        assert_eq!(phase.certified, Some(true));
        // The last round trained on ⌊0.25 · n_train⌋ = 8 hard starts of d = 4 or 8 entries,
        // none of which collides at t = 0.
        let d = if name == "ring" { 8 } else { 4 };
        assert_eq!(phase.hard_starts.len(), 8 * d, "{name}");
        // eval (x₀, its default n_t = 50) computes the same numbers from the saved best
        // model, and they pass.
        let eval: serde_json::Value = serde_json::from_str(&neural_oc_ok(&[
            "eval",
            "--checkpoint",
            path_str(&run),
            "--json",
        ]))
        .unwrap();
        let logged = &last["check"]["x0_eval_nt"];
        assert_eq!(
            logged["min_pair_distance_over_2r"],
            eval["min_pair_distance_over_2r"]
        );
        assert_eq!(
            logged["max_obstacle_penetration"],
            eval["max_obstacle_penetration"]
        );
        let pair = eval["min_pair_distance_over_2r"].as_f64().unwrap();
        assert!(pair >= 1.01, "{name}: certified, yet eval says {pair}");
        assert_eq!(eval["max_obstacle_penetration"].as_f64(), Some(0.0));
        assert_eq!(
            (eval["Q"].as_f64(), eval["W"].as_f64()),
            (Some(0.0), Some(0.0))
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// Raises `interrupt` after iteration `at`.
struct StopAfter {
    at: usize,
    interrupt: Interrupt,
}

impl Observer for StopAfter {
    fn on_iteration(&mut self, _: &Trainer, r: &IterationReport) -> Result<()> {
        if r.iteration == self.at {
            self.interrupt.raise();
        }
        Ok(())
    }
}

/// Collects the certify reports.
struct Reports(std::sync::Arc<std::sync::Mutex<Vec<CertifyReport>>>);

impl Observer for Reports {
    fn on_iteration(&mut self, _: &Trainer, _: &IterationReport) -> Result<()> {
        Ok(())
    }

    fn on_certify(&mut self, _: &Trainer, r: &CertifyReport) -> Result<()> {
        self.0.lock().unwrap().push(r.clone());
        Ok(())
    }
}

/// The rows of `metrics.jsonl` without the wall-clock fields.
fn rows_without_time(dir: &std::path::Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(dir.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| {
            let mut v: serde_json::Value = serde_json::from_str(l).unwrap();
            let o = v.as_object_mut().unwrap();
            o.remove("elapsed_s");
            o.remove("certificate_s");
            o.remove("hard_starts_s");
            v
        })
        .collect()
}

#[test]
fn a_run_resumed_inside_a_certify_round_ends_bit_identical_to_the_uninterrupted_one() {
    // Two agents whose starts are 1.5 · 2r apart, and a margin that asks for 1.9 · 2r: x₀
    // itself fails, so every certificate fails, and the run trains both rounds (α₃ × 3 each).
    let agents = "starts = [[-0.45, 3.0], [0.45, 3.0]]\ntargets = [[0.45, 4.5], [-0.45, 4.5]]";
    let text = ring_disc(agents, "{ rounds = 2, iters = 8, margin = 0.9 }");
    let config = RunConfig::from_toml(&text, "t").unwrap();
    let dir = temp_dir("resume");
    let device = neural_oc::device::device_by_name("ndarray").unwrap();
    let train = |run: &std::path::Path, stop: Option<usize>| -> Result<Vec<CertifyReport>> {
        let reports = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let interrupt = Interrupt::new();
        let mut trainer = if run.join("state.json").is_file() {
            Trainer::resume(run, None, &device)?
        } else {
            std::fs::create_dir_all(run).unwrap();
            neural_oc::train::checkpoint::save_config(&config, run)?;
            Trainer::new(config.clone(), &device)?
        };
        let mut observers: Vec<Box<dyn Observer>> = vec![
            Box::new(MetricsFile::resume(run, 5, trainer.iteration())?),
            Box::new(Checkpointer {
                dir: run.to_path_buf(),
                freq: 10,
            }),
            Box::new(Reports(reports.clone())),
        ];
        if let Some(at) = stop {
            observers.push(Box::new(StopAfter {
                at,
                interrupt: interrupt.clone(),
            }));
        }
        trainer.run_until(&mut observers, &interrupt)?;
        Ok(reports.lock().unwrap().clone())
    };
    let whole = dir.join("whole");
    let reports = train(&whole, None).unwrap();
    assert_eq!(reports.len(), 3, "{reports:?}");
    assert_eq!(
        reports
            .iter()
            .map(|r| (r.iteration, r.round))
            .collect::<Vec<_>>(),
        [(30, 0), (38, 1), (46, 2)]
    );
    assert!(reports.iter().all(|r| !r.certified && r.violated.pairs));
    assert_eq!(reports[1].alpha[2], 900.0);
    assert_eq!(reports[2].alpha[2], 2700.0);
    assert!(reports[2].finished && reports[2].next.is_none());
    assert!(
        reports[2]
            .line()
            .starts_with("not certified after 2 rounds")
    );
    assert!(
        reports[2].line().contains("α₃ 2700"),
        "{}",
        reports[2].line()
    );

    // Stopped at iteration 41 (round 2 is 39 … 46), a checkpoint committed there, resumed.
    let split = dir.join("split");
    match train(&split, Some(41)) {
        Err(neural_oc::Error::Interrupted { iteration: 41, .. }) => {}
        other => panic!("expected the interrupt at 41, got {other:?}"),
    }
    let state = RunDir::open(&split).unwrap().state;
    let c = state.certify.clone().expect("the certify state is saved");
    assert_eq!((state.iteration, c.round, c.round_end), (41, 2, 46));
    assert_eq!(c.multipliers.alpha[2], 2700.0);
    train(&split, None).unwrap();

    assert_eq!(run_parameters(&split), run_parameters(&whole));
    assert_eq!(rows_without_time(&split), rows_without_time(&whole));
    // The whole state but the Adam record's hash: its bytes differ between the two runs,
    // although every parameter, which Adam's moments move, is the same bit for bit.
    let state = |dir| {
        let mut s = RunDir::open(dir).unwrap().state;
        s.optimizer = None;
        s
    };
    assert_eq!(state(&split), state(&whole));
    // A finished phase is not trained again.
    assert!(Trainer::resume(&whole, None, &device).unwrap().iteration() == 46);
    let _ = std::fs::remove_dir_all(&dir);
}

/// `eval --certify` gives the certify phase's check of a saved run, and `train --resume` of a
/// finished run that never had the phase (trained with it off, or before it existed) runs it;
/// the check of the model it ends with is the phase's last, number for number.
#[test]
fn eval_certify_checks_a_run_and_resume_runs_the_phase_a_run_never_had() {
    let dir = temp_dir("certify-resume-never");
    let (run, _) = train_quiet(&dir, "ring", &weak(ring_disc(RING, "false")), &[]);
    assert!(certify_rows(&run).is_empty(), "certify = false: no phase");
    let check = |run: &std::path::Path| -> serde_json::Value {
        serde_json::from_str(&neural_oc_ok(&[
            "eval",
            "--checkpoint",
            path_str(run),
            "--certify",
            "--json",
        ]))
        .unwrap()
    };
    let before = check(&run);
    assert_eq!(before["certified"], false, "{before}");
    assert_eq!(before["violated"]["pairs"], true, "{before}");
    // x₀ on eval's default grid: eval's own certificate.
    let eval: serde_json::Value = serde_json::from_str(&neural_oc_ok(&[
        "eval",
        "--checkpoint",
        path_str(&run),
        "--json",
    ]))
    .unwrap();
    assert_eq!(
        before["check"]["x0_eval_nt"]["min_pair_distance_over_2r"],
        eval["min_pair_distance_over_2r"]
    );
    assert_eq!(before["check"]["n_starts"].as_u64(), Some(32));
    let line = neural_oc_ok(&["eval", "--checkpoint", path_str(&run), "--certify"]);
    assert!(line.starts_with("not certified (bound"), "{line}");
    // With the phase off in its config, the finished run has nothing to resume.
    let err = common::neural_oc_err(&["train", "--resume", path_str(&run), "--quiet"]);
    assert!(err.contains("no more"), "{err}");
    // Turned on (as a run from before the phase reads), resume runs it.
    let text = std::fs::read_to_string(run.join("config.toml")).unwrap();
    let text = text.replace("certify = false\n", "");
    assert!(!text.contains("certify"), "{text}");
    std::fs::write(
        run.join("config.toml"),
        text.replace(
            "[train]\n",
            "[train]\ncertify = { factor = 10.0, iters = 30 }\n",
        ),
    )
    .unwrap();
    let out = common::neural_oc(&["train", "--resume", path_str(&run)]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("the certify phase, which this run has not had"),
        "{stderr}"
    );
    let rows = certify_rows(&run);
    assert_eq!(rows[0]["iteration"], 30, "{:?}", rows[0]);
    assert_eq!(
        rows[0]["check"], before["check"],
        "the phase's first check is eval's"
    );
    let last = rows.last().unwrap();
    assert_eq!(last["finished"], true);
    let after = check(&run);
    assert_eq!(after["certified"], last["certified"]);
    if last["certified"] == true {
        assert_eq!(after["check"], last["check"]);
    } else {
        // Not certified: the run keeps the schedule's parameters, whose check is the first.
        assert_eq!(last["kept_schedule"].as_u64(), Some(30));
        assert_eq!(after["check"], rows[0]["check"]);
    }
    // A scenario with nothing to certify is refused, naming what is missing.
    let corridor = neural_oc_err_eval_certify();
    assert!(corridor.contains("nothing to certify"), "{corridor}");
}

/// `eval --certify` of a run of a problem without hard obstacles or interaction term.
fn neural_oc_err_eval_certify() -> String {
    let dir = temp_dir("certify-nothing");
    let text = ring_disc("starts = [[-2.0, 0.0]]\ntargets = [[2.0, 0.0]]", "false");
    // One agent, the disc made soft: nothing to certify.
    let text = text
        .replace(
            "kind = \"truncated_gaussians\"",
            "kind = \"gaussian_hills\"",
        )
        .replace("radius = 0.6\ntrain_margin = 1.0\n", "");
    let (run, _) = train_quiet(&dir, "single", &text, &["--iters", "2"]);
    common::neural_oc_err(&["eval", "--checkpoint", path_str(&run), "--certify"])
}

/// A phase whose rounds do not certify ends with the schedule's parameters: `eval` of the run
/// gives the numbers of the same schedule trained with the phase off, and the last line says
/// so.
#[test]
fn a_phase_that_does_not_certify_keeps_the_schedules_parameters() {
    let dir = temp_dir("certify-keeps-schedule");
    let mut evals = Vec::new();
    for (name, certify) in [
        ("off", "false"),
        // One round of two iterations at factor 1.5 cannot fix the weak multipliers.
        ("on", "{ rounds = 1, iters = 2, factor = 1.5 }"),
    ] {
        let (run, stdout) = train_quiet(&dir, name, &weak(ring_disc(RING, certify)), &[]);
        if name == "on" {
            let last = stdout.lines().last().unwrap_or_default();
            assert!(
                last.starts_with("not certified after 1 rounds")
                    && last.contains("the run keeps the schedule's best parameters"),
                "{stdout}"
            );
            let rows = certify_rows(&run);
            assert_eq!(rows.last().unwrap()["kept_schedule"].as_u64(), Some(30));
            // The kept parameters' closed loop with the safety filter, checked at the end, is
            // `eval --certify --safety-filter`'s check, and the last line gives its verdict.
            // (On this coarse grid, 8 validation steps, the filter does not certify the ring:
            // the filter's own tests show it at work.)
            let filtered: serde_json::Value = serde_json::from_str(&neural_oc_ok(&[
                "eval",
                "--checkpoint",
                path_str(&run),
                "--certify",
                "--safety-filter",
                "--json",
            ]))
            .unwrap();
            let logged = &rows.last().unwrap()["safety_filter"];
            assert_eq!(logged["check"], filtered["check"]);
            assert_eq!(logged["interventions"], filtered["interventions"]);
            assert_eq!(logged["certified"], filtered["certified"]);
            assert_eq!(filtered["safety_filter"].as_bool(), Some(true));
            assert!(filtered["interventions"]["corrected"].as_u64().unwrap() > 0);
            let verdict = if filtered["certified"].as_bool().unwrap() {
                "certified"
            } else {
                "not certified"
            };
            assert!(
                last.contains(&format!(
                    "; with the safety filter (eval --certify --safety-filter) it is {verdict}: \
                     worst of 32 validation starts"
                )),
                "{last}"
            );
            let plain: serde_json::Value = serde_json::from_str(&neural_oc_ok(&[
                "eval",
                "--checkpoint",
                path_str(&run),
                "--certify",
                "--json",
            ]))
            .unwrap();
            assert_eq!(plain["safety_filter"].as_bool(), Some(false));
            assert_eq!(plain["certified"].as_bool(), Some(false));
            assert_ne!(
                plain["check"], filtered["check"],
                "the filter changed the paths"
            );
            let state = RunDir::open(&run).unwrap().state;
            assert_eq!(state.iteration, 32);
            assert_eq!(state.best_iteration, 30, "the schedule's best iteration");
            // No copy of the schedule's parameters is left once the phase has ended.
            assert!(
                !run.join(&state.checkpoint)
                    .join("schedule-best.bpk")
                    .exists()
            );
        }
        evals.push(neural_oc_ok(&[
            "eval",
            "--checkpoint",
            path_str(&run),
            "--json",
        ]));
    }
    assert_eq!(evals[0], evals[1], "the kept parameters are the schedule's");
}

/// Rounds that do not bring the certificate closer end the phase after `patience` of them
/// in a row (a rate of 1e-12 leaves the parameters, and so the certificate, as they were);
/// `patience = 0` trains every round.
#[test]
fn rounds_that_bring_the_certificate_no_closer_end_the_phase_after_patience_of_them() {
    let dir = temp_dir("certify-patience");
    let still = "rounds = 5, iters = 1, factor = 1.5, lr = 1e-12";
    for (name, certify, line, checks, gave_up, iterations) in [
        (
            "patient",
            format!("{{ {still} }}"),
            "not certified after 2 rounds of 5: the last 2 did not bring the certificate closer",
            3, // the schedule's check and two rounds'
            Some(2),
            32,
        ),
        (
            "all",
            format!("{{ {still}, patience = 0 }}"),
            "not certified after 5 rounds (",
            6,
            None,
            35,
        ),
    ] {
        let (run, stdout) = train_quiet(&dir, name, &weak(ring_disc(RING, &certify)), &[]);
        let last = stdout.lines().last().unwrap_or_default();
        assert!(last.starts_with(line), "{name}: {stdout}");
        let rows = certify_rows(&run);
        assert_eq!(rows.len(), checks, "{name}");
        assert_eq!(
            rows.last()
                .unwrap()
                .get("gave_up_after")
                .and_then(|v| v.as_u64()),
            gave_up,
            "{name}"
        );
        assert_eq!(
            RunDir::open(&run).unwrap().state.iteration,
            iterations,
            "{name}"
        );
    }
}
