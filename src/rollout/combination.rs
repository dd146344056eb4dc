//! RK4's linear combinations as single operations on the CPU devices.
//!
//! A step forms three stage states z + c·k and two updates x + (h/6)(k₁ + 2k₂ + 2k₃ + k₄) (the
//! state, and the integrals added to their running totals): as tensor operations that is
//! eighteen small operations per step, each with its autodiff node, for arrays as small as the
//! corridor's `[n, 4]`. Here each combination is one operation whose reverse pass hands every
//! input its weight times the incoming gradient. Other devices use the tensor formulas.

// burn-ndarray is deprecated upstream, but it is this crate's default device.
#![allow(deprecated)]

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, Backend, TensorMetadata, backend_extension};
use burn::tensor::{Tensor, TensorData};

use crate::host::{host_values, supports_host_kernels};

/// Σᵢ wᵢ xᵢ of equally shaped tensors of a CPU backend, computed on the host.
fn host_weighted_sum<B: Backend, const N: usize>(
    terms: [&FloatTensor<B>; N],
    weights: [f32; N],
) -> FloatTensor<B> {
    let (shape, device) = (terms[0].shape(), terms[0].device());
    let values = terms.map(|x| host_values::<B>(x.clone()));
    B::float_from_data(
        TensorData::new(weighted_sum(&values, &weights), shape),
        &device,
    )
}

/// Σᵢ wᵢ xᵢ of equally shaped row-major arrays.
fn weighted_sum(terms: &[Vec<f32>], weights: &[f32]) -> Vec<f32> {
    let mut out = terms[0].clone();
    if weights[0] != 1.0 {
        out.iter_mut().for_each(|v| *v *= weights[0]);
    }
    for (x, &w) in terms.iter().zip(weights).skip(1) {
        out.iter_mut().zip(x).for_each(|(o, &v)| *o += w * v);
    }
    out
}

/// The linear combinations as operations on a backend.
#[backend_extension(
    NdArray: cfg(feature = "ndarray"),
    Flex: cfg(feature = "flex"),
    Autodiff
)]
pub trait CombinationOps: Backend {
    /// x + c·y.
    fn axpy(x: FloatTensor<Self>, y: FloatTensor<Self>, c: f32) -> FloatTensor<Self> {
        host_weighted_sum::<Self, 2>([&x, &y], [1.0, c])
    }

    /// x + w₁k₁ + w₂k₂ + w₃k₃ + w₄k₄.
    fn update(
        x: FloatTensor<Self>,
        k1: FloatTensor<Self>,
        k2: FloatTensor<Self>,
        k3: FloatTensor<Self>,
        k4: FloatTensor<Self>,
        w: [f32; 4],
    ) -> FloatTensor<Self> {
        host_weighted_sum::<Self, 5>([&x, &k1, &k2, &k3, &k4], [1.0, w[0], w[1], w[2], w[3]])
    }
}

#[cfg(feature = "ndarray")]
impl CombinationOps for burn::backend::NdArray {}

#[cfg(feature = "flex")]
impl CombinationOps for burn::backend::Flex {}

/// The reverse pass of Σᵢ wᵢ xᵢ: each tracked input gets wᵢ times the incoming gradient.
#[derive(Debug)]
struct CombinationBackward;

impl<B: Backend, const N: usize> Backward<B, N> for CombinationBackward {
    type State = [f32; N];

    fn backward(self, ops: Ops<Self::State, N>, grads: &mut Gradients, _: &mut Checkpointer) {
        let upstream = grads.consume::<B>(&ops.node);
        for (node, &w) in ops.parents.iter().zip(&ops.state) {
            if let Some(node) = node {
                let g = if w == 1.0 {
                    upstream.clone()
                } else {
                    B::float_mul_scalar(upstream.clone(), w.into())
                };
                grads.register::<B>(node.id, g);
            }
        }
    }
}

/// Σᵢ wᵢ xᵢ on the inner backend `B` of autodiff tensors, tracked as one operation.
fn tracked<B: Backend, C: CheckpointStrategy, const N: usize>(
    terms: [FloatTensor<Autodiff<B, C>>; N],
    weights: [f32; N],
) -> FloatTensor<Autodiff<B, C>> {
    let output = host_weighted_sum::<B, N>(terms.each_ref().map(|x| x.primitive()), weights);
    match CombinationBackward
        .prepare::<C>(terms.each_ref().map(|x| x.node()))
        .compute_bound()
        .stateful()
    {
        OpsKind::Tracked(prep) => prep.finish(weights, output),
        OpsKind::UnTracked(prep) => prep.finish(output),
    }
}

impl<B: Backend + CombinationOps, C: CheckpointStrategy> CombinationOps for Autodiff<B, C> {
    fn axpy(x: FloatTensor<Self>, y: FloatTensor<Self>, c: f32) -> FloatTensor<Self> {
        tracked::<B, C, 2>([x, y], [1.0, c])
    }

    fn update(
        x: FloatTensor<Self>,
        k1: FloatTensor<Self>,
        k2: FloatTensor<Self>,
        k3: FloatTensor<Self>,
        k4: FloatTensor<Self>,
        w: [f32; 4],
    ) -> FloatTensor<Self> {
        tracked::<B, C, 5>([x, k1, k2, k3, k4], [1.0, w[0], w[1], w[2], w[3]])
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
    let out =
        <burn::backend::Dispatch as CombinationOps>::axpy(x.into_dispatch(), y.into_dispatch(), c);
    Tensor::from_dispatch(out)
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
    let out = <burn::backend::Dispatch as CombinationOps>::update(
        x.into_dispatch(),
        k1.into_dispatch(),
        k2.into_dispatch(),
        k3.into_dispatch(),
        k4.into_dispatch(),
        [sixth, third, third, sixth],
    );
    Tensor::from_dispatch(out)
}

#[cfg(test)]
mod tests;
