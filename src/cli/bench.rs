//! `neural-oc bench`: medians of wall times of the workloads of issue 7, with the peak resident
//! memory of the training workloads.
//!
//! Each training workload runs in a fresh child process of the same binary (the hidden
//! `bench --child WORKLOAD`), because the peak resident set (`VmHWM` in `/proc/self/status`) is
//! process-wide: measured in one process, the swarm's peak would hide the corridor's. The
//! controller workloads run in-process; they allocate nothing per call. Under an MPI launcher
//! (the `mpi` feature) a training workload runs in each rank's own process instead
//! ([`ranks`]), with the compute and all-reduce time of each step and rank.

#[cfg(feature = "mpi")]
mod ranks;

use std::path::PathBuf;
use std::process::Command;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use burn::tensor::Device;
use clap::Args;
use serde::{Deserialize, Serialize};

use crate::config::RunConfig;
use crate::controller::Controller;
use crate::device::{default_device_name, device_by_name};
use crate::error::{Error, Result};
use crate::problem::scenario::agents::MAX_AGENTS;
use crate::problem::{Problem, build_problem, named_problem};
use crate::safety::{FilterOptions, SafetyFilter};
use crate::train::{RunDir, Trainer};
use crate::value_fn::{ValueFn, ValueFnConfig};

/// The workloads `bench` knows, in the order of the table, then the later issues'
/// (the last, `scale`, runs only when named).
pub const WORKLOADS: [&str; 12] = [
    "corridor-train",
    "swarm-train",
    "corridor-control",
    "swarm-control",
    "corridor-rollout",
    "quad-control",
    "quad-train",
    "quad-expr-train",
    "quad-expr-control",
    "swarm-filter",
    "filter-scale",
    "scale",
];

/// The quadcopter with its built-in kind, and the same written as expressions (your own
/// dynamics): `quad-train` and `quad-expr-train` time the two side by side.
const QUAD_CONFIG: &str = include_str!("../../configs/singlequad-cpu.toml");
const QUAD_EXPR_CONFIG: &str = include_str!("../../configs/quadcopter-expr.toml");

/// The agent counts of `--workload scale` (issue 28).
const SCALE_AGENTS: [usize; 5] = [50, 100, 200, 500, 1000];

/// The swarm's shipped config; the benchmark takes its problem and shape from it.
const SWARM_CONFIG: &str = include_str!("../../configs/swarm50.toml");

#[derive(Debug, Args)]
pub struct BenchArgs {
    /// One workload (default: all but scale): corridor-train, swarm-train, corridor-control,
    /// swarm-control, corridor-rollout, quad-control (the reference's quadcopter, d = 12,
    /// m = 128: thrust and torques of one state), quad-train and quad-expr-train (training
    /// iterations of the quadcopter built in and written as expressions, configs/
    /// singlequad-cpu.toml and configs/quadcopter-expr.toml), quad-expr-control, swarm-filter
    /// (swarm-control with the safety filter, at a state where agents crowd: many barriers in
    /// every program), filter-scale (the safety filter alone, u* given, on the 50-agent swarm crowded
    /// the same way and overlapping, the 1000-agent swarm at x₀, crowded, and with 60 agents stacked on three points; u* from a fresh Φ), scale (one training iteration of N point agents in space on a grid, for
    /// each N of `--agents`, and the fitted exponent of the time in N).
    #[arg(long)]
    pub workload: Option<String>,
    /// The agent counts of `--workload scale`, comma-separated (default 50,100,200,500,1000).
    #[arg(long, value_delimiter = ',')]
    pub agents: Option<Vec<usize>>,
    /// Devices for the training workloads, comma-separated (default: ndarray). The controller
    /// workloads run on the host whatever the device.
    #[arg(long, default_value_t = default_device_name().to_string())]
    pub device: String,
    /// Timed repetitions (after warm-up); default 10 for the corridor, 3 for the swarm's
    /// training, 25 batches for the controller workloads.
    #[arg(long)]
    pub repeats: Option<usize>,
    /// A run directory whose best Φ the controller workloads use (default: a freshly
    /// initialised Φ of the workload's shape; the time does not depend on the weights).
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    /// One JSON object per line.
    #[arg(long)]
    pub json: bool,
    /// Keep N cores busy (one spinning thread each) while measuring: how the
    /// training workloads fare on a machine that is not idle. Rows are named
    /// `WORKLOAD+busyN`.
    #[arg(long, default_value_t = 0)]
    pub busy: usize,
    /// Internal: measure one training workload in this process and print its JSON row.
    #[arg(long, hide = true)]
    pub child: Option<String>,
}

