//! The corridor (paper Sec. V-B, reference `softcorridor`, SPEC §5.1): two agents in R² swap
//! sides through the gap between two Gaussian hills without colliding. d = 4.

use burn::tensor::Tensor;

use super::{Geometry, Mode, Multipliers, Problem, half_square_norm};
use crate::tensor_io::{matrix, row};

/// Agent radius r.
pub const RADIUS: f32 = 0.5;
/// Centres μ_k of the four obstacle Gaussians.
pub const OBSTACLE_CENTRES: [[f32; 2]; 4] = [[-2.5, 0.0], [2.5, 0.0], [-1.5, 0.0], [1.5, 0.0]];
/// The Gaussians' variance, the same in both coordinates.
pub const OBSTACLE_VARIANCE: f32 = 0.2;

/// The corridor problem.
#[derive(Debug, Clone)]
pub struct Corridor {
    x0: [f32; 4],
    y: [f32; 4],
    multipliers: Multipliers,
}

impl Corridor {
    /// The reference's defaults: α = (100, 10 000, 300), β = (0.02, 0.02, 0.02).
    pub fn default_multipliers() -> Multipliers {
        Multipliers {
            alpha: [100.0, 10_000.0, 300.0],
            beta: [0.02, 0.02, 0.02],
        }
    }

    pub fn new(multipliers: Multipliers) -> Self {
        Corridor {
            x0: [-2.0, -2.0, 2.0, -2.0],
            y: [2.0, 2.0, -2.0, 2.0],
            multipliers,
        }
    }

    /// The collision cut-off of W: 2.2 r in training, 2 r in evaluation.
    pub fn interaction_cutoff(mode: Mode) -> f32 {
        match mode {
            Mode::Train => 2.2 * RADIUS,
            Mode::Eval => 2.0 * RADIUS,
        }
    }
}

impl Default for Corridor {
    fn default() -> Self {
        Corridor::new(Corridor::default_multipliers())
    }
}

impl Problem for Corridor {
    fn name(&self) -> &str {
        "corridor"
    }
    fn state_dim(&self) -> usize {
        4
    }
    fn control_dim(&self) -> usize {
        4
    }
    fn initial_state(&self) -> &[f32] {
        &self.x0
    }
    fn target(&self) -> &[f32] {
        &self.y
    }
    fn initial_std(&self) -> f32 {
        1.0
    }
    fn multipliers(&self) -> Multipliers {
        self.multipliers
    }
    fn set_multipliers(&mut self, multipliers: Multipliers) {
        self.multipliers = multipliers;
    }

    fn is_autonomous(&self) -> bool {
        true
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

    /// Q(z) = Σ_agents Σ_k N(z_i; μ_k, diag(0.2, 0.2)); the same in both modes.
    fn obstacle(&self, z: Tensor<2>, _mode: Mode) -> Option<Tensor<2>> {
        let device = z.device();
        // Two-dimensional operations only (a broadcast over [n, agents, centres, 2] costs far
        // more on the CPU backends): z·pick repeats each agent's position once per centre, and
        // with 0/1 weights that product and the pairwise sum below are exact.
        let (pick, centres, pair_sum) = obstacle_matrices();
        let diff = z.matmul(matrix(pick, 4, 16, &device)) - row(&centres, &device); // [n, 16]
        let sq = (diff.clone() * diff).matmul(matrix(pair_sum, 16, 8, &device)); // [n, 8]
        let density = sq.mul_scalar(-0.5 / OBSTACLE_VARIANCE).exp();
        let norm = 1.0 / (2.0 * std::f32::consts::PI * OBSTACLE_VARIANCE);
        Some(density.sum_dim(1).mul_scalar(norm))
    }

    /// W(z) = exp(−|z₁ − z₂|²/(2r²)) when |z₁ − z₂| is below the mode's cut-off, else 0.
    fn interaction(&self, z: Tensor<2>, mode: Mode) -> Option<Tensor<2>> {
        // z₁ − z₂ as one exact product with ±1/0 weights instead of two slices and a difference.
        let minus = [1.0, 0.0, 0.0, 1.0, -1.0, 0.0, 0.0, -1.0];
        let diff = z.clone().matmul(matrix(minus.to_vec(), 4, 2, &z.device())); // [n, 2]
        let d2 = (diff.clone() * diff).sum_dim(1); // [n, 1]
        let cutoff = Self::interaction_cutoff(mode);
        let far = d2.clone().greater_equal_elem(cutoff * cutoff);
        let w = d2.mul_scalar(-0.5 / (RADIUS * RADIUS)).exp();
        Some(w.mask_fill(far, 0.0))
    }

    /// Two agents in R² of radius r; no hard obstacle (Q is a soft Gaussian cost), so the
    /// certificate's obstacle penetration is 0 by definition.
    fn geometry(&self) -> Option<Geometry> {
        Some(Geometry {
            agent_dim: 2,
            radius: RADIUS,
            boxes: Vec::new(),
        })
    }
}

/// The constants of [`Corridor::obstacle`]: `pick` `[4, 16]` with column 2(4a + k) + c equal to
/// coordinate c of agent a, the matching centres μ_k `[16]`, and `pair_sum` `[16, 8]` adding
/// the two coordinates of each (agent, centre) pair.
fn obstacle_matrices() -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let mut pick = vec![0.0; 4 * 16];
    let mut centres = vec![0.0; 16];
    let mut pair_sum = vec![0.0; 16 * 8];
    for agent in 0..2 {
        for (k, mu) in OBSTACLE_CENTRES.iter().enumerate() {
            let pair = 4 * agent + k;
            for c in 0..2 {
                pick[(2 * agent + c) * 16 + 2 * pair + c] = 1.0;
                centres[2 * pair + c] = mu[c];
                pair_sum[(2 * pair + c) * 8 + pair] = 1.0;
            }
        }
    }
    (pick, centres, pair_sum)
}

#[cfg(test)]
#[path = "corridor_tests.rs"]
mod tests;
