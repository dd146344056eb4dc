//! Tests of the shipped scenarios against hand-computed values (SPEC §5), through the same
//! scenario path as a user's problem.

pub(crate) mod corridor;
mod harness;
mod quadcopter;
mod scenarios;
mod swarm;

use super::MultiAgent;
use super::scenario::ProblemSection;

/// The shipped scenario `name` with its own multipliers.
pub(crate) fn named(name: &str) -> MultiAgent {
    let mut section = ProblemSection {
        name: name.to_string(),
        ..Default::default()
    };
    section.resolve().expect("a shipped scenario resolves");
    MultiAgent::new(section.scenario().expect("a scenario"))
}
