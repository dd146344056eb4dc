//! The multi-agent problem of the paper (Sec. V) built from a [`Scenario`]: point agents with
//! ż = u (a = 0, B = I, R = I), L = ½|u|² + α₂Q(z) + α₃W(z), G = (α₁/2)|z − y|², or
//! quadcopters (SPEC §5.3, [`Quadcopter`]), L = 2 + u² + |τ|² + α₂Q + α₃W per quadcopter, or
//! agents of the config's own dynamics ([`crate::problem::dynamics::Custom`]). Q, W,
//! the certificate and ρ₀'s spread act on the agents' positions; a quadcopter starts and ends at
//! rest, level (its other nine entries 0 in x₀ and y).
//!
//! Q sums the scenario's obstacle terms over the agents' positions ([`super::obstacles`]), W
//! is the pair interaction ([`super::interaction`]). On the CPU devices both run as the host
//! kernel of [`super::penalty_kernel`]; elsewhere (or with `NEURAL_OC_TENSOR_PATH=1`) as tensor
//! formulas. The corridor, the swarm and the reference's further scenarios are all this type.

use std::sync::Arc;

use burn::tensor::Tensor;
use rand_chacha::ChaCha8Rng;

use super::dynamics::{ControlAffine, Integrator, Quadcopter};
use super::geometry::{AgentLayout, Geometry};
use super::interaction::{PairInteraction, pair_interaction};
use super::obstacles::{Obstacle, ObstacleTerm};
use super::penalty_kernel::{SamplePenalty, host_penalty};
use super::point_stage::{PointStage, point_stage_integrands};
use super::scenario::{AgentKind, FirstBatch, Scenario};
use super::{Mode, Multipliers, Problem, ShockSpec, sample_around, stage_formula};
use crate::ops::supports_host_kernels;
use crate::stage::StageTerms;

/// A multi-agent scenario as an optimal control problem.
#[derive(Debug, Clone)]
pub struct MultiAgent {
    scenario: Scenario,
    system: Arc<dyn ControlAffine>,
    layout: AgentLayout,
    x0: Vec<f32>,
    y: Vec<f32>,
    obstacles: Vec<Arc<dyn Obstacle>>,
    /// Q of each mode (training, evaluation), built once: the RK4 stages only share them.
    obstacle_terms: [Arc<ObstacleTerm>; 2],
    multipliers: Multipliers,
}

/// The index of a mode in [`MultiAgent`]'s per-mode terms.
fn mode_index(mode: Mode) -> usize {
    match mode {
        Mode::Train => 0,
        Mode::Eval => 1,
    }
}

