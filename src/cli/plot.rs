//! `neural-oc plot`: one rollout of a trained Φ as a figure (SVG, PNG) or an animation (GIF),
//! or the paper's Fig. 2 from the trajectories `compare --out` saved.

use std::path::{Path, PathBuf};

use clap::Args;

use crate::controller::Controller;
use crate::device::{default_device_name, device_by_name};
use crate::error::{Error, Result};
use crate::eval::parse_vector;
use crate::experiments::shock::Shock;
use crate::plot::{
    Scene, Size, TrajectoryRecord, add_record, filtered_scene, read_trajectories, rollout_scene,
    table_one_figures_sized,
};
use crate::safety::SafetyFilter;
use crate::train::RunDir;

#[derive(Debug, Args)]
pub struct PlotArgs {
    /// A run directory (from `train` or `import`): draws one rollout of its Φ. With
    /// --from-compare, the run compare was given: its [problem] is what the figures show.
    #[arg(long, required_unless_present = "from_compare")]
    pub checkpoint: Option<PathBuf>,
    /// A `compare --out` folder (or its trajectories.json): writes fig2-<scenario>.svg and .png
    /// for each scenario into the folder --out. The problem is read from --checkpoint, else
    /// from a config.toml in that folder, else by the name in the file (shipped scenarios).
    #[arg(long, conflicts_with_all = ["x0", "shock", "baseline", "last"])]
    pub from_compare: Option<PathBuf>,
    /// The initial state, v1,…,vd (default: the problem's x₀).
    #[arg(long, allow_hyphen_values = true)]
    pub x0: Option<String>,
    /// A shock TIME:ξ1,…,ξd, e.g. 0.1:-0.2,-0.7,0,-0.6, drawn as red arrows.
    #[arg(long, allow_hyphen_values = true)]
    pub shock: Option<String>,
    /// Draw the closed loop with the safety filter on the feedback law (see `eval
    /// --safety-filter`).
    #[arg(long, conflicts_with = "shock")]
    pub safety_filter: bool,
    /// The safety filter's settings for this call, KEY=VALUE pairs separated by commas
    /// (gamma, margin, reach, max_splits; e.g. gamma=10,max_splits=6): they replace the run
    /// config's `[safety_filter]` keys.
    #[arg(long, value_name = "KEY=VALUE,…", requires = "safety_filter")]
    pub filter: Option<String>,
    /// RK4 steps on [0, 1] (the dots on the paths; the frames of a GIF).
    #[arg(long, default_value_t = 50)]
    pub nt: usize,
    /// A baseline trajectory to draw in grey: {"times", "states"} or compare's
    /// trajectories.json (its "baseline" rows with the same shock).
    #[arg(long)]
    pub baseline: Option<PathBuf>,
    /// The figure: FILE.svg, FILE.png or FILE.gif (an animation); with --from-compare, a folder.
    #[arg(long)]
    pub out: PathBuf,
    /// Width x height in pixels.
    #[arg(long, default_value = "800x800")]
    pub size: String,
    /// Draw the last parameters instead of the best validated ones.
    #[arg(long)]
    pub last: bool,
    #[arg(long, default_value_t = default_device_name().to_string())]
    pub device: String,
}

pub fn run(args: PlotArgs) -> Result<()> {
    for file in figures(&args)? {
        match &file.title {
            Some(title) => {
                crate::stdout::line(&format!("wrote {} ({title})", file.path.display()))?
            }
            None => crate::stdout::line(&format!("wrote {}", file.path.display()))?,
        }
    }
    Ok(())
}

/// A file `neural-oc plot` wrote, with the figure's title for a rollout.
#[derive(Debug, Clone, PartialEq)]
pub struct Written {
    pub path: PathBuf,
    pub title: Option<String>,
}

