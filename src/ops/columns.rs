//! Column slices of a matrix on the CPU devices, copied row by row.
//!
//! The rollout splits ∇ₛΦ `[n, d+1]` into ∇ₓΦ and ∂ₜΦ at every RK4 stage. burn's `narrow` on
//! ndarray copies a strided view element by element through dynamic-rank indexing, which took a
//! noticeable share of a corridor training iteration (docs/performance.md); here the slice is
//! one host operation (a contiguous read-back, then row-by-row copies) whose backward pass
//! writes the incoming gradient into the same columns of a zero matrix. Other devices use
//! `narrow`.

use std::sync::Arc;

use burn::tensor::Tensor;
use neural_oc_kernels::columns::{copy_columns, spread_columns};

use super::{HostOp, HostTensor, InputBar, OutputBar, Saved, apply, supports_host_kernels};

/// `scale` times columns `start .. start + len`.
#[derive(Debug)]
struct Columns {
    start: usize,
    len: usize,
    scale: f32,
}

impl HostOp for Columns {
    fn forward(&self, inputs: Vec<HostTensor>, record: bool) -> (HostTensor, Option<Saved>) {
        let x = &inputs[0];
        let (rows, cols) = (x.rows(), x.cols());
        let values = copy_columns(&x.values, cols, self.start, self.len, self.scale);
        let saved: Option<Saved> = record.then(|| Arc::new(cols) as Saved);
        (HostTensor::new(values, vec![rows, self.len]), saved)
    }

    fn backward(&self, saved: &Saved, up: &OutputBar, _: &[bool]) -> Vec<Option<InputBar>> {
        let cols = *saved.downcast_ref::<usize>().expect("the input's width");
        let up = up.host();
        let rows = up.rows();
        let x_bar = spread_columns(&up.values, rows, cols, self.start, self.scale);
        vec![Some(InputBar::Host(HostTensor::new(
            x_bar,
            vec![rows, cols],
        )))]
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
    apply(Arc::new(Columns { start, len, scale }), vec![x])
}

#[cfg(test)]
mod tests;
