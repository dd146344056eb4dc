//! Optimal control problems (SPEC §2 and §5).
//!
//! A problem is a control-affine system f = a(t, x) + B(t, x)u with the running cost
//! L = ½uᵀRu + ℓ(t, x) + α₂Q + α₃W and the terminal cost G ([`dynamics`]); the optimal control
//! u* = −R⁻¹Bᵀp, the Hamiltonian H and the closed-loop dynamics ż = f(t, z, u*) = −∇ₚH follow
//! generically, so no problem writes its own u*, and the neural rollout and the baseline share
//! one copy of the dynamics and costs. The multi-agent problems are data ([`scenario`]): typed
//! obstacle terms ([`obstacles`]) and one interaction term ([`interaction`]), evaluated on the
//! CPU by one host kernel ([`penalty_kernel`]).

pub mod dynamics;
pub mod geometry;
pub mod interaction;
mod lq;
pub mod multi_agent;
pub(crate) mod multipliers;
pub mod obstacles;
pub mod penalty_kernel;
pub mod point_stage;
pub mod registry;
pub mod scenario;

pub use dynamics::ControlAffine;
pub use geometry::{AgentLayout, AxisBox, Geometry, HardRegion};
pub use lq::LinearQuadratic;
pub use multi_agent::MultiAgent;
pub use multipliers::Multipliers;
pub use registry::{ProblemSpec, build_problem, named_problem};
pub use scenario::{AgentKind, ProblemSection, ShockSpec, problem_names};

use burn::tensor::Tensor;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::stage::{StageTerms, split_gradient};

/// Training mode uses slightly inflated radii in some penalties; evaluation mode the true ones.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    Train,
    Eval,
}

/// The closed-loop quantities at one time for a batch of states.
pub struct ClosedLoop {
    /// u* = u*(t, z, p), `[n, control_dim]`.
    pub control: Tensor<2>,
    /// ż = f(t, z, u*) = −∇ₚH, `[n, d]`.
    pub velocity: Tensor<2>,
    /// L(t, z, u*), `[n, 1]`.
    pub running_cost: Tensor<2>,
    /// H(t, z, p), `[n, 1]`.
    pub hamiltonian: Tensor<2>,
    /// Q(z), `[n, 1]`, when the problem has an obstacle.
    pub obstacle: Option<Tensor<2>>,
    /// W(z), `[n, 1]`, when the problem has an interaction term.
    pub interaction: Option<Tensor<2>>,
}

/// A rollout stage by the tensor formulas of [`Problem::closed_loop`]: the definition, which
/// every problem's [`Problem::rollout_stage`] computes.
///
/// # Shapes
/// - `z`: `[n, d]`, `grad`: ∇ₛΦ `[n, d+1]` = (∇ₓΦ, ∂ₜΦ)
pub fn stage_formula<P: Problem + ?Sized>(
    problem: &P,
    t: f32,
    z: Tensor<2>,
    grad: Tensor<2>,
    mode: Mode,
) -> StageTerms {
    let d = problem.state_dim();
    let n = z.dims()[0];
    let (p, dt_phi) = split_gradient(grad, d);
    let device = z.device();
    let cl = problem.closed_loop(t, z, p, mode);
    let zeros = || Tensor::<2>::zeros([n, 1], &device);
    let hjt = (dt_phi - cl.hamiltonian).abs();
    let q = cl.obstacle.unwrap_or_else(zeros);
    let w = cl.interaction.unwrap_or_else(zeros);
    StageTerms {
        velocity: cl.velocity,
        integrands: Tensor::cat(vec![cl.running_cost, hjt, q, w], 1),
    }
}

/// An optimal control problem on [0, T], T = 1.
pub trait Problem: Send + Sync + std::fmt::Debug {
    /// The problem's name, as in configs (`corridor`, `swarm50`, …).
    fn name(&self) -> &str;

    /// The control-affine system ẋ = a + Bu with its control cost ½uᵀRu + ℓ.
    fn system(&self) -> &dyn ControlAffine;

