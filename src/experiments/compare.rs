//! Table I of the paper (Sec. V-B, V-C): the network against the baseline, from x₀ without a
//! shock and after each shock the problem's `[problem]` section names (for the corridor the
//! paper's minor and major shocks at t = 0.1); any problem, any shocks.
//!
//! For each scenario the NN row is the feedback rollout (RK4, n_t steps on [0, 1], evaluation
//! mode; with a shock the protocol of [`super::shock`] and the columns of [t_s, 1]); the
//! baseline row is [`crate::baseline`] solved from the same state: x₀ on [0, 1] with n_t Euler
//! steps, or the network's shocked state z(t_s) + ξ on [t_s, 1] with the network's post-shock
//! step count 1 + n_t − ⌊t_s n_t⌋ (so both rows share the grid). Both report ℓ + G, ℓ, G, and
//! how long each took: the NN to roll out its post-shock trajectory (the whole one without a
//! shock), the baseline to solve (re-solve) its problem.
//!
//! # `trajectories.json`
//!
//! `compare --out DIR` writes the paths for the figures as one JSON object
//!
//! ```text
//! { "problem": "corridor", "nt": 50,
//!   "trajectories": [ { "scenario": "no shock" | "minor shock |ξ| = 0.94" | …,
//!                       "method": "NN" | "baseline",
//!                       "times":  [t_0, …, t_K],
//!                       "states": [[z_1, …, z_d] at t_0, …, at t_K],
//!                       "shock":  { "time": 0.1, "xi": [ξ_1, …, ξ_d] } | null,
//!                       "pre_shock": { "times": […], "states": [[…], …] } | null }, … ] }
//! ```
//!
//! `times`/`states` cover the interval the table reports: [0, 1], or [t_s, 1] after a shock,
//! where `states[0]` is the shocked state. `pre_shock` is the network's path on [0, t_s] before
//! the jump (NN rows of shocked scenarios only; its last state plus ξ is `states[0]`). For the
//! corridor a state is (x₁, y₁, x₂, y₂): agent 1, then agent 2.

use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::baseline::{Baseline, BaselineStatus, DiscreteProblem};
use crate::controller::Controller;
use crate::error::{Error, Result};
use crate::experiments::filtered::{evaluate_filtered, evaluate_filtered_shocked};
use crate::experiments::shock::{Shock, shocked_rollout};
use crate::problem::{Mode, Problem};
use crate::rollout::{CostColumns, RolloutOptions, Trajectory, rollout};
use crate::safety::{FilterOptions, SafetyFilter};
use crate::tensor_io::{matrix, row, values};
use crate::value_fn::ValueFn;

/// One scenario of Table I.
#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    /// The row label, e.g. `minor shock |ξ| = 0.94`.
    pub name: String,
    pub shock: Option<Shock>,
}

/// The scenarios of the table for `problem`: no shock, then each shock its `[problem]` names
/// (for the corridor the paper's minor and major shocks at t = 0.1).
pub fn table_scenarios(problem: &dyn Problem) -> Vec<Scenario> {
    let mut out = vec![Scenario {
        name: "no shock".into(),
        shock: None,
    }];
    out.extend(problem.shocks().into_iter().map(|s| Scenario {
        name: s.name,
        shock: Some(Shock {
            time: s.time,
            xi: s.xi,
        }),
    }));
    out
}

/// The method of the rows of [`CompareOptions::safety_filter`].
pub const FILTERED: &str = "NN + safety filter";

/// One row of the table (the JSON keys of `compare --json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CompareRow {
    pub scenario: String,
    /// `NN`, `baseline` or [`FILTERED`].
    pub method: String,
    /// The time span of the columns, e.g. `[0.1, 1]`.
    pub interval: String,
    #[serde(rename = "l_plus_G")]
    pub l_plus_g: f64,
    pub l: f64,
    #[serde(rename = "G")]
    pub g: f64,
    /// NN: the rollout of the (post-shock) trajectory; baseline: the (re-)solve. Seconds.
    pub seconds: f64,
    /// The baseline's L-BFGS iterations.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub iterations: Option<usize>,
    /// The baseline's exit status.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub status: Option<BaselineStatus>,
}

/// A path on a time grid: `times` (K + 1) and `states` (K + 1 rows of d).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Path {
    pub times: Vec<f32>,
    pub states: Vec<Vec<f32>>,
}

/// A shock as recorded in `trajectories.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShockRecord {
    pub time: f32,
    pub xi: Vec<f32>,
}

/// One entry of `trajectories.json` (see the module docs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrajectoryRecord {
    pub scenario: String,
    pub method: String,
    #[serde(flatten)]
    pub path: Path,
    pub shock: Option<ShockRecord>,
    pub pre_shock: Option<Path>,
}

