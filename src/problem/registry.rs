//! Building a problem from its `[problem]` section: the LQ oracle, or a multi-agent scenario
//! (shipped or the user's), through one code path.

use super::scenario::ProblemSection;
use super::{LinearQuadratic, MultiAgent, Problem};
use crate::error::{Error, Result};

/// A resolved problem specification: the `[problem]` section with every key filled in.
pub type ProblemSpec = ProblemSection;

/// Builds the problem a section describes (resolving a copy first, so an unresolved section
/// works too).
pub fn build_problem(spec: &ProblemSpec) -> Result<Box<dyn Problem>> {
    let mut spec = spec.clone();
    spec.resolve().map_err(|(key, message)| Error::ConfigKey {
        path: "[problem]".to_string(),
        key: format!("problem.{key}"),
        message,
    })?;
    if spec.is_lq() {
        return Ok(Box::new(LinearQuadratic::new(
            spec.dim.unwrap_or(2),
            spec.multipliers(),
        )));
    }
    let scenario = spec.scenario().ok_or_else(|| {
        Error::Invalid(format!("problem `{}`: not a complete scenario", spec.name))
    })?;
    Ok(Box::new(MultiAgent::new(scenario)))
}

/// The shipped problem called `name` with its own multipliers (`corridor`, `swarm50`, …,
/// `lq`, or a reference name such as `softcorridor`).
pub fn named_problem(name: &str) -> Result<Box<dyn Problem>> {
    build_problem(&ProblemSection {
        name: name.to_string(),
        ..Default::default()
    })
}