/// The `--busy` load: threads of this process that spin until dropped. Threads rather than
/// processes, so that they end with `bench` however it ends (`kill -9`, `timeout`).
struct BusyLoad {
    stop: Arc<AtomicBool>,
    spinners: Vec<std::thread::JoinHandle<()>>,
}

impl BusyLoad {
    fn start(n: usize) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let spinners = (0..n)
            .map(|_| {
                let stop = Arc::clone(&stop);
                std::thread::spawn(move || {
                    let mut x = 0u64;
                    while !stop.load(Ordering::Relaxed) {
                        x = std::hint::black_box(
                            x.wrapping_mul(6364136223846793005).wrapping_add(1),
                        );
                    }
                })
            })
            .collect();
        BusyLoad { stop, spinners }
    }
}

impl Drop for BusyLoad {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for s in self.spinners.drain(..) {
            let _ = s.join();
        }
    }
}

/// Ends this process (a measuring child) as soon as its parent `bench` is gone, so that a
/// killed `bench` leaves no measurement running: an orphan is adopted by another process.
fn exit_with_parent() {
    #[cfg(unix)]
    {
        // The parent's pid as the parent passed it: one read from parent_id() here could
        // already be the reaper's, when bench was killed while this child was starting.
        let parent = std::env::var(PARENT_VAR)
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or_else(std::os::unix::process::parent_id);
        std::thread::spawn(move || {
            loop {
                if std::os::unix::process::parent_id() != parent {
                    std::process::exit(1);
                }
                std::thread::sleep(std::time::Duration::from_millis(100));
            }
        });
    }
}

/// The environment variable through which bench tells its measuring child its pid.
const PARENT_VAR: &str = "NEURAL_OC_BENCH_PARENT";

/// One measured workload.
#[derive(Debug, Serialize, Deserialize)]
pub struct BenchRow {
    pub workload: String,
    pub device: String,
    /// Median seconds per unit (one training iteration, one control, one rollout).
    pub median_s: f64,
    /// Peak resident memory of the measuring process (training workloads only).
    pub peak_rss_bytes: Option<u64>,
    pub min_s: f64,
    pub max_s: f64,
    pub repeats: usize,
}

pub fn run(args: BenchArgs) -> Result<()> {
    #[cfg(feature = "mpi")]
    if let Some(job) = crate::distributed::Job::start() {
        return ranks::run(args, job);
    }
    if let Some(workload) = &args.child {
        exit_with_parent();
        let agents = args.agents.as_ref().and_then(|a| a.first().copied());
        let row = train_row(workload, agents, args.device.trim(), args.repeats)?;
        crate::stdout::line(&serde_json::to_string(&row).expect("a row serialises"))?;
        return Ok(());
    }
    let workloads: Vec<&str> = match &args.workload {
        Some(w) if WORKLOADS.contains(&w.as_str()) => vec![w.as_str()],
        Some(w) => {
            return Err(Error::Invalid(format!(
                "unknown workload `{w}`; allowed: {}",
                WORKLOADS.join(", ")
            )));
        }
        None => WORKLOADS[..WORKLOADS.len() - 1].to_vec(),
    };
    if args.repeats == Some(0) {
        return Err(Error::Invalid("--repeats must be at least 1".into()));
    }
    let devices: Vec<&str> = args.device.split(',').map(str::trim).collect();
    for name in &devices {
        device_by_name(name)?;
    }
    if !args.json {
        crate::stdout::line(&format!(
            "{:<18} {:<8} {:>11} {:>11} {:>11} {:>9}",
            "workload", "device", "median_s", "min_s", "max_s", "peak_rss"
        ))?;
    }
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    if args.busy > cores {
        return Err(Error::Invalid(format!(
            "--busy {}: at most the {cores} cores of this machine (one spinning thread each)",
            args.busy
        )));
    }
    let _load = BusyLoad::start(args.busy);
    for &workload in &workloads {
        let rows = match workload {
            "scale" => return scale(&args, &devices),
            "corridor-train" | "swarm-train" | "quad-train" | "quad-expr-train" => {
                let mut rows = Vec::new();
                for name in &devices {
                    let mut row = train_in_child(workload, None, name, args.repeats)?;
                    if args.busy > 0 {
                        row.workload = format!("{workload}+busy{}", args.busy);
                    }
                    rows.push(row);
                }
                rows
            }
            "filter-scale" => filter_scale_rows(&args)?,
            _ => vec![control_row(workload, &args)?],
        };
        for row in rows {
            print_row(&row, args.json)?;
        }
    }
    Ok(())
}

