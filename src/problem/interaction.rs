//! The interaction term W of a multi-agent scenario (SPEC §5): with d_ij the distance between
//! the positions of agents i and j,
//!
//! ```text
//! W(z) = Σ_{i<j, d_ij < c} exp(−d_ij²/(2r²)),    ∂W/∂p_i = −Σ_j w_ij (p_i − p_j)/r²,
//! ```
//!
//! with the cut-off c of the mode (training inflates it: 2.2r for the corridor, 3.2r for the
//! swarm; 2r in evaluation). Written once: as a host penalty for the kernel of
//! [`super::penalty_kernel`] and as a tensor formula (the definition, and the GPU devices' path).

use burn::tensor::Tensor;
use serde::{Deserialize, Serialize};

use super::Mode;
use super::geometry::AgentLayout;
use super::penalty_kernel::SamplePenalty;

/// `[problem.interaction]`: the cut-offs of W, in units of the agents' radius r.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InteractionSpec {
    /// The cut-off in training (default 2.2, the reference's 10 % margin on 2r).
    #[serde(default = "train_cutoff")]
    pub train_cutoff: f32,
    /// The cut-off in evaluation (default 2: W counts overlapping agents only).
    #[serde(default = "eval_cutoff")]
    pub eval_cutoff: f32,
}

fn train_cutoff() -> f32 {
    2.2
}
fn eval_cutoff() -> f32 {
    2.0
}

impl Default for InteractionSpec {
    fn default() -> Self {
        InteractionSpec {
            train_cutoff: train_cutoff(),
            eval_cutoff: eval_cutoff(),
        }
    }
}

impl InteractionSpec {
    /// The cut-off distance of `mode` for agents of radius `radius`.
    pub fn cutoff(&self, mode: Mode, radius: f32) -> f32 {
        match mode {
            Mode::Train => self.train_cutoff * radius,
            Mode::Eval => self.eval_cutoff * radius,
        }
    }
}

/// W for the agents of `layout` with radius r and cut-off c, one sample at a time.
#[derive(Debug, Clone, Copy)]
pub struct PairInteraction {
    pub layout: AgentLayout,
    pub radius: f32,
    pub cutoff: f32,
}

impl SamplePenalty for PairInteraction {
    fn state_dim(&self) -> usize {
        self.layout.state_dim()
    }

    fn sample(&self, x: &[f32], mut grad: Option<&mut [f32]>) -> f32 {
        let (c2, scale) = (
            self.cutoff * self.cutoff,
            -0.5 / (self.radius * self.radius),
        );
        let lay = self.layout;
        let q = lay.dim;
        let mut diff = [0.0f32; 3];
        let mut w = 0.0f32;
        for i in 0..lay.count {
            let pi = lay.position(x, i);
            for j in i + 1..lay.count {
                let pj = lay.position(x, j);
                let mut d2 = 0.0f32;
                for k in 0..q {
                    diff[k] = pi[k] - pj[k];
                    d2 += diff[k] * diff[k];
                }
                // Skip `d2 ≥ c²` rather than keep `d2 < c²`: a NaN distance counts, as in the
                // tensor formula's mask (NaN ≥ c² is false, so the pair is not masked out).
                if d2 >= c2 {
                    continue;
                }
                let e = crate::fast_math::exp_nonpositive(d2 * scale);
                w += e;
                if let Some(g) = grad.as_deref_mut() {
                    let f = 2.0 * scale * e;
                    let (oi, oj) = (lay.offset(i), lay.offset(j));
                    for k in 0..q {
                        g[oi + k] += f * diff[k];
                        g[oj + k] -= f * diff[k];
                    }
                }
            }
        }
        w
    }
}

/// The squared distances |p_i − p_j|² between all agents of each sample.
///
/// The value comes from the differences p_i − p_j (to f32 rounding of d² itself); the
/// derivative from the Gram form |q_i|² + |q_j|² − 2 q_i·q_j, whose graph keeps only the
/// `[n, agents, k]` positions instead of the `[n, agents, agents, k]` differences: the result is
/// gram + (exact − gram) with the bracket outside the autodiff graph. The Gram form alone
/// loses ~1e-7 × |q|² to cancellation (a 1e-3 relative error in d² for agents 0.05 apart at 4
/// from the centre); its derivative 2(q_i − q_j) only loses ~1e-7 × |q|/d relative. The Gram
/// form uses positions centred on the sample's mean, q = p − p̄, p̄ a constant for autodiff
/// (d² does not depend on a common shift, so the derivative through p̄ is 0 anyway).
///
/// # Shapes
/// - `p`: `[n, agents, k]`; returns `[n, agents, agents]`
pub fn pairwise_square_distances(p: Tensor<3>) -> Tensor<3> {
    let [n, agents, k] = p.dims();
    let fixed = p.clone().detach();
    let diff = fixed.clone().reshape([n, agents, 1, k]) - fixed.reshape([n, 1, agents, k]);
    let exact = (diff.clone() * diff)
        .sum_dim(3)
        .reshape([n, agents, agents]);
    let centre = p.clone().mean_dim(1).detach(); // [n, 1, k]
    let q = p - centre;
    let sq = (q.clone() * q.clone()).sum_dim(2); // [n, agents, 1]
    let cross = q.clone().matmul(q.swap_dims(1, 2)); // [n, agents, agents]
    let gram = sq.clone() + sq.swap_dims(1, 2) - cross.mul_scalar(2.0);
    gram.clone() + (exact - gram.detach())
}

/// W = Σ_{i<j, d_ij < cutoff} exp(−d_ij²/(2r²)) for each sample.
///
/// # Shapes
/// - `p`: `[n, agents, k]`; returns `[n, 1]`
pub fn pair_interaction(p: Tensor<3>, radius: f32, cutoff: f32) -> Tensor<2> {
    let [n, agents, _] = p.dims();
    let d2 = pairwise_square_distances(p);
    let far = d2.clone().greater_equal_elem(cutoff * cutoff);
    let w = d2
        .mul_scalar(-0.5 / (radius * radius))
        .exp()
        .mask_fill(far, 0.0)
        .triu(1); // unordered pairs i < j
    w.reshape([n, agents * agents]).sum_dim(1)
}
