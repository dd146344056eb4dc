//! `neural-oc eval`.

use super::EvalArgs;
use crate::device::device_by_name;
use crate::error::{Error, Result};
use crate::eval::{EvalReport, evaluate, parse_vector, read_states};
use crate::experiments::certificate::{POINTS_PER_STEP, certify};
use crate::experiments::shock::{Shock, shocked_rollout};
use crate::problem::Mode;
use crate::stdout;
use crate::tensor_io::{matrix, row};
use crate::train::RunDir;
use crate::train::budget;

pub fn run(args: EvalArgs) -> Result<()> {
    let report = report(&args)?;
    if args.json {
        stdout::line(&serde_json::to_string(&report).expect("report serialises"))?;
    } else {
        stdout::line(&report.table())?;
        if let Some(depth) = report.max_obstacle_penetration {
            let pair = report
                .min_pair_distance_over_2r
                .map_or("-".to_string(), |v| format!("{v:.4}"));
            stdout::line(&format!(
                "certificate ({POINTS_PER_STEP} points per RK4 step): min pair distance / 2r {pair}, max obstacle penetration {depth:.4}"
            ))?;
        }
    }
    Ok(())
}

/// What `neural-oc eval` prints (its `--json` object), checked finite: for a library caller
/// (the Python binding).
pub fn report(args: &EvalArgs) -> Result<EvalReport> {
    if args.nt == 0 {
        return Err(Error::Invalid("--nt must be at least 1".into()));
    }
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
    // With a shock, the columns and the certificate are those of the leg [t_s, 1] from
    // z(t_s) + ξ; its rollout is the protocol's second leg.
    let (mut report, states, nt, t0): (EvalReport, _, _, _) = match &args.shock {
        None => {
            let report = evaluate(&model, problem.as_ref(), states.clone(), args.nt, 0.0);
            (report, states, args.nt, 0.0)
        }
        Some(text) => {
            let shock = Shock::parse(text, d)?;
            let ts = shock.grid_time(args.nt)?;
            if (ts - shock.time).abs() > 1e-6 {
                eprintln!(
                    "note: the shock at t = {} is applied at t = {ts}, the grid point \
                     ⌊t·n_t⌋/n_t of --nt {}",
                    shock.time, args.nt
                );
            }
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
