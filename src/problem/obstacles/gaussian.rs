//! The normalised Gaussian density with diagonal covariance (SPEC §5),
//! N(p; μ, Σ) = exp(−½ Σ_k (p_k − μ_k)²/Σ_k) / ((2π)^{q/2} √(Π_k Σ_k)),
//! as a host function with its gradient and as a tensor formula. The obstacle kinds build on it.

use burn::tensor::Tensor;
use serde::{Deserialize, Serialize};

/// One Gaussian: its mean μ and diagonal covariance Σ (variances), both of the agents' dimension.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Gaussian {
    pub mean: Vec<f32>,
    pub variance: Vec<f32>,
}

impl Gaussian {
    /// 1/((2π)^{q/2} √(Π_k Σ_k)).
    pub fn normalisation(&self) -> f32 {
        let q = self.variance.len() as f32;
        1.0 / ((2.0 * std::f32::consts::PI).powf(q / 2.0)
            * self.variance.iter().product::<f32>().sqrt())
    }

    /// N(p; μ, Σ) for one point `p`; adds ∂N/∂p to `grad` when given.
    pub fn density(&self, norm: f32, p: &[f32], grad: Option<&mut [f32]>) -> f32 {
        // (p_k − μ_k)/Σ_k, kept for the gradient (agents are 2-D or 3-D; beyond 3 it is
        // recomputed), so that each coordinate costs one division.
        let mut scaled = [0.0f32; 3];
        let mut e = 0.0f32;
        for (k, ((&pk, &mk), &vk)) in p.iter().zip(&self.mean).zip(&self.variance).enumerate() {
            let dk = pk - mk;
            let sk = dk / vk;
            if let Some(slot) = scaled.get_mut(k) {
                *slot = sk;
            }
            e += dk * sk;
        }
        let density = neural_oc_kernels::math::exp_nonpositive(e * -0.5) * norm;
        if let Some(g) = grad {
            for (k, gk) in g.iter_mut().enumerate().take(p.len()) {
                let sk = scaled
                    .get(k)
                    .copied()
                    .unwrap_or_else(|| (p[k] - self.mean[k]) / self.variance[k]);
                *gk -= density * sk;
            }
        }
        density
    }

    /// N(p; μ, Σ) of every agent position.
    ///
    /// # Shapes
    /// - `p`: `[n, agents, q]`; returns `[n, agents, 1]`
    pub fn formula(&self, p: Tensor<3>) -> Tensor<3> {
        let device = p.device();
        let q = self.mean.len();
        let mu = Tensor::<1>::from_floats(self.mean.as_slice(), &device).reshape([1, 1, q]);
        let inv: Vec<f32> = self.variance.iter().map(|v| 1.0 / v).collect();
        let inv = Tensor::<1>::from_floats(inv.as_slice(), &device).reshape([1, 1, q]);
        let diff = p - mu; // [n, agents, q]
        (diff.clone() * diff * inv)
            .sum_dim(2)
            .mul_scalar(-0.5)
            .exp()
            .mul_scalar(self.normalisation())
    }
}

/// Σ_c N(p; μ_c, Σ_c) of every agent position.
///
/// # Shapes
/// - `p`: `[n, agents, q]`; returns `[n, agents, 1]`
pub fn sum_formula(gaussians: &[Gaussian], p: Tensor<3>) -> Tensor<3> {
    let [n, agents, _] = p.dims();
    gaussians
        .iter()
        .map(|g| g.formula(p.clone()))
        .reduce(|a, b| a + b)
        .unwrap_or_else(|| Tensor::zeros([n, agents, 1], &p.device()))
}
