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
        if (LANES..=MAX_LANE_AGENTS).contains(&self.layout.count) {
            pairs_found_in_lanes(self, x, grad)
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
    let e = crate::fast_math::exp_nonpositive(d2 * scale);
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

/// Partners j tested together for one agent i in [`pairs_found_in_lanes`] (an AVX-512
/// register); scenarios with fewer agents go pair by pair.
const LANES: usize = 16;
/// Agents up to which [`pairs_found_in_lanes`] keeps the positions on the stack (more go pair
/// by pair).
const MAX_LANE_AGENTS: usize = 256;

/// [`pairs_one_by_one`], the same numbers bit for bit, with the pairs inside the cut-off found
/// 16 at a time where the CPU has AVX-512 (else pair by pair): in the swarm's training few of
/// the 1225 pairs are inside, and the test of each, one by one, was most of the term's time.
fn pairs_found_in_lanes(pen: &PairInteraction, x: &[f32], grad: Option<&mut [f32]>) -> f32 {
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx512f") {
        // SAFETY: the CPU has AVX-512F (checked just above).
        return unsafe { pairs_found_avx512(pen, x, grad) };
    }
    pairs_one_by_one(pen, x, grad)
}

/// The positions are copied into one array per coordinate; agent i's squared distances to 16
/// partners are computed in a register with the operations of [`pair`], in its order (a third
/// coordinate of 0 in the plane adds +0), and the partners inside the cut-off (or at a NaN
/// distance) are handed to [`pair`] in the order of the loop.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn pairs_found_avx512(pen: &PairInteraction, x: &[f32], mut grad: Option<&mut [f32]>) -> f32 {
    use std::arch::x86_64::*;
    let lay = pen.layout;
    let count = lay.count;
    assert!(count <= MAX_LANE_AGENTS);
    let padded = count.div_ceil(LANES) * LANES;
    let mut p = [[0.0f32; MAX_LANE_AGENTS]; 3];
    for (k, coordinate) in p.iter_mut().enumerate().take(lay.dim) {
        for (i, v) in coordinate.iter_mut().enumerate().take(count) {
            *v = x[lay.offset(i) + k];
        }
    }
    let cut = pen.cut();
    let c2 = _mm512_set1_ps(cut.0);
    let mut w = 0.0f32;
    for i in 0..count {
        let pi = [0, 1, 2].map(|k| _mm512_set1_ps(p[k][i]));
        for j0 in ((i + 1) / LANES * LANES..padded).step_by(LANES) {
            let mut d2 = _mm512_setzero_ps();
            for k in 0..3 {
                // SAFETY: j0 + 16 ≤ padded ≤ MAX_LANE_AGENTS.
                let pj = unsafe { _mm512_loadu_ps(p[k].as_ptr().add(j0)) };
                let d = _mm512_sub_ps(pi[k], pj);
                d2 = _mm512_add_ps(d2, _mm512_mul_ps(d, d));
            }
            // Not d² ≥ c² (true for NaN), for the partners j0 + l with i < j < count.
            let not_outside = _mm512_cmp_ps_mask::<_CMP_NGE_UQ>(d2, c2) as u32;
            let (first, end) = ((i + 1).saturating_sub(j0), (count - j0).min(LANES));
            let partners = ((1u32 << end) - 1) & !((1u32 << first) - 1);
            let mut inside = not_outside & partners;
            while inside != 0 {
                let j = j0 + inside.trailing_zeros() as usize;
                inside &= inside - 1;
                pair(pen, cut, x, (i, j), &mut w, grad.as_deref_mut());
            }
        }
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
mod tests {
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::*;

    /// The pairs found in lanes give what the pairs one by one give, bit for bit, in the plane
    /// with velocities between the positions and in space, with pairs inside and outside the
    /// cut-off, and with a NaN and an infinite coordinate.
    #[test]
    fn pairs_found_in_lanes_are_the_pairs_one_by_one() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let layouts = [(50, 3, 3), (21, 2, 4), (16, 2, 2), (33, 3, 6)];
        for (count, dim, stride) in layouts {
            let lay = AgentLayout { count, dim, stride };
            let pen = PairInteraction {
                layout: lay,
                radius: 0.4,
                cutoff: 0.88,
            };
            for case in 0..6 {
                let mut x: Vec<f32> = (0..lay.state_dim())
                    .map(|_| rng.random_range(-1.5..1.5f32))
                    .collect();
                match case {
                    4 => x[lay.offset(7)] = f32::NAN,
                    5 => x[lay.offset(3) + 1] = f32::INFINITY,
                    _ => {}
                }
                let mut g_lanes = vec![0.25f32; x.len()];
                let mut g_pairs = g_lanes.clone();
                let lanes = pairs_found_in_lanes(&pen, &x, Some(&mut g_lanes));
                let pairs = pairs_one_by_one(&pen, &x, Some(&mut g_pairs));
                let what = format!("{count} agents in {dim} dimensions, case {case}");
                assert!(pairs > 0.0 || pairs.is_nan(), "{what}: no pair inside");
                assert_eq!(
                    lanes.to_bits(),
                    pairs.to_bits(),
                    "{what}: W {lanes} vs {pairs}"
                );
                let values_only = pairs_found_in_lanes(&pen, &x, None);
                assert_eq!(values_only.to_bits(), pairs.to_bits(), "{what}: W alone");
                let bits = |v: &[f32]| v.iter().map(|g| g.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&g_lanes), bits(&g_pairs), "{what}: ∂W");
            }
        }
    }
}
