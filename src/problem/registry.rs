//! Building a problem from its name and settings (the `[problem]` section of a config).

use serde::{Deserialize, Serialize};

use super::{Corridor, LinearQuadratic, Multipliers, Problem, Swarm};
use crate::error::{Error, Result};

/// The problem names that are implemented.
pub const PROBLEM_NAMES: [&str; 3] = ["corridor", "lq", "swarm50"];

/// A resolved problem specification: the name, the multipliers and any problem option.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProblemSpec {
    pub name: String,
    /// α₁ α₂ α₃.
    pub alpha: [f32; 3],
    /// β₁ β₂ β₃.
    pub beta: [f32; 3],
    /// State dimension, for problems whose dimension is free (`lq`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dim: Option<usize>,
}

impl ProblemSpec {
    pub fn multipliers(&self) -> Multipliers {
        Multipliers {
            alpha: self.alpha,
            beta: self.beta,
        }
    }
}

/// The canonical name of a problem, accepting the reference's names (`softcorridor`).
pub fn canonical_name(name: &str) -> Option<&'static str> {
    match name {
        "corridor" | "softcorridor" => Some("corridor"),
        "lq" => Some("lq"),
        "swarm50" => Some("swarm50"),
        _ => None,
    }
}

/// The default multipliers of the problem called `name`.
pub fn default_multipliers(name: &str) -> Result<Multipliers> {
    match canonical_name(name) {
        Some("corridor") => Ok(Corridor::default_multipliers()),
        Some("lq") => Ok(LinearQuadratic::default_multipliers()),
        Some("swarm50") => Ok(Swarm::default_multipliers()),
        _ => Err(unknown(name)),
    }
}

fn unknown(name: &str) -> Error {
    Error::UnknownProblem {
        name: name.to_string(),
        allowed: PROBLEM_NAMES.join(", "),
    }
}

/// Builds the problem a spec describes.
pub fn build_problem(spec: &ProblemSpec) -> Result<Box<dyn Problem>> {
    let multipliers = spec.multipliers();
    match canonical_name(&spec.name) {
        Some("corridor") => Ok(Box::new(Corridor::new(multipliers))),
        Some("lq") => Ok(Box::new(LinearQuadratic::new(
            spec.dim.unwrap_or(2),
            multipliers,
        ))),
        Some("swarm50") => Ok(Box::new(Swarm::new(multipliers))),
        _ => Err(unknown(&spec.name)),
    }
}
