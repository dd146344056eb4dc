//! The safety filter's quadratic program: the projection of a nominal control onto half-spaces,
//!
//! ```text
//! minimise ½ |u − u₀|²   subject to   a_kᵀ u ≥ b_k,  k = 1 … K,
//! ```
//!
//! solved through its dual, a QP over λ ≥ 0 only: u = u₀ + Aᵀλ with λ minimising
//! ½ λᵀ(AAᵀ + εI)λ − λᵀ(b − A u₀). The dual is solved exactly by an active-set method (the
//! Lawson–Hanson scheme for non-negative least squares, with the QP's matrix in place of the
//! normal equations): each step solves the equations of the free multipliers by Cholesky, and
//! the method ends after finitely many steps. K is the number of barriers near an agent, a few
//! dozen at most, so a dense K × K matrix is the fast choice.
//!
//! The small ε makes the program that of soft constraints, ½|u − u₀|² + |s|²/(2ε) with
//! a_kᵀu + s_k ≥ b_k: always solvable. Where the hard program is feasible its solution moves by
//! about ε|λ| (1e-12 relative here); where it is not, the result is the control of least squared
//! violation nearest u₀, which [`Status::Infeasible`] reports with the violation left. No input
//! gives a NaN: a non-finite row, bound or u₀ returns u₀ with [`Status::NonFinite`].
//!
//! The objective is a sum over the control's entries, so the program falls apart into
//! independent ones over the groups of entries that the rows tie together (two entries are in
//! one group when some row has both, directly or through a chain of rows): [`project_split`]
//! solves each group that u₀ violates on its own, which is the same projection at a fraction of
//! the cost when the rows are sparse (a pair barrier has the controls of its two agents) and
//! many (a crowded swarm's).

/// The constraints a_kᵀ u ≥ b_k on a control of `c` entries, row-major `[K, c]`, with each
/// row's nonzero entries listed (a barrier's row has the controls of one or two agents, so the
/// products with u and the split into groups cost the nonzeros, not K · c).
#[derive(Debug, Clone, Default)]
pub struct HalfSpaces {
    c: usize,
    rows: Vec<f64>,
    bounds: Vec<f64>,
    /// The nonzero entries' indices of every row, in order; row k's are
    /// `nonzeros[starts[k]..starts[k + 1]]`.
    nonzeros: Vec<usize>,
    starts: Vec<usize>,
}

impl HalfSpaces {
    /// No constraint yet, on controls of `c` entries.
    pub fn new(c: usize) -> Self {
        HalfSpaces {
            c,
            rows: Vec::new(),
            bounds: Vec::new(),
            nonzeros: Vec::new(),
            starts: vec![0],
        }
    }

    /// Removes every constraint (keeping the allocations).
    pub fn clear(&mut self) {
        self.rows.clear();
        self.bounds.clear();
        self.nonzeros.clear();
        self.starts.clear();
        self.starts.push(0);
    }

    /// Adds aᵀ u ≥ b; `a` has `c` entries.
    pub fn push(&mut self, a: &[f64], b: f64) {
        assert_eq!(a.len(), self.c, "a constraint row has c entries");
        self.rows.extend_from_slice(a);
        self.bounds.push(b);
        self.nonzeros.extend(
            a.iter()
                .enumerate()
                .filter(|(_, v)| **v != 0.0)
                .map(|(e, _)| e),
        );
        self.starts.push(self.nonzeros.len());
    }

    /// The number of constraints K.
    pub fn len(&self) -> usize {
        self.bounds.len()
    }

    /// Whether there is no constraint.
    pub fn is_empty(&self) -> bool {
        self.bounds.is_empty()
    }

    /// a_k.
    pub(crate) fn row(&self, k: usize) -> &[f64] {
        &self.rows[k * self.c..(k + 1) * self.c]
    }

    /// The indices of a_k's nonzero entries (NaN counts as nonzero).
    fn support(&self, k: usize) -> &[usize] {
        &self.nonzeros[self.starts[k]..self.starts[k + 1]]
    }

    /// a_kᵀ u over a_k's nonzero entries.
    fn row_dot(&self, k: usize, u: &[f64]) -> f64 {
        let row = self.row(k);
        self.support(k).iter().map(|&e| row[e] * u[e]).sum()
    }

