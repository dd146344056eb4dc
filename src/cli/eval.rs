//! `neural-oc eval`.

use super::EvalArgs;
use crate::device::device_by_name;
use crate::error::{Error, Result};
use crate::eval::{EvalReport, evaluate, parse_vector, read_states};
use crate::experiments::certificate::{POINTS_PER_STEP, certify};
use crate::problem::build_problem;
use crate::tensor_io::matrix;
use crate::train::RunDir;

pub fn run(args: EvalArgs) -> Result<()> {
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
    let mut report: EvalReport = evaluate(&model, problem.as_ref(), states.clone(), args.nt, 0.0);
    if let Some(cert) = certify(&model, problem.as_ref(), states, args.nt, 0.0) {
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
