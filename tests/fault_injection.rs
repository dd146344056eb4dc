//! Fault injection (issue 13): real training processes killed with SIGKILL at several points
//! (one inside a checkpoint write, held there by the test-only
//! `NEURAL_OC_TEST_PAUSE_IN_CHECKPOINT`), interrupted with SIGINT, raced by a second writer,
//! and writing into a closed pipe. Every resumed run must end bit-identical to an
//! uninterrupted one, with one metrics row per iteration.

mod common;
use common::{
    committed_iteration, metrics_iterations, neural_oc, path_str, run_parameters, temp_dir,
    write_small_config,
};

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use neural_oc::train::{PAUSE_IN_CHECKPOINT_ENV, PAUSE_MARKER};

const ITERS: usize = 30;

fn binary() -> Command {
    Command::new(env!("CARGO_BIN_EXE_neural-oc"))
}

/// A training process started by a test; killed if the test ends (or fails) without waiting
/// for it, so that a failed assertion leaves no training running.
struct Training(Option<Child>);

impl Training {
    fn id(&self) -> u32 {
        self.0.as_ref().expect("running").id()
    }

    /// SIGKILL, then reap.
    fn kill(mut self) {
        if let Some(mut child) = self.0.take() {
            child.kill().expect("kill -9");
            child.wait().expect("reap");
        }
    }
}

