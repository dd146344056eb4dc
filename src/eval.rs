//! Evaluating a trained Φ: roll the feedback law out from given initial states with the problem
//! in evaluation mode and report the cost columns (the paper's Table I reports ℓ + G, ℓ and G of
//! a single initial state).

use std::path::Path;

use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::problem::{Mode, Problem};
use crate::rollout::{CostSummary, RolloutOptions, rollout};
use crate::tensor_io::matrix;
use crate::value_fn::ValueFn;

/// The evaluation columns, means over the initial states, with the JSON keys of `eval --json`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    #[serde(rename = "l_plus_G")]
    pub l_plus_g: f64,
    pub l: f64,
    #[serde(rename = "G")]
    pub g: f64,
    #[serde(rename = "HJt")]
    pub hjt: f64,
    #[serde(rename = "HJfin")]
    pub hjfin: f64,
    #[serde(rename = "HJgrad")]
    pub hjgrad: f64,
    #[serde(rename = "Q")]
    pub q: f64,
    #[serde(rename = "W")]
    pub w: f64,
    /// The collision certificate ([`crate::experiments::certificate`]): the smallest distance
    /// between two agents over a fine time grid, divided by 2r (worst over the states).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min_pair_distance_over_2r: Option<f64>,
    /// The deepest penetration of an agent's centre into a hard obstacle over the fine grid
    /// (0 when none, and for the corridor, which has no hard obstacle).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_obstacle_penetration: Option<f64>,
    /// The farthest any agent ends from its target, divided by 2r (worst over the states):
    /// "every agent within 2r of its target" is a value ≤ 1.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_target_distance_over_2r: Option<f64>,
}

impl From<CostSummary> for EvalReport {
    fn from(s: CostSummary) -> Self {
        EvalReport {
            l_plus_g: s.l_plus_g,
            l: s.l,
            g: s.g,
            hjt: s.hjt,
            hjfin: s.hjfin,
            hjgrad: s.hjgrad,
            q: s.q,
            w: s.w,
            min_pair_distance_over_2r: None,
            max_obstacle_penetration: None,
            max_target_distance_over_2r: None,
        }
    }
}

impl EvalReport {
    /// A two-line table, header and values.
    pub fn table(&self) -> String {
        format!(
            "{:>10} {:>10} {:>10} {:>10} {:>10} {:>10} {:>10} {:>10}\n{:>10.4} {:>10.4} {:>10.4} {:>10.4} {:>10.4} {:>10.4} {:>10.4} {:>10.4}",
            "l+G",
            "l",
            "G",
            "HJt",
            "HJfin",
            "HJgrad",
            "Q",
            "W",
            self.l_plus_g,
            self.l,
            self.g,
            self.hjt,
            self.hjfin,
            self.hjgrad,
            self.q,
            self.w
        )
    }
}

/// Rolls out from `states` (`[n, d]`) over [t0, 1] with `nt` RK4 steps in evaluation mode.
pub fn evaluate(
    value_fn: &ValueFn,
    problem: &dyn Problem,
    states: Tensor<2>,
    nt: usize,
    t0: f32,
) -> EvalReport {
    let opts = RolloutOptions::new(nt, Mode::Eval).span(t0, 1.0);
    let out = rollout(value_fn, problem, states, opts);
    out.costs.summary(&problem.multipliers()).into()
}

/// Parses `v1,…,vd`; `what` names the option in errors.
pub fn parse_vector(text: &str, d: usize, what: &str) -> Result<Vec<f32>> {
    let values = text
        .split(',')
        .map(|s| {
            let s = s.trim();
            let v: f32 = s.parse().map_err(|_| Error::NotFinite {
                what: what.to_string(),
                value: s.to_string(),
            })?;
            if v.is_finite() {
                Ok(v)
            } else {
                Err(Error::NotFinite {
                    what: what.to_string(),
                    value: s.to_string(),
                })
            }
        })
        .collect::<Result<Vec<f32>>>()?;
    if values.len() != d {
        return Err(Error::Dimension {
            what: what.to_string(),
            expected: d,
            found: values.len(),
        });
    }
    Ok(values)
}

/// Reads initial states from a CSV file, one state of `d` comma-separated numbers per line
/// (blank lines and lines starting with `#` are skipped); returns `[n, d]`.
pub fn read_states(path: &Path, d: usize, device: &Device) -> Result<Tensor<2>> {
    let text = crate::input::read_text_capped(path, "states", crate::input::MAX_STATES_BYTES)?;
    let mut values = Vec::new();
    let mut n = 0;
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let what = format!("{} line {}", path.display(), i + 1);
        values.extend(parse_vector(line, d, &what)?);
        n += 1;
    }
    if n == 0 {
        return Err(Error::Invalid(format!(
            "{}: no states in the file",
            path.display()
        )));
    }
    Ok(matrix(values, n, d, device))
}
