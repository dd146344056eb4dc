//! The obstacle term Q and the interaction term W of every multi-agent scenario as one host
//! kernel with its own backward pass, for the CPU devices.
//!
//! As tensor operations, W builds the pair distances and their masks (in blocks of agent rows,
//! [`super::interaction::block_rows`]) at every RK4 stage, and Q a dozen `[n, agents, q]` temporaries; on the CPU that element-wise
//! traffic, not the network, was most of a small swarm model's training time. Here one pass over
//! each sample's agents gives the per-sample value and, when autodiff tracks the states, its
//! derivative ∂/∂z `[n, d]`, which the reverse pass scales by the incoming gradient. What a
//! sample's penalty is comes from a [`SamplePenalty`] (the obstacle kinds of
//! [`super::obstacles`], the pair term of [`super::interaction`]). Other devices, or
//! `NEURAL_OC_TENSOR_PATH=1`, keep the tensor formulas; tests pin the two.

use std::sync::{Arc, Mutex};

use burn::tensor::Tensor;
use neural_oc_kernels::pool;

use crate::ops::{HostOp, HostTensor, InputBar, OutputBar, Saved, apply};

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
    let par = crate::ops::parallelism();
    let per_task = n.div_ceil(par.threads()).max(MIN_SAMPLES_PER_TASK);
    let tasks = n.div_ceil(per_task).max(1);
    let mut value = vec![0.0f32; n];
    let mut derivative = with_derivative.then(|| vec![0.0f32; n * d]);
    {
        let values: Vec<Mutex<&mut [f32]>> = value.chunks_mut(per_task).map(Mutex::new).collect();
        let derivatives: Option<Vec<Mutex<&mut [f32]>>> = derivative
            .as_mut()
            .map(|g| g.chunks_mut(per_task * d).map(Mutex::new).collect());
        pool::run(par, tasks.min(values.len()), &|task| {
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

/// The penalty of each sample `[n, 1]` of the states `[n, d]`; the reverse pass scales each
/// sample's derivative by the incoming gradient.
#[derive(Debug)]
struct PenaltyOp(Arc<dyn SamplePenalty>);

impl HostOp for PenaltyOp {
    fn forward(&self, inputs: Vec<HostTensor>, record: bool) -> (HostTensor, Option<Saved>) {
        let (value, derivative) = penalty(self.0.as_ref(), &inputs[0].values, record);
        let n = value.len();
        let saved = derivative.map(|g| Arc::new(g) as Saved);
        (HostTensor::new(value, vec![n, 1]), saved)
    }

    fn backward(&self, saved: &Saved, up: &OutputBar, _: &[bool]) -> Vec<Option<InputBar>> {
        let derivative = saved.downcast_ref::<Vec<f32>>().expect("∂penalty/∂z");
        let upstream = &up.host().values; // [n]
        let n = upstream.len();
        let d = derivative.len() / n.max(1);
        let mut z_bar = derivative.clone();
        for (row, &u) in z_bar.chunks_exact_mut(d.max(1)).zip(upstream) {
            row.iter_mut().for_each(|g| *g *= u);
        }
        vec![Some(InputBar::Host(HostTensor::new(z_bar, vec![n, d])))]
    }
}

/// The penalty `kind` of each sample through the host kernel.
///
/// # Shapes
/// - `z`: `[n, d]`; returns `[n, 1]`
pub fn host_penalty(z: Tensor<2>, kind: Arc<dyn SamplePenalty>) -> Tensor<2> {
    apply(Arc::new(PenaltyOp(kind)), vec![z])
}

#[cfg(test)]
mod tests;