    /// b_k.
    #[cfg(test)]
    pub(crate) fn bound(&self, k: usize) -> f64 {
        self.bounds[k]
    }

    /// max_k (b_k − a_kᵀ u), at least 0: how far `u` is from satisfying every constraint.
    pub fn violation(&self, u: &[f64]) -> f64 {
        (0..self.len())
            .map(|k| self.bounds[k] - self.row_dot(k, u))
            .fold(0.0, f64::max)
    }

    /// Whether every row, bound and entry of `u` is finite (only the rows' nonzero entries
    /// need looking at).
    fn finite_with(&self, u: &[f64]) -> bool {
        u.iter().chain(&self.bounds).all(|v| v.is_finite())
            && (0..self.len()).all(|k| {
                let row = self.row(k);
                self.support(k).iter().all(|&e| row[e].is_finite())
            })
    }
}

/// How the program ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Status {
    /// Every constraint holds (to the tolerance): the result is the projection.
    Solved,
    /// The constraints contradict each other: the result is the least-violating control.
    Infeasible,
    /// A constraint or u₀ was not finite: the result is u₀, unchanged.
    NonFinite,
}

/// What [`project`] found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Outcome {
    pub status: Status,
    /// max_k (b_k − a_kᵀ u) at the result, ≥ 0.
    pub violation: f64,
    /// Active-set steps taken.
    pub steps: usize,
}

/// The relative size of the soft constraints' weight 1/ε against the rows' scale.
const SOFTNESS: f64 = 1e-12;

/// A constraint holds when b − aᵀu ≤ TOLERANCE · (1 + |b|).
pub const TOLERANCE: f64 = 1e-7;

/// Reusable buffers of [`project`].
#[derive(Debug, Clone, Default)]
pub struct Workspace {
    gram: Vec<f64>,
    residual: Vec<f64>,
    lambda: Vec<f64>,
    trial: Vec<f64>,
    free: Vec<usize>,
    chol: Vec<f64>,
    rhs: Vec<f64>,
}

/// Starts a projection: `u0` into `u` (both `[c]`), and the outcome without a solve where
/// there is none to do (`u0` or a row not finite, or `u0` satisfying every row).
fn settled(u0: &[f64], hs: &HalfSpaces, u: &mut [f64]) -> Option<Outcome> {
    assert!(
        u0.len() == hs.c && u.len() == hs.c,
        "u0 and u have c entries"
    );
    u.copy_from_slice(u0);
    if !hs.finite_with(u0) {
        return Some(Outcome {
            status: Status::NonFinite,
            violation: f64::INFINITY,
            steps: 0,
        });
    }
    (hs.violation(u0) == 0.0).then_some(Outcome {
        status: Status::Solved,
        violation: 0.0,
        steps: 0,
    })
}

/// The outcome of the result `u` after `steps` steps: solved where every row holds to
/// [`TOLERANCE`], else infeasible, with the violation left.
fn judged(hs: &HalfSpaces, u: &[f64], steps: usize) -> Outcome {
    let violation = hs.violation(u);
    let tolerance = TOLERANCE * (1.0 + hs.bounds.iter().fold(0.0f64, |m, b| m.max(b.abs())));
    Outcome {
        status: if violation <= tolerance {
            Status::Solved
        } else {
            Status::Infeasible
        },
        violation,
        steps,
    }
}

/// The control nearest `u0` with every constraint of `hs` satisfied, into `u` (both `[c]`).
pub fn project(u0: &[f64], hs: &HalfSpaces, work: &mut Workspace, u: &mut [f64]) -> Outcome {
    if let Some(done) = settled(u0, hs, u) {
        return done;
    }
    let k = hs.len();
    // The dual's matrix AAᵀ + εI and vector r = b − A u₀.
    let w = work;
    w.gram.clear();
    w.gram.resize(k * k, 0.0);
    let mut scale = 0.0f64;
    for i in 0..k {
        for j in 0..=i {
            let g = dot(hs.row(i), hs.row(j));
            w.gram[i * k + j] = g;
            w.gram[j * k + i] = g;
        }
        scale = scale.max(w.gram[i * k + i]);
    }
    let eps = SOFTNESS * scale.max(1e-300);
    for i in 0..k {
        w.gram[i * k + i] += eps;
    }
    w.residual.clear();
    w.residual
        .extend((0..k).map(|i| hs.bounds[i] - hs.row_dot(i, u0)));
    w.lambda.clear();
    w.lambda.resize(k, 0.0);
    w.free.clear();
    let steps = active_set(k, w);
    for (i, &l) in w.lambda.iter().enumerate() {
        if l != 0.0 {
            for (uj, aj) in u.iter_mut().zip(hs.row(i)) {
                *uj += l * aj;
            }
        }
    }
    judged(hs, u, steps)
}

