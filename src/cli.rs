//! The `neural-oc` command line: argument structs (parsed in `main.rs`) and the commands.

mod bench;

use std::io::IsTerminal;
use std::path::{Path, PathBuf};

use clap::{Args, Parser, Subcommand};

use crate::config::{DEFAULT_CONFIG_NAME, RunConfig};
use crate::device::{default_device_name, device_by_name};
use crate::error::{Error, Result};
use crate::eval::{EvalReport, evaluate, parse_vector, read_states};
use crate::interop::{ImportOptions, ReferenceModel, export_run, import_run, read_safetensors};
use crate::problem::{Multipliers, build_problem};
use crate::tensor_io::matrix;
use crate::train::checkpoint::{create_dir, save_config};
use crate::train::{Checkpointer, ConsoleLog, MetricsFile, Observer, RunDir, Trainer};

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
    /// Export a run's best parameters in the reference's safetensors layout.
    Export(ExportArgs),
    /// Time the training iteration and other workloads.
    Bench(bench::BenchArgs),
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
    /// The multipliers α₁,α₂,α₃,β₁,β₂,β₃, when the file does not carry them.
    #[arg(long, allow_hyphen_values = true)]
    pub alph: Option<String>,
    #[arg(long, default_value_t = default_device_name().to_string())]
    pub device: String,
}

#[derive(Debug, Args)]
pub struct ExportArgs {
    /// The run directory.
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// The safetensors file to write.
    #[arg(long)]
    pub out: PathBuf,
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
}

#[derive(Debug, Args)]
pub struct EvalArgs {
    /// A run directory (from `train` or `import`).
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// RK4 steps on [0, 1].
    #[arg(long, default_value_t = 50)]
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
    /// Print one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
    #[arg(long, default_value_t = default_device_name().to_string())]
    pub device: String,
}

/// Runs a parsed command line.
pub fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Train(args) => train(args),
        Command::Eval(args) => eval(args),
        Command::Import(args) => import(args),
        Command::Export(args) => export(args),
        Command::Bench(args) => bench::run(args),
    }
}

fn import(args: ImportArgs) -> Result<()> {
    let device = device_by_name(&args.device)?;
    if args.out.join("state.json").exists() {
        return Err(Error::Invalid(format!(
            "{} already holds a run; choose another --out",
            args.out.display()
        )));
    }
    let model = read_reference(&args.weights)?;
    let multipliers = match &args.alph {
        Some(text) => {
            let v = parse_vector(text, 6, "--alph")?;
            Some(Multipliers::from_array([
                v[0], v[1], v[2], v[3], v[4], v[5],
            ]))
        }
        None => None,
    };
    let options = ImportOptions {
        problem: args.problem.clone(),
        multipliers,
    };
    let run = import_run(&model, &options, &args.out, &device)?;
    eprintln!(
        "imported {} ({}, d = {}, m = {}, n_th = {}) into {}",
        args.weights.display(),
        run.config.problem.name,
        model.value_fn_config()?.d,
        run.config.model.width,
        run.config.model.depth,
        args.out.display()
    );
    Ok(())
}

/// Reads reference weights by their file's extension.
fn read_reference(path: &Path) -> Result<ReferenceModel> {
    match path.extension().and_then(|e| e.to_str()) {
        Some("safetensors") => read_safetensors(path),
        _ => Err(Error::Invalid(format!(
            "{}: unsupported weights file; expected .safetensors",
            path.display()
        ))),
    }
}

fn export(args: ExportArgs) -> Result<()> {
    let device = device_by_name(&args.device)?;
    let run = RunDir::open(&args.checkpoint)?;
    export_run(&run, &args.out, &device)?;
    eprintln!("wrote {}", args.out.display());
    Ok(())
}

fn train(args: TrainArgs) -> Result<()> {
    let device = device_by_name(&args.device)?;
    let (mut trainer, dir) = match &args.resume {
        Some(dir) => {
            let trainer = Trainer::resume(dir, args.iters, &device)?;
            eprintln!(
                "resuming {} at iteration {} of {}",
                dir.display(),
                trainer.iteration(),
                trainer.config().train.iters
            );
            (trainer, dir.clone())
        }
        None => {
            let (mut config, name) = match &args.config {
                Some(path) => (RunConfig::from_file(path)?, config_name(path)),
                None => (
                    RunConfig::default_corridor(),
                    DEFAULT_CONFIG_NAME.to_string(),
                ),
            };
            if let Some(n) = args.iters {
                config.train.iters = n;
            }
            if let Some(seed) = args.seed {
                config.train.seed = seed;
            }
            config.resolve("command line")?;
            let dir = args
                .out
                .clone()
                .unwrap_or_else(|| Path::new("runs").join(&name));
            if dir.join("state.json").exists() {
                return Err(Error::Invalid(format!(
                    "{} already holds a run; continue it with `neural-oc train --resume {}` \
                     or choose another directory with --out",
                    dir.display(),
                    dir.display()
                )));
            }
            create_dir(&dir)?;
            save_config(&config, &dir)?;
            eprintln!("training {} into {}", config.problem.name, dir.display());
            (Trainer::new(config, &device)?, dir)
        }
    };
    let t = trainer.config().train.clone();
    let progress = !args.quiet && std::io::stderr().is_terminal();
    let mut observers: Vec<Box<dyn Observer>> = vec![
        Box::new(ConsoleLog::new(
            t.log_freq,
            t.iters,
            trainer.iteration(),
            progress,
        )),
        Box::new(MetricsFile::open(&dir, t.log_freq)?),
        Box::new(Checkpointer {
            dir: dir.clone(),
            freq: t.checkpoint_freq,
        }),
    ];
    match trainer.run(&mut observers) {
        Err(Error::Diverged {
            iteration, value, ..
        }) => Err(Error::Diverged {
            iteration,
            value,
            run_dir: dir,
        }),
        Err(e) => Err(e),
        Ok(()) => {
            eprintln!(
                "done: {} iterations, best validation loss {:.4}; evaluate with `neural-oc eval --checkpoint {}`",
                trainer.iteration(),
                trainer.best_val(),
                dir.display()
            );
            Ok(())
        }
    }
}

/// The run name of a config file: its file stem.
fn config_name(path: &Path) -> String {
    path.file_stem()
        .map(|s| s.to_string_lossy().to_string())
        .unwrap_or_else(|| "run".into())
}

fn eval(args: EvalArgs) -> Result<()> {
    if args.nt == 0 {
        return Err(Error::Invalid("--nt must be at least 1".into()));
    }
    let device = device_by_name(&args.device)?;
    let run = RunDir::open(&args.checkpoint)?;
    let problem = build_problem(&run.config.problem_spec())?;
    let d = problem.state_dim();
    let model = if args.last {
        run.last_model(&device)?
    } else {
        run.best_model(&device)?
    };
    let states = match (&args.x0, &args.states) {
        (_, Some(path)) => read_states(path, d, &device)?,
        (Some(text), None) => matrix(parse_vector(text, d, "--x0")?, 1, d, &device),
        (None, None) => matrix(problem.initial_state().to_vec(), 1, d, &device),
    };
    let report: EvalReport = evaluate(&model, problem.as_ref(), states, args.nt, 0.0);
    if args.json {
        println!(
            "{}",
            serde_json::to_string(&report).expect("report serialises")
        );
    } else {
        println!("{}", report.table());
    }
    Ok(())
}
