//! Control-affine dynamics (SPEC §2): f(t, x, u) = a(t, x) + B(t, x) u with the running cost
//! L = ½ uᵀ R u + ℓ(t, x), R diagonal and positive.
//!
//! The optimal control and the Hamiltonian follow once for every such system:
//!
//! ```text
//! u*(t, x, p) = argmax_u { −pᵀ(a + B u) − ½ uᵀ R u − ℓ } = −R⁻¹ Bᵀ p
//! H(t, x, p)  = −pᵀ a + ½ (Bᵀp)ᵀ R⁻¹ (Bᵀp) − ℓ,    ∇ₚH = −a − B R⁻¹ Bᵀ p = −f(t, x, u*)
//! ```
//!
//! With control bounds lo ≤ u ≤ hi (a custom system's `control_bounds`), the pre-Hamiltonian
//! is a sum of one concave parabola per control (R is diagonal), so its maximiser over the box is
//! u* = clip(−R⁻¹Bᵀp, lo, hi) entry by entry; H = −p·f(u*) − L(u*) follows from it as before
//! ([`super::Problem::closed_loop`]), and ∇ₚH = −f(t, x, u*) still holds (Danskin).
//!
//! A system states a, B (as the products B u and Bᵀ p, which is all the method needs), R and
//! ℓ; nothing else writes its own u*. Each product has a tensor form (the rollout, differentiated
//! by autodiff) and a host form for one state (the real-time controller); tests pin the two.

pub mod custom;
pub mod expression;
mod integrator;
pub mod lowering;
pub mod quadcopter;

use burn::tensor::Tensor;

use crate::tensor_io::row;

pub use custom::{Custom, DynamicsSpec};
pub use integrator::Integrator;
pub use lowering::{GraphOps, Node};
pub use quadcopter::Quadcopter;

/// A control-affine system ẋ = a(t, x) + B(t, x) u with control cost ½ uᵀ R u + ℓ(t, x).
pub trait ControlAffine: Send + Sync + std::fmt::Debug {
    /// State dimension d.
    fn state_dim(&self) -> usize;

    /// Control dimension c.
    fn control_dim(&self) -> usize;

    /// A boxed copy (the real-time controller keeps its own).
    fn clone_box(&self) -> Box<dyn ControlAffine>;

    /// The diagonal of R, length c, every entry > 0.
    fn control_weights(&self) -> &[f32];

    /// Whether a, B and ℓ do not depend on t.
    fn is_autonomous(&self) -> bool {
        true
    }

    /// The drift a(t, x), or `None` when a = 0.
    ///
    /// # Shapes
    /// - `x`: `[n, d]`; returns `[n, d]`
    fn drift(&self, t: f32, x: Tensor<2>) -> Option<Tensor<2>>;

    /// B(t, x) u.
    ///
    /// # Shapes
    /// - `x`: `[n, d]`, `u`: `[n, c]`; returns `[n, d]`
    fn input(&self, t: f32, x: Tensor<2>, u: Tensor<2>) -> Tensor<2>;

    /// B(t, x)ᵀ p.
    ///
    /// # Shapes
    /// - `x`, `p`: `[n, d]`; returns `[n, c]`
    fn input_transpose(&self, t: f32, x: Tensor<2>, p: Tensor<2>) -> Tensor<2>;

    /// The control-independent running cost ℓ(t, x) the system carries (2 per quadcopter),
    /// or `None` when it is 0.
    ///
    /// # Shapes
    /// - `x`: `[n, d]`; returns `[n, 1]`
    fn state_cost(&self, t: f32, x: Tensor<2>) -> Option<Tensor<2>> {
        let _ = (t, x);
        None
    }

    /// a(t, x) for one state: `x` `[d]` → `out` `[d]` (zeros when a = 0).
    fn drift_host(&self, t: f32, x: &[f32], out: &mut [f32]);

    /// Adds B(t, x) u to `out`: `x` `[d]`, `u` `[c]`, `out` `[d]`.
    fn add_input_host(&self, t: f32, x: &[f32], u: &[f32], out: &mut [f32]);

    /// B(t, x)ᵀ p for one state: `x`, `p` `[d]` → `out` `[c]`.
    fn input_transpose_host(&self, t: f32, x: &[f32], p: &[f32], out: &mut [f32]);

    /// B(t, x)ᵀ p for one state whose p is zero outside `support` (indices into `[d]`,
    /// ascending): writes the entries of `out` (`[c]`) that can be nonzero, lists them
    /// ascending in `written` (cleared first), and leaves the other entries of `out` as they
    /// were. The safety filter's rows are such products: a barrier's gradient touches one or
    /// two agents of N. The default computes all of Bᵀp and lists every entry; a system whose
    /// B is block-diagonal by agent computes only the blocks `support` touches, the same
    /// numbers as [`Self::input_transpose_host`] there.
    fn input_transpose_host_sparse(
        &self,
        t: f32,
        x: &[f32],
        p: &[f32],
        support: &[usize],
        out: &mut [f32],
        written: &mut Vec<usize>,
    ) {
        let _ = support;
        self.input_transpose_host(t, x, p, out);
        written.clear();
        written.extend(0..out.len());
    }