/// Reusable buffers of [`project_split`].
#[derive(Debug, Clone, Default)]
pub struct SplitWorkspace {
    /// Union–find over the control's entries.
    parent: Vec<usize>,
    /// Each row's first nonzero entry (`usize::MAX`: a row of zeros).
    first: Vec<usize>,
    /// Rows and entries sorted by group.
    rows: Vec<(usize, usize)>,
    entries: Vec<(usize, usize)>,
    /// The local index of each entry within its group.
    local: Vec<usize>,
    group: HalfSpaces,
    u0: Vec<f64>,
    u: Vec<f64>,
    inner: Workspace,
}

/// The root of `a`'s set in the union–find forest `parent`, halving the path on the way.
fn find(parent: &mut [usize], mut a: usize) -> usize {
    while parent[a] != a {
        parent[a] = parent[parent[a]];
        a = parent[a];
    }
    a
}

/// [`project`], solved group by group (see the module docs): the same projection, one
/// program per group of control entries that the rows tie together, each group that `u0`
/// satisfies left at `u0`. The outcome is that of the whole program: its status by the
/// violation of every row at the result, its steps summed over the groups.
pub fn project_split(
    u0: &[f64],
    hs: &HalfSpaces,
    work: &mut SplitWorkspace,
    u: &mut [f64],
) -> Outcome {
    if let Some(done) = settled(u0, hs, u) {
        return done;
    }
    let (c, k) = (hs.c, hs.len());
    let w = work;
    w.parent.clear();
    w.parent.extend(0..c);
    w.first.clear();
    for r in 0..k {
        let support = hs.support(r);
        let first = support.first().copied().unwrap_or(usize::MAX);
        for &e in support.iter().skip(1) {
            let (x, y) = (find(&mut w.parent, first), find(&mut w.parent, e));
            if x != y {
                w.parent[x.max(y)] = x.min(y);
            }
        }
        w.first.push(first);
    }
    // Rows by group (their root), entries by group; rows of zeros have no group: they hold or
    // not whatever u is, and count only in the violation at the end.
    w.rows.clear();
    for r in 0..k {
        if w.first[r] != usize::MAX {
            let root = find(&mut w.parent, w.first[r]);
            w.rows.push((root, r));
        }
    }
    w.rows.sort_unstable();
    w.entries.clear();
    for e in 0..c {
        let root = find(&mut w.parent, e);
        w.entries.push((root, e));
    }
    w.entries.sort_unstable();
    w.local.clear();
    w.local.resize(c, 0);
    let mut steps = 0;
    let (mut ri, mut ei) = (0, 0);
    while ri < w.rows.len() {
        let root = w.rows[ri].0;
        let r_end = ri + w.rows[ri..].partition_point(|&(g, _)| g == root);
        while w.entries[ei].0 < root {
            ei += 1;
        }
        let e_end = ei + w.entries[ei..].partition_point(|&(g, _)| g == root);
        let group_rows = &w.rows[ri..r_end];
        let group_entries = &w.entries[ei..e_end];
        let violated = group_rows
            .iter()
            .any(|&(_, r)| hs.bounds[r] - hs.row_dot(r, u0) > 0.0);
        if violated {
            let cg = group_entries.len();
            for (l, &(_, e)) in group_entries.iter().enumerate() {
                w.local[e] = l;
            }
            w.group.c = cg;
            w.group.clear();
            w.u0.clear();
            w.u0.extend(group_entries.iter().map(|&(_, e)| u0[e]));
            for &(_, r) in group_rows {
                let start = w.group.rows.len();
                w.group.rows.resize(start + cg, 0.0);
                let row = hs.row(r);
                for &e in hs.support(r) {
                    w.group.rows[start + w.local[e]] = row[e];
                    w.group.nonzeros.push(w.local[e]);
                }
                w.group.bounds.push(hs.bounds[r]);
                w.group.starts.push(w.group.nonzeros.len());
            }
            w.u.clear();
            w.u.resize(cg, 0.0);
            steps += project(&w.u0, &w.group, &mut w.inner, &mut w.u).steps;
            for (l, &(_, e)) in group_entries.iter().enumerate() {
                u[e] = w.u[l];
            }
        }
        ri = r_end;
        ei = e_end;
    }
    judged(hs, u, steps)
}

