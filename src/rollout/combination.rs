//! RK4's linear combinations as single operations on the CPU devices.
//!
//! A step forms three stage states z + c·k and two updates x + (h/6)(k₁ + 2k₂ + 2k₃ + k₄) (the
//! state, and the integrals added to their running totals), or in evaluation the increments
//! (h/6)(k₁ + 2k₂ + 2k₃ + k₄) alone, added to compensated sums: as tensor operations that is
//! eighteen small operations per step, each with its autodiff node, for arrays as small as the
//! corridor's `[n, 4]`. Here each combination is one operation whose reverse pass hands every
//! input its weight times the incoming gradient. Other devices use the tensor formulas.

use std::sync::Arc;

use burn::tensor::Tensor;

use crate::ops::{HostOp, HostTensor, InputBar, OutputBar, Saved, apply, supports_host_kernels};

/// Σᵢ wᵢ xᵢ of equally shaped row-major arrays.
fn weighted_sum(terms: &[&[f32]], weights: &[f32]) -> Vec<f32> {
    let mut out = terms[0].to_vec();
    if weights[0] != 1.0 {
        out.iter_mut().for_each(|v| *v *= weights[0]);
    }
    for (x, &w) in terms.iter().zip(weights).skip(1) {
        out.iter_mut().zip(x.iter()).for_each(|(o, &v)| *o += w * v);
    }
    out
}

/// Σᵢ wᵢ xᵢ of equally shaped inputs, with the weights wᵢ; the reverse pass hands each input
/// wᵢ times the incoming gradient.
#[derive(Debug)]
struct WeightedSum(Vec<f32>);

impl HostOp for WeightedSum {
    fn forward(&self, inputs: Vec<HostTensor>, record: bool) -> (HostTensor, Option<Saved>) {
        let terms: Vec<&[f32]> = inputs.iter().map(|x| x.values.as_slice()).collect();
        let out = HostTensor::new(weighted_sum(&terms, &self.0), inputs[0].shape.clone());
        (out, record.then(|| Arc::new(()) as Saved))
    }

    fn backward(&self, _: &Saved, _: &OutputBar, _: &[bool]) -> Vec<Option<InputBar>> {
        self.0.iter().map(|&w| Some(InputBar::Scaled(w))).collect()
    }
}

/// x + c·y.
///
/// # Shapes
/// - `x`, `y`: `[n, k]`; returns `[n, k]`
pub fn axpy(x: Tensor<2>, y: Tensor<2>, c: f32) -> Tensor<2> {
    if !supports_host_kernels(&x.device()) {
        return x + y.mul_scalar(c);
    }
    apply(Arc::new(WeightedSum(vec![1.0, c])), vec![x, y])
}

/// RK4's update x + (h/6)(k₁ + 2k₂ + 2k₃ + k₄).
///
/// # Shapes
/// - `x`, each `k`: `[n, k]`; returns `[n, k]`
pub fn rk4_update(x: Tensor<2>, k: [Tensor<2>; 4], h: f32) -> Tensor<2> {
    let [k1, k2, k3, k4] = k;
    if !supports_host_kernels(&x.device()) {
        return x + (k1 + (k2 + k3).mul_scalar(2.0) + k4).mul_scalar(h / 6.0);
    }
    let (sixth, third) = (h / 6.0, h / 3.0);
    let weights = vec![1.0, sixth, third, third, sixth];
    apply(Arc::new(WeightedSum(weights)), vec![x, k1, k2, k3, k4])
}

/// RK4's increment (h/6)(k₁ + 2k₂ + 2k₃ + k₄).
///
/// # Shapes
/// - each `k`: `[n, k]`; returns `[n, k]`
pub fn rk4_increment(k: [Tensor<2>; 4], h: f32) -> Tensor<2> {
    let [k1, k2, k3, k4] = k;
    if !supports_host_kernels(&k1.device()) {
        return (k1 + (k2 + k3).mul_scalar(2.0) + k4).mul_scalar(h / 6.0);
    }
    let (sixth, third) = (h / 6.0, h / 3.0);
    let weights = vec![sixth, third, third, sixth];
    apply(Arc::new(WeightedSum(weights)), vec![k1, k2, k3, k4])
}

#[cfg(test)]
mod tests;
