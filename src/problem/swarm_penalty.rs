//! The swarm's obstacle Q and interaction W (SPEC §5.2) as host kernels with their own backward
//! pass, for the CPU devices.
//!
//! As tensor operations, W builds the `[n, 50, 50]` pair distances and their masks at every RK4
//! stage, and Q a dozen `[n, 50, 3]` temporaries; on the CPU that element-wise traffic, not the
//! network, was most of a small swarm model's training time. Here one pass over each sample's
//! agents gives the per-sample value and, when autodiff tracks the states, its derivative
//! ∂/∂z `[n, d]`, which the reverse pass scales by the incoming gradient. Other devices, or
//! `NEURAL_OC_TENSOR_PATH=1`, keep the tensor formulas of [`super::swarm`]; tests pin the two.
//!
//! Q in training: Σ_agents [N(p; μ₁, Σ₁) + N(p; μ₂, Σ₂) + 999] · 1[p inside an inflated box],
//! whose derivative is the Gaussians' (0 outside); in evaluation the plain indicator, derivative
//! 0. W = Σ_{i<j, d_ij² < c²} exp(−d_ij²/(2r²)), ∂W/∂p_i = −Σ_j w_ij (p_i − p_j)/r².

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

use super::AxisBox;
use super::swarm::{AGENT_DIM, AGENTS, GAUSSIAN_MEANS, GAUSSIAN_VARIANCES, PLATEAU};
use crate::host::host_values;
use crate::value_fn::pool;

/// Which of the swarm's penalties, with what it needs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Penalty {
    /// Q in training mode: Gaussians plus the plateau inside these (inflated) boxes.
    ObstacleTrain([AxisBox; 2]),
    /// Q in evaluation mode: the indicator of these boxes.
    ObstacleEval([AxisBox; 2]),
    /// W with the agents' radius r and the cut-off distance c.
    Interaction { radius: f32, cutoff: f32 },
}

/// Samples below which a batch is not split over threads.
const MIN_SAMPLES_PER_TASK: usize = 16;

/// The penalty of each sample, `[n]`, and with `with_derivative` its derivative with respect to
/// the sample's state, `[n, d]` row-major; `z` is `[n, d]` row-major with d = 150.
pub fn penalty(kind: Penalty, z: &[f32], with_derivative: bool) -> (Vec<f32>, Option<Vec<f32>>) {
    let d = AGENTS * AGENT_DIM;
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
            for (k, v) in out.iter_mut().enumerate() {
                let s = first + k;
                let x = &z[s * d..(s + 1) * d];
                let g = grad.as_mut().map(|g| &mut g[k * d..(k + 1) * d]);
                *v = sample_penalty(kind, x, g);
            }
        });
    }
    (value, derivative)
}

/// The penalty of one sample `x` `[d]`; adds its derivative to `grad` `[d]` when given.
fn sample_penalty(kind: Penalty, x: &[f32], grad: Option<&mut [f32]>) -> f32 {
    match kind {
        Penalty::ObstacleTrain(boxes) => obstacle_train(&boxes, x, grad),
        Penalty::ObstacleEval(boxes) => x
            .chunks_exact(AGENT_DIM)
            .filter(|p| inside_any(&boxes, p))
            .count() as f32,
        Penalty::Interaction { radius, cutoff } => interaction(radius, cutoff, x, grad),
    }
}

/// Whether `p` lies strictly inside one of `boxes` (infinite faces bound nothing; a NaN
/// coordinate is inside nothing, as in the tensor formula).
fn inside_any(boxes: &[AxisBox], p: &[f32]) -> bool {
    boxes.iter().any(|b| {
        (0..AGENT_DIM).all(|k| {
            (!b.lo[k].is_finite() || p[k] > b.lo[k]) && (!b.hi[k].is_finite() || p[k] < b.hi[k])
        })
    })
}