/// Lawson–Hanson on min ½λᵀHλ − rᵀλ, λ ≥ 0, H = `work.gram` (positive definite), r =
/// `work.residual`; the solution into `work.lambda`. Returns the steps taken.
fn active_set(k: usize, w: &mut Workspace) -> usize {
    let mut steps = 0;
    let limit = 10 * k + 10;
    while steps < limit {
        // The most negative gradient entry among the multipliers held at 0.
        let mut best = None;
        let mut best_value = 0.0;
        for j in 0..k {
            if w.free.contains(&j) {
                continue;
            }
            let g = w.residual[j] - dot(&w.gram[j * k..(j + 1) * k], &w.lambda);
            if g > best_value * (1.0 + 1e-12) && g > 1e-14 * (1.0 + w.residual[j].abs()) {
                best = Some(j);
                best_value = g;
            }
        }
        let Some(j) = best else { break };
        w.free.push(j);
        loop {
            steps += 1;
            if !solve_free(k, w) {
                // H_FF lost positive definiteness to rounding: keep the last iterate.
                w.free.pop();
                return steps;
            }
            if w.free.iter().zip(&w.trial).all(|(_, &z)| z > 0.0) {
                for (&i, &z) in w.free.iter().zip(&w.trial) {
                    w.lambda[i] = z;
                }
                break;
            }
            // Step from λ towards the trial point until the first free multiplier reaches 0.
            let mut alpha = 1.0f64;
            for (&i, &z) in w.free.iter().zip(&w.trial) {
                if z <= 0.0 {
                    let l = w.lambda[i];
                    alpha = alpha.min(l / (l - z));
                }
            }
            for (&i, &z) in w.free.iter().zip(&w.trial) {
                w.lambda[i] += alpha * (z - w.lambda[i]);
            }
            let lambda = &mut w.lambda;
            w.free.retain(|&i| {
                if lambda[i] <= 1e-300 {
                    lambda[i] = 0.0;
                    false
                } else {
                    true
                }
            });
            if steps >= limit {
                return steps;
            }
        }
    }
    steps
}

/// Solves H_FF z = r_F by Cholesky into `work.trial` (in the order of `work.free`); false when
/// H_FF is not numerically positive definite.
fn solve_free(k: usize, w: &mut Workspace) -> bool {
    let f = w.free.len();
    w.chol.clear();
    w.chol.resize(f * f, 0.0);
    for a in 0..f {
        for b in 0..=a {
            let mut s = w.gram[w.free[a] * k + w.free[b]];
            for q in 0..b {
                s -= w.chol[a * f + q] * w.chol[b * f + q];
            }
            if a == b {
                if s <= 0.0 || !s.is_finite() {
                    return false;
                }
                w.chol[a * f + a] = s.sqrt();
            } else {
                w.chol[a * f + b] = s / w.chol[b * f + b];
            }
        }
    }
    w.rhs.clear();
    w.rhs.extend(w.free.iter().map(|&i| w.residual[i]));
    for a in 0..f {
        let mut s = w.rhs[a];
        for q in 0..a {
            s -= w.chol[a * f + q] * w.rhs[q];
        }
        w.rhs[a] = s / w.chol[a * f + a];
    }
    for a in (0..f).rev() {
        let mut s = w.rhs[a];
        for q in a + 1..f {
            s -= w.chol[q * f + a] * w.rhs[q];
        }
        w.rhs[a] = s / w.chol[a * f + a];
    }
    w.trial.clear();
    w.trial.extend_from_slice(&w.rhs);
    true
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

#[cfg(test)]
mod tests;