    /// B(t, x)ᵀ p as standard operators ([`lowering`]), for exporting the feedback law:
    /// `t` `[n, 1]`, `x` and `p` `[n, d]` → `[n, c]`. `None` for a system without that form,
    /// which then cannot be exported.
    fn lower_input_transpose(
        &self,
        g: &mut dyn GraphOps,
        t: Node,
        x: Node,
        p: Node,
    ) -> Option<Node> {
        let _ = (g, t, x, p);
        None
    }

    /// `[lo, hi]` for each control (±inf allowed), when the controls are bounded; u* is then
    /// clipped to them ([`optimal_control`], [`HostClosedLoop::control`]).
    fn control_bounds(&self) -> Option<&[[f32; 2]]> {
        None
    }

    /// The names of the state's and of the control's entries, when the system knows them.
    fn entry_names(&self) -> Option<(Vec<String>, Vec<String>)> {
        None
    }
}

/// Calls `block(x_a, p_a, out_a)` for each agent block a that `support` (ascending indices
/// into `[d]`) touches, ascending and once each, with agent a's `s` entries of `x` and `p` and
/// its `c` entries of `out`, and lists those blocks' controls in `written` (cleared first): the
/// [`ControlAffine::input_transpose_host_sparse`] of the block-diagonal systems.
fn for_touched_blocks(
    support: &[usize],
    (s, c): (usize, usize),
    (x, p): (&[f32], &[f32]),
    out: &mut [f32],
    written: &mut Vec<usize>,
    mut block: impl FnMut(&[f32], &[f32], &mut [f32]),
) {
    written.clear();
    let mut last = None;
    for &k in support {
        let a = k / s.max(1);
        if last != Some(a) {
            last = Some(a);
            written.extend(a * c..(a + 1) * c);
            let states = a * s..(a + 1) * s;
            block(&x[states.clone()], &p[states], &mut out[a * c..(a + 1) * c]);
        }
    }
}

/// Whether every weight of R is 1 (then R and R⁻¹ are skipped, which keeps ż = u problems'
/// numbers exactly those of u* = −p).
fn unit_weights(sys: &dyn ControlAffine) -> bool {
    sys.control_weights().iter().all(|&r| r == 1.0)
}

/// u* = clip(−R⁻¹ Bᵀ p, lo, hi) (no clip without bounds).
///
/// # Shapes
/// - `x`, `p`: `[n, d]`; returns `[n, c]`
pub fn optimal_control(sys: &dyn ControlAffine, t: f32, x: Tensor<2>, p: Tensor<2>) -> Tensor<2> {
    let device = x.device();
    let btp = sys.input_transpose(t, x, p);
    let u = if unit_weights(sys) {
        -btp
    } else {
        let inv: Vec<f32> = sys.control_weights().iter().map(|r| -1.0 / r).collect();
        btp * row(&inv, &device)
    };
    match sys.control_bounds() {
        Some(bounds) => clip_to_bounds(u, bounds),
        None => u,
    }
}

/// The finite stand-ins of a box's sides (±inf → ±f32::MAX, so that no inf enters the graph).
fn bound_rows(bounds: &[[f32; 2]]) -> (Vec<f32>, Vec<f32>) {
    let finite = |v: f32| v.clamp(-f32::MAX, f32::MAX);
    bounds
        .iter()
        .map(|[lo, hi]| (finite(*lo), finite(*hi)))
        .unzip()
}

/// u clipped column by column to `bounds`: exactly lo or hi where it is outside (burn's
/// autodiff gives 0 there).
///
/// # Shapes
/// - `u`: `[n, c]`, `bounds`: `[c]`; returns `[n, c]`
pub fn clip_to_bounds(u: Tensor<2>, bounds: &[[f32; 2]]) -> Tensor<2> {
    let [n, c] = u.dims();
    let device = u.device();
    let (lo, hi) = bound_rows(bounds);
    let (lo, hi) = (row(&lo, &device), row(&hi, &device)); // [1, c]
    u.max_pair(lo.expand([n, c])).min_pair(hi.expand([n, c]))
}

/// f(t, x, u) = a(t, x) + B(t, x) u.
///
/// # Shapes
/// - `x`: `[n, d]`, `u`: `[n, c]`; returns `[n, d]`
pub fn velocity(sys: &dyn ControlAffine, t: f32, x: Tensor<2>, u: Tensor<2>) -> Tensor<2> {
    let bu = sys.input(t, x.clone(), u);
    match sys.drift(t, x) {
        Some(a) => a + bu,
        None => bu,
    }
}

