//! `[problem.agents]`: where the agents start and where they go. Either explicit lists
//! (`starts`, `targets`) or one generator a user reaches for:
//!
//! - `line`: `count` agents evenly spaced from `from` to `to`, each crossing to the mirror image
//!   of its start through `centre` (the origin by default): the reference's `midcross` problems;
//! - `ring`: `count` agents on a circle (in the x–y plane) of `radius` around `centre`, each
//!   swapping to the antipode of its start; `phase` (degrees) turns the first agent;
//! - `grid`: a grid of `counts` agents per axis, `spacing` apart, centred on `start_centre`,
//!   moving as a block to the same grid centred on `target_centre`.

use serde::{Deserialize, Serialize};

/// A key relative to `problem.agents` and what is wrong with it.
pub type KeyError = (String, String);

#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AgentsSpec {
    /// Explicit start positions, one list of `agent_dim` numbers per agent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub starts: Option<Vec<Vec<f32>>>,
    /// Explicit targets, as many as starts.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub targets: Option<Vec<Vec<f32>>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub line: Option<LineSpec>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ring: Option<RingSpec>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grid: Option<GridSpec>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LineSpec {
    pub count: usize,
    pub from: Vec<f32>,
    pub to: Vec<f32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub centre: Option<Vec<f32>>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RingSpec {
    pub count: usize,
    pub radius: f32,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub centre: Option<Vec<f32>>,
    #[serde(default)]
    pub phase: f32,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GridSpec {
    pub counts: Vec<usize>,
    pub spacing: f32,
    pub start_centre: Vec<f32>,
    pub target_centre: Vec<f32>,
}

/// One `[agent_dim]` position per agent.
pub type Points = Vec<Vec<f32>>;

/// The most agents a scenario may have (W is quadratic in their number).
pub const MAX_AGENTS: usize = 2000;

fn finite_point(key: &str, p: &[f32], dim: usize) -> Result<(), KeyError> {
    finite_state(key, p, dim, dim)
}

/// A position (`dim` entries) or a whole agent state (`stride` entries), finite.
fn finite_state(key: &str, p: &[f32], dim: usize, stride: usize) -> Result<(), KeyError> {
    if stride == dim && p.len() != dim {
        return Err((
            key.to_string(),
            format!("has {} coordinates; agent_dim is {dim}", p.len()),
        ));
    }
    if p.len() != dim && p.len() != stride {
        return Err((
            key.to_string(),
            format!(
                "has {} entries; give a position (agent_dim = {dim}) or a whole agent state \
                 ({stride} entries)",
                p.len()
            ),
        ));
    }
    if p.iter().any(|v| !v.is_finite()) {
        return Err((
            key.to_string(),
            format!("must be finite numbers, got {p:?}"),
        ));
    }
    Ok(())
}

fn count(key: &str, n: usize) -> Result<(), KeyError> {
    if n == 0 || n > MAX_AGENTS {
        return Err((
            key.to_string(),
            format!("must be between 1 and {MAX_AGENTS}, got {n}"),
        ));
    }
    Ok(())
}

fn mirrored(p: &[f32], centre: &[f32]) -> Vec<f32> {
    p.iter().zip(centre).map(|(&v, &c)| 2.0 * c - v).collect()
}

impl AgentsSpec {
    /// The starts and targets, one `[agent_dim]` row per agent, after checking the spec.
    pub fn expand(&self, dim: usize) -> Result<(Points, Points), KeyError> {
        self.expand_states(dim, dim)
    }

    /// As [`Self::expand`], where explicit starts and targets may also be whole agent states of
    /// `stride` entries (a custom agent's velocity, heading, …).
    pub fn expand_states(&self, dim: usize, stride: usize) -> Result<(Points, Points), KeyError> {
        let given = [
            self.starts.is_some() || self.targets.is_some(),
            self.line.is_some(),
            self.ring.is_some(),
            self.grid.is_some(),
        ];
        let n_given = given.iter().filter(|&&g| g).count();
        if n_given != 1 {
            return Err((
                String::new(),
                format!(
                    "give exactly one of `starts` and `targets`, `line`, `ring` or `grid` \
                     ({n_given} given)"
                ),
            ));
        }
        let zero = vec![0.0; dim];
        if given[0] {
            let starts = self
                .starts
                .clone()
                .ok_or_else(|| ("starts".to_string(), "missing (targets are given)".into()))?;
            let targets = self
                .targets
                .clone()
                .ok_or_else(|| ("targets".to_string(), "missing (starts are given)".into()))?;
            count("starts", starts.len())?;
            if starts.len() != targets.len() {
                return Err((
                    "targets".into(),
                    format!(
                        "{} targets for {} starts: give one target per agent",
                        targets.len(),
                        starts.len()
                    ),
                ));
            }
            for (i, p) in starts.iter().enumerate() {
                finite_state(&format!("starts[{i}]"), p, dim, stride)?;
            }
            for (i, p) in targets.iter().enumerate() {
                finite_state(&format!("targets[{i}]"), p, dim, stride)?;
            }
            return Ok((starts, targets));
        }
        if let Some(l) = &self.line {
            count("line.count", l.count)?;
            finite_point("line.from", &l.from, dim)?;
            finite_point("line.to", &l.to, dim)?;
            let centre = l.centre.clone().unwrap_or(zero);
            finite_point("line.centre", &centre, dim)?;
            let starts: Vec<Vec<f32>> = (0..l.count)
                .map(|i| {
                    let s = if l.count == 1 {
                        0.0
                    } else {
                        i as f32 / (l.count - 1) as f32
                    };
                    l.from
                        .iter()
                        .zip(&l.to)
                        .map(|(&a, &b)| a + s * (b - a))
                        .collect()
                })
                .collect();
            let targets = starts.iter().map(|p| mirrored(p, &centre)).collect();
            return Ok((starts, targets));
        }
        if let Some(r) = &self.ring {
            count("ring.count", r.count)?;
            if !(r.radius.is_finite() && r.radius > 0.0) {
                return Err((
                    "ring.radius".into(),
                    format!("must be finite and > 0, got {}", r.radius),
                ));
            }
            if !r.phase.is_finite() {
                return Err((
                    "ring.phase".into(),
                    format!("must be finite, got {}", r.phase),
                ));
            }
            let centre = r.centre.clone().unwrap_or(zero);
            finite_point("ring.centre", &centre, dim)?;
            let starts: Vec<Vec<f32>> = (0..r.count)
                .map(|i| {
                    let a = (r.phase as f64).to_radians()
                        + 2.0 * std::f64::consts::PI * i as f64 / r.count as f64;
                    let mut p = centre.clone();
                    p[0] += r.radius * a.cos() as f32;
                    p[1] += r.radius * a.sin() as f32;
                    p
                })
                .collect();
            let targets = starts.iter().map(|p| mirrored(p, &centre)).collect();
            return Ok((starts, targets));
        }
        let g = self.grid.as_ref().expect("one generator is given");
        if g.counts.len() != dim {
            return Err((
                "grid.counts".into(),
                format!("needs one count per axis ({dim}), got {:?}", g.counts),
            ));
        }
        let total = g
            .counts
            .iter()
            .try_fold(1usize, |acc, &c| acc.checked_mul(c))
            .unwrap_or(usize::MAX);
        count("grid.counts", total)?;
        if !(g.spacing.is_finite() && g.spacing > 0.0) {
            return Err((
                "grid.spacing".into(),
                format!("must be finite and > 0, got {}", g.spacing),
            ));
        }
        finite_point("grid.start_centre", &g.start_centre, dim)?;
        finite_point("grid.target_centre", &g.target_centre, dim)?;
        let mut offsets = vec![Vec::new()];
        for &c in &g.counts {
            let mut next = Vec::new();
            for o in &offsets {
                for j in 0..c {
                    let mut o: Vec<f32> = o.clone();
                    o.push((j as f32 - (c - 1) as f32 / 2.0) * g.spacing);
                    next.push(o);
                }
            }
            offsets = next;
        }
        let place = |centre: &[f32]| -> Vec<Vec<f32>> {
            offsets
                .iter()
                .map(|o| o.iter().zip(centre).map(|(a, b)| a + b).collect())
                .collect()
        };
        Ok((place(&g.start_centre), place(&g.target_centre)))
    }
}
