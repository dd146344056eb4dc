//! The swarm (paper Sec. V-D, reference `swarm50`, SPEC §5.2): 50 agents in R³ fly from their
//! starts to their targets around two box obstacles and each other. d = 150.
//!
//! f = u, L = ½|u|² + α₂Q + α₃W. Q is a plateau of 999 plus two Gaussians inside the boxes
//! (pushed out by r while training) and the indicator of the boxes in evaluation; W sums
//! exp(−d_ij²/(2r²)) over the unordered pairs closer than 3.2r (training) or 2r (evaluation).
//! On the CPU devices both run as host kernels with their own backward pass
//! ([`super::swarm_penalty`]); elsewhere as tensor formulas vectorised over the batch and the
//! agents: Q on `[n, 50, 3]` positions, W on the `[n, 50, 50]` matrix of squared distances.

use burn::tensor::{Bool, Tensor};
use rand_chacha::ChaCha8Rng;

use super::swarm_penalty::{Penalty, swarm_penalty};
use super::{AxisBox, Geometry, Mode, Multipliers, Problem, half_square_norm, sample_around};
use crate::host::supports_host_kernels;

/// The number of agents.
pub const AGENTS: usize = 50;
/// The dimension of one agent's position.
pub const AGENT_DIM: usize = 3;
/// Agent radius r.
pub const RADIUS: f32 = 0.1;
/// The standard deviation of ρ₀ = x₀ + 0.1 N(0, I) (the reference's `var0`).
pub const INITIAL_STD: f32 = 0.1;
/// The targets of agents 1–25; agents 26–50 aim at the same points shifted by [`TARGET_SHIFT`].
pub const TARGETS: [[f32; 3]; 25] = [
    [-2.0, 2.0, 6.0],
    [-1.0, 2.0, 6.0],
    [0.0, 2.0, 6.0],
    [1.0, 2.0, 6.0],
    [2.0, 2.0, 6.0],
    [3.0, 2.0, 6.0],
    [4.0, 2.0, 6.0],
    [-2.5, 3.0, 7.0],
    [-1.5, 3.0, 7.0],
    [-0.5, 3.0, 7.0],
    [0.5, 3.0, 7.0],
    [1.5, 3.0, 7.0],
    [2.5, 3.0, 7.0],
    [3.5, 3.0, 7.0],
    [-2.0, 4.0, 8.0],
    [-1.0, 4.0, 8.0],
    [0.0, 4.0, 8.0],
    [1.0, 4.0, 8.0],
    [2.0, 4.0, 8.0],
    [3.0, 4.0, 8.0],
    [4.0, 4.0, 8.0],
    [-2.0, 3.0, 5.0],
    [-1.0, 3.0, 5.0],
    [1.0, 3.0, 5.0],
    [2.0, 3.0, 5.0],
];
/// The shift from the targets of agents 1–25 to those of agents 26–50.
pub const TARGET_SHIFT: [f32; 3] = [0.0, -0.5, -3.0];
/// The obstacles B₁ = {−2 < p_x < 2, −0.5 < p_y < 0.5, p_z < 7} and
/// B₂ = {2 < p_x < 4, −1 < p_y < 1, p_z < 4} (no floor), as in evaluation.
pub const BOXES: [AxisBox; 2] = [
    AxisBox {
        lo: [-2.0, -0.5, f32::NEG_INFINITY],
        hi: [2.0, 0.5, 7.0],
    },
    AxisBox {
        lo: [2.0, -1.0, f32::NEG_INFINITY],
        hi: [4.0, 1.0, 4.0],
    },
];
/// The means of the two Gaussians of the training obstacle.
pub const GAUSSIAN_MEANS: [[f32; 3]; 2] = [[0.0, 0.0, 2.0], [2.5, 0.0, 2.0]];
/// Their diagonal covariances.
pub const GAUSSIAN_VARIANCES: [[f32; 3]; 2] = [[9.0, 3.0, 9.0], [9.0, 3.0, 3.0]];
/// The plateau added to the Gaussians inside the training obstacle.
pub const PLATEAU: f32 = 999.0;

/// The swarm problem.
#[derive(Debug, Clone)]
pub struct Swarm {
    x0: Vec<f32>,
    y: Vec<f32>,
    multipliers: Multipliers,
}

impl Swarm {
    /// The reference's defaults: α = (1800, 1e7, 25 000), β = (2, 1, 3).
    pub fn default_multipliers() -> Multipliers {
        Multipliers {
            alpha: [1800.0, 1e7, 25_000.0],
            beta: [2.0, 1.0, 3.0],
        }
    }

    pub fn new(multipliers: Multipliers) -> Self {
        let shifted = TARGETS.map(|t| [0, 1, 2].map(|k| t[k] + TARGET_SHIFT[k]));
        let y: Vec<f32> = TARGETS.iter().chain(&shifted).flatten().copied().collect();
        // Start of agent i: (y_i,x, −y_i,y, 10 − y_i,z).
        let x0 = y
            .chunks(AGENT_DIM)
            .flat_map(|t| [t[0], -t[1], 10.0 - t[2]])
            .collect();
        Swarm { x0, y, multipliers }
    }

