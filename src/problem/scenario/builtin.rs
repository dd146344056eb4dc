//! The shipped scenarios: every `configs/scenarios/NAME.toml`, embedded by `build.rs`. Each file
//! is a `[problem]` section in the format users write, so the shipped problems go through the
//! same code path as a user's.

use serde::Deserialize;

use super::ProblemSection;

include!(concat!(env!("OUT_DIR"), "/scenarios.rs"));

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ScenarioFile {
    problem: ProblemSection,
}

/// The shipped scenarios' names.
pub fn names() -> Vec<&'static str> {
    FILES.iter().map(|(name, _)| *name).collect()
}

/// The shipped scenario of that name, or whose `reference_name` it is (`softcorridor`).
pub fn find(name: &str) -> Option<ProblemSection> {
    let all = FILES.iter().map(|(stem, text)| (*stem, parse(stem, text)));
    let mut by_reference = None;
    for (stem, section) in all {
        if stem == name {
            return Some(section);
        }
        if section.reference_name.as_deref() == Some(name) {
            by_reference = Some(section);
        }
    }
    by_reference
}

/// A shipped file's `[problem]`; its name is the file's stem.
fn parse(stem: &str, text: &str) -> ProblemSection {
    let file: ScenarioFile = toml::from_str(text)
        .unwrap_or_else(|e| panic!("the shipped configs/scenarios/{stem}.toml is invalid: {e}"));
    let mut section = file.problem;
    section.name = stem.to_string();
    section
}
