//! `neural-oc compare`: Table I of the paper (NN against the baseline, without and after shocks).

use std::path::PathBuf;

use clap::Args;
use serde::Serialize;

use crate::baseline::Baseline;
use crate::device::{default_device_name, device_by_name};
use crate::error::{Error, Result};
use crate::experiments::compare::{
    CompareOptions, CompareRow, Comparison, compare, table_scenarios,
};
use crate::train::RunDir;
use crate::train::checkpoint::{create_dir, save_config, write_atomic};

#[derive(Debug, Args)]
pub struct CompareArgs {
    /// A run directory (from `train` or `import`).
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// RK4 steps of the network on [0, 1] (and Euler steps of the baseline from x₀).
    #[arg(long, default_value_t = 50)]
    pub nt: usize,
    /// Start the baseline from the network's own controls instead of the straight line.
    #[arg(long)]
    pub warm_start: bool,
    /// Also evaluate the network through the safety filter (`eval --safety-filter`): one more
    /// row per scenario, `NN + safety filter`.
    #[arg(long)]
    pub safety_filter: bool,
    /// The safety filter's settings for this call, KEY=VALUE pairs separated by commas
    /// (gamma, margin, reach, max_splits; e.g. gamma=10,max_splits=6): they replace the run
    /// config's `[safety_filter]` keys.
    #[arg(long, value_name = "KEY=VALUE,…", requires = "safety_filter")]
    pub filter: Option<String>,
    /// Use the last parameters instead of the best validated ones.
    #[arg(long)]
    pub last: bool,
    /// Print `{"rows": […]}` as JSON instead of the Markdown table.
    #[arg(long)]
    pub json: bool,
    /// Also write table.md, results.json and trajectories.json (for the figures) here.
    #[arg(long)]
    pub out: Option<PathBuf>,
    #[arg(long, default_value_t = default_device_name().to_string())]
    pub device: String,
}

/// `results.json` and the `--json` output.
#[derive(Debug, Serialize)]
pub struct Results {
    pub problem: String,
    pub nt: usize,
    pub rows: Vec<CompareRow>,
    /// The Markdown table (`table.md`, what `compare` prints without `--json`).
    #[serde(skip)]
    pub table: String,
}

pub fn run(args: CompareArgs) -> Result<()> {
    let results = results(&args)?;
    if args.json {
        crate::stdout::line(&serde_json::to_string(&results).expect("results serialise"))?;
    } else {
        crate::stdout::text(&results.table)?;
        crate::stdout::line(&format!(
            "\nNN seconds: the feedback rollout of the reported trajectory (after a shock, from \
             the shocked state){}; baseline seconds: its L-BFGS (re-)solve, {}.",
            if args.safety_filter {
                "; NN + safety filter seconds: its filtered closed loop on the host (with a \
                 shock, both legs)"
            } else {
                ""
            },
            if args.warm_start {
                "warm-started from the network's controls"
            } else {
                "from the straight line (for a control that is not the state's velocity, \
                 from the control that holds x₀ still)"
            }
        ))?;
    }
    Ok(())
}

/// `neural-oc compare` without its printing (for a library caller, the Python binding): the
/// table's rows, with the files of `--out` written when it is given.
pub fn results(args: &CompareArgs) -> Result<Results> {
    if args.nt < 2 {
        return Err(Error::Invalid("--nt must be at least 2".into()));
    }
    let device = device_by_name(&args.device)?;
    let run = RunDir::open(&args.checkpoint)?;
    let problem = run.problem()?;
    let model = if args.last {
        run.last_model(&device)?
    } else {
        run.best_model(&device)?
    };
    let options = CompareOptions {
        nt: args.nt,
        baseline: Baseline::new(),
        warm_start: args.warm_start,
        safety_filter: super::filter_options_if(&run, args.safety_filter, args.filter.as_deref())?,
    };
    let scenarios = table_scenarios(problem.as_ref());
    for shock in scenarios.iter().filter_map(|s| s.shock.as_ref()) {
        super::shock_on_grid(shock, args.nt)?;
    }
    let comparison = compare(&model, problem.as_ref(), &scenarios, &options)?;
    let table = comparison.markdown();
    if let Some(dir) = &args.out {
        create_dir(dir)?;
        // The run's resolved config beside the figures' data, so that `plot --from-compare`
        // rebuilds the problem, a user's scenario included.
        save_config(&run.config, dir)?;
        write_atomic(&dir.join("table.md"), table.as_bytes())?;
        let json = serde_json::to_string_pretty(&results_of(&comparison, &table))
            .expect("results serialise");
        write_atomic(&dir.join("results.json"), json.as_bytes())?;
        let json =
            serde_json::to_string(&comparison.trajectory_file()).expect("trajectories serialise");
        write_atomic(&dir.join("trajectories.json"), json.as_bytes())?;
    }
    Ok(results_of(&comparison, &table))
}

fn results_of(comparison: &Comparison, table: &str) -> Results {
    Results {
        problem: comparison.problem.clone(),
        nt: comparison.nt,
        rows: comparison.rows.clone(),
        table: table.to_string(),
    }
}