impl MultiAgent {
    /// The problem of a checked scenario.
    pub fn new(scenario: Scenario) -> Self {
        let (count, dim) = (scenario.starts.len(), scenario.agent_dim);
        let layout = AgentLayout {
            count,
            dim,
            stride: scenario.agent_kind.stride(dim, scenario.dynamics.as_ref()),
        };
        let system: Arc<dyn ControlAffine> = match scenario.agent_kind {
            AgentKind::Point => Arc::new(Integrator::new(layout.state_dim())),
            AgentKind::Quadcopter => Arc::new(Quadcopter::new(count)),
            AgentKind::Custom => Arc::new(
                scenario
                    .dynamics
                    .as_ref()
                    .expect("a checked custom scenario has its dynamics")
                    .build(count)
                    .expect("a checked scenario's dynamics build"),
            ),
        };
        let x0 = padded(&scenario.starts, layout);
        let y = padded(&scenario.targets, layout);
        let obstacles: Vec<Arc<dyn Obstacle>> = scenario
            .obstacles
            .iter()
            .map(|o| o.build(scenario.agent_dim, scenario.radius))
            .collect();
        let obstacle_terms = [Mode::Train, Mode::Eval].map(|mode| {
            Arc::new(ObstacleTerm {
                layout,
                obstacles: obstacles.clone(),
                mode,
            })
        });
        MultiAgent {
            system,
            layout,
            x0,
            y,
            obstacles,
            obstacle_terms,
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

    /// The pair interaction of `mode`, when the scenario has one and it is weighed or reported:
    /// with α₃ = 0 a training rollout's W enters neither the loss nor its gradient, so its
    /// pair search is skipped and its ∫W column is 0 (validation and `eval` run in evaluation
    /// mode and report ∫W).
    fn pair_term(&self, mode: Mode) -> Option<PairInteraction> {
        let spec = self.scenario.interaction?;
        if mode == Mode::Train && self.multipliers.alpha[2] == 0.0 {
            return None;
        }
        let radius = self.scenario.radius;
        Some(PairInteraction {
            layout: self.layout,
            radius,
            cutoff: spec.cutoff(mode, radius),
        })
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
    /// around x₀, the other ⌊n/2⌋ around the targets y; every other batch around x₀. Only the
    /// positions spread (all of a point agent's state; a quadcopter's first three entries, as
    /// the reference's `singlequad` draws its samples).
    fn sample_initial_states(&self, n: usize, rng: &mut ChaCha8Rng, first_batch: bool) -> Vec<f32> {
        let std = self.scenario.initial_std;
        let sample = |centre: &[f32], n: usize, rng: &mut ChaCha8Rng| {
            sample_positions(centre, self.layout, std, n, rng)
        };
        if !first_batch || self.scenario.first_batch == FirstBatch::AroundStart {
            return sample(&self.x0, n, rng);
        }
        let around_targets = n / 2;
        let mut out = sample(&self.x0, n - around_targets, rng);
        out.extend(sample(&self.y, around_targets, rng));
        out
    }

    fn obstacle(&self, z: Tensor<2>, mode: Mode) -> Option<Tensor<2>> {
        if self.obstacles.is_empty() {
            return None;
        }
        let term = &self.obstacle_terms[mode_index(mode)];
        Some(if supports_host_kernels(&z.device()) {
            host_penalty(z, term.clone())
        } else {
            term.formula(z)
        })
    }

    fn interaction(&self, z: Tensor<2>, mode: Mode) -> Option<Tensor<2>> {
        let term = self.pair_term(mode)?;
        Some(if supports_host_kernels(&z.device()) {
            host_penalty(z, Arc::new(term))
        } else {
            pair_interaction(self.layout.positions(z), term.radius, term.cutoff)
        })
    }

    /// Point agents on the CPU devices: ż = −∇ₓΦ and the integrands in two host operations
    /// ([`super::point_stage`]); otherwise the tensor formulas.
    fn rollout_stage(&self, t: f32, z: Tensor<2>, grad: Tensor<2>, mode: Mode) -> StageTerms {
        if self.scenario.agent_kind != AgentKind::Point || !supports_host_kernels(&z.device()) {
            return stage_formula(self, t, z, grad, mode);
        }
        let d = self.layout.state_dim();
        let obstacle = (!self.obstacles.is_empty())
            .then(|| self.obstacle_terms[mode_index(mode)].clone() as Arc<dyn SamplePenalty>);
        let interaction = self
            .pair_term(mode)
            .map(|term| Arc::new(term) as Arc<dyn SamplePenalty>);
        let stage = PointStage {
            obstacle,
            interaction,
            alpha_obstacle: self.multipliers.alpha[1],
            alpha_interaction: self.multipliers.alpha[2],
        };
        StageTerms {
            velocity: crate::ops::scaled_columns(grad.clone(), 0, d, -1.0),
            integrands: point_stage_integrands(z, grad, stage),
        }
    }

    fn starts_on_grid(&self) -> bool {
        self.scenario.starts_on_grid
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

/// The agents' positions (or whole agent states) as a state of `layout`: each position
/// followed by zeros up to the stride (a quadcopter level and at rest).
fn padded(positions: &[Vec<f32>], layout: AgentLayout) -> Vec<f32> {
    let mut x = vec![0.0; layout.state_dim()];
    for (i, p) in positions.iter().enumerate() {
        x[layout.offset(i)..][..p.len()].copy_from_slice(p);
    }
    x
}

/// `n` samples of `centre` with σ N(0, I) added to the agents' positions only, row-major
/// `[n, d]`. For point agents (the whole state is positions) this is [`sample_around`], draw
/// for draw.
fn sample_positions(
    centre: &[f32],
    layout: AgentLayout,
    std: f32,
    n: usize,
    rng: &mut ChaCha8Rng,
) -> Vec<f32> {
    if layout.stride == layout.dim {
        return sample_around(centre, std, n, rng);
    }
    let mut out = Vec::with_capacity(n * centre.len());
    for _ in 0..n {
        let mut x = centre.to_vec();
        for i in 0..layout.count {
            let p = &mut x[layout.offset(i)..][..layout.dim];
            let noise = sample_around(p, std, 1, rng);
            p.copy_from_slice(&noise);
        }
        out.extend(x);
    }
    out
}
