//! `neural-oc baseline`: the paper's trajectory optimiser (SPEC §6) for one initial state.

use std::path::PathBuf;

use clap::Args;
use serde::Serialize;

use crate::baseline::{Baseline, BaselineReport, BaselineSummary, DiscreteProblem};
use crate::config::RunConfig;
use crate::device::{default_device_name, device_by_name};
use crate::error::{Error, Result};
use crate::eval::parse_vector;
use crate::experiments::shock::{Shock, shocked_rollout};
use crate::problem::{Mode, Problem, build_problem};
use crate::tensor_io::{matrix, values};
use crate::train::RunDir;
use crate::train::checkpoint::write_atomic;
use crate::value_fn::ValueFn;

#[derive(Debug, Args)]
pub struct BaselineArgs {
    /// A TOML run config that names the problem.
    #[arg(
        long,
        conflicts_with = "checkpoint",
        required_unless_present = "checkpoint"
    )]
    pub config: Option<PathBuf>,
    /// A run directory: its problem, and its network for --shock and --warm-start.
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    /// The initial state v1,…,vd (default: the problem's x₀); with --t0 the state at t0, with
    /// --shock where the network's rollout starts.
    #[arg(long, allow_hyphen_values = true)]
    pub x0: Option<String>,
    /// The start time t₀ of the problem on [t₀, 1].
    #[arg(long, conflicts_with = "shock")]
    pub t0: Option<f32>,
    /// Euler steps on [t₀, 1]. With --shock, the steps of the whole [0, 1] grid, as in
    /// `eval --shock`: the re-solve on [t_s, 1] takes the network's post-shock count
    /// 1 + n_t − ⌊t_s n_t⌋.
    #[arg(long, default_value_t = 50)]
    pub nt: usize,
    /// T:ξ1,…,ξd — roll the network out from x₀ to T, add ξ, and re-solve from there to 1
    /// (needs --checkpoint).
    #[arg(long, allow_hyphen_values = true)]
    pub shock: Option<String>,
    /// Start from the network's own controls along its Euler closed loop instead of the
    /// straight line (needs --checkpoint).
    #[arg(long)]
    pub warm_start: bool,
    /// The most L-BFGS iterations.
    #[arg(long, default_value_t = 1000)]
    pub max_iters: usize,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Also write the solution to this JSON file: the summary and `times` (n_t + 1),
    /// `states` (n_t + 1 rows of d) and `controls` (n_t rows).
    #[arg(long)]
    pub out: Option<PathBuf>,
    #[arg(long, default_value_t = default_device_name().to_string())]
    pub device: String,
}

pub fn run(args: BaselineArgs) -> Result<()> {
    let solved = solve(&args)?;
    if args.json {
        crate::stdout::line(
            &serde_json::to_string(&solved.report.summary()).expect("summary serialises"),
        )?;
    } else {
        print_table(&solved)?;
    }
    Ok(())
}

/// What `neural-oc baseline` solved: the solution, and the discrete problem its table names.
pub struct Solved {
    /// The solution (`--json` prints its summary).
    pub report: BaselineReport,
    problem: String,
    /// The discrete problem's initial state, start time and Euler steps.
    start: Vec<f32>,
    t0: f32,
    steps: usize,
}

