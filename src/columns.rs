//! Column slices of a matrix on the CPU devices, copied row by row.
//!
//! The rollout splits ∇ₛΦ `[n, d+1]` into ∇ₓΦ and ∂ₜΦ at every RK4 stage. burn's `narrow` on
//! ndarray copies a strided view element by element through dynamic-rank indexing, which took a
//! twentieth of a corridor training iteration; here the slice is one custom operation (a
//! contiguous read-back, then row-by-row copies) whose backward pass writes the incoming
//! gradient into the same columns of a zero matrix. Other devices use `narrow`.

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

/// Columns `start .. start + len` of the row-major `[rows, cols]` matrix `x`, times `scale`.
fn copy_columns(x: &[f32], cols: usize, start: usize, len: usize, scale: f32) -> Vec<f32> {
    let mut out = Vec::with_capacity(x.len() / cols.max(1) * len);
    for row in x.chunks_exact(cols) {
        out.extend_from_slice(&row[start..start + len]);
    }
    if scale != 1.0 {
        out.iter_mut().for_each(|v| *v *= scale);
    }
    out
}

/// A column slice as one operation on a backend.
#[backend_extension(
    NdArray: cfg(feature = "ndarray"),
    Flex: cfg(feature = "flex"),
    Autodiff
)]
pub trait ColumnOps: Backend {
    /// Columns `start .. start + len` of `x` `[n, k]`, times `scale` → `[n, len]`.
    fn take_columns(
        x: FloatTensor<Self>,
        start: usize,
        len: usize,
        scale: f32,
    ) -> FloatTensor<Self> {
        let [n, k] = x.shape().dims::<2>();
        let device = x.device();
        let values = copy_columns(&host_values::<Self>(x), k, start, len, scale);
        Self::float_from_data(TensorData::new(values, [n, len]), &device)
    }
}

#[cfg(feature = "ndarray")]
impl ColumnOps for burn::backend::NdArray {}

#[cfg(feature = "flex")]
impl ColumnOps for burn::backend::Flex {}

/// What the reverse pass needs: the input's shape, the columns taken and their factor.
#[derive(Debug, Clone)]
struct ColumnsState<B: Backend> {
    rows: usize,
    cols: usize,
    start: usize,
    scale: f32,
    device: B::Device,
}

#[derive(Debug)]
struct ColumnsBackward;

impl<B: Backend> Backward<B, 1> for ColumnsBackward {
    type State = ColumnsState<B>;

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node] = ops.parents;
        let upstream = host_values::<B>(grads.consume::<B>(&ops.node)); // [rows, len]
        let ColumnsState {
            rows,
            cols,
            start,
            scale,
            device,
        } = ops.state;
        if let Some(node) = node {
            let len = upstream.len() / rows.max(1);
            let mut x_bar = vec![0.0f32; rows * cols];
            for (out, up) in x_bar
                .chunks_exact_mut(cols)
                .zip(upstream.chunks_exact(len.max(1)))
            {
                let out = &mut out[start..start + len];
                if scale == 1.0 {
                    out.copy_from_slice(up);
                } else {
                    out.iter_mut().zip(up).for_each(|(o, &u)| *o = scale * u);
                }
            }
            let data = TensorData::new(x_bar, [rows, cols]);
            grads.register::<B>(node.id, B::float_from_data(data, &device));
        }
    }
}

impl<B: Backend + ColumnOps, C: CheckpointStrategy> ColumnOps for Autodiff<B, C> {
    fn take_columns(
        x: FloatTensor<Self>,
        start: usize,
        len: usize,
        scale: f32,
    ) -> FloatTensor<Self> {
        let [rows, cols] = x.primitive().shape().dims::<2>();
        let device = x.primitive().device();
        let x_host = host_values::<B>(x.primitive().clone());
        let values = copy_columns(&x_host, cols, start, len, scale);
        let output = B::float_from_data(TensorData::new(values, [rows, len]), &device);
        match ColumnsBackward
            .prepare::<C>([x.node()])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => {
                let state = ColumnsState {
                    rows,
                    cols,
                    start,
                    scale,
                    device: device.clone(),
                };
                prep.finish(state, output)
            }
            OpsKind::UnTracked(prep) => prep.finish(output),
        }
    }
}

/// Columns `start .. start + len` of `x` `[n, k]` → `[n, len]`: the custom operation on the CPU
/// devices, `narrow` elsewhere.
pub fn columns(x: Tensor<2>, start: usize, len: usize) -> Tensor<2> {
    scaled_columns(x, start, len, 1.0)
}

/// `scale` times columns `start .. start + len` of `x` `[n, k]` → `[n, len]`, as one operation
/// on the CPU devices (the point agents' velocity −∇ₓΦ).
pub fn scaled_columns(x: Tensor<2>, start: usize, len: usize, scale: f32) -> Tensor<2> {
    if !supports_host_kernels(&x.device()) {
        let slice = x.narrow(1, start, len);
        return if scale == 1.0 {
            slice
        } else {
            slice.mul_scalar(scale)
        };
    }
    let out =
        <burn::backend::Dispatch as ColumnOps>::take_columns(x.into_dispatch(), start, len, scale);
    Tensor::from_dispatch(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tensor_io::{matrix, values};

    /// The (scaled) slice and its gradient against `narrow` and burn's autodiff of it.
    #[test]
    fn columns_match_narrow_in_values_and_gradients() {
        let device = burn::tensor::Device::default().autodiff();
        let data: Vec<f32> = (0..35).map(|i| (i as f32 * 0.37).sin()).collect();
        let weights: Vec<f32> = (0..35).map(|i| 1.0 + i as f32).collect();
        for (start, len, scale) in [(0, 4, 1.0), (4, 1, 1.0), (1, 3, -1.0), (0, 5, 0.5)] {
            let x1 = matrix(data.clone(), 7, 5, &device).require_grad();
            let x2 = matrix(data.clone(), 7, 5, &device).require_grad();
            let w = matrix(weights.clone(), 7, 5, &device).narrow(1, 0, len);
            let a = scaled_columns(x1.clone(), start, len, scale);
            let b = x2.clone().narrow(1, start, len).mul_scalar(scale);
            assert_eq!(values(a.clone()), values(b.clone()));
            let ga = (a * w.clone()).sum().backward();
            let gb = (b * w).sum().backward();
            let (ga, gb) = (x1.grad(&ga).expect("grad"), x2.grad(&gb).expect("grad"));
            assert_eq!(
                values(Tensor::from_inner(ga)),
                values(Tensor::from_inner(gb))
            );
        }
    }
}