/// ½ uᵀ R u row-wise.
///
/// # Shapes
/// - `u`: `[n, c]`; returns `[n, 1]`
pub fn control_cost(sys: &dyn ControlAffine, u: Tensor<2>) -> Tensor<2> {
    if unit_weights(sys) {
        return super::half_square_norm(u);
    }
    let weights: Vec<f32> = sys.control_weights().iter().map(|r| 0.5 * r).collect();
    let weights = row(&weights, &u.device());
    (u.clone() * u * weights).sum_dim(1)
}

/// The workspace for the host form of u* and f for one state.
#[derive(Debug, Clone)]
pub struct HostClosedLoop {
    btp: Vec<f32>,
    inv_weights: Vec<f32>,
    /// lo and hi of each control (±inf without bounds).
    lo: Vec<f32>,
    hi: Vec<f32>,
}

impl HostClosedLoop {
    pub fn new(sys: &dyn ControlAffine) -> Self {
        let c = sys.control_dim();
        let (lo, hi) = match sys.control_bounds() {
            Some(b) => b.iter().map(|[lo, hi]| (*lo, *hi)).unzip(),
            None => (vec![f32::NEG_INFINITY; c], vec![f32::INFINITY; c]),
        };
        HostClosedLoop {
            btp: vec![0.0; c],
            inv_weights: sys.control_weights().iter().map(|r| 1.0 / r).collect(),
            lo,
            hi,
        }
    }

    /// u = clip(−R⁻¹ Bᵀ p, lo, hi) for one state: `x`, `p` `[d]` → `u` `[c]`.
    pub fn control(
        &mut self,
        sys: &dyn ControlAffine,
        t: f32,
        x: &[f32],
        p: &[f32],
        u: &mut [f32],
    ) {
        sys.input_transpose_host(t, x, p, &mut self.btp);
        for (k, u) in u.iter_mut().enumerate() {
            *u = (-self.btp[k] * self.inv_weights[k]).clamp(self.lo[k], self.hi[k]);
        }
    }

    /// f = a + B u for one state: `x` `[d]`, `u` `[c]` → `f` `[d]`.
    pub fn velocity(sys: &dyn ControlAffine, t: f32, x: &[f32], u: &[f32], f: &mut [f32]) {
        sys.drift_host(t, x, f);
        sys.add_input_host(t, x, u, f);
    }
}

/// The control that best holds the state `x` still at time `t`: the least-squares solution of
/// a(t, x) + B(t, x) u = 0, `[c]` (a quadcopter's hover thrust m g when level; 0 for ż = u).
/// B is read column by column from [`ControlAffine::add_input_host`]; a direction B does not
/// reach (a zero column) gets 0.
pub fn rest_control(sys: &dyn ControlAffine, t: f32, x: &[f32]) -> Vec<f32> {
    let (d, c) = (sys.state_dim(), sys.control_dim());
    let mut a = vec![0.0f32; d];
    sys.drift_host(t, x, &mut a);
    let mut columns = Vec::with_capacity(c);
    let mut e = vec![0.0f32; c];
    for j in 0..c {
        e[j] = 1.0;
        let mut col = vec![0.0f32; d];
        sys.add_input_host(t, x, &e, &mut col);
        e[j] = 0.0;
        columns.push(col);
    }
    let dot =
        |u: &[f32], v: &[f32]| -> f64 { u.iter().zip(v).map(|(&p, &q)| p as f64 * q as f64).sum() };
    // The normal equations BᵀB u = −Bᵀa, by Gaussian elimination with partial pivoting.
    let mut m: Vec<Vec<f64>> = (0..c)
        .map(|i| {
            let mut row: Vec<f64> = (0..c).map(|j| dot(&columns[i], &columns[j])).collect();
            row.push(-dot(&columns[i], &a));
            row
        })
        .collect();
    let scale = m
        .iter()
        .map(|r| r[..c].iter().fold(0.0f64, |s, v| s.max(v.abs())))
        .fold(0.0, f64::max);
    let tiny = 1e-12 * scale.max(f64::MIN_POSITIVE);
    let mut pivots = vec![None; c];
    let mut row = 0;
    for col in 0..c {
        let Some(p) = (row..c).max_by(|&i, &j| m[i][col].abs().total_cmp(&m[j][col].abs())) else {
            break;
        };
        if m[p][col].abs() <= tiny {
            continue;
        }
        m.swap(row, p);
        let pivot = m[row].clone();
        for (i, r) in m.iter_mut().enumerate() {
            if i != row {
                let f = r[col] / pivot[col];
                for (v, q) in r[col..].iter_mut().zip(&pivot[col..]) {
                    *v -= f * q;
                }
            }
        }
        pivots[col] = Some(row);
        row += 1;
    }
    pivots
        .iter()
        .enumerate()
        .map(|(col, p)| p.map_or(0.0, |r| (m[r][c] / m[r][col]) as f32))
        .collect()
}