/// `neural-oc baseline` without its printing (for a library caller, the Python binding): solves
/// the discrete problem `args` pose, and writes `--out` when given.
pub fn solve(args: &BaselineArgs) -> Result<Solved> {
    super::check_nt(args.nt)?;
    if let Some(out) = &args.out {
        crate::train::checkpoint::refuse_inside_run(out, "--out")?;
    }
    let device = device_by_name(&args.device)?;
    let (problem, run) = match (&args.config, &args.checkpoint) {
        (_, Some(dir)) => {
            let run = RunDir::open(dir)?;
            (run.problem()?, Some(run))
        }
        (Some(path), None) => {
            let config = RunConfig::from_file(path)?;
            (build_problem(&config.problem_spec())?, None)
        }
        (None, None) => {
            return Err(Error::Invalid(
                "baseline: give --config FILE or --checkpoint DIR".into(),
            ));
        }
    };
    let d = problem.state_dim();
    let model = match &run {
        Some(run) if args.warm_start || args.shock.is_some() => Some(run.best_model(&device)?),
        _ => None,
    };
    let needs_network = |what: &str| {
        Error::Invalid(format!(
            "baseline {what} needs --checkpoint DIR (the network's rollout); \
             without a network give the state explicitly with --t0 T --x0 …"
        ))
    };
    let x0 = match &args.x0 {
        Some(text) => parse_vector(text, d, "--x0")?,
        None => problem.initial_state().to_vec(),
    };
    let (t0, start, nt) = match &args.shock {
        Some(text) => {
            let shock = Shock::parse(text, d)?;
            super::shock_on_grid(&shock, args.nt)?;
            let model = model.as_ref().ok_or_else(|| needs_network("--shock"))?;
            let z = shocked_state(model, problem.as_ref(), &x0, args.nt, &shock, &device);
            (shock.start_time(args.nt), z, shock.steps_after(args.nt))
        }
        None => (args.t0.unwrap_or(0.0), x0, args.nt),
    };
    let discrete = DiscreteProblem::new(problem.as_ref(), &start, t0, nt, &device)?;
    let initial = if args.warm_start {
        let model = model
            .as_ref()
            .ok_or_else(|| needs_network("--warm-start"))?;
        Some(discrete.feedback_controls(model))
    } else {
        None
    };
    let report = Baseline::new()
        .with_max_iterations(args.max_iters)
        .solve(&discrete, initial.as_deref())?;
    if let Some(path) = &args.out {
        let solution = Solution {
            summary: report.summary(),
            times: &report.times,
            states: &report.states,
            controls: &report.controls,
        };
        let json = serde_json::to_string_pretty(&solution).expect("solution serialises");
        write_atomic(path, json.as_bytes())?;
    }
    Ok(Solved {
        report,
        problem: problem.name().to_string(),
        start: discrete.initial_state().to_vec(),
        t0: discrete.start_time(),
        steps: discrete.steps(),
    })
}

/// The file `--out` writes.
#[derive(Serialize)]
struct Solution<'a> {
    #[serde(flatten)]
    summary: BaselineSummary,
    times: &'a [f32],
    states: &'a [Vec<f32>],
    controls: &'a [Vec<f32>],
}

/// z(t_s) + ξ of the network's rollout from `x0` on the `nt`-step grid (SPEC §5.1).
fn shocked_state(
    model: &ValueFn,
    problem: &dyn Problem,
    x0: &[f32],
    nt: usize,
    shock: &Shock,
    device: &burn::tensor::Device,
) -> Vec<f32> {
    let d = x0.len();
    let x = matrix(x0.to_vec(), 1, d, device);
    let legs = shocked_rollout(model, problem, x, nt, shock, Mode::Eval, false);
    let before = values(legs.before.final_state);
    before.iter().zip(&shock.xi).map(|(z, xi)| z + xi).collect()
}

fn print_table(solved: &Solved) -> Result<()> {
    let x0: Vec<String> = solved.start.iter().map(|v| format!("{v:.4}")).collect();
    let report = &solved.report;
    crate::stdout::line(&format!(
        "baseline: {} from ({}) on [{}, 1], {} Euler steps, L-BFGS",
        solved.problem,
        x0.join(", "),
        solved.t0,
        solved.steps
    ))?;
    crate::stdout::line(&format!(
        "{:>10} {:>10} {:>10} {:>10} {:>10} {:>10}  status",
        "l+G", "l", "G", "iterations", "evals", "seconds"
    ))?;
    crate::stdout::line(&format!(
        "{:>10.4} {:>10.4} {:>10.4} {:>10} {:>10} {:>10.3}  {}",
        report.l_plus_g,
        report.l,
        report.g,
        report.iterations,
        report.evaluations,
        report.seconds,
        report.status
    ))?;
    Ok(())
}
