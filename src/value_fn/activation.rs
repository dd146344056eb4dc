//! The activation σ(x) = log(eˣ + e⁻ˣ) and its derivative.

use burn::tensor::Tensor;

/// σ(x) = log(eˣ + e⁻ˣ), evaluated stably as |x| + log(1 + e^{−2|x|}) (finite for any |x|).
pub fn sigma<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    let abs = x.abs();
    abs.clone() + abs.mul_scalar(-2.0).exp().log1p()
}

/// σ′(x) = tanh(x).
pub fn sigma_prime<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    x.tanh()
}

/// σ(x) as one operation on the CPU devices (the host kernel's σ, and tanh kept for the
/// reverse pass x̄ = ȳ ⊙ tanh x; [`crate::ops::sigma`]), the formula [`sigma`] elsewhere. For
/// Φ's value where nothing needs the formula's own autodiff graph: the final time of a
/// rollout, whose ∇Φ already comes from the host kernel.
pub fn sigma_fused(x: Tensor<2>) -> Tensor<2> {
    crate::ops::sigma::sigma(x, sigma)
}
