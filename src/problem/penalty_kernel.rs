//! The obstacle term Q and the interaction term W of every multi-agent scenario as one host
//! kernel with its own backward pass, for the CPU devices.
//!
//! As tensor operations, W builds the `[n, agents, agents]` pair distances and their masks at
//! every RK4 stage, and Q a dozen `[n, agents, q]` temporaries; on the CPU that element-wise
//! traffic, not the network, was most of a small swarm model's training time. Here one pass over
//! each sample's agents gives the per-sample value and, when autodiff tracks the states, its
//! derivative ∂/∂z `[n, d]`, which the reverse pass scales by the incoming gradient. What a
//! sample's penalty is comes from a [`SamplePenalty`] (the obstacle kinds of
//! [`super::obstacles`], the pair term of [`super::interaction`]). Other devices, or
//! `NEURAL_OC_TENSOR_PATH=1`, keep the tensor formulas; tests pin the two.

// burn-ndarray is deprecated upstream, but it is this crate's default device.
#![allow(deprecated)]

use std::sync::{Arc, Mutex};

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, Backend, TensorMetadata, backend_extension};
use burn::tensor::{Tensor, TensorData};

use crate::host::host_values;
use crate::value_fn::pool;

/// A penalty of one sample's whole state, with its derivative: what the host kernel runs for
/// every sample of a batch (the obstacle term Q and the interaction term W).
pub trait SamplePenalty: std::fmt::Debug + Send + Sync {
    /// The state dimension d the penalty reads.
    fn state_dim(&self) -> usize;

    /// The penalty of the state `x` `[d]`; adds its derivative to `grad` `[d]` when given.
    fn sample(&self, x: &[f32], grad: Option<&mut [f32]>) -> f32;

    /// The penalties of a block of states `z` `[rows, d]` into `values` `[rows]`, adding their
    /// derivatives to `grad` `[rows, d]` when given: [`Self::sample`] row by row, unless a kind
    /// has a form that works across rows (the same numbers, bit for bit).
    fn samples(&self, z: &[f32], values: &mut [f32], mut grad: Option<&mut [f32]>) {
        let d = self.state_dim().max(1);
        for (s, v) in values.iter_mut().enumerate() {
            let g = grad.as_deref_mut().map(|g| &mut g[s * d..(s + 1) * d]);
            *v = self.sample(&z[s * d..(s + 1) * d], g);
        }
    }
}

/// A shared [`SamplePenalty`], the argument of the custom operation.
#[derive(Debug, Clone)]
pub struct Penalty(pub Arc<dyn SamplePenalty>);

/// Samples below which a batch is not split over threads.
const MIN_SAMPLES_PER_TASK: usize = 16;

/// The penalty of each sample, `[n]`, and with `with_derivative` its derivative with respect to
/// the sample's state, `[n, d]` row-major; `z` is `[n, d]` row-major.
pub fn penalty(
    kind: &dyn SamplePenalty,
    z: &[f32],
    with_derivative: bool,
) -> (Vec<f32>, Option<Vec<f32>>) {
    let d = kind.state_dim().max(1);
    let n = z.len() / d;
    let per_task = n.div_ceil(pool::threads()).max(MIN_SAMPLES_PER_TASK);
    let tasks = n.div_ceil(per_task).max(1);
    let mut value = vec![0.0f32; n];
    let mut derivative = with_derivative.then(|| vec![0.0f32; n * d]);
    {
        let values: Vec<Mutex<&mut [f32]>> = value.chunks_mut(per_task).map(Mutex::new).collect();
        let derivatives: Option<Vec<Mutex<&mut [f32]>>> = derivative
            .as_mut()
            .map(|g| g.chunks_mut(per_task * d).map(Mutex::new).collect());
        pool::run(tasks.min(values.len()), &|task| {
            let first = task * per_task;
            let mut out = values[task].lock().unwrap_or_else(|e| e.into_inner());
            let mut grad = derivatives
                .as_ref()
                .map(|g| g[task].lock().unwrap_or_else(|e| e.into_inner()));
            let rows = out.len();
            let block = &z[first * d..(first + rows) * d];
            kind.samples(block, &mut out, grad.as_deref_mut().map(|g| &mut **g));
        });
    }
    (value, derivative)
}

/// A per-sample penalty as one operation on a backend.
#[backend_extension(
    NdArray: cfg(feature = "ndarray"),
    Flex: cfg(feature = "flex"),
    Autodiff
)]
pub trait PenaltyOps: Backend {
    /// The penalty `kind` of each sample of `z` `[n, d]` → `[n, 1]`.
    fn sample_penalty(z: FloatTensor<Self>, kind: Penalty) -> FloatTensor<Self> {
        let device = z.device();
        let zs = host_values::<Self>(z);
        let (value, _) = penalty(kind.0.as_ref(), &zs, false);
        let n = value.len();
        Self::float_from_data(TensorData::new(value, [n, 1]), &device)
    }
}

#[cfg(feature = "ndarray")]
impl PenaltyOps for burn::backend::NdArray {}

#[cfg(feature = "flex")]
impl PenaltyOps for burn::backend::Flex {}

/// What the reverse pass needs: ∂penalty/∂z `[n, d]`.
#[derive(Debug, Clone)]
struct PenaltyState<B: Backend> {
    derivative: Arc<Vec<f32>>,
    device: B::Device,
}

#[derive(Debug)]
struct PenaltyBackward;

impl<B: Backend> Backward<B, 1> for PenaltyBackward {
    type State = PenaltyState<B>;

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node_z] = ops.parents;
        let upstream = host_values::<B>(grads.consume::<B>(&ops.node)); // [n]
        let PenaltyState { derivative, device } = ops.state;
        if let Some(node) = node_z {
            let n = upstream.len();
            let d = derivative.len() / n.max(1);
            let mut z_bar = derivative.as_ref().clone();
            for (row, &u) in z_bar.chunks_exact_mut(d.max(1)).zip(&upstream) {
                row.iter_mut().for_each(|g| *g *= u);
            }
            let data = TensorData::new(z_bar, [n, d]);
            grads.register::<B>(node.id, B::float_from_data(data, &device));
        }
    }
}

impl<B: Backend + PenaltyOps, C: CheckpointStrategy> PenaltyOps for Autodiff<B, C> {
    fn sample_penalty(z: FloatTensor<Self>, kind: Penalty) -> FloatTensor<Self> {
        let device = z.primitive().device();
        let zs = host_values::<B>(z.primitive().clone());
        let output = |value: Vec<f32>| {
            let n = value.len();
            B::float_from_data(TensorData::new(value, [n, 1]), &device)
        };
        match PenaltyBackward
            .prepare::<C>([z.node()])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => {
                let (value, derivative) = penalty(kind.0.as_ref(), &zs, true);
                let state = PenaltyState {
                    derivative: Arc::new(derivative.expect("asked for")),
                    device: device.clone(),
                };
                prep.finish(state, output(value))
            }
            OpsKind::UnTracked(prep) => prep.finish(output(penalty(kind.0.as_ref(), &zs, false).0)),
        }
    }
}

/// The penalty `kind` of each sample through the host kernel.
///
/// # Shapes
/// - `z`: `[n, d]`; returns `[n, 1]`
pub fn host_penalty(z: Tensor<2>, kind: Arc<dyn SamplePenalty>) -> Tensor<2> {
    let out =
        <burn::backend::Dispatch as PenaltyOps>::sample_penalty(z.into_dispatch(), Penalty(kind));
    Tensor::from_dispatch(out)
}

#[cfg(test)]
#[path = "penalty_kernel_tests.rs"]
mod tests;
