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
    /// The hills' means one after the other, `[hills, q]`, and 1/Σ_k `[q]`: the host form,
    /// read at every RK4 stage for every agent.
    means: Vec<f32>,
    inverse_variance: Vec<f32>,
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
        GaussianHills {
            hills,
            norm,
            means: centres.concat(),
            inverse_variance: variance.iter().map(|v| 1.0 / v).collect(),
        }
    }
}

impl Obstacle for GaussianHills {
    /// Σ_c N(p; μ_c, Σ), each density as in [`Gaussian::density`] but with the shared 1/Σ
    /// (as the tensor formula has it) and the means read from one array.
    fn agent_value(&self, p: &[f32], mut grad: Option<&mut [f32]>, _mode: Mode) -> f32 {
        let q = p.len();
        let inv = &self.inverse_variance[..q];
        let mut total = 0.0f32;
        for mu in self.means.chunks_exact(q) {
            let mut e = 0.0f32;
            for ((&pk, &mk), &ik) in p.iter().zip(mu).zip(inv) {
                let dk = pk - mk;
                e += dk * dk * ik;
            }
            let density = crate::fast_math::exp_nonpositive(e * -0.5) * self.norm;
            total += density;
            if let Some(g) = grad.as_deref_mut() {
                for (((gk, &pk), &mk), &ik) in g.iter_mut().zip(p).zip(mu).zip(inv) {
                    *gk -= density * (pk - mk) * ik;
                }
            }
        }
        total
    }

    fn agent_formula(&self, p: Tensor<3>, _mode: Mode) -> Tensor<3> {
        sum_formula(&self.hills, p)
    }

    fn hard_regions(&self) -> Vec<HardRegion> {
        Vec::new()
    }
}