fn print_row(row: &BenchRow, json: bool) -> Result<()> {
    if json {
        crate::stdout::line(&serde_json::to_string(row).expect("a row serialises"))?;
        return Ok(());
    }
    let rss = row
        .peak_rss_bytes
        .map(|b| format!("{:.0} MB", b as f64 / 1e6))
        .unwrap_or_else(|| "-".into());
    crate::stdout::line(&format!(
        "{:<18} {:<8} {:>11} {:>11} {:>11} {:>9}",
        row.workload,
        row.device,
        seconds(row.median_s),
        seconds(row.min_s),
        seconds(row.max_s),
        rss
    ))?;
    Ok(())
}

/// Seconds with four significant digits, in plain notation above 1 ms.
fn seconds(s: f64) -> String {
    if s >= 1e-3 {
        format!("{s:.4}")
    } else {
        format!("{s:.3e}")
    }
}

fn median(sorted: &[f64]) -> f64 {
    let n = sorted.len();
    if n % 2 == 1 {
        sorted[n / 2]
    } else {
        0.5 * (sorted[n / 2 - 1] + sorted[n / 2])
    }
}

fn summarise(workload: &str, device: &str, mut times: Vec<f64>, rss: Option<u64>) -> BenchRow {
    times.sort_by(f64::total_cmp);
    BenchRow {
        workload: workload.to_string(),
        device: device.to_string(),
        median_s: median(&times),
        peak_rss_bytes: rss,
        min_s: times[0],
        max_s: times[times.len() - 1],
        repeats: times.len(),
    }
}

