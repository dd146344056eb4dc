//! One RK4 stage of the rollout for point agents (ż = u, R = I) as one host operation with its
//! own reverse pass, for the CPU devices.
//!
//! From ∇ₛΦ `[n, d+1]` = (p, ∂ₜΦ) and the states z `[n, d]`, with u* = −p:
//! L = ½|p|² + α₂Q(z) + α₃W(z), H = −p·u* − L = |p|² − L, and the stage's integrands
//! [L, |∂ₜΦ − H|, Q, W] `[n, 4]` (Q, W zero where the scenario has none). As tensor operations
//! ([`super::stage_formula`], the definition) that is about fifteen small operations per stage,
//! each with its autodiff node, plus the two penalty kernels; for the corridor (d = 4) their
//! bookkeeping cost more than their arithmetic. The reverse pass, for the incoming
//! ḡ = (ḡ_L, ḡ_HJ, ḡ_Q, ḡ_W) and σ = sign(∂ₜΦ − H):
//! ∂/∂p = (ḡ_L − ḡ_HJ σ) p, ∂/∂(∂ₜΦ) = ḡ_HJ σ, and
//! ∂/∂z = ((ḡ_L + ḡ_HJ σ) α₂ + ḡ_Q) ∇Q + ((ḡ_L + ḡ_HJ σ) α₃ + ḡ_W) ∇W.

use std::sync::Arc;

use burn::tensor::Tensor;

use super::penalty_kernel::{SamplePenalty, penalty};
use crate::ops::{HostOp, HostTensor, InputBar, OutputBar, Saved, apply};
use crate::stage::STAGE_INTEGRANDS;

/// What a point-agent stage evaluates besides ∇Φ: the obstacle term Q and the interaction term
/// W (each when the scenario has it) and their multipliers α₂, α₃.
#[derive(Debug, Clone)]
pub struct PointStage {
    pub obstacle: Option<Arc<dyn SamplePenalty>>,
    pub interaction: Option<Arc<dyn SamplePenalty>>,
    pub alpha_obstacle: f32,
    pub alpha_interaction: f32,
}

impl PointStage {
    fn has_penalties(&self) -> bool {
        self.obstacle.is_some() || self.interaction.is_some()
    }
}

/// What the reverse pass keeps: ∇ₛΦ, σ and the penalties' derivatives.
#[derive(Debug)]
struct Tape {
    /// ∇ₛΦ's columns d + 1.
    d1: usize,
    grad: Vec<f32>,
    sign: Vec<f32>,
    obstacle: Option<Vec<f32>>,
    interaction: Option<Vec<f32>>,
}

/// The integrands `[n, 4]` row-major from z `[n, d]` and ∇ₛΦ `[n, d1]` (d1 = d + 1); with
/// `keep`, what the reverse pass needs.
fn integrands(
    stage: &PointStage,
    z: &[f32],
    grad: Vec<f32>,
    d1: usize,
    keep: bool,
) -> (Vec<f32>, Option<Tape>) {
    let rows = grad.len() / d1;
    let term =
        |kind: &Option<Arc<dyn SamplePenalty>>| kind.as_ref().map(|k| penalty(k.as_ref(), z, keep));
    let (q, dq) = term(&stage.obstacle).map_or((None, None), |(v, g)| (Some(v), g));
    let (w, dw) = term(&stage.interaction).map_or((None, None), |(v, g)| (Some(v), g));
    let (a2, a3) = (stage.alpha_obstacle, stage.alpha_interaction);
    let mut out = vec![0.0f32; rows * STAGE_INTEGRANDS];
    let mut sign = if keep { vec![0.0f32; rows] } else { Vec::new() };
    for (i, (row, o)) in grad
        .chunks_exact(d1)
        .zip(out.chunks_exact_mut(STAGE_INTEGRANDS))
        .enumerate()
    {
        let (p, dt_phi) = row.split_at(d1 - 1);
        let pp: f32 = p.iter().map(|v| v * v).sum();
        let qi = q.as_ref().map_or(0.0, |q| q[i]);
        let wi = w.as_ref().map_or(0.0, |w| w[i]);
        let l = 0.5 * pp + a2 * qi + a3 * wi;
        let r = dt_phi[0] - (pp - l);
        o.copy_from_slice(&[l, r.abs(), qi, wi]);
        if keep {
            sign[i] = if r > 0.0 {
                1.0
            } else if r < 0.0 {
                -1.0
            } else {
                0.0
            };
        }
    }
    let tape = keep.then_some(Tape {
        d1,
        grad,
        sign,
        obstacle: dq,
        interaction: dw,
    });
    (out, tape)
}

