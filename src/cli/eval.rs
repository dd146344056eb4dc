//! `neural-oc eval`.

use super::EvalArgs;
use burn::tensor::{Device, Tensor};

use crate::controller::Controller;
use crate::device::device_by_name;
use crate::error::{Error, Result};
use crate::eval::{EvalReport, parse_vector, read_states};
use crate::experiments::certificate::{POINTS_PER_STEP, certify};
use crate::experiments::filtered::{evaluate_filtered, evaluate_filtered_shocked};
use crate::experiments::shock::{Shock, shocked_rollout};
use crate::problem::{Mode, Problem};
use crate::rollout::{CostColumns, RolloutOptions, rollout};
use crate::safety::{FilterOptions, FilterStats, SafetyFilter};
use crate::stdout;
use crate::tensor_io::{matrix, row, values};
use crate::train::certify::{Check, FilteredCheck, Terms};
use crate::train::{RunDir, budget, validation_set};
use crate::value_fn::ValueFn;

pub fn run(args: EvalArgs) -> Result<()> {
    if args.certify {
        return run_certify(&args);
    }
    if args.safety_filter {
        return run_filtered(&args);
    }
    let report = report(&args)?;
    if args.json {
        stdout::line(&serde_json::to_string(&report).expect("report serialises"))?;
    } else {
        stdout::line(&report.table())?;
        if let Some(depth) = report.max_obstacle_penetration {
            print_certificate(
                report.min_pair_distance_over_2r,
                depth,
                report.max_target_distance_over_2r,
            )?;
        }
    }
    Ok(())
}

/// The certificate's line under the table.
fn print_certificate(pair: Option<f64>, depth: f64, target: Option<f64>) -> Result<()> {
    let pair = pair.map_or("-".to_string(), |v| format!("{v:.4}"));
    let target = target.map_or(String::new(), |v| {
        format!(", max distance to target / 2r {v:.4}")
    });
    stdout::line(&format!(
        "certificate ({POINTS_PER_STEP} points per RK4 step): min pair distance / 2r {pair}, \
         max obstacle penetration {depth:.4}{target}"
    ))
}

/// What an evaluation starts from: the run's problem and Φ, and the initial states `[n, d]`.
struct Setup {
    problem: Box<dyn Problem>,
    model: ValueFn,
    states: Tensor<2>,
    device: Device,
    /// The safety filter's options (the run's `[safety_filter]` with `--filter`).
    filter: FilterOptions,
}

/// Opens the run and reads the initial states of `args` (or takes `given`, `[n, d]` row-major),
/// with the step count checked.
fn setup(args: &EvalArgs, given: Option<&[f32]>) -> Result<Setup> {
    super::check_nt(args.nt)?;
    let device = device_by_name(&args.device)?;
    let run = RunDir::open(&args.checkpoint)?;
    let problem = run.problem()?;
    let d = problem.state_dim();
    let model = if args.last {
        run.last_model(&device)?
    } else {
        run.best_model(&device)?
    };
    let states = match (given, &args.x0, &args.states) {
        (Some(x), _, _) => {
            if x.is_empty() || !x.len().is_multiple_of(d) {
                return Err(Error::Invalid(format!(
                    "eval: the states must be a non-empty [n, {d}] array, got {} numbers",
                    x.len()
                )));
            }
            matrix(x.to_vec(), x.len() / d, d, &device)
        }
        (None, _, Some(path)) => read_states(path, d, &device)?,
        (None, Some(text), None) => matrix(parse_vector(text, d, "--x0")?, 1, d, &device),
        (None, None, None) => matrix(problem.initial_state().to_vec(), 1, d, &device),
    };
    let n = states.dims()[0];
    budget::check_eval(&run.config, d, n, args.nt, "eval")?;
    let filter = super::filter_options(&run, args.filter.as_deref())?;
    Ok(Setup {
        problem,
        model,
        states,
        device,
        filter,
    })
}

