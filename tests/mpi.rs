//! Data-parallel training over MPI (issue 27), with the `mpi` feature: real `mpirun -np 2`
//! jobs of the built binary (as root and oversubscribed, so that they run on a two-core CI
//! machine), against one process with as many shards.
//!
//! Without `mpirun` on the PATH these tests skip, except under `CI=true`, where they fail.
#![cfg(feature = "mpi")]

mod common;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use common::{committed_iteration, metrics_iterations, path_str, run_parameters, temp_dir};

const BIN: &str = env!("CARGO_BIN_EXE_neural-oc");

/// Whether `mpirun` is there (it must be under CI).
fn have_mpirun() -> bool {
    let found = Command::new("mpirun")
        .arg("--version")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if !found {
        assert!(
            std::env::var("CI").as_deref() != Ok("true"),
            "CI=true but mpirun is absent (apt-get install openmpi-bin libopenmpi-dev)"
        );
        eprintln!("skipped: mpirun is absent");
    }
    found
}

/// `mpirun -np 2 neural-oc ARGS`, one thread per rank, as root and oversubscribed.
fn mpirun(args: &[&str]) -> Command {
    let mut cmd = Command::new("mpirun");
    cmd.args([
        "--allow-run-as-root",
        "--oversubscribe",
        "--bind-to",
        "none",
    ])
    .args(["-np", "2", "-x", "NEURAL_OC_THREADS=1"])
    .arg(BIN)
    .args(args)
    .stdin(Stdio::null());
    cmd
}

/// One process of two threads, hence two shards of a batch of 128.
fn alone(args: &[&str]) -> Output {
    Command::new(BIN)
        .args(args)
        .env("NEURAL_OC_THREADS", "2")
        .output()
        .expect("run neural-oc")
}

fn ok(what: &str, out: Output) -> String {
    assert!(
        out.status.success(),
        "{what} failed ({}): {}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// The tests' small corridor config with a batch of 128: two shards of 64 in one process of
/// two threads, one slice of 64 on each of two ranks.
fn config(dir: &Path, iters: usize) -> PathBuf {
    let toml = common::small_config_toml(iters, 4).replace("n_train = 64", "n_train = 128");
    assert!(toml.contains("n_train = 128"), "{toml}");
    let path = dir.join("small128.toml");
    std::fs::write(&path, toml).expect("write the config");
    path
}

const ITERS: usize = 12;

/// One process's run of [`config`] for [`ITERS`] iterations, made once for every test.
fn reference() -> &'static Path {
    static RUN: OnceLock<PathBuf> = OnceLock::new();
    RUN.get_or_init(|| {
        let dir = temp_dir("reference");
        let run = dir.join("one-process");
        let config = config(&dir, ITERS);
        ok(
            "one process",
            alone(&[
                "train",
                "--config",
                path_str(&config),
                "--out",
                path_str(&run),
                "--quiet",
            ]),
        );
        run
    })
}

/// The rows of `metrics.jsonl` without the wall-clock field.
fn metrics(run: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(run.join("metrics.jsonl"))
        .expect("metrics.jsonl")
        .lines()
        .map(|l| {
            let mut v: serde_json::Value = serde_json::from_str(l).expect("a JSON row");
            v.as_object_mut().expect("an object").remove("elapsed_s");
            v
        })
        .collect()
}

#[test]
fn two_ranks_train_bit_for_bit_what_one_process_with_two_shards_does() {
    if !have_mpirun() {
        return;
    }
    let dir = temp_dir("two-ranks");
    let run = dir.join("two-ranks");
    let config = config(&dir, ITERS);
    let out = mpirun(&[
        "train",
        "--config",
        path_str(&config),
        "--out",
        path_str(&run),
        "--quiet",
    ])
    .output()
    .expect("run mpirun");
    let log = ok("mpirun -np 2 train", out);
    assert_eq!(run_parameters(&run), run_parameters(reference()));
    assert_eq!(metrics(&run), metrics(reference()), "metrics.jsonl differs");
    // Rank 0 alone logs: one header.
    assert_eq!(log.matches("val loss").count(), 1, "{log}");
    // The run is an ordinary run directory: eval reads it without MPI.
    ok(
        "eval",
        Command::new(BIN)
            .args(["eval", "--checkpoint", path_str(&run), "--json"])
            .output()
            .expect("eval"),
    );
}

#[test]
fn a_two_rank_run_into_a_locked_directory_is_refused() {
    if !have_mpirun() {
        return;
    }
    let dir = temp_dir("locked");
    let run = dir.join("held");
    let config = config(&dir, ITERS);
    let holder = Spawned(
        Command::new(BIN)
            .args([
                "train",
                "--config",
                path_str(&config),
                "--out",
                path_str(&run),
                "--quiet",
            ])
            .env("NEURAL_OC_TEST_PAUSE_IN_CHECKPOINT", "8")
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("spawn the holder"),
    );
    wait_for("the holder's pause", || {
        run.join(".paused-in-checkpoint").exists()
    });
    let pid = holder.0.id().to_string();
    for args in [
        vec!["train", "--resume", path_str(&run), "--iters", "20"],
        vec![
            "train",
            "--config",
            path_str(&config),
            "--out",
            path_str(&run),
        ],
    ] {
        let out = mpirun(&args).output().expect("run mpirun");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} was not refused: {err}");
        assert!(
            err.contains(&pid) && err.contains(path_str(&run)),
            "{args:?}: {err}"
        );
        // Rank 0 says why; the other rank says nothing of its own.
        assert!(!err.contains("rank 1 of 2"), "{args:?}: {err}");
    }
    assert_eq!(
        committed_iteration(&run),
        Some(4),
        "the holder's checkpoint was touched"
    );
}

