//! A problem described as data: the `[problem]` section of a config (issue "pose your own
//! problem"). A multi-agent scenario names its agents' dimension, radius and start/target
//! positions, the spread of ρ₀, typed obstacles, the interaction term and the multipliers; the
//! shipped scenarios (`corridor`, `swarm50`, `swap2`, …) are files of the same format under
//! `configs/scenarios/`, embedded in the binary ([`builtin`]). A section that names a shipped
//! scenario takes every key it leaves out from that file; any other name is a new scenario and
//! must describe itself. The resolved section (every key filled in) is what a run directory
//! saves, so evaluation rebuilds exactly the problem that was trained.

pub mod agents;
pub mod builtin;
mod check;

use serde::{Deserialize, Serialize};

pub use agents::AgentsSpec;

use super::Multipliers;
use super::dynamics::DynamicsSpec;
use super::interaction::InteractionSpec;
use super::obstacles::ObstacleSpec;

/// How the first training batch is drawn (SPEC §5.2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FirstBatch {
    /// Every sample around the starts x₀ (every later batch is drawn so too).
    #[default]
    AroundStart,
    /// The swarm's rule: the first ⌈n/2⌉ samples around x₀, the other ⌊n/2⌋ around the targets.
    HalfAroundTargets,
}

/// What an agent is: a point whose velocity is its control (ż = u), or a quadcopter (SPEC §5.3)
/// whose 12 state entries begin with its position.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AgentKind {
    /// ż = u: the state of an agent is its position.
    #[default]
    Point,
    /// The reference's quadcopter: position, Euler angles, velocity, angular velocity.
    Quadcopter,
    /// The dynamics of `[problem.dynamics]` (README, "Your own dynamics").
    Custom,
}

impl AgentKind {
    /// The state entries of one agent whose position has `dim` coordinates (a custom agent's:
    /// its `dynamics.state`).
    pub fn stride(self, dim: usize, dynamics: Option<&DynamicsSpec>) -> usize {
        match self {
            AgentKind::Point => dim,
            AgentKind::Quadcopter => crate::problem::dynamics::quadcopter::QUAD_STATE_DIM,
            AgentKind::Custom => dynamics.map_or(dim, |d| d.state.len()),
        }
    }
}

/// A shock the `compare` table applies (paper Sec. V-C): at `time` the state jumps by `xi`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShockSpec {
    /// The row label, e.g. `minor shock |ξ| = 0.94`.
    pub name: String,
    pub time: f32,
    pub xi: Vec<f32>,
}

/// `[problem]`: a shipped problem by name, or a new scenario described in full. Every key but
/// `name` is optional here; [`ProblemSection::resolve`] fills them in.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProblemSection {
    /// A shipped scenario (`corridor`, `swarm50`, …, or the reference's name such as
    /// `softcorridor`), `lq` (the test oracle), or the name of a new scenario.
    pub name: String,
    /// α₁ α₂ α₃: weights of G, Q and W.
    #[serde(
        default,
        skip_serializing_if = "Option::is_none",
        deserialize_with = "crate::problem::multipliers::three_or_none"
    )]
    pub alpha: Option<[f32; 3]>,
    /// β₁ β₂ β₃: weights of the HJB penalties HJt, HJfin, HJgrad.
    #[serde(
        default,
        skip_serializing_if = "Option::is_none",
        deserialize_with = "crate::problem::multipliers::three_or_none"
    )]
    pub beta: Option<[f32; 3]>,
    /// State dimension of `lq` (the only problem whose dimension is free).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dim: Option<usize>,
    /// One line saying what the scenario is.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub description: Option<String>,
    /// The reference implementation's `--data` name of this scenario, for import and export.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reference_name: Option<String>,
    /// The dimension of one agent's position: 2 (the plane) or 3 (space).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub agent_dim: Option<usize>,
    /// What the agents are: `point` (the default, ż = u) or `quadcopter` (agent_dim 3).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub agent_kind: Option<AgentKind>,
    /// The agents' radius r (> 0): two agents collide below 2r.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub radius: Option<f32>,
    /// σ₀ of ρ₀ = x₀ + σ₀ N(0, I) (the reference's `var0`, a standard deviation).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub initial_std: Option<f32>,
    /// How the first training batch is drawn: `around_start` or `half_around_targets`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub first_batch: Option<FirstBatch>,
    /// `[problem.agents]`: the starts and targets.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub agents: Option<AgentsSpec>,
    /// `[[problem.obstacles]]`: the obstacles, each with its `kind`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub obstacles: Option<Vec<ObstacleSpec>>,
    /// `[problem.interaction]`: the cut-offs of W.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub interaction: Option<InteractionSpec>,
    /// `[[problem.shocks]]`: the shocks of the `compare` table.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shocks: Option<Vec<ShockSpec>>,
    /// `[problem.dynamics]`: the agents' own dynamics (implies `agent_kind = "custom"`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dynamics: Option<DynamicsSpec>,
}

