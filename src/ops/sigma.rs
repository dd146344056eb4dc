//! σ(x) = log(eˣ + e⁻ˣ) as one host operation on the CPU devices, its reverse pass
//! x̄ = ȳ ⊙ tanh x from the tanh kept by the forward pass.

use std::sync::Arc;

use burn::tensor::Tensor;
use neural_oc_kernels::elementwise::{product, sigma_tanh};

use super::{HostOp, HostTensor, InputBar, OutputBar, Saved, apply, supports_host_kernels};

/// σ of every value; tanh kept for the reverse pass.
#[derive(Debug)]
struct Sigma;

impl HostOp for Sigma {
    fn forward(&self, inputs: Vec<HostTensor>, record: bool) -> (HostTensor, Option<Saved>) {
        let x = &inputs[0];
        let (s, tanh) = sigma_tanh(&x.values);
        let saved: Option<Saved> = record.then(|| Arc::new(tanh) as Saved);
        (HostTensor::new(s, x.shape.clone()), saved)
    }

    fn backward(&self, saved: &Saved, up: &OutputBar, _: &[bool]) -> Vec<Option<InputBar>> {
        let tanh = saved.downcast_ref::<Vec<f32>>().expect("tanh of the input");
        let up = up.host();
        let x_bar = HostTensor::new(product(&up.values, tanh), up.shape.clone());
        vec![Some(InputBar::Host(x_bar))]
    }
}

/// σ(x) of `x` `[n, k]` as one operation on the CPU devices, `formula` (the definition,
/// `value_fn::sigma`) elsewhere.
pub fn sigma(x: Tensor<2>, formula: fn(Tensor<2>) -> Tensor<2>) -> Tensor<2> {
    if !supports_host_kernels(&x.device()) {
        return formula(x);
    }
    apply(Arc::new(Sigma), vec![x])
}