    /// The collision cut-off of W: 3.2 r in training, 2 r in evaluation.
    pub fn interaction_cutoff(mode: Mode) -> f32 {
        match mode {
            Mode::Train => 3.2 * RADIUS,
            Mode::Eval => 2.0 * RADIUS,
        }
    }

    /// The obstacle boxes of a mode: each face pushed out by r in training.
    pub fn obstacle_boxes(mode: Mode) -> [AxisBox; 2] {
        match mode {
            Mode::Train => BOXES.map(|b| b.inflated(RADIUS)),
            Mode::Eval => BOXES,
        }
    }
}

impl Default for Swarm {
    fn default() -> Self {
        Swarm::new(Swarm::default_multipliers())
    }
}

/// Which agents lie strictly inside one of `boxes`.
///
/// # Shapes
/// - `p`: `[n, agents, 3]`; returns `[n, agents, 1]`
fn inside_any(p: Tensor<3>, boxes: &[AxisBox]) -> Tensor<3, Bool> {
    let coord = |k: usize| p.clone().narrow(2, k, 1); // [n, agents, 1]
    let mut any: Option<Tensor<3, Bool>> = None;
    for b in boxes {
        let mut inside: Option<Tensor<3, Bool>> = None;
        for k in 0..AGENT_DIM {
            let mut faces = Vec::new();
            if b.lo[k].is_finite() {
                faces.push(coord(k).greater_elem(b.lo[k]));
            }
            if b.hi[k].is_finite() {
                faces.push(coord(k).lower_elem(b.hi[k]));
            }
            for face in faces {
                inside = Some(match inside {
                    None => face,
                    Some(m) => m.bool_and(face),
                });
            }
        }
        if let Some(inside) = inside {
            any = Some(match any {
                None => inside,
                Some(m) => m.bool_or(inside),
            });
        }
    }
    any.unwrap_or_else(|| coord(0).greater_elem(f32::INFINITY))
}

/// The normalised Gaussian densities N(p; μ, Σ) of the training obstacle, summed.
///
/// # Shapes
/// - `p`: `[n, agents, 3]`; returns `[n, agents, 1]`
fn obstacle_gaussians(p: Tensor<3>) -> Tensor<3> {
    let device = p.device();
    let mut total: Option<Tensor<3>> = None;
    for (mu, var) in GAUSSIAN_MEANS.iter().zip(&GAUSSIAN_VARIANCES) {
        let mu = Tensor::<1>::from_floats(mu.as_slice(), &device).reshape([1, 1, 3]);
        let inv = var.map(|v| 1.0 / v);
        let inv = Tensor::<1>::from_floats(inv.as_slice(), &device).reshape([1, 1, 3]);
        let diff = p.clone() - mu; // [n, agents, 3]
        let norm =
            1.0 / ((2.0 * std::f32::consts::PI).powf(1.5) * var.iter().product::<f32>().sqrt());
        let density = (diff.clone() * diff * inv)
            .sum_dim(2)
            .mul_scalar(-0.5)
            .exp()
            .mul_scalar(norm); // [n, agents, 1]
        total = Some(match total {
            None => density,
            Some(t) => t + density,
        });
    }
    total.expect("two Gaussians")
}

/// Q(z) of a mode as tensor operations (the devices without the host kernel use it).
///
/// # Shapes
/// - `z`: `[n, 150]`; returns `[n, 1]`
pub fn obstacle_formula(z: Tensor<2>, mode: Mode) -> Tensor<2> {
    let n = z.dims()[0];
    let p = z.reshape([n, AGENTS, AGENT_DIM]);
    let inside = inside_any(p.clone(), &Swarm::obstacle_boxes(mode)); // [n, agents, 1]
    let q = match mode {
        Mode::Train => obstacle_gaussians(p)
            .add_scalar(PLATEAU)
            .mask_fill(inside.bool_not(), 0.0),
        Mode::Eval => inside.float(),
    };
    q.reshape([n, AGENTS]).sum_dim(1)
}