#[test]
fn a_two_rank_run_killed_in_one_rank_resumes_from_its_last_checkpoint_with_two_ranks_or_one() {
    if !have_mpirun() {
        return;
    }
    let dir = temp_dir("kill9");
    let run = dir.join("killed");
    let config = config(&dir, ITERS);
    // Rank 0 stops half-way through the checkpoint of iteration 8, the one of 4 committed.
    let mut job = mpirun(&[
        "train",
        "--config",
        path_str(&config),
        "--out",
        path_str(&run),
        "--quiet",
    ]);
    job.env("NEURAL_OC_TEST_PAUSE_IN_CHECKPOINT", "8")
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    let mut job = Spawned(job.spawn().expect("spawn mpirun"));
    wait_for("rank 0's pause", || {
        run.join(".paused-in-checkpoint").exists()
    });
    let rank1 = rank_pid(job.0.id(), 1).expect("rank 1's process");
    let killed = Command::new("kill")
        .args(["-9", &rank1.to_string()])
        .status();
    assert!(killed.is_ok_and(|s| s.success()), "kill -9 rank 1");
    let start = Instant::now();
    let status = loop {
        if let Some(status) = job.0.try_wait().expect("wait for mpirun") {
            break status;
        }
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "the job did not end"
        );
        std::thread::sleep(Duration::from_millis(100));
    };
    let mut err = String::new();
    std::io::Read::read_to_string(job.0.stderr.as_mut().expect("stderr"), &mut err).ok();
    assert!(
        !status.success(),
        "the job ended well after a kill -9: {err}"
    );
    assert_eq!(committed_iteration(&run), Some(4), "{err}");
    assert_eq!(*metrics_iterations(&run).last().expect("rows"), 8);

    // Another K: one process of two shards resumes a copy of the same directory.
    let copy = dir.join("copy");
    copy_dir(&run, &copy);
    let out = mpirun(&["train", "--resume", path_str(&run), "--quiet"])
        .output()
        .expect("run mpirun");
    ok("mpirun -np 2 train --resume", out);
    ok(
        "train --resume in one process",
        alone(&["train", "--resume", path_str(&copy), "--quiet"]),
    );
    for resumed in [&run, &copy] {
        assert_eq!(committed_iteration(resumed), Some(ITERS as u64));
        assert_eq!(
            run_parameters(resumed),
            run_parameters(reference()),
            "{}",
            resumed.display()
        );
        assert_eq!(
            metrics(resumed),
            metrics(reference()),
            "{}",
            resumed.display()
        );
    }
}

#[test]
fn what_every_rank_fails_to_open_rank_0_alone_reports() {
    if !have_mpirun() {
        return;
    }
    let dir = temp_dir("missing");
    let missing = dir.join("no-such.toml");
    let out = mpirun(&[
        "train",
        "--config",
        path_str(&missing),
        "--out",
        path_str(&dir.join("r")),
    ])
    .output()
    .expect("run mpirun");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert_eq!(err.matches("error:").count(), 1, "{err}");
    assert!(
        err.contains("no-such.toml") && !err.contains("rank 1 of 2"),
        "{err}"
    );
}

/// A child process killed if the test ends before it.
struct Spawned(Child);

impl Drop for Spawned {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn wait_for(what: &str, mut done: impl FnMut() -> bool) {
    let start = Instant::now();
    while !done() {
        assert!(
            start.elapsed() < Duration::from_secs(120),
            "timed out waiting for {what}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// The process of rank `rank` among the descendants of `mpirun`'s process `root` (by the
/// `OMPI_COMM_WORLD_RANK` of its environment).
fn rank_pid(root: u32, rank: usize) -> Option<u32> {
    let mut todo = vec![root];
    while let Some(pid) = todo.pop() {
        let environ = std::fs::read(format!("/proc/{pid}/environ")).unwrap_or_default();
        let wanted = format!("OMPI_COMM_WORLD_RANK={rank}");
        if environ.split(|&b| b == 0).any(|v| v == wanted.as_bytes()) {
            return Some(pid);
        }
        for task in std::fs::read_dir(format!("/proc/{pid}/task"))
            .into_iter()
            .flatten()
            .flatten()
        {
            let children =
                std::fs::read_to_string(task.path().join("children")).unwrap_or_default();
            todo.extend(
                children
                    .split_whitespace()
                    .filter_map(|c| c.parse::<u32>().ok()),
            );
        }
    }
    None
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).expect("create the copy");
    for entry in std::fs::read_dir(from).expect("read the run").flatten() {
        let target = to.join(entry.file_name());
        if entry.path().is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), target).expect("copy a file");
        }
    }
}
