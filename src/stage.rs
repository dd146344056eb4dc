//! What one RK4 stage of the rollout (SPEC §3) passes between the rollout and the problem:
//! ∇ₛΦ split into ∇ₓΦ and ∂ₜΦ, and the stage terms the problem hands back (ż and the running
//! integrands). It sits below both the problem and the rollout modules and uses neither, so that
//! the rollout uses the problem and the problem nothing of the rollout.

use burn::tensor::Tensor;

use crate::ops::columns;

/// The columns of a stage's integrands: L, |∂ₜΦ − H|, Q, W.
pub const STAGE_INTEGRANDS: usize = 4;

/// What one RK4 stage of the rollout integrates: ż and the running integrands.
pub struct StageTerms {
    /// ż = f(t, z, u*), `[n, d]`.
    pub velocity: Tensor<2>,
    /// [L, |∂ₜΦ − H|, Q, W] `[n, 4]`, in that order; Q and W are 0 where the problem has none.
    pub integrands: Tensor<2>,
}

/// ∇ₓΦ `[n, d]` and ∂ₜΦ `[n, 1]` from ∇ₛΦ `[n, d+1]`.
pub fn split_gradient(grad: Tensor<2>, d: usize) -> (Tensor<2>, Tensor<2>) {
    (columns(grad.clone(), 0, d), columns(grad, d, 1))
}