/// The squared distances |p_i − p_j|² between all agents of each sample.
///
/// The value comes from the differences p_i − p_j (to f32 rounding of d² itself); the
/// derivative from the Gram form |q_i|² + |q_j|² − 2 q_i·q_j, whose graph keeps only the
/// `[n, agents, k]` positions instead of the `[n, agents, agents, k]` differences: the result is
/// gram + (exact − gram) with the bracket outside the autodiff graph. The Gram form alone
/// loses ~1e-7 × |q|² to cancellation (a 1e-3 relative error in d² for agents 0.05 apart at 4
/// from the centre); its derivative 2(q_i − q_j) only loses ~1e-7 × |q|/d relative. The Gram
/// form uses positions centred on the sample's mean, q = p − p̄, p̄ a constant for autodiff
/// (d² does not depend on a common shift, so the derivative through p̄ is 0 anyway).
///
/// # Shapes
/// - `p`: `[n, agents, k]`; returns `[n, agents, agents]`
pub fn pairwise_square_distances(p: Tensor<3>) -> Tensor<3> {
    let [n, agents, k] = p.dims();
    let fixed = p.clone().detach();
    let diff = fixed.clone().reshape([n, agents, 1, k]) - fixed.reshape([n, 1, agents, k]);
    let exact = (diff.clone() * diff)
        .sum_dim(3)
        .reshape([n, agents, agents]);
    let centre = p.clone().mean_dim(1).detach(); // [n, 1, k]
    let q = p - centre;
    let sq = (q.clone() * q.clone()).sum_dim(2); // [n, agents, 1]
    let cross = q.clone().matmul(q.swap_dims(1, 2)); // [n, agents, agents]
    let gram = sq.clone() + sq.swap_dims(1, 2) - cross.mul_scalar(2.0);
    gram.clone() + (exact - gram.detach())
}

/// W = Σ_{i<j, d_ij < cutoff} exp(−d_ij²/(2r²)) for each sample.
///
/// # Shapes
/// - `p`: `[n, agents, k]`; returns `[n, 1]`
pub fn pair_interaction(p: Tensor<3>, radius: f32, cutoff: f32) -> Tensor<2> {
    let [n, agents, _] = p.dims();
    let d2 = pairwise_square_distances(p);
    let far = d2.clone().greater_equal_elem(cutoff * cutoff);
    let w = d2
        .mul_scalar(-0.5 / (radius * radius))
        .exp()
        .mask_fill(far, 0.0)
        .triu(1); // unordered pairs i < j
    w.reshape([n, agents * agents]).sum_dim(1)
}

impl Problem for Swarm {
    fn name(&self) -> &str {
        "swarm50"
    }
    fn state_dim(&self) -> usize {
        AGENTS * AGENT_DIM
    }
    fn control_dim(&self) -> usize {
        AGENTS * AGENT_DIM
    }
    fn initial_state(&self) -> &[f32] {
        &self.x0
    }
    fn target(&self) -> &[f32] {
        &self.y
    }
    fn initial_std(&self) -> f32 {
        INITIAL_STD
    }
    fn multipliers(&self) -> Multipliers {
        self.multipliers
    }
    fn set_multipliers(&mut self, multipliers: Multipliers) {
        self.multipliers = multipliers;
    }

    /// The first training batch, as the reference draws it: the first ⌈n/2⌉ samples around x₀,
    /// the other ⌊n/2⌋ around the targets y; every other batch around x₀.
    fn sample_initial_states(&self, n: usize, rng: &mut ChaCha8Rng, first_batch: bool) -> Vec<f32> {
        if !first_batch {
            return sample_around(&self.x0, INITIAL_STD, n, rng);
        }
        let around_targets = n / 2;
        let mut out = sample_around(&self.x0, INITIAL_STD, n - around_targets, rng);
        out.extend(sample_around(&self.y, INITIAL_STD, around_targets, rng));
        out
    }

    fn dynamics(&self, _t: f32, _z: Tensor<2>, u: Tensor<2>) -> Tensor<2> {
        u
    }

    fn control_cost(&self, _t: f32, _z: Tensor<2>, u: Tensor<2>) -> Tensor<2> {
        half_square_norm(u)
    }

    fn feedback_control(&self, _t: f32, _z: Tensor<2>, p: Tensor<2>) -> Tensor<2> {
        -p
    }

    /// Q = Σ_i Q_i: in training 999 plus the two Gaussians inside the inflated boxes, in
    /// evaluation the indicator of the boxes.
    fn obstacle(&self, z: Tensor<2>, mode: Mode) -> Option<Tensor<2>> {
        let boxes = Swarm::obstacle_boxes(mode);
        Some(if supports_host_kernels(&z.device()) {
            let kind = match mode {
                Mode::Train => Penalty::ObstacleTrain(boxes),
                Mode::Eval => Penalty::ObstacleEval(boxes),
            };
            swarm_penalty(z, kind)
        } else {
            obstacle_formula(z, mode)
        })
    }

    /// W = Σ_{i<j} exp(−d_ij²/(2r²)) over the pairs closer than the mode's cut-off.
    fn interaction(&self, z: Tensor<2>, mode: Mode) -> Option<Tensor<2>> {
        let cutoff = Swarm::interaction_cutoff(mode);
        Some(if supports_host_kernels(&z.device()) {
            swarm_penalty(
                z,
                Penalty::Interaction {
                    radius: RADIUS,
                    cutoff,
                },
            )
        } else {
            let n = z.dims()[0];
            pair_interaction(z.reshape([n, AGENTS, AGENT_DIM]), RADIUS, cutoff)
        })
    }

    fn geometry(&self) -> Option<Geometry> {
        Some(Geometry {
            agent_dim: AGENT_DIM,
            radius: RADIUS,
            boxes: BOXES.to_vec(),
        })
    }
}

#[cfg(test)]
#[path = "swarm_tests.rs"]
mod tests;
