//! `neural-oc eval`.

use super::EvalArgs;
use crate::device::device_by_name;
use crate::error::{Error, Result};
use crate::eval::{EvalReport, evaluate, parse_vector, read_states};
use crate::experiments::certificate::{POINTS_PER_STEP, certify};
use crate::experiments::shock::{Shock, shocked_rollout};
use crate::problem::Mode;
use crate::tensor_io::{matrix, row};
use crate::train::RunDir;

pub fn run(args: EvalArgs) -> Result<()> {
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
    // With a shock, the columns and the certificate are those of the leg [t_s, 1] from
    // z(t_s) + ξ; its rollout is the protocol's second leg.
    let (mut report, states, nt, t0): (EvalReport, _, _, _) = match &args.shock {
        None => {
            let report = evaluate(&model, problem.as_ref(), states.clone(), args.nt, 0.0);
            (report, states, args.nt, 0.0)
        }
        Some(text) => {
            let shock = Shock::parse(text, d)?;
            let (nt, mode) = (args.nt, Mode::Eval);
            let legs = shocked_rollout(&model, problem.as_ref(), states, nt, &shock, mode, false);
            let report = legs.after.costs.summary(&problem.multipliers()).into();
            let shocked = legs.before.final_state + row(&shock.xi, &device);
            (
                report,
                shocked,
                shock.steps_after(args.nt),
                shock.start_time(args.nt),
            )
        }
    };
    if let Some(cert) = certify(&model, problem.as_ref(), states, nt, t0) {
        report.min_pair_distance_over_2r = cert.min_pair_distance_over_2r;
        report.max_obstacle_penetration = Some(cert.max_obstacle_penetration);
    }
    if args.json {
        println!(
            "{}",
            serde_json::to_string(&report).expect("report serialises")
        );
    } else {
        println!("{}", report.table());
        if let Some(depth) = report.max_obstacle_penetration {
            let pair = report
                .min_pair_distance_over_2r
                .map_or("-".to_string(), |v| format!("{v:.4}"));
            println!(
                "certificate ({POINTS_PER_STEP} points per RK4 step): min pair distance / 2r {pair}, max obstacle penetration {depth:.4}"
            );
        }
    }
    Ok(())
}
