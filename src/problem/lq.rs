//! A linear-quadratic problem with a closed-form value function: the oracle that tests the
//! whole method end to end.
//!
//! f = u, L = ½|u|², G = (α₁/2)|x − y|², T = 1. Then
//! Φ(x, t) = α₁|x − y|² / (2(1 + α₁(T − t))) and the optimal cost from x₀ is
//! α₁|x₀ − y|² / (2(1 + α₁T)).

use super::dynamics::{ControlAffine, Integrator};
use super::{Multipliers, Problem};

/// The LQ oracle problem.
#[derive(Debug, Clone)]
pub struct LinearQuadratic {
    system: Integrator,
    x0: Vec<f32>,
    y: Vec<f32>,
    std: f32,
    multipliers: Multipliers,
}

impl LinearQuadratic {
    /// An LQ problem in dimension `d` from x₀ = (−1, …) to y = (1, …), ρ₀ = x₀ + 0.5 N(0, I).
    pub fn new(d: usize, multipliers: Multipliers) -> Self {
        LinearQuadratic {
            system: Integrator::new(d),
            x0: vec![-1.0; d],
            y: vec![1.0; d],
            std: 0.5,
            multipliers,
        }
    }

    /// The defaults: α₁ = 10, no obstacle or interaction, β = (0.1, 0.1, 0.1).
    pub fn default_multipliers() -> Multipliers {
        Multipliers {
            alpha: [10.0, 0.0, 0.0],
            beta: [0.1, 0.1, 0.1],
        }
    }

    /// The exact Φ(x, t) = α₁|x − y|² / (2(1 + α₁(1 − t))).
    pub fn exact_value(&self, x: &[f32], t: f32) -> f64 {
        let a = self.multipliers.alpha[0] as f64;
        let r2: f64 = x
            .iter()
            .zip(&self.y)
            .map(|(&xi, &yi)| ((xi - yi) as f64).powi(2))
            .sum();
        a * r2 / (2.0 * (1.0 + a * (1.0 - t as f64)))
    }
}

impl Problem for LinearQuadratic {
    fn name(&self) -> &str {
        "lq"
    }
    fn system(&self) -> &dyn ControlAffine {
        &self.system
    }
    fn initial_state(&self) -> &[f32] {
        &self.x0
    }
    fn target(&self) -> &[f32] {
        &self.y
    }
    fn initial_std(&self) -> f32 {
        self.std
    }
    fn multipliers(&self) -> Multipliers {
        self.multipliers
    }
    fn set_multipliers(&mut self, multipliers: Multipliers) {
        self.multipliers = multipliers;
    }
}