/// The whole comparison.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Comparison {
    pub problem: String,
    pub nt: usize,
    pub rows: Vec<CompareRow>,
    #[serde(skip)]
    pub trajectories: Vec<TrajectoryRecord>,
}

/// The JSON object of `trajectories.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrajectoryFile {
    pub problem: String,
    pub nt: usize,
    pub trajectories: Vec<TrajectoryRecord>,
}

/// The settings of [`compare`].
#[derive(Debug, Clone)]
pub struct CompareOptions {
    /// RK4 steps of the NN on [0, 1] (and Euler steps of the baseline without a shock).
    pub nt: usize,
    pub baseline: Baseline,
    /// Start the baseline from the network's own controls instead of the straight line.
    pub warm_start: bool,
    /// Add a row per scenario for the network's feedback law through the safety filter
    /// ([`crate::safety`]): the host closed loop of [`evaluate_filtered`] (with a shock,
    /// [`evaluate_filtered_shocked`]), its seconds those of the whole filtered loop. Its path
    /// is not written to `trajectories.json` (Fig. 2 stays the network against the baseline).
    /// `None`: no such rows.
    pub safety_filter: Option<FilterOptions>,
}

impl Default for CompareOptions {
    fn default() -> Self {
        CompareOptions {
            nt: 50,
            baseline: Baseline::new(),
            warm_start: false,
            safety_filter: None,
        }
    }
}

/// The states of a single-sample trajectory as rows.
fn path_of(trajectory: &Trajectory) -> Path {
    Path {
        times: trajectory.times.clone(),
        states: trajectory.states.iter().cloned().map(values).collect(),
    }
}

fn interval(t0: f32) -> String {
    format!(
        "[{}, 1]",
        if t0 == 0.0 {
            "0".into()
        } else {
            t0.to_string()
        }
    )
}

/// The network's reported leg of one scenario.
struct NnLeg {
    costs: CostColumns,
    path: Option<Path>,
    pre_shock: Option<Path>,
    /// The state the baseline starts from, at `t0`, and its step count.
    start: Vec<f32>,
    t0: f32,
    steps: usize,
    seconds: f64,
}

/// Rolls the network out from `x0` on the `nt`-step grid (with the shock, if any) and times
/// the rollout of the reported leg.
fn nn_leg(
    value_fn: &ValueFn,
    problem: &dyn Problem,
    x0: &[f32],
    nt: usize,
    shock: Option<&Shock>,
) -> NnLeg {
    let device = value_fn.w.val().device();
    let x = matrix(x0.to_vec(), 1, x0.len(), &device);
    match shock {
        None => {
            let opts = RolloutOptions::new(nt, Mode::Eval).recording();
            let clock = Instant::now();
            let out = rollout(value_fn, problem, x, opts);
            let seconds = clock.elapsed().as_secs_f64();
            NnLeg {
                path: out.trajectory.as_ref().map(path_of),
                costs: out.costs,
                pre_shock: None,
                start: x0.to_vec(),
                t0: 0.0,
                steps: nt,
                seconds,
            }
        }
        Some(shock) => {
            let legs = shocked_rollout(value_fn, problem, x, nt, shock, Mode::Eval, true);
            let ts = shock.start_time(nt);
            let shocked = legs.before.final_state.clone() + row(&shock.xi, &device);
            // The timed part: the feedback law's trajectory from the shocked state, the same
            // rollout as the protocol's second leg.
            let opts = RolloutOptions::new(shock.steps_after(nt), Mode::Eval)
                .span(ts, 1.0)
                .recording();
            let clock = Instant::now();
            rollout(value_fn, problem, shocked.clone(), opts);
            let seconds = clock.elapsed().as_secs_f64();
            NnLeg {
                path: legs.after.trajectory.as_ref().map(path_of),
                pre_shock: legs.before.trajectory.as_ref().map(path_of),
                costs: legs.after.costs,
                start: values(shocked),
                t0: ts,
                steps: shock.steps_after(nt),
                seconds,
            }
        }
    }
}

