//! The multi-agent problem of the paper (Sec. V) built from a [`Scenario`]: agents with
//! ż = u (a = 0, B = I, R = I), L = ½|u|² + α₂Q(z) + α₃W(z), G = (α₁/2)|z − y|².
//!
//! Q sums the scenario's obstacle terms over the agents' positions ([`super::obstacles`]), W
//! is the pair interaction ([`super::interaction`]). On the CPU devices both run as the host
//! kernel of [`super::penalty_kernel`]; elsewhere (or with `NEURAL_OC_TENSOR_PATH=1`) as tensor
//! formulas. The corridor, the swarm and the reference's further scenarios are all this type.

use std::sync::Arc;

use burn::tensor::Tensor;
use rand_chacha::ChaCha8Rng;

use super::dynamics::{ControlAffine, Integrator};
use super::geometry::{AgentLayout, Geometry};
use super::interaction::{PairInteraction, pair_interaction};
use super::obstacles::{Obstacle, ObstacleTerm};
use super::penalty_kernel::host_penalty;
use super::scenario::{FirstBatch, Scenario};
use super::{Mode, Multipliers, Problem, ShockSpec, sample_around};
use crate::host::supports_host_kernels;

/// A multi-agent scenario as an optimal control problem.
#[derive(Debug, Clone)]
pub struct MultiAgent {
    scenario: Scenario,
    system: Arc<dyn ControlAffine>,
    layout: AgentLayout,
    x0: Vec<f32>,
    y: Vec<f32>,
    obstacles: Vec<Arc<dyn Obstacle>>,
    multipliers: Multipliers,
}

impl MultiAgent {
    /// The problem of a checked scenario.
    pub fn new(scenario: Scenario) -> Self {
        let layout = AgentLayout::points(scenario.starts.len(), scenario.agent_dim);
        let x0 = scenario.starts.concat();
        let y = scenario.targets.concat();
        let obstacles = scenario
            .obstacles
            .iter()
            .map(|o| o.build(scenario.agent_dim, scenario.radius))
            .collect();
        MultiAgent {
            system: Arc::new(Integrator::new(layout.state_dim())),
            layout,
            x0,
            y,
            obstacles,
            multipliers: scenario.multipliers,
            scenario,
        }
    }

    /// The scenario it was built from.
    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }

    /// The agents' layout in the state.
    pub fn layout(&self) -> AgentLayout {
        self.layout
    }

    fn obstacle_term(&self, mode: Mode) -> ObstacleTerm {
        ObstacleTerm {
            layout: self.layout,
            obstacles: self.obstacles.clone(),
            mode,
        }
    }
}

impl Problem for MultiAgent {
    fn name(&self) -> &str {
        &self.scenario.name
    }
    fn system(&self) -> &dyn ControlAffine {
        self.system.as_ref()
    }
    fn initial_state(&self) -> &[f32] {
        &self.x0
    }
    fn target(&self) -> &[f32] {
        &self.y
    }
    fn initial_std(&self) -> f32 {
        self.scenario.initial_std
    }
    fn multipliers(&self) -> Multipliers {
        self.multipliers
    }
    fn set_multipliers(&mut self, multipliers: Multipliers) {
        self.multipliers = multipliers;
    }
    fn shocks(&self) -> Vec<ShockSpec> {
        self.scenario.shocks.clone()
    }

    /// The first training batch of [`FirstBatch::HalfAroundTargets`]: the first ⌈n/2⌉ samples
    /// around x₀, the other ⌊n/2⌋ around the targets y; every other batch around x₀.
    fn sample_initial_states(&self, n: usize, rng: &mut ChaCha8Rng, first_batch: bool) -> Vec<f32> {
        let std = self.scenario.initial_std;
        if !first_batch || self.scenario.first_batch == FirstBatch::AroundStart {
            return sample_around(&self.x0, std, n, rng);
        }
        let around_targets = n / 2;
        let mut out = sample_around(&self.x0, std, n - around_targets, rng);
        out.extend(sample_around(&self.y, std, around_targets, rng));
        out
    }

    fn obstacle(&self, z: Tensor<2>, mode: Mode) -> Option<Tensor<2>> {
        if self.obstacles.is_empty() {
            return None;
        }
        let term = self.obstacle_term(mode);
        Some(if supports_host_kernels(&z.device()) {
            host_penalty(z, Arc::new(term))
        } else {
            term.formula(z)
        })
    }

    fn interaction(&self, z: Tensor<2>, mode: Mode) -> Option<Tensor<2>> {
        let spec = self.scenario.interaction?;
        let radius = self.scenario.radius;
        let cutoff = spec.cutoff(mode, radius);
        Some(if supports_host_kernels(&z.device()) {
            let term = PairInteraction {
                layout: self.layout,
                radius,
                cutoff,
            };
            host_penalty(z, Arc::new(term))
        } else {
            pair_interaction(self.layout.positions(z), radius, cutoff)
        })
    }

    fn geometry(&self) -> Option<Geometry> {
        Some(Geometry {
            layout: self.layout,
            radius: self.scenario.radius,
            hard: self
                .obstacles
                .iter()
                .flat_map(|o| o.hard_regions())
                .collect(),
        })
    }
}