/// The reverse pass: (∂/∂∇ₛΦ `[n, d+1]`, ∂/∂z `[n, d]` when there are penalties) from the
/// incoming gradient `[n, 4]`.
fn reverse(stage: &PointStage, tape: &Tape, upstream: &[f32]) -> (Vec<f32>, Option<Vec<f32>>) {
    let (rows, d1) = (tape.sign.len(), tape.d1);
    let d = d1 - 1;
    let mut grad_bar = vec![0.0f32; rows * d1];
    let mut z_bar = stage.has_penalties().then(|| vec![0.0f32; rows * d]);
    let (a2, a3) = (stage.alpha_obstacle, stage.alpha_interaction);
    for i in 0..rows {
        let g = &upstream[i * STAGE_INTEGRANDS..][..STAGE_INTEGRANDS];
        let s = tape.sign[i];
        let c = g[0] - g[1] * s;
        let p = &tape.grad[i * d1..][..d];
        let out = &mut grad_bar[i * d1..][..d1];
        for (o, &pj) in out[..d].iter_mut().zip(p) {
            *o = c * pj;
        }
        out[d] = g[1] * s;
        if let Some(z_bar) = z_bar.as_mut() {
            let zr = &mut z_bar[i * d..][..d];
            let through_l = g[0] + g[1] * s;
            let mut add = |derivative: &Option<Vec<f32>>, coef: f32| {
                if let Some(dv) = derivative {
                    for (o, &v) in zr.iter_mut().zip(&dv[i * d..][..d]) {
                        *o += coef * v;
                    }
                }
            };
            add(&tape.obstacle, through_l * a2 + g[2]);
            add(&tape.interaction, through_l * a3 + g[3]);
        }
    }
    (grad_bar, z_bar)
}

/// The stage's integrands `[n, 4]` of the inputs [z `[n, d]`, ∇ₛΦ `[n, d+1]`].
#[derive(Debug)]
struct StageOp(PointStage);

impl HostOp for StageOp {
    fn forward(&self, inputs: Vec<HostTensor>, record: bool) -> (HostTensor, Option<Saved>) {
        let [z, grad] = <[HostTensor; 2]>::try_from(inputs).expect("z and ∇ₛΦ");
        let d1 = grad.cols();
        let (out, tape) = integrands(&self.0, &z.values, grad.values, d1, record);
        let n = out.len() / STAGE_INTEGRANDS;
        let saved = tape.map(|t| Arc::new(t) as Saved);
        (HostTensor::new(out, vec![n, STAGE_INTEGRANDS]), saved)
    }

    fn backward(&self, saved: &Saved, up: &OutputBar, _: &[bool]) -> Vec<Option<InputBar>> {
        let tape = saved.downcast_ref::<Tape>().expect("the stage's tape");
        let (grad_bar, z_bar) = reverse(&self.0, tape, &up.host().values);
        let rows = tape.sign.len();
        let z_bar = z_bar.map(|z| InputBar::Host(HostTensor::new(z, vec![rows, tape.d1 - 1])));
        let grad_bar = HostTensor::new(grad_bar, vec![rows, tape.d1]);
        vec![z_bar, Some(InputBar::Host(grad_bar))]
    }
}

/// The stage's integrands [L, |∂ₜΦ − H|, Q, W] through the host operation.
///
/// # Shapes
/// - `z`: `[n, d]`, `grad`: ∇ₛΦ `[n, d+1]`; returns `[n, 4]`
pub fn point_stage_integrands(z: Tensor<2>, grad: Tensor<2>, stage: PointStage) -> Tensor<2> {
    // Without Q and W the states do not enter: an untracked z gives the reverse pass no parent
    // to owe a gradient to.
    let z = if stage.has_penalties() { z } else { z.detach() };
    apply(Arc::new(StageOp(stage)), vec![z, grad])
}

#[cfg(test)]
mod tests;