fn obstacle_train(boxes: &[AxisBox], x: &[f32], mut grad: Option<&mut [f32]>) -> f32 {
    let mut q = 0.0f32;
    for (a, p) in x.chunks_exact(AGENT_DIM).enumerate() {
        if !inside_any(boxes, p) {
            continue;
        }
        let mut agent = 0.0f32;
        for (mu, var) in GAUSSIAN_MEANS.iter().zip(&GAUSSIAN_VARIANCES) {
            let norm =
                1.0 / ((2.0 * std::f32::consts::PI).powf(1.5) * var.iter().product::<f32>().sqrt());
            let mut e = 0.0f32;
            for k in 0..AGENT_DIM {
                let dk = p[k] - mu[k];
                e += dk * dk * (1.0 / var[k]);
            }
            let density = (e * -0.5).exp() * norm;
            agent += density;
            if let Some(g) = grad.as_deref_mut() {
                for k in 0..AGENT_DIM {
                    g[a * AGENT_DIM + k] -= density * (p[k] - mu[k]) * (1.0 / var[k]);
                }
            }
        }
        q += agent + PLATEAU;
    }
    q
}

fn interaction(radius: f32, cutoff: f32, x: &[f32], mut grad: Option<&mut [f32]>) -> f32 {
    let (c2, scale) = (cutoff * cutoff, -0.5 / (radius * radius));
    let mut w = 0.0f32;
    for i in 0..AGENTS {
        let pi = &x[i * AGENT_DIM..(i + 1) * AGENT_DIM];
        for j in i + 1..AGENTS {
            let pj = &x[j * AGENT_DIM..(j + 1) * AGENT_DIM];
            let diff = [pi[0] - pj[0], pi[1] - pj[1], pi[2] - pj[2]];
            let d2 = diff[0] * diff[0] + diff[1] * diff[1] + diff[2] * diff[2];
            // Skip `d2 ≥ c²` rather than keep `d2 < c²`: a NaN distance counts, as in the
            // tensor formula's mask (NaN ≥ c² is false, so the pair is not masked out).
            if d2 >= c2 {
                continue;
            }
            let e = (d2 * scale).exp();
            w += e;
            if let Some(g) = grad.as_deref_mut() {
                let f = 2.0 * scale * e;
                for k in 0..AGENT_DIM {
                    g[i * AGENT_DIM + k] += f * diff[k];
                    g[j * AGENT_DIM + k] -= f * diff[k];
                }
            }
        }
    }
    w
}

/// The swarm's penalties as one operation on a backend.
#[backend_extension(
    NdArray: cfg(feature = "ndarray"),
    Flex: cfg(feature = "flex"),
    Autodiff
)]
pub trait SwarmPenaltyOps: Backend {
    /// The penalty `kind` of each sample of `z` `[n, d]` → `[n, 1]`.
    fn swarm_penalty(z: FloatTensor<Self>, kind: Penalty) -> FloatTensor<Self> {
        let device = z.device();
        let zs = host_values::<Self>(z);
        let (value, _) = penalty(kind, &zs, false);
        let n = value.len();
        Self::float_from_data(TensorData::new(value, [n, 1]), &device)
    }
}

#[cfg(feature = "ndarray")]
impl SwarmPenaltyOps for burn::backend::NdArray {}

#[cfg(feature = "flex")]
impl SwarmPenaltyOps for burn::backend::Flex {}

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

impl<B: Backend + SwarmPenaltyOps, C: CheckpointStrategy> SwarmPenaltyOps for Autodiff<B, C> {
    fn swarm_penalty(z: FloatTensor<Self>, kind: Penalty) -> FloatTensor<Self> {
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
                let (value, derivative) = penalty(kind, &zs, true);
                let state = PenaltyState {
                    derivative: Arc::new(derivative.expect("asked for")),
                    device: device.clone(),
                };
                prep.finish(state, output(value))
            }
            OpsKind::UnTracked(prep) => prep.finish(output(penalty(kind, &zs, false).0)),
        }
    }
}

/// The penalty `kind` of each sample through the host kernel.
///
/// # Shapes
/// - `z`: `[n, 150]`; returns `[n, 1]`
pub fn swarm_penalty(z: Tensor<2>, kind: Penalty) -> Tensor<2> {
    let out = <burn::backend::Dispatch as SwarmPenaltyOps>::swarm_penalty(z.into_dispatch(), kind);
    Tensor::from_dispatch(out)
}

#[cfg(test)]
#[path = "swarm_penalty_tests.rs"]
mod tests;
