//! The `neural-oc` command line: argument structs (parsed in `main.rs`) and the commands.

mod ablation;
mod baseline;
mod bench;
mod compare;
mod eval;
mod interop;
mod plot;
mod train;

// For library callers (the Python binding): the commands' work without their printing.
pub use baseline::{BaselineArgs, Solved as BaselineSolved, solve as baseline_solve};
pub use compare::{CompareArgs, Results as CompareResults, results as compare_results};
pub use eval::report as eval_report;
pub use eval::{CertifyCheck, certify_check};
pub use eval::{StateColumns, state_columns as eval_state_columns};
pub use interop::{export, import};
pub use plot::{PlotArgs, Written as PlotWritten, figures as plot_figures};
pub use train::train_run;

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};

use crate::device::default_device_name;
use crate::error::{Error, Result};

/// Solve high-dimensional optimal control problems with a neural value function
/// (Onken et al., ECC 2021).
#[derive(Debug, Parser)]
#[command(name = "neural-oc", version, about)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Train Φ from a config (default: the corridor), or resume a run.
    Train(TrainArgs),
    /// Evaluate a trained Φ from x₀ (or given states) in evaluation mode.
    Eval(EvalArgs),
    /// Import weights trained with the reference implementation into a run directory.
    Import(ImportArgs),
    /// Export a run's best parameters in the reference's safetensors layout (--out), or its
    /// feedback law as an ONNX model (--onnx).
    Export(ExportArgs),
    /// The penalizer study (paper Fig. 3): train six variants × seeds and plot their curves.
    Ablation(AblationArgs),
    /// Time the training iteration and other workloads.
    Bench(bench::BenchArgs),
    /// Solve the discrete problem of one initial state with the paper's baseline (L-BFGS).
    Baseline(BaselineArgs),
    /// Table I: the network against the baseline on the corridor, without and after shocks.
    Compare(CompareArgs),
    /// Draw one rollout (SVG, PNG, or a GIF animation), or Fig. 2 from `compare --out`.
    Plot(PlotArgs),
}

#[derive(Debug, Args)]
pub struct ImportArgs {
    /// The reference's weights: NAME.safetensors (or NAME.pth).
    #[arg(long)]
    pub weights: PathBuf,
    /// The run directory to create.
    #[arg(long)]
    pub out: PathBuf,
    /// The problem, when the file does not name it (or to override it).
    #[arg(long)]
    pub problem: Option<String>,
    /// A config file whose `[problem]` the weights are for (e.g. your own dynamics), instead of
    /// the problem the file names; it may hold only `[problem]`.
    #[arg(long, conflicts_with = "problem")]
    pub config: Option<PathBuf>,
    /// The multipliers α₁,α₂,α₃,β₁,β₂,β₃, when the file does not carry them.
    #[arg(long, allow_hyphen_values = true)]
    pub alph: Option<String>,
    #[arg(long, default_value_t = default_device_name().to_string())]
    pub device: String,
}

#[derive(Debug, Args)]
#[command(group(clap::ArgGroup::new("target").required(true).args(["out", "onnx"])))]
pub struct ExportArgs {
    /// The run directory.
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// The safetensors file to write (the reference's layout).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// The ONNX model of the feedback law to write: inputs `t` [n, 1] and `x` [n, d].
    #[arg(long)]
    pub onnx: Option<PathBuf>,
    /// The ONNX model's outputs, comma-separated: control (u*, [n, c]; the default), value
    /// (Φ, [n, 1]), gradient (∇ₛΦ, [n, d+1]).
    #[arg(long, conflicts_with = "out")]
    pub outputs: Option<String>,
    #[arg(long, default_value_t = default_device_name().to_string())]
    pub device: String,
}

#[derive(Debug, Args)]
pub struct TrainArgs {
    /// The TOML config; without it, the embedded corridor config (configs/corridor.toml).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Continue the run in this directory from its last checkpoint.
    #[arg(long, conflicts_with = "config")]
    pub resume: Option<PathBuf>,
    /// Total iteration count (also when resuming: a larger N extends a finished run).
    #[arg(long)]
    pub iters: Option<usize>,
    /// Seed of the initialisation and of the sampling.
    #[arg(long, conflicts_with = "resume")]
    pub seed: Option<u64>,
    /// The run directory (default: runs/<config name>/).
    #[arg(long, conflicts_with = "resume")]
    pub out: Option<PathBuf>,
    /// ndarray (default), flex, wgpu or cuda (the last three when compiled in).
    #[arg(long, default_value_t = default_device_name().to_string())]
    pub device: String,
    /// No progress bar, even on a terminal.
    #[arg(long)]
    pub quiet: bool,
    /// With --resume: start Adam and the learning-rate schedule afresh where their saved state
    /// is missing or does not fit the model (otherwise that is an error).
    #[arg(long, requires = "resume")]
    pub reset_optimizer: bool,
    /// End after the schedule, without the certify phase (as `certify = false` in [train]).
    #[arg(long, conflicts_with = "resume")]
    pub no_certify: bool,
}

