//! `neural-oc eval`.

use super::EvalArgs;
use burn::tensor::{Device, Tensor};

use crate::controller::Controller;
use crate::device::device_by_name;
use crate::error::{Error, Result};
use crate::eval::{EvalReport, evaluate, parse_vector, read_states};
use crate::experiments::certificate::{POINTS_PER_STEP, certify};
use crate::experiments::filtered::{evaluate_filtered, evaluate_filtered_shocked};
use crate::experiments::shock::{Shock, shocked_rollout};
use crate::problem::{Mode, Problem};
use crate::safety::{FilterOptions, SafetyFilter};
use crate::stdout;
use crate::tensor_io::{matrix, row, values};
use crate::train::RunDir;
use crate::train::budget;
use crate::value_fn::ValueFn;

pub fn run(args: EvalArgs) -> Result<()> {
    if args.safety_filter {
        return run_filtered(&args);
    }
    let report = report(&args)?;
    if args.json {
        stdout::line(&serde_json::to_string(&report).expect("report serialises"))?;
    } else {
        stdout::line(&report.table())?;
        if let Some(depth) = report.max_obstacle_penetration {
            print_certificate(report.min_pair_distance_over_2r, depth)?;
        }
    }
    Ok(())
}

/// The certificate's line under the table.
fn print_certificate(pair: Option<f64>, depth: f64) -> Result<()> {
    let pair = pair.map_or("-".to_string(), |v| format!("{v:.4}"));
    stdout::line(&format!(
        "certificate ({POINTS_PER_STEP} points per RK4 step): min pair distance / 2r {pair}, \
         max obstacle penetration {depth:.4}"
    ))
}

/// What an evaluation starts from: the run's problem and Φ, and the initial states `[n, d]`.
struct Setup {
    problem: Box<dyn Problem>,
    model: ValueFn,
    states: Tensor<2>,
    device: Device,
}

/// Opens the run and reads the initial states of `args`, with the step count checked.
fn setup(args: &EvalArgs) -> Result<Setup> {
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
    let states = match (&args.x0, &args.states) {
        (_, Some(path)) => read_states(path, d, &device)?,
        (Some(text), None) => matrix(parse_vector(text, d, "--x0")?, 1, d, &device),
        (None, None) => matrix(problem.initial_state().to_vec(), 1, d, &device),
    };
    let n = states.dims()[0];
    budget::check_eval(&run.config, d, n, args.nt, "eval")?;
    Ok(Setup {
        problem,
        model,
        states,
        device,
    })
}

/// What `neural-oc eval` prints (its `--json` object), checked finite: for a library caller
/// (the Python binding).
pub fn report(args: &EvalArgs) -> Result<EvalReport> {
    let Setup {
        problem,
        model,
        states,
        device,
    } = setup(args)?;
    let d = problem.state_dim();
    // With a shock, the columns and the certificate are those of the leg [t_s, 1] from
    // z(t_s) + ξ; its rollout is the protocol's second leg.
    let (mut report, states, nt, t0): (EvalReport, _, _, _) = match &args.shock {
        None => {
            let report = evaluate(&model, problem.as_ref(), states.clone(), args.nt, 0.0);
            (report, states, args.nt, 0.0)
        }
        Some(text) => {
            let shock = parse_shock(text, d, args.nt)?;
            let ts = shock.start_time(args.nt);
            let (nt, mode) = (args.nt, Mode::Eval);
            let legs = shocked_rollout(&model, problem.as_ref(), states, nt, &shock, mode, false);
            let report = legs.after.costs.summary(&problem.multipliers()).into();
            let shocked = legs.before.final_state + row(&shock.xi, &device);
            (report, shocked, shock.steps_after(args.nt), ts)
        }
    };
    if let Some(cert) = certify(&model, problem.as_ref(), states, nt, t0) {
        report.min_pair_distance_over_2r = cert.min_pair_distance_over_2r;
        report.max_obstacle_penetration = Some(cert.max_obstacle_penetration);
    }
    check_finite(&report, args)?;
    Ok(report)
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
    } = setup(args)?;
    let problem = problem.as_ref();
    let mut controller = Controller::new(&model, problem)?;
    controller.set_safety_filter(Some(SafetyFilter::new(problem, FilterOptions::default())?));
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