/// A resolved and checked multi-agent scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    pub name: String,
    pub description: String,
    pub agent_dim: usize,
    pub agent_kind: AgentKind,
    /// A custom agent's dynamics.
    pub dynamics: Option<DynamicsSpec>,
    pub radius: f32,
    pub initial_std: f32,
    pub first_batch: FirstBatch,
    /// One start and target per agent: a position `[agent_dim]` or a whole agent state.
    pub starts: Vec<Vec<f32>>,
    pub targets: Vec<Vec<f32>>,
    /// Whether the starts are a `grid` generator's block ([`agents`]), whose agents move in
    /// columns along the direction of travel.
    pub starts_on_grid: bool,
    pub obstacles: Vec<ObstacleSpec>,
    /// `None` with a single agent.
    pub interaction: Option<InteractionSpec>,
    pub shocks: Vec<ShockSpec>,
    pub multipliers: Multipliers,
}

/// The name of the test oracle, the one problem that is not a scenario.
pub const LQ: &str = "lq";

/// Every name a `[problem]` section may give for a shipped problem.
pub fn problem_names() -> Vec<String> {
    let mut names: Vec<String> = builtin::names().iter().map(|s| s.to_string()).collect();
    names.push(LQ.to_string());
    names
}

impl ProblemSection {
    /// The multipliers (after [`Self::resolve`]).
    pub fn multipliers(&self) -> Multipliers {
        Multipliers {
            alpha: self.alpha.unwrap_or_default(),
            beta: self.beta.unwrap_or_default(),
        }
    }

    /// Whether this is the LQ oracle.
    pub fn is_lq(&self) -> bool {
        self.name == LQ
    }

    /// Fills in every key from the shipped scenario of the same name (or the defaults of a new
    /// scenario) and checks the whole description. Errors name the key under `problem.`.
    pub fn resolve(&mut self) -> Result<(), (String, String)> {
        check::resolve(self)
    }

    /// The checked scenario (after [`Self::resolve`]); `None` for the LQ oracle.
    pub fn scenario(&self) -> Option<Scenario> {
        if self.is_lq() {
            return None;
        }
        let dim = self.agent_dim?;
        let kind = self.agent_kind.unwrap_or_default();
        let stride = kind.stride(dim, self.dynamics.as_ref());
        let (starts, targets) = self.agents.as_ref()?.expand_states(dim, stride).ok()?;
        Some(Scenario {
            name: self.name.clone(),
            description: self.description.clone().unwrap_or_default(),
            agent_dim: dim,
            agent_kind: kind,
            dynamics: self.dynamics.clone(),
            radius: self.radius?,
            initial_std: self.initial_std?,
            first_batch: self.first_batch.unwrap_or_default(),
            starts,
            targets,
            starts_on_grid: self.agents.as_ref().is_some_and(|a| a.grid.is_some()),
            obstacles: self.obstacles.clone().unwrap_or_default(),
            interaction: self.interaction,
            shocks: self.shocks.clone().unwrap_or_default(),
            multipliers: self.multipliers(),
        })
    }
}

/// The shipped problem a name means (its own name, or the reference's `--data` name of a
/// shipped scenario such as `softcorridor`), or `None`.
pub fn canonical_name(name: &str) -> Option<String> {
    if name == LQ {
        return Some(LQ.to_string());
    }
    builtin::find(name).map(|s| s.name)
}
