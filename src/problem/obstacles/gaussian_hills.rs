//! Soft Gaussian hills: Q_o(p) = Σ_c N(p; μ_c, Σ), the same in both modes (the corridor's
//! obstacle, SPEC §5.1). A cost, not a region: no hard region to certify.

use burn::tensor::Tensor;

use super::gaussian::{Gaussian, sum_formula};
use super::{HardRegion, Mode, Obstacle};

/// Hills of one shared diagonal covariance.
#[derive(Debug, Clone)]
pub struct GaussianHills {
    hills: Vec<Gaussian>,
    norm: f32,
}

impl GaussianHills {
    pub fn new(centres: &[Vec<f32>], variance: &[f32]) -> Self {
        let hills: Vec<Gaussian> = centres
            .iter()
            .map(|c| Gaussian {
                mean: c.clone(),
                variance: variance.to_vec(),
            })
            .collect();
        let norm = hills.first().map_or(1.0, Gaussian::normalisation);
        GaussianHills { hills, norm }
    }
}

impl Obstacle for GaussianHills {
    fn agent_value(&self, p: &[f32], mut grad: Option<&mut [f32]>, _mode: Mode) -> f32 {
        self.hills
            .iter()
            .map(|g| g.density(self.norm, p, grad.as_deref_mut()))
            .sum()
    }

    fn agent_formula(&self, p: Tensor<3>, _mode: Mode) -> Tensor<3> {
        sum_formula(&self.hills, p)
    }

    fn hard_regions(&self) -> Vec<HardRegion> {
        Vec::new()
    }
}