/// Runs `bench --child WORKLOAD` (with `--agents N` for `scale`) in a fresh process and reads
/// its row.
fn train_in_child(
    workload: &str,
    agents: Option<usize>,
    device: &str,
    repeats: Option<usize>,
) -> Result<BenchRow> {
    let exe = std::env::current_exe().map_err(|e| Error::io("the running executable", e))?;
    let mut cmd = Command::new(&exe);
    cmd.args(["bench", "--child", workload, "--device", device]);
    cmd.env(PARENT_VAR, std::process::id().to_string());
    if let Some(n) = agents {
        cmd.args(["--agents", &n.to_string()]);
    }
    if let Some(r) = repeats {
        cmd.args(["--repeats", &r.to_string()]);
    }
    let out = cmd.output().map_err(|e| Error::io(&exe, e))?;
    if !out.status.success() {
        return Err(Error::Invalid(format!(
            "bench {workload} on {device} failed ({}): {}",
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        )));
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let line = text.lines().last().unwrap_or_default();
    serde_json::from_str(line).map_err(|e| {
        Error::Invalid(format!(
            "bench {workload}: unreadable child output `{line}`: {e}"
        ))
    })
}

/// The peak resident set of this process, from `VmHWM` in `/proc/self/status` (Linux).
fn peak_rss_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

/// The training configs at the scale: the corridor (d = 4, m = 32, n = 1024, n_t = 20)
/// and the swarm (d = 150, m = 512, n = 1024, n_t = 26). Validation is pushed past the timed
/// iterations.
fn train_config(workload: &str, agents: Option<usize>) -> Result<RunConfig> {
    let mut config = match workload {
        "corridor-train" => RunConfig::default_corridor(),
        "scale" => {
            let n = agents.unwrap_or(SCALE_AGENTS[SCALE_AGENTS.len() - 1]);
            RunConfig::from_toml(&scale_config(n)?, "<the scale workload's config>")?
        }
        "swarm-train" => {
            let mut c = RunConfig::from_toml(SWARM_CONFIG, "<embedded configs/swarm50.toml>")?;
            c.model.width = 512;
            c.train.nt = 26;
            c
        }
        "quad-train" => {
            RunConfig::from_toml(QUAD_CONFIG, "<embedded configs/singlequad-cpu.toml>")?
        }
        "quad-expr-train" => {
            RunConfig::from_toml(QUAD_EXPR_CONFIG, "<embedded configs/quadcopter-expr.toml>")?
        }
        other => {
            return Err(Error::Invalid(format!(
                "`{other}` is not a training workload"
            )));
        }
    };
    if workload != "scale" {
        // The batch for the paper's problems; `scale` keeps its own (256 samples).
        config.train.n_train = 1024;
    }
    config.train.iters = 1_000_000;
    config.train.val_freq = 1_000_000;
    config.train.switch = None;
    config.train.refine = None;
    Ok(config)
}

/// Times training iterations (rollout, backward, Adam step) in this process.
fn train_row(
    workload: &str,
    agents: Option<usize>,
    device_name: &str,
    repeats: Option<usize>,
) -> Result<BenchRow> {
    let device = device_by_name(device_name)?;
    let (warmup, default_repeats) = if workload == "corridor-train" {
        (2, 10)
    } else {
        (1, 3)
    };
    let repeats = repeats.unwrap_or(default_repeats).max(1);
    let mut trainer = Trainer::new(train_config(workload, agents)?, &device)?;
    let mut times = Vec::with_capacity(repeats);
    for i in 0..warmup + repeats {
        let start = Instant::now();
        trainer.step()?;
        if i >= warmup {
            times.push(start.elapsed().as_secs_f64());
        }
    }
    let name = match agents {
        Some(n) if workload == "scale" => format!("scale-{n}"),
        _ => workload.to_string(),
    };
    Ok(summarise(&name, device_name, times, peak_rss_bytes()))
}

/// The three counts per axis of a grid of `n` agents, as near a cube as `n`'s factors allow
/// (1000 → 10 × 10 × 10, 500 → 10 × 10 × 5), the longest axis first.
fn grid_counts(n: usize) -> [usize; 3] {
    let mut best = [n, 1, 1];
    for a in 1..=n {
        for b in 1..=a {
            if n.is_multiple_of(a * b) && n / (a * b) <= b && a < best[0] {
                best = [a, b, n / (a * b)];
            }
        }
    }
    best
}

/// Issue 28's setup: `n` point agents in space (r = 0.1) on a grid 0.5 apart, the block
/// crossing 16 units along x to the same grid, W on (α₃ = 300), no obstacle; m = 128,
/// n = 256, n_t = 16, validation past the timed iterations.
fn scale_config(n: usize) -> Result<String> {
    if !(2..=MAX_AGENTS).contains(&n) {
        return Err(Error::Invalid(format!(
            "--agents: {n} agents; allowed: 2 to {MAX_AGENTS}"
        )));
    }
    let [a, b, c] = grid_counts(n);
    Ok(format!(
        "[problem]
name = \"scale{n}\"
agent_dim = 3
radius = 0.1
initial_std = 0.1
alpha = [100.0, 0.0, 300.0]
beta = [0.02, 0.02, 0.02]

[problem.agents.grid]
counts = [{a}, {b}, {c}]
spacing = 0.5
start_centre = [-8.0, 0.0, 0.0]
target_centre = [8.0, 0.0, 0.0]

[model]
width = 128
depth = 2

[train]
iters = 1000000
n_train = 256
nt = 16
nt_val = 16
lr = 0.01
lr_freq = 1000000
sample_freq = 1000000
val_freq = 1000000
"
    ))
}

/// The least-squares slope of log t against log N over `(N, t)` points.
fn exponent(points: &[(usize, f64)]) -> Option<f64> {
    let logs: Vec<(f64, f64)> = points
        .iter()
        .map(|&(n, t)| ((n as f64).ln(), t.ln()))
        .collect();
    let k = logs.len() as f64;
    let (mx, my) = logs
        .iter()
        .fold((0.0, 0.0), |(a, b), (x, y)| (a + x / k, b + y / k));
    let sxx: f64 = logs.iter().map(|(x, _)| (x - mx).powi(2)).sum();
    let sxy: f64 = logs.iter().map(|(x, y)| (x - mx) * (y - my)).sum();
    (logs.len() >= 2 && sxx > 0.0).then(|| sxy / sxx)
}

/// `--workload scale`: one child process per N and device, its row, then the fitted exponents
/// of the median time in N (over every N, and over 200 ≤ N ≤ 1000) and the time per agent at
/// the largest N over that at 100 (or the smallest N).
fn scale(args: &BenchArgs, devices: &[&str]) -> Result<()> {
    let counts = args.agents.clone().unwrap_or_else(|| SCALE_AGENTS.to_vec());
    for &n in &counts {
        scale_config(n)?;
    }
    for name in devices {
        let mut times = Vec::new();
        for &n in &counts {
            let row = train_in_child("scale", Some(n), name, args.repeats)?;
            print_row(&row, args.json)?;
            times.push((n, row.median_s));
        }
        let within: Vec<(usize, f64)> = times
            .iter()
            .copied()
            .filter(|&(n, _)| (200..=1000).contains(&n))
            .collect();
        let per_agent = |&(n, t): &(usize, f64)| t / n as f64;
        let small = times.iter().find(|(n, _)| *n == 100).or(times.first());
        let ratio = small
            .zip(times.last())
            .map(|(s, l)| per_agent(l) / per_agent(s));
        let fit = ScaleFit {
            device: name.to_string(),
            exponent: exponent(&times),
            exponent_200_1000: exponent(&within),
            per_agent_ratio: ratio,
        };
        if args.json {
            crate::stdout::line(&serde_json::to_string(&fit).expect("a fit serialises"))?;
        } else {
            let show = |v: Option<f64>| v.map_or_else(|| "-".into(), |v| format!("{v:.3}"));
            crate::stdout::line(&format!(
                "scale on {name}: time ∝ N^{} (all N), N^{} (200 ≤ N ≤ 1000); time per agent \
                 at N = {} / at N = {}: {}",
                show(fit.exponent),
                show(fit.exponent_200_1000),
                times.last().map_or(0, |t| t.0),
                small.map_or(0, |t| t.0),
                show(fit.per_agent_ratio)
            ))?;
        }
    }
    Ok(())
}

/// The fit of `--workload scale`.
#[derive(Debug, Serialize)]
struct ScaleFit {
    device: String,
    /// The slope of log(median s) in log N over every N.
    exponent: Option<f64>,
    /// The same over 200 ≤ N ≤ 1000.
    exponent_200_1000: Option<f64>,
    /// Seconds per agent at the largest N over seconds per agent at N = 100 (or the smallest).
    per_agent_ratio: Option<f64>,
}

/// The Φ and problem of a controller workload.
fn control_setup(workload: &str, args: &BenchArgs) -> Result<Controller> {
    #[allow(deprecated)]
    let device = Device::ndarray();
    let filtered = workload == "swarm-filter";
    if let Some(dir) = &args.checkpoint {
        let mut controller = Controller::from_checkpoint(dir, &device)?;
        if filtered {
            let problem = RunDir::open(dir)?.problem()?;
            let filter = SafetyFilter::new(problem.as_ref(), FilterOptions::default())?;
            controller.set_safety_filter(Some(filter));
        }
        return Ok(controller);
    }
    let (problem, m): (Box<dyn Problem>, usize) = match workload {
        "swarm-control" | "swarm-filter" => {
            let spec = RunConfig::from_toml(SWARM_CONFIG, "<embedded configs/swarm50.toml>")?
                .problem_spec();
            (build_problem(&spec)?, 512)
        }
        // The width of the reference's pretrained `singlequad`.
        "quad-control" => (named_problem("singlequad")?, 128),
        "quad-expr-control" => {
            let spec =
                RunConfig::from_toml(QUAD_EXPR_CONFIG, "<embedded configs/quadcopter-expr.toml>")?
                    .problem_spec();
            (build_problem(&spec)?, 128)
        }
        _ => (named_problem("corridor")?, 32),
    };
    let value_fn: ValueFn = ValueFnConfig {
        d: problem.state_dim(),
        m,
        n_th: 2,
    }
    .init(0, &device);
    let mut controller = Controller::new(&value_fn, problem.as_ref())?;
    if filtered {
        let filter = SafetyFilter::new(problem.as_ref(), FilterOptions::default())?;
        controller.set_safety_filter(Some(filter));
    }
    Ok(controller)
}

/// The swarm's x₀ drawn together about its centre until the nearest two agents are 1.1 · 2r
/// apart: every agent has its grid neighbours near, so each filtered control solves a
/// program with a barrier per neighbouring pair.
fn crowded_swarm(args: &BenchArgs) -> Result<Vec<f32>> {
    let problem = match &args.checkpoint {
        Some(dir) => RunDir::open(dir)?.problem()?,
        None => build_problem(
            &RunConfig::from_toml(SWARM_CONFIG, "<embedded configs/swarm50.toml>")?.problem_spec(),
        )?,
    };
    crowded(problem.as_ref(), 1.1)
}

/// `problem`'s x₀ drawn together about its centre until the nearest two agents are 1.1 · 2r
/// apart.
fn crowded(problem: &dyn Problem, spacing: f32) -> Result<Vec<f32>> {
    let geometry = problem
        .geometry()
        .ok_or_else(|| Error::Invalid("bench swarm-filter: the problem has no agents".into()))?;
    let (lay, x0) = (geometry.layout, problem.initial_state());
    let mut centre = vec![0.0f32; lay.dim];
    for i in 0..lay.count {
        for (c, p) in centre.iter_mut().zip(lay.position(x0, i)) {
            *c += p / lay.count as f32;
        }
    }
    let mut nearest = f32::INFINITY;
    for i in 0..lay.count {
        for j in i + 1..lay.count {
            let d2: f32 = lay
                .position(x0, i)
                .iter()
                .zip(lay.position(x0, j))
                .map(|(a, b)| (a - b) * (a - b))
                .sum();
            nearest = nearest.min(d2.sqrt());
        }
    }
    let scale = spacing * 2.0 * geometry.radius / nearest;
    let mut x = x0.to_vec();
    for i in 0..lay.count {
        for (k, c) in centre.iter().enumerate() {
            let v = &mut x[lay.offset(i) + k];
            *v = c + scale * (*v - c);
        }
    }
    Ok(x)
}

/// Puts agents 0 … `count` − 1 of the state `x` on three points (agent i on point i mod 3):
/// agent 0's place and two more 0.9 · 2r from it in directions neither of the axes nor
/// opposite.
fn stack_on_three(problem: &dyn Problem, count: usize, x: &mut [f32]) -> Result<()> {
    if count == 0 {
        return Ok(());
    }
    let geometry = problem
        .geometry()
        .ok_or_else(|| Error::Invalid("bench filter-scale: the problem has no agents".into()))?;
    let (lay, two_r) = (geometry.layout, 2.0 * geometry.radius);
    let base = lay.position(x, 0).to_vec();
    let offsets = [[0.0f32; 3], [0.6, 0.7, 0.2], [-0.5, 0.4, 0.75]];
    for i in 0..count.min(lay.count) {
        let o = offsets[i % 3];
        let norm = o.iter().map(|v| v * v).sum::<f32>().sqrt();
        let scale = if norm > 0.0 { 0.9 * two_r / norm } else { 0.0 };
        for k in 0..lay.dim {
            x[lay.offset(i) + k] = base[k] + scale * o[k];
        }
    }
    Ok(())
}

/// Times [`SafetyFilter::filter`] alone (u* computed once, by a fresh Φ with m = 128):
/// `filter-swarm50` at the crowded x₀ of `swarm-filter`, `filter-swarm1000` at the x₀ of the
/// scenario swarm1000 (a block 0.5 apart, 2r = 0.2: the pair search is the work), and both
/// drawn together until the nearest agents are 1.1 · 2r apart (`-crowded`: many small groups
/// of rows) or 0.05 · 2r (`-overlapping`: every agent overlaps dozens of others, one group of
/// a thousand coupled rows and more), and the first 60 of the 1000 at x₀ on top of each
/// other (`-stacked`: on three points, two of them 0.9 · 2r from the first; the rows of each
/// point's pairs share one normal, numerically dependent by the hundred).
fn filter_scale_rows(args: &BenchArgs) -> Result<Vec<BenchRow>> {
    #[allow(deprecated)]
    let device = Device::ndarray();
    let mut rows = Vec::new();
    for (name, scenario, spacing, stacked) in [
        ("filter-swarm50", "swarm50", Some(1.1), 0),
        ("filter-swarm50-overlapping", "swarm50", Some(0.05), 0),
        ("filter-swarm1000", "swarm1000", None, 0),
        ("filter-swarm1000-crowded", "swarm1000", Some(1.1), 0),
        ("filter-swarm1000-stacked", "swarm1000", None, 60),
    ] {
        let problem = named_problem(scenario)?;
        let mut x = match spacing {
            Some(spacing) => crowded(problem.as_ref(), spacing)?,
            None => problem.initial_state().to_vec(),
        };
        stack_on_three(problem.as_ref(), stacked, &mut x)?;
        let value_fn: ValueFn = ValueFnConfig {
            d: problem.state_dim(),
            m: 128,
            n_th: 2,
        }
        .init(0, &device);
        let mut controller = Controller::new(&value_fn, problem.as_ref())?;
        let mut nominal = vec![0.0f32; problem.control_dim()];
        controller.control(0.0, &x, &mut nominal);
        let mut filter = SafetyFilter::new(problem.as_ref(), FilterOptions::default())?;
        let mut u = nominal.clone();
        let program_rows = filter.filter(0.0, &x, &mut u).barriers;
        let calls = if problem.state_dim() > 1000 { 5 } else { 50 };
        let mut one_batch = || {
            let start = Instant::now();
            for _ in 0..calls {
                u.copy_from_slice(&nominal);
                std::hint::black_box(filter.filter(0.0, &x, &mut u));
            }
            start.elapsed().as_secs_f64() / calls as f64
        };
        one_batch();
        let repeats = args.repeats.unwrap_or(25).max(1);
        let times = (0..repeats).map(|_| one_batch()).collect();
        // The program's size beside the time: the pair search's share depends on it.
        let name = format!("{name}:{program_rows}rows");
        rows.push(summarise(&name, "cpu", times, None));
    }
    Ok(rows)
}

/// Times the controller: one feedback control u(t, x) (`*-control`) or one n_t = 50 rollout
/// of one state through [`Controller::step`] (`corridor-rollout`). Each timed sample runs a
/// batch of calls, so that the clock's resolution does not matter.
fn control_row(workload: &str, args: &BenchArgs) -> Result<BenchRow> {
    let mut ctl = control_setup(workload, args)?;
    let d = ctl.state_dim();
    let x0: Vec<f32> = match workload {
        "swarm-filter" => crowded_swarm(args)?,
        _ => (0..d).map(|i| ((i % 7) as f32 - 3.0) * 0.5).collect(),
    };
    let mut u = vec![0.0f32; ctl.control_dim()];
    let mut x = x0.clone();
    let rollout = workload == "corridor-rollout";
    // Calls per sample: about 10 ms of work each.
    let calls = match workload {
        "corridor-control" | "quad-control" | "quad-expr-control" => 5000,
        "swarm-control" | "swarm-filter" => 20,
        _ => 20,
    };
    let mut one_batch = |ctl: &mut Controller| {
        let start = Instant::now();
        for k in 0..calls {
            if rollout {
                x.copy_from_slice(&x0);
                ctl.rollout(&mut x, 0.0, 1.0, 50);
            } else {
                ctl.control((k % 10) as f32 * 0.1, &x0, &mut u);
            }
        }
        std::hint::black_box((&x, &u));
        start.elapsed().as_secs_f64() / calls as f64
    };
    for _ in 0..3 {
        one_batch(&mut ctl);
    }
    let repeats = args.repeats.unwrap_or(25).max(1);
    let times = (0..repeats).map(|_| one_batch(&mut ctl)).collect();
    Ok(summarise(workload, "cpu", times, None))
}