    /// State dimension d.
    fn state_dim(&self) -> usize {
        self.system().state_dim()
    }

    /// Control dimension.
    fn control_dim(&self) -> usize {
        self.system().control_dim()
    }

    /// The nominal initial state x₀, length d.
    fn initial_state(&self) -> &[f32];

    /// The target y of the terminal cost, length d.
    fn target(&self) -> &[f32];

    /// The standard deviation of ρ₀ = x₀ + σ₀ N(0, I).
    fn initial_std(&self) -> f32;

    /// The multipliers α, β.
    fn multipliers(&self) -> Multipliers;

    /// Replaces the multipliers (the switch of SPEC §4).
    fn set_multipliers(&mut self, multipliers: Multipliers);

    /// The shocks the `compare` table applies (none unless the problem names some).
    fn shocks(&self) -> Vec<ShockSpec> {
        Vec::new()
    }

    /// `n` samples of ρ₀, row-major `[n, d]`. `first_batch` is true for the first training
    /// batch, which some problems draw differently (the swarm).
    fn sample_initial_states(&self, n: usize, rng: &mut ChaCha8Rng, first_batch: bool) -> Vec<f32> {
        let _ = first_batch;
        sample_around(self.initial_state(), self.initial_std(), n, rng)
    }

    /// The dynamics f(t, z, u) = a(t, z) + B(t, z)u.
    ///
    /// # Shapes
    /// - `z`: `[n, d]`, `u`: `[n, control_dim]`; returns `[n, d]`
    fn dynamics(&self, t: f32, z: Tensor<2>, u: Tensor<2>) -> Tensor<2> {
        dynamics::velocity(self.system(), t, z, u)
    }

    /// Whether f and L do not depend on t. Then the baseline evaluates L on its whole time
    /// grid in one call (rows of different times) instead of one call per step, for speed (see
    /// `docs/performance.md`, "Figures that were in code comments").
    fn is_autonomous(&self) -> bool {
        self.system().is_autonomous()
    }

    /// The control-dependent part of L, ½uᵀRu.
    ///
    /// # Shapes
    /// - `z`: `[n, d]`, `u`: `[n, control_dim]`; returns `[n, 1]`
    fn control_cost(&self, _t: f32, _z: Tensor<2>, u: Tensor<2>) -> Tensor<2> {
        dynamics::control_cost(self.system(), u)
    }

    /// The optimal control u*(t, z, p) = −R⁻¹B(t, z)ᵀp = argmax_u {−p·f(t, z, u) − L(t, z, u)}.
    ///
    /// # Shapes
    /// - `z`, `p`: `[n, d]`; returns `[n, control_dim]`
    fn feedback_control(&self, t: f32, z: Tensor<2>, p: Tensor<2>) -> Tensor<2> {
        dynamics::optimal_control(self.system(), t, z, p)
    }

    /// The obstacle term Q(z), `[n, d]` → `[n, 1]`, or `None` when there is no obstacle.
    fn obstacle(&self, z: Tensor<2>, mode: Mode) -> Option<Tensor<2>> {
        let _ = (z, mode);
        None
    }

    /// The interaction term W(z), `[n, d]` → `[n, 1]`, or `None` when there is none.
    fn interaction(&self, z: Tensor<2>, mode: Mode) -> Option<Tensor<2>> {
        let _ = (z, mode);
        None
    }

    /// The agents' layout, radius and hard obstacles, for the collision certificate; `None`
    /// for problems whose state is not a stack of agent positions.
    fn geometry(&self) -> Option<Geometry> {
        None
    }

    /// Whether the agents start as a block on a grid (the scenarios' `grid` generator), each
    /// column of it along the direction of travel: the figures colour such agents by column.
    fn starts_on_grid(&self) -> bool {
        false
    }

