//! Issue 13: the cases that lost or corrupted work, each driven through the built binary
//! (divergence, the optimizer state, sizes without bounds, duplicate metrics, silent wrong
//! answers and messages). Signals, kills, two writers and closed pipes are in
//! `tests/fault_injection.rs`.

mod common;
use common::{
    committed_iteration, metrics_iterations, neural_oc, neural_oc_err, neural_oc_ok, path_str,
    run_parameters, small_config_toml, temp_dir, write_small_config,
};

use std::path::Path;

/// Trains the small config for `iters` iterations into `dir/name` and returns the run's path.
fn trained(dir: &Path, name: &str, iters: usize, checkpoint_freq: usize) -> std::path::PathBuf {
    let config = write_small_config(dir, &format!("{name}.toml"), iters, checkpoint_freq);
    let run = dir.join(name);
    neural_oc_ok(&[
        "train",
        "--config",
        path_str(&config),
        "--out",
        path_str(&run),
        "--quiet",
    ]);
    run
}

/// Replaces `old` by `new` in the text file at `path`.
fn edit(path: &Path, old: &str, new: &str) {
    let text = std::fs::read_to_string(path).unwrap();
    assert!(text.contains(old), "{} has no `{old}`", path.display());
    std::fs::write(path, text.replacen(old, new, 1)).unwrap();
}

// Defect 2: a NaN checkpoint was committed as good.

#[test]
fn a_divergence_commits_no_checkpoint_and_says_that_none_is_kept() {
    let dir = temp_dir("nan-fresh");
    let config = write_small_config(&dir, "nan.toml", 20, 1);
    edit(&config, "lr = 0.01", "lr = 1000.0");
    let run = dir.join("N");
    let err = neural_oc_err(&[
        "train",
        "--config",
        path_str(&config),
        "--out",
        path_str(&run),
        "--quiet",
    ]);
    assert!(err.contains("iteration 1") && err.contains("NaN"), "{err}");
    assert!(err.contains("no checkpoint was committed"), "{err}");
    assert!(!err.contains("last good checkpoint"), "{err}");
    assert_eq!(
        committed_iteration(&run),
        None,
        "a checkpoint was committed"
    );
}

#[test]
fn a_divergence_after_a_checkpoint_names_the_one_that_is_kept() {
    let dir = temp_dir("nan-later");
    let run = trained(&dir, "R", 5, 5);
    let before = common::run_parameters(&run);
    // The same run, continued with a learning rate that blows up.
    edit(&run.join("config.toml"), "lr = 0.01", "lr = 1000.0");
    edit(
        &run.join("config.toml"),
        "checkpoint_freq = 5",
        "checkpoint_freq = 1",
    );
    let err = neural_oc_err(&["train", "--resume", path_str(&run), "--iters", "30"]);
    assert!(
        err.contains("ckpt-000005") && err.contains("is kept"),
        "{err}"
    );
    assert_eq!(committed_iteration(&run), Some(5));
    assert_eq!(common::run_parameters(&run), before);
}

// Defect 5: resume silently dropped the Adam state.

#[test]
fn a_missing_or_foreign_optimizer_state_is_an_error_unless_reset_is_asked() {
    let dir = temp_dir("optim");
    let run = trained(&dir, "R", 6, 3);
    let other = dir.join("other");
    let config = write_small_config(&dir, "other.toml", 6, 3);
    neural_oc_ok(&[
        "train",
        "--config",
        path_str(&config),
        "--out",
        path_str(&other),
        "--seed",
        "5",
        "--quiet",
    ]);
    let optim = run.join("ckpt-000006/optimizer.bpk");
    std::fs::copy(other.join("ckpt-000006/optimizer.bpk"), &optim).unwrap();
    let err = neural_oc_err(&["train", "--resume", path_str(&run), "--iters", "8"]);
    assert!(
        err.contains("optimizer.bpk") && err.contains("--reset-optimizer"),
        "{err}"
    );
    std::fs::remove_file(&optim).unwrap();
    let err = neural_oc_err(&["train", "--resume", path_str(&run), "--iters", "8"]);
    assert!(
        err.contains("missing") && err.contains("--reset-optimizer"),
        "{err}"
    );
    let out = neural_oc(&[
        "train",
        "--resume",
        path_str(&run),
        "--iters",
        "8",
        "--reset-optimizer",
        "--quiet",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stderr).contains("--reset-optimizer"));
    assert_eq!(committed_iteration(&run), Some(8));
}

// Defect 6: sizes without bounds aborted or ate the machine.