/// What `neural-oc eval` prints (its `--json` object), checked finite: for a library caller
/// (the Python binding).
pub fn report(args: &EvalArgs) -> Result<EvalReport> {
    let Evaluated {
        problem,
        model,
        costs,
        states,
        nt,
        t0,
    } = evaluated(args, None)?;
    let mut report: EvalReport = costs.summary(&problem.multipliers()).into();
    if let Some(cert) = certify(&model, problem.as_ref(), states, nt, t0) {
        report.min_pair_distance_over_2r = cert.min_pair_distance_over_2r;
        report.max_obstacle_penetration = Some(cert.max_obstacle_penetration);
        report.max_target_distance_over_2r = cert.max_target_distance_over_2r;
    }
    check_finite(&report, args)?;
    Ok(report)
}

/// The evaluation columns of each initial state, `[n]` each, whose means are [`report`]'s
/// (`eval --states` prints those means): for a library caller (the Python binding).
#[derive(Debug, Clone, PartialEq)]
pub struct StateColumns {
    pub l_plus_g: Vec<f64>,
    pub l: Vec<f64>,
    pub g: Vec<f64>,
    pub hjt: Vec<f64>,
    pub hjfin: Vec<f64>,
    pub hjgrad: Vec<f64>,
    pub q: Vec<f64>,
    pub w: Vec<f64>,
}