    /// The running cost L(t, z, u) = ½uᵀRu + ℓ(t, z) + α₂Q(z) + α₃W(z), with Q and W.
    ///
    /// # Shapes
    /// - `z`: `[n, d]`, `u`: `[n, control_dim]`; returns `[n, 1]` and Q, W `[n, 1]`
    fn running_cost(
        &self,
        t: f32,
        z: Tensor<2>,
        u: Tensor<2>,
        mode: Mode,
    ) -> (Tensor<2>, Option<Tensor<2>>, Option<Tensor<2>>) {
        let alpha = self.multipliers().alpha;
        let mut cost = self.control_cost(t, z.clone(), u);
        if let Some(l) = self.system().state_cost(t, z.clone()) {
            cost = cost + l;
        }
        let q = self.obstacle(z.clone(), mode);
        let w = self.interaction(z, mode);
        if let Some(q) = &q {
            cost = cost + q.clone().mul_scalar(alpha[1]);
        }
        if let Some(w) = &w {
            cost = cost + w.clone().mul_scalar(alpha[2]);
        }
        (cost, q, w)
    }

    /// Everything the rollout needs at one time: u*, ż = f(t, z, u*), L, and
    /// H(t, z, p) = −p·f(t, z, u*) − L(t, z, u*).
    ///
    /// # Shapes
    /// - `z`, `p`: `[n, d]`
    fn closed_loop(&self, t: f32, z: Tensor<2>, p: Tensor<2>, mode: Mode) -> ClosedLoop {
        let u = self.feedback_control(t, z.clone(), p.clone());
        let velocity = self.dynamics(t, z.clone(), u.clone());
        let (running_cost, obstacle, interaction) = self.running_cost(t, z, u.clone(), mode);
        let hamiltonian = -(p * velocity.clone()).sum_dim(1) - running_cost.clone();
        ClosedLoop {
            control: u,
            velocity,
            running_cost,
            hamiltonian,
            obstacle,
            interaction,
        }
    }

    /// One RK4 stage of the rollout from the states and ∇ₛΦ there: [`stage_formula`], which a
    /// problem may compute another way (the point agents' host operation) as long as the
    /// numbers are the same.
    ///
    /// # Shapes
    /// - `z`: `[n, d]`, `grad`: ∇ₛΦ `[n, d+1]`
    fn rollout_stage(&self, t: f32, z: Tensor<2>, grad: Tensor<2>, mode: Mode) -> StageTerms {
        stage_formula(self, t, z, grad, mode)
    }

    /// G(z) = (α₁/2)|z − y|², `[n, d]` → `[n, 1]`.
    fn terminal_cost(&self, z: Tensor<2>) -> Tensor<2> {
        let r = self.terminal_residual(z);
        (r.clone() * r)
            .sum_dim(1)
            .mul_scalar(0.5 * self.multipliers().alpha[0])
    }

    /// ∇G(z) = α₁(z − y), `[n, d]` → `[n, d]`.
    fn terminal_gradient(&self, z: Tensor<2>) -> Tensor<2> {
        self.terminal_residual(z)
            .mul_scalar(self.multipliers().alpha[0])
    }

    /// z − y, `[n, d]` → `[n, d]`.
    fn terminal_residual(&self, z: Tensor<2>) -> Tensor<2> {
        let y = crate::tensor_io::row(self.target(), &z.device());
        z - y
    }
}

/// `n` samples of `center + std · N(0, I)`, row-major `[n, center.len()]`.
pub fn sample_around(center: &[f32], std: f32, n: usize, rng: &mut ChaCha8Rng) -> Vec<f32> {
    let mut out = Vec::with_capacity(n * center.len());
    for _ in 0..n {
        for &c in center {
            let e: f32 = rng.sample(StandardNormal);
            out.push(c + std * e);
        }
    }
    out
}

/// ½|u|² row-wise, `[n, k]` → `[n, 1]`.
pub fn half_square_norm(u: Tensor<2>) -> Tensor<2> {
    (u.clone() * u).sum_dim(1).mul_scalar(0.5)
}

#[cfg(test)]
pub(crate) mod tests;
