//! ∇ₛΦ as one tensor operation with its own backward pass (a burn backend extension).
//!
//! On the CPU devices (ndarray, flex) the rollout evaluates ∇ₛΦ at every RK4 stage through
//! [`value_fn_gradient`]: the forward pass runs the host kernel of [`super::kernel`] and, when
//! autodiff tracks the inputs, keeps its intermediate values for the hand-derived reverse pass.
//! The autodiff graph then holds one node per stage for the whole value function instead of a
//! few dozen. Other devices keep the tensor formula ([`super::ValueFn::gradient`]).

// burn-ndarray is deprecated upstream, but it is this crate's default device.
#![allow(deprecated)]

use std::sync::Arc;

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, Backend, TensorMetadata, backend_extension};
use burn::tensor::{Tensor, TensorData};

use super::kernel::{self, Layout, Tape};
use crate::host::host_values;

/// The fused ∇ₛΦ on a backend.
#[backend_extension(
    NdArray: cfg(feature = "ndarray"),
    Flex: cfg(feature = "flex"),
    Autodiff
)]
pub trait ValueFnOps: Backend {
    /// ∇ₛΦ at (z, t) with θ packed as [`Layout`] `{d, m, n_th, r}` says: `z` `[n, d]`,
    /// `theta` `[len]` → `[n, d+1]`. `theta_host` holds the values of `theta`, read once per
    /// rollout rather than once per stage; `theta` itself is the input gradients flow to.
    #[allow(clippy::too_many_arguments)]
    fn value_fn_gradient(
        z: FloatTensor<Self>,
        theta: FloatTensor<Self>,
        theta_host: Arc<[f32]>,
        t: f32,
        d: usize,
        m: usize,
        n_th: usize,
        r: usize,
    ) -> FloatTensor<Self> {
        let _ = theta;
        let layout = Layout { d, m, n_th, r };
        let device = z.device();
        let zs = host_values::<Self>(z);
        let n = zs.len() / d;
        let (out, _) = kernel::gradient(&layout, theta_host, Arc::new(zs), t, false);
        Self::float_from_data(TensorData::new(out, [n, d + 1]), &device)
    }
}

#[cfg(feature = "ndarray")]
#[allow(deprecated)]
impl ValueFnOps for burn::backend::NdArray {}

#[cfg(feature = "flex")]
impl ValueFnOps for burn::backend::Flex {}

/// What the reverse pass of the fused ∇ₛΦ needs.
#[derive(Debug, Clone)]
struct GradientState<B: Backend> {
    tape: Arc<Tape>,
    device: B::Device,
}

#[derive(Debug)]
struct GradientBackward;

impl<B: Backend> Backward<B, 2> for GradientBackward {
    type State = GradientState<B>;

    fn backward(self, ops: Ops<Self::State, 2>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node_z, node_theta] = ops.parents;
        let g_bar = host_values::<B>(grads.consume::<B>(&ops.node));
        let GradientState { tape, device } = ops.state;
        let (z_bar, theta_bar) = kernel::gradient_backward(&tape, &g_bar);
        let lay = tape.layout();
        if let Some(node) = node_z {
            let rows = z_bar.len() / lay.d;
            let data = TensorData::new(z_bar, [rows, lay.d]);
            grads.register::<B>(node.id, B::float_from_data(data, &device));
        }
        if let Some(node) = node_theta {
            let data = TensorData::new(theta_bar, [lay.len()]);
            grads.register::<B>(node.id, B::float_from_data(data, &device));
        }
    }
}

impl<B: Backend + ValueFnOps, C: CheckpointStrategy> ValueFnOps for Autodiff<B, C> {
    fn value_fn_gradient(
        z: FloatTensor<Self>,
        theta: FloatTensor<Self>,
        theta_host: Arc<[f32]>,
        t: f32,
        d: usize,
        m: usize,
        n_th: usize,
        r: usize,
    ) -> FloatTensor<Self> {
        let layout = Layout { d, m, n_th, r };
        let device = z.primitive().device();
        let zs = Arc::new(host_values::<B>(z.primitive().clone()));
        let th = theta_host;
        let n = zs.len() / d;
        let output = |out: Vec<f32>| B::float_from_data(TensorData::new(out, [n, d + 1]), &device);
        match GradientBackward
            .prepare::<C>([z.node(), theta.node()])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => {
                let (out, tape) = kernel::gradient(&layout, th, zs, t, true);
                let state = GradientState {
                    tape: Arc::new(tape.expect("recorded")),
                    device: device.clone(),
                };
                prep.finish(state, output(out))
            }
            OpsKind::UnTracked(prep) => {
                let (out, _) = kernel::gradient(&layout, th, zs, t, false);
                prep.finish(output(out))
            }
        }
    }
}

/// ∇ₛΦ at (z, t) through the fused operation; `theta_host` holds the values of `theta`.
///
/// # Shapes
/// - `z`: `[n, d]`, `theta`: `[layout.len()]`; returns `[n, d+1]`
pub fn value_fn_gradient(
    layout: &Layout,
    theta: Tensor<1>,
    theta_host: Arc<[f32]>,
    z: Tensor<2>,
    t: f32,
) -> Tensor<2> {
    let out = <burn::backend::Dispatch as ValueFnOps>::value_fn_gradient(
        z.into_dispatch(),
        theta.into_dispatch(),
        theta_host,
        t,
        layout.d,
        layout.m,
        layout.n_th,
        layout.r,
    );
    Tensor::from_dispatch(out)
}