/// Runs the scenarios of the table for `value_fn` on `problem`.
pub fn compare(
    value_fn: &ValueFn,
    problem: &dyn Problem,
    scenarios: &[Scenario],
    options: &CompareOptions,
) -> Result<Comparison> {
    let nt = options.nt;
    if nt < 2 {
        return Err(Error::Invalid("compare: --nt must be at least 2".into()));
    }
    let device = value_fn.w.val().device();
    let d = problem.state_dim();
    let x0 = problem.initial_state().to_vec();
    let multipliers = problem.multipliers();
    // One untimed rollout first, so that no timing includes the backend's first-use set-up.
    let warm_up = RolloutOptions::new(nt, Mode::Eval);
    rollout(
        value_fn,
        problem,
        matrix(x0.clone(), 1, d, &device),
        warm_up,
    );

    let mut filtered = match options.safety_filter {
        Some(filter_options) => {
            let mut controller = Controller::new(value_fn, problem)?;
            let filter = SafetyFilter::new(problem, filter_options)?;
            controller.set_safety_filter(Some(filter));
            Some(controller)
        }
        None => None,
    };

    let mut rows = Vec::new();
    let mut trajectories = Vec::new();
    for scenario in scenarios {
        if let Some(shock) = &scenario.shock
            && shock.xi.len() != d
        {
            return Err(Error::Dimension {
                what: format!("scenario `{}`: ξ", scenario.name),
                expected: d,
                found: shock.xi.len(),
            });
        }
        let nn = nn_leg(value_fn, problem, &x0, nt, scenario.shock.as_ref());
        let (start, t0, steps) = (nn.start, nn.t0, nn.steps);
        let summary = nn.costs.summary(&multipliers);
        rows.push(CompareRow {
            scenario: scenario.name.clone(),
            method: "NN".into(),
            interval: interval(t0),
            l_plus_g: summary.l_plus_g,
            l: summary.l,
            g: summary.g,
            seconds: nn.seconds,
            iterations: None,
            status: None,
        });
        if let Some(controller) = filtered.as_mut() {
            let clock = Instant::now();
            let report = match &scenario.shock {
                None => evaluate_filtered(controller, problem, &x0, nt, 0.0, &device).0,
                Some(shock) => {
                    evaluate_filtered_shocked(controller, problem, &x0, nt, shock, &device).0
                }
            };
            rows.push(CompareRow {
                scenario: scenario.name.clone(),
                method: FILTERED.into(),
                interval: interval(t0),
                l_plus_g: report.l_plus_g,
                l: report.l,
                g: report.g,
                seconds: clock.elapsed().as_secs_f64(),
                iterations: None,
                status: None,
            });
        }
        let shock_record = scenario.shock.as_ref().map(|s| ShockRecord {
            time: s.time,
            xi: s.xi.clone(),
        });
        if let Some(path) = nn.path {
            trajectories.push(TrajectoryRecord {
                scenario: scenario.name.clone(),
                method: "NN".into(),
                path,
                shock: shock_record.clone(),
                pre_shock: nn.pre_shock,
            });
        }

        // The baseline from the same state.
        let discrete = DiscreteProblem::new(problem, &start, t0, steps, &device)?;
        let initial = options
            .warm_start
            .then(|| discrete.feedback_controls(value_fn));
        let report = options.baseline.solve(&discrete, initial.as_deref())?;
        rows.push(CompareRow {
            scenario: scenario.name.clone(),
            method: "baseline".into(),
            interval: interval(t0),
            l_plus_g: report.l_plus_g,
            l: report.l,
            g: report.g,
            seconds: report.seconds,
            iterations: Some(report.iterations),
            status: Some(report.status),
        });
        trajectories.push(TrajectoryRecord {
            scenario: scenario.name.clone(),
            method: "baseline".into(),
            path: Path {
                times: report.times,
                states: report.states,
            },
            shock: shock_record,
            pre_shock: None,
        });
    }
    Ok(Comparison {
        problem: problem.name().to_string(),
        nt,
        rows,
        trajectories,
    })
}

impl Comparison {
    /// Table I as Markdown: one row per scenario and method.
    pub fn markdown(&self) -> String {
        let mut out = String::from(
            "| scenario | t | method | ℓ + G | ℓ | G | seconds | baseline status |\n\
             | --- | --- | --- | ---: | ---: | ---: | ---: | --- |\n",
        );
        for r in &self.rows {
            let status = match (&r.status, r.iterations) {
                (Some(s), Some(i)) => format!("{s}, {i} iterations"),
                _ => String::new(),
            };
            out.push_str(&format!(
                "| {} | {} | {} | {:.2} | {:.2} | {:.2} | {:.3} | {} |\n",
                r.scenario.replace('|', "\\|"),
                r.interval,
                r.method,
                r.l_plus_g,
                r.l,
                r.g,
                r.seconds,
                status
            ));
        }
        out
    }

    /// The file `trajectories.json` holds.
    pub fn trajectory_file(&self) -> TrajectoryFile {
        TrajectoryFile {
            problem: self.problem.clone(),
            nt: self.nt,
            trajectories: self.trajectories.clone(),
        }
    }
}

#[cfg(test)]
mod tests;