#[test]
fn absurd_sizes_are_refused_before_anything_is_allocated() {
    let dir = temp_dir("sizes");
    let cases = [
        ("width = 8", "width = 100000000", "model.width"),
        ("width = 8", "width = 9223372036854775807", "model.width"),
        ("depth = 2", "depth = 100000000", "model.depth"),
        ("n_train = 64", "n_train = 10000000000", "train.n_train"),
        ("nt = 4", "nt = 100000000", "train.nt"),
        ("nt_val = 4", "nt_val = 100000000000000", "train.nt_val"),
    ];
    for (i, (old, new, key)) in cases.into_iter().enumerate() {
        let config = write_small_config(&dir, &format!("c{i}.toml"), 2, 1);
        edit(&config, old, new);
        let started = std::time::Instant::now();
        let out = neural_oc(&[
            "train",
            "--config",
            path_str(&config),
            "--out",
            path_str(&dir.join(format!("r{i}"))),
            "--quiet",
        ]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{new}: {err}");
        assert!(err.contains(key) && err.contains("memory"), "{new}: {err}");
        assert!(
            started.elapsed().as_secs() < 10,
            "{new} took {:?}",
            started.elapsed()
        );
        assert!(!dir.join(format!("r{i}/config.toml")).exists(), "{new}");
    }
}

#[test]
fn an_imported_file_with_an_absurd_n_train_is_refused() {
    let dir = temp_dir("import-size");
    let run = trained(&dir, "R", 3, 3);
    let file = dir.join("r.safetensors");
    neural_oc_ok(&[
        "export",
        "--checkpoint",
        path_str(&run),
        "--out",
        path_str(&file),
    ]);
    let mut model = neural_oc::interop::read_safetensors(&file).unwrap();
    model
        .settings
        .insert("n_train".into(), "10000000000".into());
    neural_oc::interop::write_safetensors(&file, &model.tensors, &model.settings).unwrap();
    let err = neural_oc_err(&[
        "import",
        "--weights",
        path_str(&file),
        "--out",
        path_str(&dir.join("imported")),
    ]);
    assert!(
        err.contains("train.n_train") && err.contains("memory"),
        "{err}"
    );
}

#[test]
fn an_eval_with_an_absurd_step_count_is_refused() {
    let err = neural_oc_err(&[
        "eval",
        "--checkpoint",
        "checkpoints/corridor",
        "--nt",
        "18446744073709551615",
    ]);
    assert!(err.contains("--nt") && err.contains("30000"), "{err}");
}

// Defect 7: metrics.jsonl got duplicate, out-of-order rows.

#[test]
fn resuming_cuts_the_metrics_logged_after_the_checkpoint() {
    let dir = temp_dir("metrics");
    let run = trained(&dir, "R", 12, 5);
    // What a process killed after its checkpoint at 12 had logged beyond it, plus a torn row.
    let metrics = run.join("metrics.jsonl");
    let text = std::fs::read_to_string(&metrics).unwrap();
    let last = text.lines().last().unwrap().to_string();
    let fake = |i: usize| last.replace("\"iteration\":12", &format!("\"iteration\":{i}"));
    std::fs::write(
        &metrics,
        format!("{text}{}\n{}\n{{\"iteration\":1", fake(13), fake(14)),
    )
    .unwrap();
    neural_oc_ok(&[
        "train",
        "--resume",
        path_str(&run),
        "--iters",
        "16",
        "--quiet",
    ]);
    assert_eq!(metrics_iterations(&run), (1..=16).collect::<Vec<_>>());
}

#[test]
fn a_fresh_run_into_the_leftovers_of_an_unfinished_one_is_refused_with_advice() {
    let dir = temp_dir("leftovers");
    let run = dir.join("D");
    std::fs::create_dir_all(&run).unwrap();
    let config = write_small_config(&dir, "c.toml", 4, 2);
    std::fs::copy(&config, run.join("config.toml")).unwrap();
    std::fs::write(run.join("metrics.jsonl"), "{\"iteration\":1}\n").unwrap();
    let args = [
        "train",
        "--config",
        path_str(&config),
        "--out",
        path_str(&run),
    ];
    let err = neural_oc_err(&args);
    assert!(
        err.contains("no checkpoint was committed") && err.contains("rm -r"),
        "{err}"
    );
    assert_eq!(
        std::fs::read_to_string(run.join("metrics.jsonl")).unwrap(),
        "{\"iteration\":1}\n"
    );
    // Defect 9: resuming it says the same, not `state.json: No such file or directory`.
    let err = neural_oc_err(&["train", "--resume", path_str(&run)]);
    assert!(err.contains("no checkpoint was committed"), "{err}");
    assert!(!err.contains("os error"), "{err}");
}

// Defect 8: silent wrong answers.

#[test]
fn a_non_finite_evaluation_exits_non_zero() {
    let out = neural_oc(&[
        "eval",
        "--checkpoint",
        "checkpoints/corridor",
        "--x0",
        "1e38,1,2,3",
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("not finite"), "{err}");
    assert!(
        out.stdout.is_empty(),
        "printed {:?}",
        String::from_utf8_lossy(&out.stdout)
    );
}

#[test]
fn weights_with_nan_or_inf_are_refused_on_import() {
    let dir = temp_dir("nan-weights");
    let run = trained(&dir, "R", 3, 3);
    for (i, bad) in [f32::NAN, f32::INFINITY].into_iter().enumerate() {
        let file = dir.join(format!("bad{i}.safetensors"));
        neural_oc_ok(&[
            "export",
            "--checkpoint",
            path_str(&run),
            "--out",
            path_str(&file),
        ]);
        let mut model = neural_oc::interop::read_safetensors(&file).unwrap();
        model.tensors.get_mut("A").unwrap().values[2] = bad;
        neural_oc::interop::write_safetensors(&file, &model.tensors, &model.settings).unwrap();
        let err = neural_oc_err(&[
            "import",
            "--weights",
            path_str(&file),
            "--out",
            path_str(&dir.join(format!("imported{i}"))),
        ]);
        assert!(
            err.contains("`A`") && err.contains("NaN or infinite"),
            "{err}"
        );
    }
}

#[test]
fn a_shock_before_the_first_grid_point_is_refused_and_an_off_grid_one_is_reported() {
    let base = ["eval", "--checkpoint", "checkpoints/corridor", "--nt"];
    let err = neural_oc_err(&[&base[..], &["2", "--shock", "0.01:0,0,0,0"]].concat());
    assert!(err.contains("0.01") && err.contains("grid"), "{err}");
    let out = neural_oc(&[&base[..], &["4", "--shock", "0.3:0,0,0,0"]].concat());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(err.contains("applied at t = 0.25"), "{err}");
    // On the grid, nothing to say.
    let out = neural_oc(&[&base[..], &["10", "--shock", "0.3:0,0,0,0"]].concat());
    assert!(out.status.success() && out.stderr.is_empty());
}

#[test]
fn resuming_with_fewer_iterations_than_done_is_an_error() {
    let dir = temp_dir("fewer");
    let run = trained(&dir, "R", 6, 3);
    let err = neural_oc_err(&["train", "--resume", path_str(&run), "--iters", "4"]);
    assert!(
        err.contains("iteration 6") && err.contains("--iters 4"),
        "{err}"
    );
    let err = neural_oc_err(&["train", "--resume", path_str(&run)]);
    assert!(
        err.contains("iteration 6") && err.contains("N > 6"),
        "{err}"
    );
}

#[test]
fn a_state_that_points_outside_its_run_directory_is_refused() {
    let dir = temp_dir("outside");
    let run = trained(&dir, "R", 3, 3);
    edit(
        &run.join("state.json"),
        "\"ckpt-000003\"",
        "\"../../checkpoints/swarm50/ckpt-008000\"",
    );
    let err = neural_oc_err(&["eval", "--checkpoint", path_str(&run)]);
    assert!(
        err.contains("state.json") && err.contains("ckpt-000003"),
        "{err}"
    );
}

// Defect 9: messages.

#[test]
fn an_io_error_is_said_once() {
    let err = neural_oc_err(&[
        "eval",
        "--checkpoint",
        "checkpoints/corridor",
        "--states",
        "/nonexistent/states.csv",
    ]);
    assert_eq!(err.matches("No such file or directory").count(), 1, "{err}");
    assert!(err.contains("/nonexistent/states.csv"), "{err}");
}

// Issue 29, item 13: `[train.refine]` without `lr` kept decaying the rate.

#[test]
fn a_refinement_phase_without_a_rate_decays_no_more() {
    // The schedule decays every 12 iterations; the phase starts at 8 with a larger batch and
    // no rate of its own: iterations 8..=30 keep the rate of iteration 8, across the decay
    // points 13 and 25 of the schedule.
    let dir = temp_dir("refine-no-lr");
    let config = write_small_config(&dir, "refine.toml", 30, 30);
    let text = std::fs::read_to_string(&config).unwrap();
    std::fs::write(
        &config,
        format!("{text}\n[train.refine]\niter = 8\nn_train = 96\n"),
    )
    .unwrap();
    let run = dir.join("R");
    neural_oc_ok(&[
        "train",
        "--config",
        path_str(&config),
        "--out",
        path_str(&run),
        "--quiet",
    ]);
    let rates: Vec<(u64, f64)> = std::fs::read_to_string(run.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .map(|v| (v["iteration"].as_u64().unwrap(), v["lr"].as_f64().unwrap()))
        .collect();
    let at = |i: u64| rates.iter().find(|(itr, _)| *itr == i).unwrap().1;
    assert_eq!(at(1), 0.01, "the schedule's first rate");
    for (itr, lr) in rates.iter().filter(|(itr, _)| *itr >= 8) {
        assert_eq!(*lr, at(8), "iteration {itr}: the phase's rate changed");
    }
}

// Issue 29, item 1: unbounded resources.

/// Runs `neural-oc args` with its virtual memory capped at `kib` KiB (`ulimit -v`), so that a
/// read without limit fails as an allocation abort instead of taking the machine down.
fn capped(kib: u64, args: &[&str]) -> std::process::Output {
    std::process::Command::new("sh")
        .arg("-c")
        .arg(format!("ulimit -v {kib}; exec \"$0\" \"$@\""))
        .arg(env!("CARGO_BIN_EXE_neural-oc"))
        .args(args)
        .output()
        .expect("run neural-oc under ulimit")
}

/// Expects `out` to be a clean failure (status 1) whose stderr names `file` and says why it is
/// not read (not an allocation failure: `out of memory` names the file too).
fn refused_naming(out: &std::process::Output, file: &str) {
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "not a clean error: {err}");
    assert!(err.contains(file), "the error does not name {file}: {err}");
    assert!(
        err.contains("larger than") || err.contains("not a regular file"),
        "not refused for its size: {err}"
    );
}

#[test]
fn endless_inputs_are_refused_naming_the_file() {
    let dir = temp_dir("endless");
    let run = trained(&dir, "R", 2, 2);
    let zero = "/dev/zero";
    let out = capped(
        2_000_000,
        &["train", "--config", zero, "--out", path_str(&dir.join("Z"))],
    );
    refused_naming(&out, zero);
    let out = capped(
        2_000_000,
        &["eval", "--checkpoint", path_str(&run), "--states", zero],
    );
    refused_naming(&out, zero);
    for ext in ["safetensors", "pth"] {
        let link = dir.join(format!("w.{ext}"));
        std::os::unix::fs::symlink(zero, &link).unwrap();
        let out = capped(
            2_000_000,
            &[
                "import",
                "--weights",
                path_str(&link),
                "--out",
                path_str(&dir.join(ext)),
            ],
        );
        refused_naming(&out, path_str(&link));
    }
}

#[test]
fn an_animation_streams_its_frames() {
    // 3,000 frames of 200×200 held at once are 360 MB, beyond the cap; streamed, two frames.
    let dir = temp_dir("gif-stream");
    let run = trained(&dir, "R", 2, 2);
    let gif = dir.join("a.gif");
    let out = capped(
        400_000,
        &[
            "plot",
            "--checkpoint",
            path_str(&run),
            "--nt",
            "3000",
            "--size",
            "200x200",
            "--out",
            path_str(&gif),
        ],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(std::fs::metadata(&gif).unwrap().len() > 0);
}

#[test]
fn a_busy_load_beyond_the_cores_is_refused() {
    let cores = std::thread::available_parallelism().unwrap().get();
    let busy = (cores + 1).to_string();
    let err = neural_oc_err(&[
        "bench",
        "--workload",
        "corridor-control",
        "--repeats",
        "1",
        "--busy",
        &busy,
    ]);
    assert!(
        err.contains("--busy") && err.contains(&cores.to_string()),
        "{err}"
    );
}

// Issue 29, item 4: writes outside the run directory through symlinks.

#[test]
fn a_run_directory_holding_a_link_is_refused_and_nothing_is_written_through_it() {
    let dir = temp_dir("symlinks");
    let run = trained(&dir, "R", 3, 3);
    let victim = dir.join("victim.txt");
    std::fs::write(&victim, "precious").unwrap();
    let lock = run.join("train.lock");
    std::fs::remove_file(&lock).unwrap();
    std::os::unix::fs::symlink(&victim, &lock).unwrap();
    let err = neural_oc_err(&["train", "--resume", path_str(&run), "--iters", "6"]);
    assert!(err.contains("train.lock") && err.contains("link"), "{err}");
    assert_eq!(std::fs::read_to_string(&victim).unwrap(), "precious");
    std::fs::remove_file(&lock).unwrap();

    // The folder of the next checkpoint, linked elsewhere.
    let elsewhere = dir.join("elsewhere");
    std::fs::create_dir(&elsewhere).unwrap();
    std::os::unix::fs::symlink(&elsewhere, run.join("ckpt-000006")).unwrap();
    let err = neural_oc_err(&["train", "--resume", path_str(&run), "--iters", "6"]);
    assert!(err.contains("ckpt-000006") && err.contains("link"), "{err}");
    assert_eq!(std::fs::read_dir(&elsewhere).unwrap().count(), 0);
    std::fs::remove_file(run.join("ckpt-000006")).unwrap();
    neural_oc_ok(&[
        "train",
        "--resume",
        path_str(&run),
        "--iters",
        "6",
        "--quiet",
    ]);
    assert_eq!(committed_iteration(&run), Some(6));
}

// Issue 29, item 5: `export` and `baseline --out` overwrote anything.

#[test]
fn outputs_inside_a_run_bad_extensions_and_non_finite_exports_are_refused() {
    let dir = temp_dir("outputs");
    let run = trained(&dir, "R", 3, 3);
    let before = common::run_parameters(&run);
    let r = path_str(&run);
    for out in [
        run.join("ckpt-000003/best.bpk"),
        run.join("ckpt-000003/w.safetensors"),
        run.join("w.safetensors"),
    ] {
        let err = neural_oc_err(&["export", "--checkpoint", r, "--out", path_str(&out)]);
        assert!(err.contains("inside the run directory"), "{err}");
    }
    let json = run.join("b.json");
    let err = neural_oc_err(&[
        "baseline",
        "--checkpoint",
        r,
        "--max-iters",
        "1",
        "--nt",
        "4",
        "--out",
        path_str(&json),
    ]);
    assert!(err.contains("inside the run directory"), "{err}");
    assert!(!json.exists());
    assert_eq!(common::run_parameters(&run), before, "the run was changed");

    let err = neural_oc_err(&[
        "export",
        "--checkpoint",
        r,
        "--out",
        path_str(&dir.join("w.bin")),
    ]);
    assert!(err.contains(".safetensors"), "{err}");
    let good = dir.join("w.safetensors");
    neural_oc_ok(&["export", "--checkpoint", r, "--out", path_str(&good)]);
    assert!(good.is_file());
    let names: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().to_string())
        .collect();
    assert!(!names.iter().any(|n| n.contains(".tmp-")), "{names:?}");

    // Parameters that are not finite are not exported (import would refuse them).
    let device = neural_oc::device::device_by_name("ndarray").unwrap();
    let opened = neural_oc::train::RunDir::open(&run).unwrap();
    let mut best = opened.best_model(&device).unwrap();
    best.c = burn::module::Param::from_tensor(neural_oc::tensor_io::matrix(
        vec![f32::NAN],
        1,
        1,
        &device,
    ));
    neural_oc::train::checkpoint::save_model(&best, &opened.file("best.bpk")).unwrap();
    let nan = dir.join("nan.safetensors");
    let err = neural_oc_err(&["export", "--checkpoint", r, "--out", path_str(&nan)]);
    assert!(err.contains("finite"), "{err}");
    assert!(!nan.exists());
}

// Issue 29, item 3: an older optimizer or scheduler state resumed silently.

#[test]
fn an_older_optimizer_or_scheduler_state_is_foreign() {
    // At iteration 6 the run keeps ckpt-000003 beside ckpt-000006: each of its Adam and
    // schedule states, copied into the current folder, is refused; the originals resume.
    let dir = temp_dir("foreign-state");
    let run = trained(&dir, "R", 6, 3);
    for file in ["scheduler.bpk", "optimizer.bpk"] {
        let current = run.join("ckpt-000006").join(file);
        let kept = std::fs::read(&current).unwrap();
        std::fs::copy(run.join("ckpt-000003").join(file), &current).unwrap();
        let err = neural_oc_err(&["train", "--resume", path_str(&run), "--iters", "8"]);
        assert!(
            err.contains(file) && err.contains("--reset-optimizer"),
            "{file}: {err}"
        );
        assert_eq!(committed_iteration(&run), Some(6));
        std::fs::write(&current, kept).unwrap();
    }
    neural_oc_ok(&[
        "train",
        "--resume",
        path_str(&run),
        "--iters",
        "8",
        "--quiet",
    ]);
    assert_eq!(committed_iteration(&run), Some(8));
}

// Issue 29, item 9: smaller ones.

#[test]
fn reset_optimizer_without_resume_is_an_error() {
    let dir = temp_dir("reset-alone");
    let config = write_small_config(&dir, "c.toml", 1, 1);
    let err = neural_oc_err(&[
        "train",
        "--config",
        path_str(&config),
        "--out",
        path_str(&dir.join("R")),
        "--reset-optimizer",
        "--quiet",
    ]);
    assert!(
        err.contains("--reset-optimizer") && err.contains("--resume"),
        "{err}"
    );
}

#[test]
fn temporaries_left_by_a_kill_are_removed_on_resume() {
    let dir = temp_dir("temporaries");
    let run = trained(&dir, "R", 3, 3);
    let left = [
        run.join(".state.json.tmp-999999"),
        run.join("ckpt-000003/.model.bpk.tmp-999999"),
    ];
    for path in &left {
        std::fs::write(path, "torn").unwrap();
    }
    neural_oc_ok(&[
        "train",
        "--resume",
        path_str(&run),
        "--iters",
        "4",
        "--quiet",
    ]);
    // ckpt-000003 stays beside ckpt-000004 (a reader may be loading it): its leftover too
    // must be gone.
    assert!(run.join("ckpt-000003").is_dir());
    for path in &left {
        assert!(!path.exists(), "{} is left", path.display());
    }
}

// Issue 29, item 7: very large n_t passed the size check and ran for many minutes.

#[test]
fn step_counts_beyond_the_ceiling_are_refused_at_once() {
    let dir = temp_dir("nt-ceiling");
    let run = trained(&dir, "R", 2, 2);
    let r = path_str(&run);
    let gif = dir.join("a.gif");
    for args in [
        vec!["eval", "--checkpoint", r, "--nt", "10000000"],
        vec![
            "baseline",
            "--checkpoint",
            r,
            "--nt",
            "100000",
            "--max-iters",
            "3",
        ],
        vec![
            "plot",
            "--checkpoint",
            r,
            "--nt",
            "100000",
            "--out",
            path_str(&gif),
        ],
    ] {
        // `timeout`: without the ceiling each of these runs for minutes.
        let out = std::process::Command::new("timeout")
            .arg("60")
            .arg(env!("CARGO_BIN_EXE_neural-oc"))
            .args(&args)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{args:?}: {err}");
        assert!(
            err.contains("--nt") && err.contains("30000"),
            "{args:?}: {err}"
        );
    }
}

// Issue 29, item 7: the cost integrals drifted with n_t (float32 running sums).

/// The corridor's shipped model from x₀ at n_t = 1000 (where RK4's error is ~1e-12) and at
/// n_t = 20000: the same ℓ + G and ℓ to 1e-6 relative (plain float32 sums moved ℓ + G by 1.8e-5
/// at 20000 and by 2e-4 at 10⁵).
#[test]
fn the_reported_integrals_do_not_drift_with_the_step_count() {
    let device = neural_oc::device::device_by_name("ndarray").unwrap();
    let run = neural_oc::train::RunDir::open(Path::new("checkpoints/corridor")).unwrap();
    let problem = run.problem().unwrap();
    let model = run.best_model(&device).unwrap();
    let x0 = problem.initial_state().to_vec();
    let x0 = neural_oc::tensor_io::matrix(x0.clone(), 1, x0.len(), &device);
    let at = |nt| neural_oc::eval::evaluate(&model, problem.as_ref(), x0.clone(), nt, 0.0);
    let (coarse, fine) = (at(1000), at(20000));
    let scale = coarse.l_plus_g;
    for (what, a, b) in [
        ("l+G", coarse.l_plus_g, fine.l_plus_g),
        ("l", coarse.l, fine.l),
    ] {
        let rel = (a - b).abs() / scale;
        assert!(
            rel <= 1e-6,
            "{what}: {a} at n_t = 1000, {b} at 20000 ({rel:.1e})"
        );
    }
}

// Issue 29, item 8: the thread setting changed a run.

/// `neural-oc train ARGS` with `NEURAL_OC_THREADS=threads`, which must succeed.
fn train_with_threads(threads: &str, args: &[&str]) {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_neural-oc"))
        .arg("train")
        .args(args)
        .arg("--quiet")
        .env("NEURAL_OC_THREADS", threads)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// A run started on 2 threads (a batch of 128 samples: 2 shards) and resumed on 1, and one
/// started on 1 and resumed on 2, end bit for bit as the uninterrupted runs of their first
/// setting: the layout is the run's (state.json's `layout_threads`), not the resuming
/// process's.
#[test]
fn a_run_resumed_on_other_threads_ends_as_an_uninterrupted_one() {
    let dir = temp_dir("layout");
    let config = dir.join("c.toml");
    let text = small_config_toml(6, 3).replace("n_train = 64", "n_train = 128");
    assert!(text.contains("n_train = 128"), "{text}");
    std::fs::write(&config, text).unwrap();
    let c = path_str(&config);
    for (first, then) in [("2", "1"), ("1", "2")] {
        let whole = dir.join(format!("whole{first}"));
        train_with_threads(first, &["--config", c, "--out", path_str(&whole)]);
        let state = std::fs::read_to_string(whole.join("state.json")).unwrap();
        assert!(
            state.contains(&format!("\"layout_threads\": {first}")),
            "{state}"
        );
        let run = dir.join(format!("resumed{first}"));
        let r = path_str(&run);
        train_with_threads(first, &["--config", c, "--out", r, "--iters", "3"]);
        train_with_threads(then, &["--resume", r, "--iters", "6"]);
        assert_eq!(committed_iteration(&run), Some(6));
        assert!(
            run_parameters(&run) == run_parameters(&whole),
            "started on {first} threads, resumed on {then}: the parameters differ"
        );
    }
}

// Issue 29, item 9: smaller ones.

#[test]
fn duplicate_shock_names_are_refused_naming_the_file_and_key() {
    let dir = temp_dir("shock-names");
    let config = dir.join("c.toml");
    let shock = "[[problem.shocks]]\nname = \"kick\"\ntime = 0.5\nxi = [0.0, 0.0, 0.0, 0.0]\n";
    let text = small_config_toml(1, 1);
    std::fs::write(&config, format!("{text}\n{shock}\n{shock}")).unwrap();
    let err = neural_oc_err(&[
        "train",
        "--config",
        path_str(&config),
        "--out",
        path_str(&dir.join("R")),
    ]);
    assert!(
        err.contains(path_str(&config))
            && err.contains("problem.shocks[3].name")
            && err.contains("`kick`"),
        "{err}"
    );
}

/// The reference corridor's `.pth` with `old` replaced by `new` in its pickled `args`
/// (`None` where the reference files are absent).
fn pth_with(dir: &Path, name: &str, old: &[u8], new: &[u8]) -> Option<std::path::PathBuf> {
    use std::io::{Read, Write};
    let seed = std::fs::read(common::reference_file("softcorridor.pth")?).unwrap();
    let mut archive = zip::ZipArchive::new(std::io::Cursor::new(seed)).unwrap();
    let mut out = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    let options =
        zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Stored);
    for i in 0..archive.len() {
        let mut entry = archive.by_index(i).unwrap();
        let mut data = Vec::new();
        entry.read_to_end(&mut data).unwrap();
        let entry_name = entry.name().unwrap().to_string();
        if entry_name.ends_with("data.pkl") {
            let at = data
                .windows(old.len())
                .position(|w| w == old)
                .expect("the field");
            data.splice(at..at + old.len(), new.iter().copied());
        }
        out.start_file(entry_name.as_str(), options).unwrap();
        out.write_all(&data).unwrap();
    }
    let path = dir.join(name);
    std::fs::write(&path, out.finish().unwrap().into_inner()).unwrap();
    Some(path)
}

/// `nt = 10³⁰` (an int wider than 64 bits) and `lr = nan` in a `.pth`'s `args` were ignored
/// silently; now each is refused naming the file and the setting, and a good file's import
/// says what it took and what it did not use.
#[test]
fn absurd_pth_args_are_refused_and_the_import_says_what_it_uses() {
    let dir = temp_dir("pth-args");
    let nt = b"X\x02\x00\x00\x00ntq\x07K\x14";
    // LONG1 with 13 bytes: 10³⁰, little-endian.
    let mut huge = b"X\x02\x00\x00\x00ntq\x07\x8a\x0d".to_vec();
    let mut v: u128 = 10u128.pow(30);
    for _ in 0..13 {
        huge.push((v & 0xff) as u8);
        v >>= 8;
    }
    let lr = b"X\x02\x00\x00\x00lrq\x0eG?\x84z\xe1G\xae\x14{";
    let nan_lr = b"X\x02\x00\x00\x00lrq\x0eG\x7f\xf8\x00\x00\x00\x00\x00\x00";
    for (name, old, new, key) in [
        ("huge-nt.pth", &nt[..], &huge[..], "`nt`"),
        ("nan-lr.pth", &lr[..], &nan_lr[..], "`lr`"),
    ] {
        let Some(file) = pth_with(&dir, name, old, new) else {
            return;
        };
        let out = dir.join(name.replace(".pth", ""));
        let err = neural_oc_err(&[
            "import",
            "--weights",
            path_str(&file),
            "--out",
            path_str(&out),
        ]);
        assert!(err.contains(path_str(&file)) && err.contains(key), "{err}");
        assert!(
            !out.exists(),
            "{name}: a refused import left {}",
            out.display()
        );
    }
    let good = common::reference_file("softcorridor.pth").unwrap();
    let out = neural_oc(&[
        "import",
        "--weights",
        path_str(&good),
        "--out",
        path_str(&dir.join("good")),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(
        err.contains("took train.nt = 20")
            && err.contains("not used: var0")
            && err.contains("lr = 0.01"),
        "{err}"
    );
}

/// `train > /dev/full` failed after writing the run's config, leaving a directory that a fresh
/// `train` then refused; the log on stdout is a copy of metrics.jsonl, so the run goes on.
#[test]
fn a_full_stdout_does_not_stop_a_training_half_made() {
    let dir = temp_dir("dev-full");
    let config = write_small_config(&dir, "c.toml", 3, 3);
    let run = dir.join("R");
    let full = std::fs::OpenOptions::new()
        .write(true)
        .open("/dev/full")
        .unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_neural-oc"))
        .args([
            "train",
            "--config",
            path_str(&config),
            "--out",
            path_str(&run),
        ])
        .stdout(full)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(err.contains("without the log on stdout"), "{err}");
    assert_eq!(committed_iteration(&run), Some(3));
    assert_eq!(metrics_iterations(&run), vec![1, 2, 3]);
}

// Issue 29, item 10: off-grid shock times, the same everywhere.

/// `baseline --shock`, `plot --shock` and `compare` (its config's shocks) refuse a time before
/// the first grid point and report one off the grid as `eval --shock` does.
#[test]
fn off_grid_shocks_are_refused_or_reported_by_every_command() {
    let dir = temp_dir("shock-grid");
    let c = "checkpoints/corridor";
    let gif = dir.join("p.svg");
    let g = path_str(&gif);
    let commands = |nt: &'static str, shock: &'static str| -> Vec<Vec<&str>> {
        vec![
            vec![
                "baseline",
                "--checkpoint",
                c,
                "--nt",
                nt,
                "--shock",
                shock,
                "--max-iters",
                "1",
            ],
            vec![
                "plot",
                "--checkpoint",
                c,
                "--nt",
                nt,
                "--shock",
                shock,
                "--out",
                g,
            ],
        ]
    };
    for args in commands("2", "0.01:0,0,0,0") {
        let err = neural_oc_err(&args);
        assert!(
            err.contains("0.01") && err.contains("grid"),
            "{args:?}: {err}"
        );
    }
    for args in commands("4", "0.3:0,0,0,0") {
        let out = neural_oc(&args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{args:?}: {err}");
        assert!(err.contains("applied at t = 0.25"), "{args:?}: {err}");
    }
    // compare: the shipped corridor's shocks at t = 0.1 are off the grid of --nt 12.
    let out = neural_oc(&["compare", "--checkpoint", c, "--nt", "12"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(
        err.contains("the shock at t = 0.1 is applied at t = 0.0833"),
        "{err}"
    );
    let err = neural_oc_err(&["compare", "--checkpoint", c, "--nt", "5"]);
    assert!(err.contains("0.1") && err.contains("grid"), "{err}");
}

// Issue 29, item 12: commands without a test.

/// `bench` on a tiny workload of each kind prints one JSON row with its fields, and an unknown
/// workload is an error that lists the allowed ones.
#[test]
fn bench_prints_its_rows_and_names_the_allowed_workloads() {
    for (workload, has_rss) in [("corridor-control", false), ("corridor-train", true)] {
        let stdout = neural_oc_ok(&["bench", "--workload", workload, "--repeats", "1", "--json"]);
        let row: serde_json::Value = serde_json::from_str(stdout.trim()).expect("one JSON row");
        assert_eq!(row["workload"], workload, "{row}");
        assert_eq!(row["repeats"], 1, "{row}");
        let (min, median, max) = (
            row["min_s"].as_f64().unwrap(),
            row["median_s"].as_f64().unwrap(),
            row["max_s"].as_f64().unwrap(),
        );
        assert!(0.0 < min && min <= median && median <= max, "{row}");
        assert_eq!(row["peak_rss_bytes"].as_u64().is_some(), has_rss, "{row}");
    }
    let err = neural_oc_err(&["bench", "--workload", "nope"]);
    assert!(
        err.contains("unknown workload `nope`") && err.contains("corridor-train"),
        "{err}"
    );
}

/// `compare --warm-start` starts each baseline from the network's own controls: L-BFGS only
/// descends from there, so no baseline row is above its network row (beyond the gap between
/// the baseline's Euler and the network's RK4), and the rows differ from the straight-line
/// start's.
#[test]
fn compare_warm_start_descends_from_the_networks_controls() {
    let rows = |extra: &[&str]| -> Vec<serde_json::Value> {
        let args = [
            &[
                "compare",
                "--checkpoint",
                "checkpoints/corridor",
                "--nt",
                "20",
                "--json",
            ][..],
            extra,
        ]
        .concat();
        let v: serde_json::Value = serde_json::from_str(neural_oc_ok(&args).trim()).unwrap();
        v["rows"].as_array().unwrap().clone()
    };
    let (warm, cold) = (rows(&["--warm-start"]), rows(&[]));
    assert_eq!(warm.len(), 6);
    let cost = |r: &serde_json::Value| r["l_plus_G"].as_f64().unwrap();
    for pair in warm.chunks(2) {
        let (nn, baseline) = (&pair[0], &pair[1]);
        assert_eq!(
            (nn["method"].as_str(), baseline["method"].as_str()),
            (Some("NN"), Some("baseline"))
        );
        assert!(cost(baseline) <= cost(nn) * 1.01, "{baseline} above {nn}");
    }
    assert!(
        warm.iter()
            .zip(&cold)
            .any(|(w, c)| w["iterations"] != c["iterations"]),
        "--warm-start changed nothing"
    );
}

/// README, "Pose your own problem", said the swarm's straight-line baseline gives 3·10⁷ at
/// n_t = 20; it gives 1596.57, stalled (L-BFGS from straight lines through the boxes), and the
/// README says so.
#[test]
fn the_readmes_swarm_baseline_figure_is_what_the_code_gives() {
    let stdout = neural_oc_ok(&[
        "baseline",
        "--checkpoint",
        "checkpoints/swarm50",
        "--nt",
        "20",
        "--json",
    ]);
    let v: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    let lg = v["l_plus_G"].as_f64().unwrap();
    assert!((lg - 1596.57).abs() <= 1e-4 * 1596.57, "{v}");
    assert_eq!(v["status"], "stalled", "{v}");
    let readme = std::fs::read_to_string("README.md").unwrap();
    assert!(
        readme.contains("1596.57 for the shipped swarm, n_t = 20"),
        "the README's figure"
    );
}

#[test]
fn a_straight_start_for_dynamics_other_than_point_agents_is_refused_naming_the_file() {
    let dir = temp_dir("straight-init");
    let config = dir.join("di.toml");
    let text = std::fs::read_to_string("configs/double-integrators.toml").unwrap();
    assert!(text.contains("[model]\n"));
    std::fs::write(
        &config,
        text.replacen("[model]\n", "[model]\ninit = \"straight\"\n", 1),
    )
    .unwrap();
    let run = dir.join("run");
    let out = neural_oc(&[
        "train",
        "--config",
        path_str(&config),
        "--out",
        path_str(&run),
        "--quiet",
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    for part in [path_str(&config), "model.init", "`reference`", "`straight`"] {
        assert!(err.contains(part), "no {part}: {err}");
    }
    assert!(
        !run.join("config.toml").exists(),
        "nothing of the run is written"
    );
}

// Issue 28: the kernels' instruction sets capped with NEURAL_OC_ISA, to run an AVX2-only
// CPU's routes on a wider one.

/// `neural-oc eval --checkpoint checkpoints/swarm50 --json` under `NEURAL_OC_ISA=isa`.
fn eval_swarm_with_isa(isa: &str) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_neural-oc"))
        .args([
            "eval",
            "--checkpoint",
            "checkpoints/swarm50",
            "--nt",
            "20",
            "--json",
        ])
        .env("NEURAL_OC_ISA", isa)
        .output()
        .unwrap()
}

/// A value that names no instruction set is refused, naming the variable, the value and the
/// allowed ones; the shipped swarm evaluated on the baseline routes (every pair one by one
/// below the grid's 64 agents, no AVX-512 or AVX2 product) gives the best routes' ℓ + G to
/// f32 rounding: the routes are compared, not one route with itself.
#[test]
fn the_isa_ceiling_is_checked_and_its_routes_agree() {
    let out = eval_swarm_with_isa("sse4");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    for part in ["NEURAL_OC_ISA", "sse4", "avx512", "avx2", "baseline"] {
        assert!(err.contains(part), "{err}");
    }
    let l_plus_g = |isa: &str| {
        let out = eval_swarm_with_isa(isa);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let text = String::from_utf8_lossy(&out.stdout);
        let line = text
            .lines()
            .find(|l| l.contains("l_plus_G"))
            .expect("a JSON line");
        let v: serde_json::Value = serde_json::from_str(line).unwrap();
        v["l_plus_G"].as_f64().expect("l_plus_G")
    };
    if !neural_oc_kernels::simd::Isa::Avx2.available() {
        // Both would take the baseline routes: one route against itself.
        eprintln!(
            "skipped the comparison: this CPU has no AVX2, the baseline routes are the only ones"
        );
        return;
    }
    let (best, baseline) = (l_plus_g("avx512"), l_plus_g("baseline"));
    let rel = (best - baseline).abs() / best.abs();
    assert!(
        rel <= 1e-5,
        "best routes {best}, baseline {baseline} ({rel:.1e})"
    );
}
