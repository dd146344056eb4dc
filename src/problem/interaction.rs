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

use std::ops::Range;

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

/// The most agent pairs of one sample in a block of W's tensor formula (its rows times its
/// columns): the block's largest temporary, the differences `[n, rows, columns, k]`, then holds
/// at most n·k·2¹⁶ numbers whatever the number of agents (50 MB at n = 64, k = 3), where all
/// pairs at once are n·k·N² (770 MB at N = 1000). Up to N = 256 agents one block holds every
/// pair, as before the blocks.
pub const PAIRS_PER_BLOCK: usize = 1 << 16;

/// The agent rows of a block among `agents`: B = max(1, min(N, ⌊2¹⁶ / N⌋)).
pub fn block_rows(agents: usize) -> usize {
    (PAIRS_PER_BLOCK / agents.max(1)).clamp(1, agents.max(1))
}

/// The differences and squared distances of the agents `rows` against the agents from
/// `rows.start` on (the columns j ≥ the block's first row: no block lies wholly below the
/// diagonal), from the exact differences p_i − p_j (to f32 rounding of d² itself).
///
/// # Shapes
/// - `p`: `[n, agents, k]`; returns `[n, rows, columns, k]` and `[n, rows, columns]`, with
///   columns = agents − `rows.start`
fn pair_block(p: &Tensor<3>, rows: Range<usize>) -> (Tensor<4>, Tensor<3>) {
    let [n, agents, k] = p.dims();
    let (b, c) = (rows.len(), agents - rows.start);
    let part = |r: Range<usize>| {
        if r.len() == agents {
            p.clone()
        } else {
            p.clone().narrow(1, r.start, r.len())
        }
    };
    let diff =
        part(rows.clone()).reshape([n, b, 1, k]) - part(rows.start..agents).reshape([n, 1, c, k]);
    let d2 = (diff.clone() * diff.clone()).sum_dim(3).reshape([n, b, c]);
    (diff, d2)
}

/// The squared distances |p_i − p_j|² between all agents of each sample: one block of
/// [`pair_block`] (tests compare against it; it is N² per sample, so nothing else calls it).
///
/// # Shapes
/// - `p`: `[n, agents, k]`; returns `[n, agents, agents]`
#[cfg(test)]
pub fn pairwise_square_distances(p: Tensor<3>) -> Tensor<3> {
    let agents = p.dims()[1];
    pair_block(&p, 0..agents).1
}

/// W = Σ_{i<j, d_ij < cutoff} exp(−d_ij²/(2r²)) for each sample, in blocks of [`block_rows`]
/// agent rows (one block up to 256 agents).
///
/// # Shapes
/// - `p`: `[n, agents, k]`; returns `[n, 1]`
pub fn pair_interaction(p: Tensor<3>, radius: f32, cutoff: f32) -> Tensor<2> {
    let rows = block_rows(p.dims()[1]);
    pair_interaction_in_blocks(p, radius, cutoff, rows)
}

/// [`pair_interaction`] in blocks of `rows` agent rows: each block, rows i against the
/// columns j ≥ its first row, adds its pairs i < j to W and, when autodiff tracks `p`, their
/// derivative ∂W/∂p_i = −Σ_j w_ij (p_i − p_j)/r² to the rows i and, with the other sign, to the
/// columns j, from the exact differences. The blocks run outside the autodiff graph; W enters it
/// as W + ⟨∂W/∂p, p⟩ − ⟨∂W/∂p, p⟩|detached, whose value is W and whose derivative is ∂W/∂p
/// (first order, all burn's autodiff takes). So a stage's graph keeps the `[n, agents, k]`
/// derivative, not every block's `[n, rows, columns]` weights and masks, which over the blocks
/// would again be N²/2 per sample and stage.
///
/// # Shapes
/// - `p`: `[n, agents, k]`; returns `[n, 1]`
fn pair_interaction_in_blocks(p: Tensor<3>, radius: f32, cutoff: f32, rows: usize) -> Tensor<2> {
    let [n, agents, k] = p.dims();
    let device = p.device();
    let tracked = p.is_tracked();
    let fixed = p.clone().detach();
    let scale = -0.5 / (radius * radius);
    let mut w = Tensor::zeros([n, 1], &device);
    let mut grad_rows = Vec::new(); // [n, rows, k] per block
    let mut grad = Tensor::zeros([n, agents, k], &device);
    for start in (0..agents).step_by(rows.max(1)) {
        let block = start..(start + rows.max(1)).min(agents);
        let (diff, d2) = pair_block(&fixed, block.clone());
        let [_, b, c] = d2.dims();
        let far = d2.clone().greater_equal_elem(cutoff * cutoff);
        // The unordered pairs i < j: the block's column above its row.
        let weights = d2.mul_scalar(scale).exp().mask_fill(far, 0.0).triu(1);
        w = w + weights.clone().reshape([n, b * c]).sum_dim(1);
        if tracked {
            // ∂w_ij/∂p_i = 2·scale·w_ij (p_i − p_j) = −∂w_ij/∂p_j
            let share = diff * weights.reshape([n, b, c, 1]).mul_scalar(2.0 * scale);
            grad_rows.push(share.clone().sum_dim(2).reshape([n, b, k]));
            let cols = share.sum_dim(1).reshape([n, c, k]).neg();
            grad = grad + pad_front(cols, start);
        }
    }
    if !tracked {
        return w;
    }
    let grad = grad + Tensor::cat(grad_rows, 1); // ∂W/∂p, [n, agents, k]
    let linear = (grad * p).reshape([n, agents * k]).sum_dim(1); // [n, 1]
    w + (linear.clone() - linear.detach())
}

/// `t` after `count` rows of zeros along dimension 1.
///
/// # Shapes
/// - `t`: `[n, c, k]`; returns `[n, count + c, k]`
fn pad_front(t: Tensor<3>, count: usize) -> Tensor<3> {
    if count == 0 {
        return t;
    }
    let [n, _, k] = t.dims();
    let zeros = Tensor::zeros([n, count, k], &t.device());
    Tensor::cat(vec![zeros, t], 1)
}

#[cfg(test)]
mod tests;