impl Drop for Training {
    fn drop(&mut self) {
        if let Some(mut child) = self.0.take() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

/// Starts `train` with `args`, stdout discarded and stderr captured.
fn spawn(args: &[&str], env: Option<(&str, &str)>) -> Training {
    let mut cmd = binary();
    cmd.arg("train")
        .args(args)
        .arg("--quiet")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    if let Some((k, v)) = env {
        cmd.env(k, v);
    }
    Training(Some(cmd.spawn().expect("start neural-oc train")))
}

/// Waits for `done` to hold, for at most a minute.
fn wait_for(what: &str, mut done: impl FnMut() -> bool) {
    let start = Instant::now();
    while !done() {
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "timed out waiting for {what}"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// The iteration of the last row of `dir/metrics.jsonl` (0 without one).
fn logged(dir: &Path) -> u64 {
    metrics_iterations(dir).last().copied().unwrap_or(0)
}

fn signal(child: &Training, name: &str) {
    let status = Command::new("kill")
        .args([&format!("-{name}"), &child.id().to_string()])
        .status()
        .expect("run kill");
    assert!(status.success(), "kill -{name} failed");
}

/// Waits for `child` and returns its status and stderr.
fn finish(mut child: Training) -> (ExitStatus, String) {
    let child = child.0.take().expect("running");
    let out = child.wait_with_output().expect("wait for neural-oc");
    (out.status, String::from_utf8_lossy(&out.stderr).to_string())
}

/// An uninterrupted run of the small config into `dir/whole`.
fn whole_run(dir: &Path, config: &Path) -> PathBuf {
    let whole = dir.join("whole");
    let (status, err) = finish(spawn(
        &["--config", path_str(config), "--out", path_str(&whole)],
        None,
    ));
    assert!(status.success(), "{err}");
    whole
}

/// `train --resume run` to the end.
fn resume_to_the_end(run: &Path) {
    let (status, err) = finish(spawn(&["--resume", path_str(run)], None));
    assert!(status.success(), "{err}");
}

#[test]
fn kills_at_several_points_then_resume_end_bit_identical() {
    let dir = temp_dir("kill9");
    let config = write_small_config(&dir, "small.toml", ITERS, 5);
    let whole = whole_run(&dir, &config);
    let run = dir.join("killed");

    // 1. Between two checkpoints.
    let child = spawn(
        &["--config", path_str(&config), "--out", path_str(&run)],
        None,
    );
    wait_for("iteration 7", || logged(&run) >= 7);
    child.kill();
    let at = committed_iteration(&run).expect("a checkpoint before the kill");
    assert!(at >= 5, "committed {at}");

    // 2. Inside the checkpoint write of iteration 15: model files written, state.json not.
    let child = spawn(
        &["--resume", path_str(&run)],
        Some((PAUSE_IN_CHECKPOINT_ENV, "15")),
    );
    wait_for("the pause inside the checkpoint", || {
        run.join(PAUSE_MARKER).is_file()
    });
    assert!(run.join("ckpt-000015/model.bpk").is_file());
    child.kill();
    std::fs::remove_file(run.join(PAUSE_MARKER)).unwrap();
    assert_eq!(committed_iteration(&run), Some(10));

    // 3. After a resume, before its first new checkpoint is committed: held inside that
    //    checkpoint's write (polling for a short window of the metrics raced a fast machine).
    let child = spawn(
        &["--resume", path_str(&run)],
        Some((PAUSE_IN_CHECKPOINT_ENV, "15")),
    );
    wait_for("the pause inside the resumed run's checkpoint", || {
        run.join(PAUSE_MARKER).is_file()
    });
    // The killed process had logged up to 15; the resumed one cut that back to 10 first, so
    // the rows are 1 … 15 once each, in order.
    let rows = metrics_iterations(&run);
    assert_eq!(
        rows,
        (1..=15).collect::<Vec<u64>>(),
        "metrics after the resume"
    );
    child.kill();
    std::fs::remove_file(run.join(PAUSE_MARKER)).unwrap();
    assert_eq!(committed_iteration(&run), Some(10));

    resume_to_the_end(&run);
    assert_eq!(committed_iteration(&run), Some(ITERS as u64));
    assert!(
        run_parameters(&whole) == run_parameters(&run),
        "parameters differ"
    );
    assert_eq!(metrics_iterations(&run), metrics_iterations(&whole));
}

#[test]
fn sigint_commits_a_checkpoint_says_how_to_resume_and_exits_130() {
    let dir = temp_dir("sigint");
    // Checkpoints only at the end: an interrupt must not lose the iterations done.
    let config = write_small_config(&dir, "small.toml", ITERS, 1000);
    let whole = whole_run(&dir, &config);
    let run = dir.join("interrupted");
    let child = spawn(
        &["--config", path_str(&config), "--out", path_str(&run)],
        None,
    );
    wait_for("iteration 8", || logged(&run) >= 8);
    signal(&child, "INT");
    let (status, err) = finish(child);
    assert_eq!(status.code(), Some(130), "{err}");
    assert!(
        err.contains(&format!("train --resume {}", run.display())),
        "{err}"
    );
    let at = committed_iteration(&run).expect("a checkpoint at the interrupt");
    assert!((8..ITERS as u64).contains(&at), "committed {at}");
    assert_eq!(metrics_iterations(&run).last(), Some(&at));

    resume_to_the_end(&run);
    assert!(
        run_parameters(&whole) == run_parameters(&run),
        "parameters differ"
    );
    assert_eq!(metrics_iterations(&run), metrics_iterations(&whole));
}

#[test]
fn sigterm_is_an_interrupt_too() {
    let dir = temp_dir("sigterm");
    let config = write_small_config(&dir, "small.toml", ITERS, 1000);
    let run = dir.join("terminated");
    let child = spawn(
        &["--config", path_str(&config), "--out", path_str(&run)],
        None,
    );
    wait_for("iteration 3", || logged(&run) >= 3);
    signal(&child, "TERM");
    let (status, err) = finish(child);
    assert_eq!(status.code(), Some(130), "{err}");
    assert!(committed_iteration(&run).is_some_and(|i| i >= 3), "{err}");
}

#[test]
fn a_second_sigint_exits_at_once() {
    let dir = temp_dir("sigint2");
    let config = write_small_config(&dir, "small.toml", ITERS, 5);
    let run = dir.join("run");
    // Held inside the first checkpoint write (which would sleep for minutes).
    let child = spawn(
        &["--config", path_str(&config), "--out", path_str(&run)],
        Some((PAUSE_IN_CHECKPOINT_ENV, "5")),
    );
    wait_for("the pause inside the checkpoint", || {
        run.join(PAUSE_MARKER).is_file()
    });
    let start = Instant::now();
    signal(&child, "INT");
    std::thread::sleep(Duration::from_millis(200));
    signal(&child, "INT");
    let (status, err) = finish(child);
    assert_eq!(status.code(), Some(130), "{err}");
    assert!(
        start.elapsed() < Duration::from_secs(20),
        "{:?}",
        start.elapsed()
    );
    // Nothing half-written is committed, and the directory says so.
    assert_eq!(committed_iteration(&run), None);
    let out = neural_oc(&["train", "--resume", path_str(&run)]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("no checkpoint was committed"), "{err}");
}

#[test]
fn a_second_writer_is_refused_while_readers_keep_working() {
    let dir = temp_dir("two-writers");
    let config = write_small_config(&dir, "long.toml", 100_000, 5);
    let run = dir.join("A");
    let first = spawn(
        &["--config", path_str(&config), "--out", path_str(&run)],
        None,
    );
    wait_for("the first checkpoint", || {
        committed_iteration(&run).is_some()
    });
    let pid = first.id().to_string();

    for args in [
        vec![
            "train",
            "--config",
            path_str(&config),
            "--out",
            path_str(&run),
        ],
        vec!["train", "--resume", path_str(&run)],
    ] {
        let out = neural_oc(&args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{args:?}: {err}");
        assert!(
            err.contains(path_str(&run)) && err.contains(&pid),
            "{args:?}: {err}"
        );
    }
    let out = neural_oc(&["eval", "--checkpoint", path_str(&run), "--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );

    // The lock goes with its process, however it ends.
    first.kill();
    let at = committed_iteration(&run).unwrap();
    let more = (at + 2).to_string();
    let out = neural_oc(&[
        "train",
        "--resume",
        path_str(&run),
        "--iters",
        &more,
        "--quiet",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let rows = metrics_iterations(&run);
    assert!(rows.windows(2).all(|w| w[1] == w[0] + 1), "{rows:?}");
}

#[test]
fn eval_of_a_run_in_training_reads_a_whole_checkpoint_every_time() {
    let dir = temp_dir("readers");
    // A commit every iteration: the reader races the removal of older folders.
    let config = write_small_config(&dir, "long.toml", 100_000, 1);
    let run = dir.join("A");
    let writer = spawn(
        &["--config", path_str(&config), "--out", path_str(&run)],
        None,
    );
    wait_for("the first checkpoint", || {
        committed_iteration(&run).is_some()
    });
    for _ in 0..20 {
        let out = neural_oc(&[
            "eval",
            "--checkpoint",
            path_str(&run),
            "--json",
            "--nt",
            "4",
        ]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    writer.kill();
}

/// The race the test above cannot be sure to provoke, played out in order: a reader that has
/// read `state.json` at iteration 3 loads its checkpoint after the writer committed 4 (the
/// commit keeps the folder the previous state named, so the reader gets the whole checkpoint
/// of 3, not a missing or a newer file), and only a second commit removes it (the reader then
/// fails with an error naming the file, never a mixture of two checkpoints).
#[test]
fn a_reader_that_read_the_state_loads_its_checkpoint_after_the_next_commit() {
    let dir = temp_dir("reader-race");
    let config = write_small_config(&dir, "c.toml", 3, 1);
    let run = dir.join("A");
    let (status, err) = finish(spawn(
        &["--config", path_str(&config), "--out", path_str(&run)],
        None,
    ));
    assert!(status.success(), "{err}");
    let device = neural_oc::device::device_by_name("ndarray").unwrap();
    let reader = neural_oc::train::RunDir::open(&run).unwrap();
    assert_eq!(reader.state.iteration, 3);
    let at_3 = run_parameters(&run);
    let resume = |iters: &str| {
        let (status, err) = finish(spawn(&["--resume", path_str(&run), "--iters", iters], None));
        assert!(status.success(), "{err}");
    };
    resume("4");
    let bits = |m: neural_oc::value_fn::ValueFn| -> Vec<Vec<u32>> {
        neural_oc::interop::ReferenceModel::from_value_fn(&m)
            .into_values()
            .map(|t| t.values.iter().map(|v| v.to_bits()).collect())
            .collect()
    };
    let last = bits(
        reader
            .last_model(&device)
            .expect("the checkpoint the reader's state named"),
    );
    let best = bits(reader.best_model(&device).expect("its best parameters"));
    let want: Vec<Vec<u32>> = at_3.iter().map(|(_, v)| v.clone()).collect();
    assert!(
        [last, best].concat() == want,
        "the reader loaded other parameters than iteration 3's"
    );
    resume("5");
    let err = reader
        .last_model(&device)
        .expect_err("ckpt-000003 is gone after two commits");
    assert!(err.to_string().contains("ckpt-000003"), "{err}");
}

/// Ctrl-C on `ablation`: the runs in progress commit a checkpoint, the study exits with status
/// 130 saying how to continue, and the same command then resumes it.
#[test]
fn sigint_stops_an_ablation_study_cleanly() {
    let dir = temp_dir("ablation-sigint");
    let config = write_small_config(&dir, "c.toml", 100_000, 5);
    let out = dir.join("study");
    let args = [
        "ablation",
        "--config",
        path_str(&config),
        "--out",
        path_str(&out),
        "--seeds",
        "1",
        "--variants",
        "none",
    ];
    let child = Command::new(env!("CARGO_BIN_EXE_neural-oc"))
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start neural-oc ablation");
    let child = Training(Some(child));
    let seed = out.join("none/seed-11");
    wait_for("the study's first checkpoint", || {
        committed_iteration(&seed).is_some()
    });
    signal(&child, "INT");
    let (status, err) = finish(child);
    assert_eq!(status.code(), Some(130), "{err}");
    assert!(err.contains("run the same command again"), "{err}");
    let at = committed_iteration(&seed).expect("a committed checkpoint");
    assert!(at >= 5, "{at}");
    assert!(at < 100_000, "the run went on to the end");
    let rows = metrics_iterations(&seed);
    assert_eq!(rows.last().copied(), Some(at), "{rows:?}");
}

/// A pipe whose reader is already closed, as stdout.
fn closed_pipe() -> std::io::PipeWriter {
    let (reader, writer) = std::io::pipe().expect("a pipe");
    drop(reader);
    writer
}

#[test]
fn a_closed_stdout_ends_eval_quietly() {
    for args in [&["--json"][..], &[][..]] {
        let out = binary()
            .args(["eval", "--checkpoint", "checkpoints/corridor"])
            .args(args)
            .stdout(closed_pipe())
            .stderr(Stdio::piped())
            .output()
            .expect("run eval");
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(0), "{err}");
        assert!(err.is_empty(), "{err}");
    }
}

#[test]
fn a_closed_stdout_does_not_stop_training() {
    let dir = temp_dir("pipe-train");
    let config = write_small_config(&dir, "small.toml", 12, 5);
    let run = dir.join("run");
    let out = binary()
        .args([
            "train",
            "--config",
            path_str(&config),
            "--out",
            path_str(&run),
        ])
        .stdout(closed_pipe())
        .stderr(Stdio::piped())
        .output()
        .expect("run train");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(err.contains("stdout was closed"), "{err}");
    assert_eq!(committed_iteration(&run), Some(12));
    assert_eq!(metrics_iterations(&run), (1..=12).collect::<Vec<_>>());
}

// Issue 29, item 14: test hooks in the release binary.

#[test]
fn the_checkpoint_pause_hook_is_announced_loudly() {
    let dir = temp_dir("hook-warning");
    let config = write_small_config(&dir, "c.toml", 2, 2);
    let run = dir.join("R");
    let out = binary()
        .args([
            "train",
            "--config",
            path_str(&config),
            "--out",
            path_str(&run),
            "--quiet",
        ])
        .env(PAUSE_IN_CHECKPOINT_ENV, "999")
        .output()
        .unwrap();
    assert!(out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("warning") && err.contains(PAUSE_IN_CHECKPOINT_ENV) && err.contains("999"),
        "the hook was silent: {err}"
    );
}

/// The processes whose parent is `pid` (from `/proc/*/stat`).
fn children_of(pid: u32) -> Vec<u32> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(child) = entry.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let Ok(stat) = std::fs::read_to_string(entry.path().join("stat")) else {
            continue;
        };
        // `pid (comm) state ppid …`, where comm may hold spaces and parentheses.
        let after = &stat[stat.rfind(')').map_or(0, |i| i + 1)..];
        let ppid = after.split_whitespace().nth(1).and_then(|p| p.parse().ok());
        if ppid == Some(pid) {
            out.push(child);
        }
    }
    out
}

/// Whether `pid` is a live process (not gone, not a zombie).
fn alive(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|stat| {
        let after = &stat[stat.rfind(')').map_or(0, |i| i + 1)..];
        after.split_whitespace().next() != Some("Z")
    })
}

#[test]
fn killing_bench_leaves_nothing_running() {
    // A long bench with a busy load, killed with SIGKILL once its measuring child runs: the
    // load and the child must end with it.
    let bench = Training(Some(
        binary()
            .args([
                "bench",
                "--workload",
                "corridor-train",
                "--repeats",
                "100000",
                "--busy",
                "1",
            ])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    ));
    let pid = bench.id();
    let mut family = Vec::new();
    wait_for("bench's measuring child", || {
        family = children_of(pid);
        family.iter().any(|c| {
            std::fs::read_to_string(format!("/proc/{c}/cmdline"))
                .is_ok_and(|cmd| cmd.contains("--child"))
        })
    });
    bench.kill();
    let start = Instant::now();
    while family.iter().any(|c| alive(*c)) && start.elapsed() < Duration::from_secs(5) {
        std::thread::sleep(Duration::from_millis(50));
    }
    let left: Vec<u32> = family.into_iter().filter(|c| alive(*c)).collect();
    for c in &left {
        let _ = Command::new("kill").args(["-9", &c.to_string()]).status();
    }
    assert!(
        left.is_empty(),
        "processes of the killed bench still run: {left:?}"
    );
}