#[derive(Debug, Args)]
pub struct EvalArgs {
    /// A run directory (from `train` or `import`).
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// RK4 steps on [0, 1].
    #[arg(long, default_value_t = crate::train::certify::EVAL_NT)]
    pub nt: usize,
    /// The initial state, v1,…,vd (default: the problem's x₀).
    #[arg(long, allow_hyphen_values = true, conflicts_with = "states")]
    pub x0: Option<String>,
    /// A CSV file of initial states, one per line; the columns are means over them.
    #[arg(long)]
    pub states: Option<PathBuf>,
    /// Evaluate the last parameters instead of the best validated ones.
    #[arg(long)]
    pub last: bool,
    /// T:ξ1,…,ξd — roll out to T on the n_t grid, add ξ, continue to 1 with the feedback law,
    /// and report the columns of [T, 1] (SPEC §5.1).
    #[arg(long, allow_hyphen_values = true)]
    pub shock: Option<String>,
    /// Roll out on the host with the safety filter on the feedback law (the least change of u*
    /// that keeps agents 2r apart and out of hard obstacles), and report how often it acted.
    #[arg(long)]
    pub safety_filter: bool,
    /// The safety filter's settings for this call, KEY=VALUE pairs separated by commas
    /// (gamma, margin, reach, max_splits; e.g. gamma=10,max_splits=6): they replace the run
    /// config's `[safety_filter]` keys.
    #[arg(long, value_name = "KEY=VALUE,…", requires = "safety_filter")]
    pub filter: Option<String>,
    /// Certify the run as training's certify phase does (`[train] certify`): from x₀ (on the
    /// validation grid and with 50 steps) and over the first validation starts (100, or the
    /// config's `starts`) that do not collide at t = 0 already; prints the verdict, or with
    /// --json the check's object. With --safety-filter, the closed loop with the filter
    #[arg(long, conflicts_with_all = ["shock", "x0", "states", "nt", "last"])]
    pub certify: bool,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
    #[arg(long, default_value_t = default_device_name().to_string())]
    pub device: String,
}

#[derive(Debug, Args)]
pub struct AblationArgs {
    /// The base config (default: the embedded corridor config).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Seeds per variant (the config's seed, seed + 1, …).
    #[arg(long, default_value_t = 3)]
    pub seeds: usize,
    /// The study's directory; finished runs in it are skipped, unfinished ones resumed.
    #[arg(long)]
    pub out: PathBuf,
    /// Iterations per run (default: the config's).
    #[arg(long)]
    pub iters: Option<usize>,
    /// Runs trained at the same time.
    #[arg(long, default_value_t = 1)]
    pub jobs: usize,
    /// A subset of the variants, comma-separated: none, hjt, hjfin, hjgrad, all, none-wd.
    #[arg(long)]
    pub variants: Option<String>,
    /// The weight decay of the `none-wd` variant (the paper does not state its value).
    #[arg(long, default_value_t = 1e-4)]
    pub weight_decay: f64,
    #[arg(long, default_value_t = default_device_name().to_string())]
    pub device: String,
}

/// Runs a parsed command line.
pub fn run(cli: Cli) -> Result<()> {
    crate::ops::check_environment()?;
    neural_oc_kernels::buffers::keep_freed_memory();
    match cli.command {
        Command::Train(args) => train::run(args),
        Command::Eval(args) => eval::run(args),
        Command::Import(args) => interop::import(args),
        Command::Export(args) => interop::export(args),
        Command::Ablation(args) => ablation::run(args),
        Command::Bench(args) => bench::run(args),
        Command::Baseline(args) => baseline::run(args),
        Command::Compare(args) => compare::run(args),
        Command::Plot(args) => plot::run(args),
    }
}

/// The exit status of a command that ends with `error`: 130 for an interrupt (as a shell reports
/// SIGINT), 0 when the reader of stdout went away ([`crate::stdout::is_closed`]), 1 otherwise.
pub fn exit_code(error: &Error) -> i32 {
    match error {
        Error::Interrupted { .. } => 130,
        e if crate::stdout::is_closed(e) => 0,
        _ => 1,
    }
}

/// The most RK4 or Euler steps `eval`, `baseline` and `plot` take: beyond it a rollout takes
/// minutes, and nothing is gained (the evaluation's integrals are compensated sums, so the
/// corridor from x₀ gives ℓ + G = 62.379259 at 10³ steps and 62.379261 at 3·10⁴).
pub const MAX_NT: usize = 30_000;

/// Where `eval`, `baseline`, `plot` and `compare` apply `shock` on the `nt`-step grid: a time
/// before the first grid point is refused, one off the grid is said on stderr with the grid
/// time used ([`Shock::placed_on_grid`]).
///
/// [`Shock::placed_on_grid`]: crate::experiments::shock::Shock::placed_on_grid
pub fn shock_on_grid(shock: &crate::experiments::shock::Shock, nt: usize) -> Result<f32> {
    let (ts, note) = shock.placed_on_grid(nt)?;
    if let Some(note) = note {
        eprintln!("{note}");
    }
    Ok(ts)
}

/// The safety filter's options for `run`: its config's `[safety_filter]`, with the keys of
/// `overrides` (`--filter`) replaced.
///
/// # Errors
/// [`crate::safety::FilterOptions::with_overrides`]'s, naming `--filter`.
pub fn filter_options(
    run: &crate::train::RunDir,
    overrides: Option<&str>,
) -> Result<crate::safety::FilterOptions> {
    let options = run.config.safety_filter;
    match overrides {
        None => Ok(options),
        Some(text) => options.with_overrides(text, "--filter"),
    }
}

/// [`filter_options`] where the filter is `on` (`--safety-filter`), else `None`.
///
/// # Errors
/// [`filter_options`]'s.
pub fn filter_options_if(
    run: &crate::train::RunDir,
    on: bool,
    overrides: Option<&str>,
) -> Result<Option<crate::safety::FilterOptions>> {
    on.then(|| filter_options(run, overrides)).transpose()
}

/// Refuses a step count `--nt` of 0 or above [`MAX_NT`].
pub fn check_nt(nt: usize) -> Result<()> {
    if nt == 0 || nt > MAX_NT {
        return Err(Error::Invalid(format!(
            "--nt {nt}: allowed 1 to {MAX_NT} (a longer rollout takes minutes, and its \
             columns agree with those of 10³ steps to about 1e-7 already)"
        )));
    }
    Ok(())
}
