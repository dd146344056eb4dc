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

use neural_oc_kernels::pairs::{MIN_POINTS, Points, Route};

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

impl PairInteraction {
    /// (c², −1/(2r²)): the squared cut-off and the exponent's factor of d².
    fn cut(&self) -> (f32, f32) {
        (
            self.cutoff * self.cutoff,
            -0.5 / (self.radius * self.radius),
        )
    }
}

impl SamplePenalty for PairInteraction {
    fn state_dim(&self) -> usize {
        self.layout.state_dim()
    }

    fn sample(&self, x: &[f32], grad: Option<&mut [f32]>) -> f32 {
        self.samples_with(&mut self.points(), x, grad)
    }

    /// One search storage for the whole block: the grid's buffers are reused row to row.
    fn samples(&self, z: &[f32], values: &mut [f32], mut grad: Option<&mut [f32]>) {
        let d = self.state_dim().max(1);
        let mut points = self.points();
        for (s, v) in values.iter_mut().enumerate() {
            let g = grad.as_deref_mut().map(|g| &mut g[s * d..(s + 1) * d]);
            *v = self.samples_with(&mut points, &z[s * d..(s + 1) * d], g);
        }
    }
}

impl PairInteraction {
    fn points(&self) -> Points {
        Points::new(self.layout.count)
    }

    /// W of one sample through the search (from [`MIN_POINTS`] agents) or pair after pair.
    fn samples_with(&self, points: &mut Points, x: &[f32], grad: Option<&mut [f32]>) -> f32 {
        if self.layout.count >= MIN_POINTS {
            pairs_found(self, points, x, grad, None)
        } else {
            pairs_one_by_one(self, x, grad)
        }
    }
}

/// W of one sample, its derivative added to `grad`, pair after pair.
fn pairs_one_by_one(pen: &PairInteraction, x: &[f32], mut grad: Option<&mut [f32]>) -> f32 {
    let (lay, cut) = (pen.layout, pen.cut());
    let mut w = 0.0f32;
    for i in 0..lay.count {
        for j in i + 1..lay.count {
            pair(pen, cut, x, (i, j), &mut w, grad.as_deref_mut());
        }
    }
    w
}

/// Adds pair (i, j)'s share of W to `w` and of ∂W to `grad`, if the pair is inside the cut-off.
#[inline(always)]
fn pair(
    pen: &PairInteraction,
    (c2, scale): (f32, f32),
    x: &[f32],
    (i, j): (usize, usize),
    w: &mut f32,
    grad: Option<&mut [f32]>,
) {
    let lay = pen.layout;
    let (pi, pj) = (lay.position(x, i), lay.position(x, j));
    let mut diff = [0.0f32; 3];
    let mut d2 = 0.0f32;
    for k in 0..lay.dim {
        diff[k] = pi[k] - pj[k];
        d2 += diff[k] * diff[k];
    }
    // Skip `d2 ≥ c²` rather than keep `d2 < c²`: a NaN distance counts, as in the tensor
    // formula's mask (NaN ≥ c² is false, so the pair is not masked out).
    if d2 >= c2 {
        return;
    }
    let e = neural_oc_kernels::math::exp_nonpositive(d2 * scale);
    *w += e;
    if let Some(g) = grad {
        let f = 2.0 * scale * e;
        let (oi, oj) = (lay.offset(i), lay.offset(j));
        for k in 0..lay.dim {
            g[oi + k] += f * diff[k];
            g[oj + k] -= f * diff[k];
        }
    }
}

/// [`pairs_one_by_one`], the same numbers bit for bit, with the pairs inside the cut-off found
/// by the kernels' search ([`neural_oc_kernels::pairs`]: all pairs, 16 at a time where the
/// CPU has AVX-512, or from `grid_from()` agents the candidates of a cell grid, O(N) at bounded
/// density): in a swarm's training few of the N(N − 1)/2 pairs are inside, and the test of
/// each, one by one, was most of the term's time. Every route hands out the pairs in the
/// order of [`pairs_one_by_one`]'s loop and computes each pair's squared distance with the
/// operations of [`pair`], in its order (a third coordinate of 0 in the plane adds +0), so it
/// finds exactly the pairs that [`pair`] keeps and the sums are the same bit for bit; `route`
/// picks one (tests).
fn pairs_found(
    pen: &PairInteraction,
    points: &mut Points,
    x: &[f32],
    mut grad: Option<&mut [f32]>,
    route: Option<Route>,
) -> f32 {
    let lay = pen.layout;
    for i in 0..lay.count {
        points.set(i, lay.position(x, i));
    }
    let cut = pen.cut();
    let mut w = 0.0f32;
    let mut found = |i: usize, j: usize| pair(pen, cut, x, (i, j), &mut w, grad.as_deref_mut());
    match route {
        None => points.pairs_within(cut.0, &mut found),
        Some(r) => assert!(points.pairs_within_on(r, cut.0, &mut found), "route ran"),
    }
    w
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

#[cfg(test)]
mod tests;