/// `neural-oc plot` without its printing (for a library caller, the Python binding): draws what
/// `args` ask and returns the files written.
pub fn figures(args: &PlotArgs) -> Result<Vec<Written>> {
    let size = Size::parse(&args.size)?;
    check_size(size)?;
    super::check_nt(args.nt)?;
    if let Some(dir) = &args.from_compare {
        let json = if dir.is_dir() {
            dir.join("trajectories.json")
        } else {
            dir.clone()
        };
        let run = args.checkpoint.as_deref();
        let paths = table_one_figures_sized(&json, run, &args.out, size)?;
        return Ok(paths
            .into_iter()
            .map(|path| Written { path, title: None })
            .collect());
    }
    let checkpoint = args.checkpoint.as_ref().ok_or_else(|| {
        Error::Invalid("plot needs --checkpoint DIR or --from-compare DIR".into())
    })?;
    crate::plot::Format::of(&args.out)?;
    let device = device_by_name(&args.device)?;
    let run = RunDir::open(checkpoint)?;
    let problem = run.problem()?;
    let d = problem.state_dim();
    let model = if args.last {
        run.last_model(&device)?
    } else {
        run.best_model(&device)?
    };
    let x0 = match &args.x0 {
        Some(text) => parse_vector(text, d, "--x0")?,
        None => problem.initial_state().to_vec(),
    };
    let shock = args
        .shock
        .as_deref()
        .map(|s| Shock::parse(s, d))
        .transpose()?;
    if let Some(shock) = &shock {
        super::shock_on_grid(shock, args.nt)?;
    }
    let mut scene = if args.safety_filter {
        if shock.is_some() {
            return Err(Error::Invalid(
                "plot: --safety-filter and --shock cannot be combined yet".into(),
            ));
        }
        let mut controller = Controller::new(&model, problem.as_ref())?;
        let options = super::filter_options(&run, args.filter.as_deref())?;
        let filter = SafetyFilter::new(problem.as_ref(), options)?;
        controller.set_safety_filter(Some(filter));
        filtered_scene(&mut controller, problem.as_ref(), &x0, args.nt, &device)?
    } else {
        rollout_scene(
            &model,
            problem.as_ref(),
            &x0,
            args.nt,
            shock.as_ref(),
            &device,
        )?
    };
    if let Some(path) = &args.baseline {
        add_baseline(&mut scene, path, shock.as_ref())?;
    }
    scene.sample_obstacle(problem.as_ref(), &device);
    crate::plot::write_figure(&scene, &args.out, size)?;
    Ok(vec![Written {
        path: args.out.clone(),
        title: Some(scene.title),
    }])
}

/// Adds the baseline of `path` to the scene: the one trajectory of a {"times", "states"} file,
/// or the "baseline" rows of a trajectories.json whose shock is `shock` (none for none).
fn add_baseline(scene: &mut Scene, path: &Path, shock: Option<&Shock>) -> Result<()> {
    let records = read_trajectories(path)?;
    let single = records.len() == 1 && records[0].method.is_empty();
    let matches = |r: &TrajectoryRecord| match (&r.shock, shock) {
        (None, None) => true,
        (Some(a), Some(b)) => {
            a.xi.len() == b.xi.len()
                && a.xi
                    .iter()
                    .zip(&b.xi)
                    .all(|(p, &q)| (p - q as f64).abs() < 1e-4)
        }
        _ => false,
    };
    let chosen: Vec<TrajectoryRecord> = records
        .iter()
        .filter(|r| single || (r.is_baseline() && matches(r)))
        .map(|r| TrajectoryRecord {
            method: "baseline".into(),
            ..r.clone()
        })
        .collect();
    if chosen.is_empty() {
        let scenarios: Vec<String> = records
            .iter()
            .filter(|r| r.is_baseline())
            .map(|r| format!("`{}`", r.scenario))
            .collect();
        return Err(Error::Invalid(format!(
            "{}: no baseline trajectory for {}; its baseline rows: {}",
            path.display(),
            match shock {
                None => "the unshocked rollout".to_string(),
                Some(s) => format!("the shock {:?}", s.xi),
            },
            if scenarios.is_empty() {
                "none".to_string()
            } else {
                scenarios.join(", ")
            }
        )));
    }
    for (i, r) in chosen.iter().enumerate() {
        add_record(scene, r, &format!("{} row {}", path.display(), i + 1))?;
    }
    Ok(())
}

/// Refuses a `--size` whose frames would not fit in memory (as `train` refuses its sizes).
fn check_size(size: Size) -> Result<()> {
    use crate::train::budget::{human, memory_limit};
    let needed = u64::from(size.width) * u64::from(size.height) * crate::plot::GIF_BYTES_PER_PIXEL;
    let (limit, why) = memory_limit();
    if needed > limit {
        return Err(Error::TooLarge {
            origin: "plot".into(),
            key: "--size".into(),
            detail: format!(
                "= {}x{} needs about {} of memory, more than the {} allowed ({why})",
                size.width,
                size.height,
                human(needed),
                human(limit)
            ),
        });
    }
    Ok(())
}
