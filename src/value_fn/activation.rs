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