impl StateColumns {
    /// Each column with its key in `eval --json`.
    pub fn columns(&self) -> [(&'static str, &[f64]); 8] {
        [
            ("l_plus_G", &self.l_plus_g),
            ("l", &self.l),
            ("G", &self.g),
            ("HJt", &self.hjt),
            ("HJfin", &self.hjfin),
            ("HJgrad", &self.hjgrad),
            ("Q", &self.q),
            ("W", &self.w),
        ]
    }
}

/// [`report`]'s columns for each of the initial states `x` (`[n, d]` row-major; `None`: those
/// of `args`), checked finite; `args.shock` applies to every state.
pub fn state_columns(args: &EvalArgs, x: Option<&[f32]>) -> Result<StateColumns> {
    let costs = evaluated(args, x)?.costs;
    let column =
        |t: &Tensor<2>| -> Vec<f64> { values(t.clone()).into_iter().map(f64::from).collect() };
    let (l, g) = (column(&costs.l), column(&costs.g));
    let columns = StateColumns {
        l_plus_g: l.iter().zip(&g).map(|(a, b)| a + b).collect(),
        l,
        g,
        hjt: column(&costs.hjt),
        hjfin: column(&costs.hjfin),
        hjgrad: column(&costs.hjgrad),
        q: column(&costs.q),
        w: column(&costs.w),
    };
    for (name, values) in columns.columns() {
        if let Some(i) = values.iter().position(|v| !v.is_finite()) {
            return Err(Error::NonFiniteResult {
                what: format!("the evaluated column {name} of state {i}"),
                value: values[i].to_string(),
                advice: "the rollout left the range of f32 (an initial state too far out, or \
                         parameters that are not finite)"
                    .into(),
            });
        }
    }
    Ok(columns)
}

/// An evaluation's rollout: the per-state costs of the leg the columns are of, and that leg's
/// initial states `[n, d]`, step count and start time (with a shock, [t_s, 1] from z(t_s) + ξ).
struct Evaluated {
    problem: Box<dyn Problem>,
    model: ValueFn,
    costs: CostColumns,
    states: Tensor<2>,
    nt: usize,
    t0: f32,
}

fn evaluated(args: &EvalArgs, given: Option<&[f32]>) -> Result<Evaluated> {
    let Setup {
        problem,
        model,
        states,
        device,
        ..
    } = setup(args, given)?;
    let d = problem.state_dim();
    // With a shock, the columns and the certificate are those of the leg [t_s, 1] from
    // z(t_s) + ξ; its rollout is the protocol's second leg.
    let (costs, states, nt, t0) = match &args.shock {
        None => {
            let opts = RolloutOptions::new(args.nt, Mode::Eval).span(0.0, 1.0);
            let out = rollout(&model, problem.as_ref(), states.clone(), opts);
            (out.costs, states, args.nt, 0.0)
        }
        Some(text) => {
            let shock = parse_shock(text, d, args.nt)?;
            let ts = shock.start_time(args.nt);
            let (nt, mode) = (args.nt, Mode::Eval);
            let legs = shocked_rollout(&model, problem.as_ref(), states, nt, &shock, mode, false);
            let shocked = legs.before.final_state + row(&shock.xi, &device);
            (legs.after.costs, shocked, shock.steps_after(args.nt), ts)
        }
    };
    Ok(Evaluated {
        problem,
        model,
        costs,
        states,
        nt,
        t0,
    })
}

/// `--shock T:ξ` for a problem of dimension `d`, placed on the `nt`-step grid
/// ([`super::shock_on_grid`]: refused before the first grid point, a note when off the grid).
fn parse_shock(text: &str, d: usize, nt: usize) -> Result<Shock> {
    let shock = Shock::parse(text, d)?;
    super::shock_on_grid(&shock, nt)?;
    Ok(shock)
}

/// `eval --safety-filter`: the filtered closed loop on the host (with `--shock`, the leg
/// [t_s, 1] from the shocked state, as without the filter).
fn run_filtered(args: &EvalArgs) -> Result<()> {
    let Setup {
        problem,
        model,
        states,
        device,
        filter,
    } = setup(args, None)?;
    let problem = problem.as_ref();
    let mut controller = Controller::new(&model, problem)?;
    controller.set_safety_filter(Some(SafetyFilter::new(problem, filter)?));
    let states = values(states);
    let report = match &args.shock {
        None => evaluate_filtered(&mut controller, problem, &states, args.nt, 0.0, &device).0,
        Some(text) => {
            let shock = parse_shock(text, problem.state_dim(), args.nt)?;
            evaluate_filtered_shocked(&mut controller, problem, &states, args.nt, &shock, &device).0
        }
    };
    let columns = [report.l_plus_g, report.l, report.g, report.q, report.w];
    if columns.iter().any(|v| !v.is_finite()) {
        return Err(Error::NonFiniteResult {
            what: "the filtered rollout's columns".into(),
            value: format!("{columns:?}"),
            advice: "the rollout left the range of f32; nothing is printed".into(),
        });
    }
    if args.json {
        stdout::line(&serde_json::to_string(&report).expect("report serialises"))?;
    } else {
        stdout::line(&report.table())?;
        if let Some(cert) = report.certificate {
            print_certificate(
                cert.min_pair_distance_over_2r,
                cert.max_obstacle_penetration,
                cert.max_target_distance_over_2r,
            )?;
        }
    }
    Ok(())
}

/// A column that is NaN or infinite is an error, not a result (exit status 1).
fn check_finite(report: &EvalReport, args: &EvalArgs) -> Result<()> {
    let columns = [
        ("l+G", report.l_plus_g),
        ("l", report.l),
        ("G", report.g),
        ("HJt", report.hjt),
        ("HJfin", report.hjfin),
        ("HJgrad", report.hjgrad),
        ("Q", report.q),
        ("W", report.w),
    ];
    let extra = [
        ("min pair distance / 2r", report.min_pair_distance_over_2r),
        ("max obstacle penetration", report.max_obstacle_penetration),
        (
            "max distance to target / 2r",
            report.max_target_distance_over_2r,
        ),
    ];
    let bad = columns
        .into_iter()
        .chain(extra.into_iter().filter_map(|(k, v)| v.map(|v| (k, v))))
        .find(|(_, v)| !v.is_finite());
    match bad {
        None => Ok(()),
        Some((name, value)) => Err(Error::NonFiniteResult {
            what: format!("the evaluated column {name}"),
            value: value.to_string(),
            advice: format!(
                "the rollout left the range of f32 (an initial state{} too far out, or \
                 parameters that are not finite); nothing is printed",
                if args.x0.is_some() || args.states.is_some() {
                    " given"
                } else {
                    ""
                }
            ),
        }),
    }
}

/// `eval --certify`: the certify phase's check of the best parameters ([`CertifyCheck`]);
/// with `--safety-filter`, of their filtered closed loop.
fn run_certify(args: &EvalArgs) -> Result<()> {
    let device = device_by_name(&args.device)?;
    let run = RunDir::open(&args.checkpoint)?;
    let filter = super::filter_options_if(&run, args.safety_filter, args.filter.as_deref())?;
    let report = certify_check(&run, &device, filter)?;
    if args.json {
        stdout::line(&serde_json::to_string(&report).expect("report serialises"))
    } else {
        stdout::line(&report.line())
    }
}

/// What `eval --certify` prints: the certify phase's check of `run`'s best parameters.
#[derive(Debug, Clone, serde::Serialize)]
pub struct CertifyCheck {
    /// Whether the check is of the closed loop with the safety filter (`--safety-filter`).
    pub safety_filter: bool,
    /// The filter's interventions over the check's rollouts, with `--safety-filter`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub interventions: Option<FilterStats>,
    pub terms: Terms,
    /// 1 + margin: the least min pair distance / 2r that counts as certified.
    pub pair_bound: f64,
    pub check: Check,
    pub violated: Terms,
    pub certified: bool,
}

impl CertifyCheck {
    /// The verdict as one line.
    pub fn line(&self) -> String {
        let with = if self.safety_filter {
            " with the safety filter"
        } else {
            ""
        };
        let verdict = if self.certified {
            format!(
                "certified{with} (bound min pair distance / 2r ≥ {}): {}",
                self.pair_bound,
                self.check.summary()
            )
        } else {
            format!(
                "not certified{with} (bound min pair distance / 2r ≥ {}): {}; violated: {}",
                self.pair_bound,
                self.check.summary(),
                self.violated.names()
            )
        };
        match &self.interventions {
            Some(s) => format!("{verdict}; safety filter: {}", s.summary()),
            None => verdict,
        }
    }
}

/// The certify phase's check of `run`'s best parameters, with its config's settings (the
/// defaults where the config turns the phase off); with `filter`, of the closed loop with the
/// safety filter of these options.
pub fn certify_check(
    run: &RunDir,
    device: &Device,
    filter: Option<FilterOptions>,
) -> Result<CertifyCheck> {
    let problem = run.problem()?;
    let model = run.best_model(device)?;
    let t = &run.config.train;
    let settings = t.certify.settings().cloned().unwrap_or_default();
    let multipliers = run.config.multipliers_at(t.iters);
    let terms = Terms::of(problem.as_ref(), &multipliers, device).ok_or_else(|| {
        Error::Invalid(format!(
            "eval --certify: problem `{}` has neither hard obstacles (with α₂ > 0) nor an \
             interaction term (with α₃ > 0): there is nothing to certify",
            problem.name()
        ))
    })?;
    let val_set = validation_set(problem.as_ref(), t.n_train, t.seed, device);
    let no_agents = || Error::Invalid("eval --certify: the problem has no agents".into());
    let (check, interventions) = if let Some(options) = filter {
        let filtered = FilteredCheck::run(
            &model,
            problem.as_ref(),
            &val_set,
            &settings,
            options,
            t.nt_val,
            terms,
        )?
        .ok_or_else(no_agents)?;
        (filtered.check, filtered.interventions)
    } else {
        let starts = settings.starts_of(t.n_train);
        let check = Check::run(
            &model,
            problem.as_ref(),
            &val_set,
            starts,
            t.nt_val,
            settings.margin,
        )
        .ok_or_else(no_agents)?;
        (check, None)
    };
    let violated = check.violated(terms, settings.margin);
    Ok(CertifyCheck {
        safety_filter: filter.is_some(),
        interventions,
        terms,
        pair_bound: 1.0 + settings.margin,
        check,
        certified: !(violated.pairs || violated.obstacles),
        violated,
    })
}
