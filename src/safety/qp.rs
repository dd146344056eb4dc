//! The safety filter's quadratic program: the projection of a nominal control onto half-spaces,
//!
//! ```text
//! minimise ½ |u − u₀|²   subject to   a_kᵀ u ≥ b_k,  k = 1 … K,
//! ```
//!
//! solved through its dual, a QP over λ ≥ 0 only: u = u₀ + Aᵀλ with λ minimising
//! ½ λᵀ(AAᵀ + εI)λ − λᵀ(b − A u₀). The dual is solved exactly by an active-set method (the
//! Lawson–Hanson scheme for non-negative least squares, with the QP's matrix in place of the
//! normal equations): each step solves the equations of the free multipliers F by a Cholesky
//! factor of H_FF that gains a row as a multiplier is freed and loses one by a rank-one update
//! as one returns to 0, and the method ends after finitely many steps. H is never formed: the
//! gradient r − Hλ of the multipliers at 0 comes from Aᵀλ and the rows' nonzeros, and H_FF's
//! rows from the free rows' nonzeros, so a step costs O(|F|² + the nonzeros), and an
//! overlapping swarm's group of a thousand coupled rows is solved in milliseconds. Rows that
//! are numerically dependent (agents on top of each other share a normal by the hundred) do
//! not make it cycle: a multiplier is freed only where its gradient exceeds the rounding of its
//! sum, and one whose trial value comes out ≤ 0 all the same is set aside until λ changes.
//!
//! The small ε makes the program that of soft constraints, ½|u − u₀|² + |s|²/(2ε) with
//! a_kᵀu + s_k ≥ b_k: always solvable. Where the hard program is feasible its solution moves by
//! about ε|λ| (1e-12 relative here); where it is not, the result is the control of least squared
//! violation nearest u₀, which [`Status::Infeasible`] reports with the violation left (computed
//! from the primal side on the free rows, where the dual's multipliers of size violation/ε
//! would leave their rounding in u₀ + Aᵀλ). No input
//! gives a NaN: a non-finite row, bound or u₀ returns u₀ with [`Status::NonFinite`]. No input
//! takes minutes either: a program whose steps reach [`WORK_LIMIT`] ends there with its last
//! iterate, [`Status::Unfinished`].
//!
//! The objective is a sum over the control's entries, so the program falls apart into
//! independent ones over the groups of entries that the rows tie together (two entries are in
//! one group when some row has both, directly or through a chain of rows): [`project_split`]
//! solves each group that u₀ violates on its own, which is the same projection at a fraction of
//! the cost when the rows are sparse (a pair barrier has the controls of its two agents) and
//! many (a crowded swarm's).

/// The constraints a_kᵀ u ≥ b_k on a control of `c` entries, `[K, c]`, stored by their
/// nonzero entries only (a barrier's row has the controls of one or two agents, so the storage,
/// the products with u and the split into groups cost the nonzeros, not K · c).
#[derive(Debug, Clone, Default)]
pub struct HalfSpaces {
    c: usize,
    bounds: Vec<f64>,
    /// The nonzero entries of every row, their indices ascending, and their values; row k's
    /// are `nonzeros[starts[k]..starts[k + 1]]` and `values[…]` of the same range.
    nonzeros: Vec<usize>,
    values: Vec<f64>,
    starts: Vec<usize>,
}

impl HalfSpaces {
    /// No constraint yet, on controls of `c` entries.
    pub fn new(c: usize) -> Self {
        HalfSpaces {
            c,
            bounds: Vec::new(),
            nonzeros: Vec::new(),
            values: Vec::new(),
            starts: vec![0],
        }
    }

    /// Removes every constraint (keeping the allocations).
    pub fn clear(&mut self) {
        self.bounds.clear();
        self.nonzeros.clear();
        self.values.clear();
        self.starts.clear();
        self.starts.push(0);
    }

    /// Adds aᵀ u ≥ b; `a` has `c` entries, of which the nonzero ones are kept (NaN counts as
    /// nonzero).
    pub fn push(&mut self, a: &[f64], b: f64) {
        assert_eq!(a.len(), self.c, "a constraint row has c entries");
        self.push_entries(a.iter().copied().enumerate(), b);
    }

    /// Adds the constraint a · u ≥ b given a's entries (index, value), the indices ascending
    /// and below c; the entries not given are 0, and so are those given as 0 (not stored).
    pub fn push_entries(&mut self, a: impl IntoIterator<Item = (usize, f64)>, b: f64) {
        self.bounds.push(b);
        let mut next = 0;
        for (e, v) in a {
            assert!(
                e >= next && e < self.c,
                "a constraint row's indices ascend below c"
            );
            next = e + 1;
            if v != 0.0 {
                self.nonzeros.push(e);
                self.values.push(v);
            }
        }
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

    /// a_k, all its c entries.
    #[cfg(test)]
    pub(crate) fn dense_row(&self, k: usize) -> Vec<f64> {
        let mut row = vec![0.0; self.c];
        for (&e, &v) in self.support(k).iter().zip(self.entries(k)) {
            row[e] = v;
        }
        row
    }

    /// The indices of a_k's nonzero entries, ascending.
    fn support(&self, k: usize) -> &[usize] {
        &self.nonzeros[self.starts[k]..self.starts[k + 1]]
    }

    /// The values of a_k's nonzero entries, in the order of [`HalfSpaces::support`].
    fn entries(&self, k: usize) -> &[f64] {
        &self.values[self.starts[k]..self.starts[k + 1]]
    }

    /// a_kᵀ u over a_k's nonzero entries.
    fn row_dot(&self, k: usize, u: &[f64]) -> f64 {
        self.support(k)
            .iter()
            .zip(self.entries(k))
            .map(|(&e, &v)| v * u[e])
            .sum()
    }

    /// a_kᵀu, as [`HalfSpaces::row_dot`], and Σ_e |a_ke u_e|, the size of the terms summed.
    fn row_dot_size(&self, k: usize, u: &[f64]) -> (f64, f64) {
        self.support(k)
            .iter()
            .zip(self.entries(k))
            .fold((0.0, 0.0), |(s, m), (&e, &v)| {
                let term = v * u[e];
                (s + term, m + term.abs())
            })
    }

    /// a_iᵀa_j, over the nonzeros both rows have (the supports are ascending).
    fn rows_dot(&self, i: usize, j: usize) -> f64 {
        let (si, vi) = (self.support(i), self.entries(i));
        let (sj, vj) = (self.support(j), self.entries(j));
        let (mut p, mut q, mut sum) = (0, 0, 0.0);
        while p < si.len() && q < sj.len() {
            match si[p].cmp(&sj[q]) {
                std::cmp::Ordering::Less => p += 1,
                std::cmp::Ordering::Greater => q += 1,
                std::cmp::Ordering::Equal => {
                    sum += vi[p] * vj[q];
                    p += 1;
                    q += 1;
                }
            }
        }
        sum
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
        u.iter()
            .chain(&self.bounds)
            .chain(&self.values)
            .all(|v| v.is_finite())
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
    /// The method reached its bound on the work of one program ([`WORK_LIMIT`]) before the
    /// end: the result is its last iterate u₀ + Aᵀλ (λ ≥ 0, the dual objective lowered at
    /// every step), with the violation it leaves; a projection may be nearer u₀.
    Unfinished,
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

/// A multiplier held at 0 is freed only where its gradient b_j − a_jᵀu exceeds this times
/// 1 + |b_j − a_jᵀu₀| + Σ_e |a_je (u − u₀)_e|: what the sums' rounding cannot make up.
const GRADIENT_ROUNDING: f64 = 1e-14;

/// The bound on one program's work, in the multiply-adds of the active-set steps as counted
/// (each the gradient's pass over the rows' nonzeros, and the O(|F|²) solves and updates of
/// the factor): twice what the largest programs that end take, 200 agents on top of each
/// other or 300 in a dense cloud; 300 stacked in space reach it (timings in
/// docs/performance.md).
pub const WORK_LIMIT: u64 = 2_000_000_000;

/// A constraint holds when b − aᵀu ≤ TOLERANCE · (1 + |b|).
pub const TOLERANCE: f64 = 1e-7;

/// Reusable buffers of [`project`].
#[derive(Debug, Clone, Default)]
pub struct Workspace {
    /// r = b − A u₀, `[K]`.
    residual: Vec<f64>,
    /// The dual's multipliers λ, `[K]`.
    lambda: Vec<f64>,
    /// Aᵀλ over the free multipliers, `[c]`: u − u₀ at λ.
    shift: Vec<f64>,
    /// The free multipliers' rows, in the order of `chol`'s rows, and a mask of them `[K]`.
    free: Vec<usize>,
    is_free: Vec<bool>,
    /// The multipliers held at 0 whose freeing came out non-positive (rounding), not tried
    /// again until λ changes; a mask `[K]` and their list.
    aside: Vec<bool>,
    set_aside: Vec<usize>,
    /// The Cholesky factor L of H_FF, lower-triangular rows packed: L_ab at a(a+1)/2 + b.
    chol: Vec<f64>,
    /// The equations' solution z (H_FF z = r_F, in the order of `free`), and a scratch column.
    trial: Vec<f64>,
    column: Vec<f64>,
    /// [`polish`]'s entries (those of the free rows), each entry's place among them
    /// (`usize::MAX`: in no free row), and its matrix εI + A_FᵀA_F, then its Cholesky factor.
    entries: Vec<usize>,
    local: Vec<usize>,
    normal: Vec<f64>,
    /// A bound in place of [`WORK_LIMIT`] (the tests' smaller one; `None`: that one).
    work_limit: Option<u64>,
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

/// The place of L_ab (b ≤ a) in a packed lower-triangular factor.
fn tri(a: usize, b: usize) -> usize {
    a * (a + 1) / 2 + b
}

/// The control nearest `u0` with every constraint of `hs` satisfied, into `u` (both `[c]`).
pub fn project(u0: &[f64], hs: &HalfSpaces, work: &mut Workspace, u: &mut [f64]) -> Outcome {
    if let Some(done) = settled(u0, hs, u) {
        return done;
    }
    let k = hs.len();
    let w = work;
    // The dual's matrix AAᵀ + εI, of which only the free rows' block is ever formed (row by
    // row as multipliers are freed, from the rows' nonzeros), and its vector r = b − A u₀.
    let scale = (0..k).map(|i| hs.rows_dot(i, i)).fold(0.0f64, f64::max);
    let eps = SOFTNESS * scale.max(1e-300);
    w.residual.clear();
    w.residual
        .extend((0..k).map(|i| hs.bounds[i] - hs.row_dot(i, u0)));
    w.lambda.clear();
    w.lambda.resize(k, 0.0);
    w.is_free.clear();
    w.is_free.resize(k, false);
    w.aside.clear();
    w.aside.resize(k, false);
    w.set_aside.clear();
    w.free.clear();
    w.chol.clear();
    w.shift.clear();
    w.shift.resize(hs.c, 0.0);
    let (steps, finished) = active_set(hs, eps, w);
    shift_from(hs, w);
    for (uj, s) in u.iter_mut().zip(&w.shift) {
        *uj += s;
    }
    let mut out = judged(hs, u, steps);
    if !finished {
        out.status = Status::Unfinished;
        return out;
    }
    if out.status == Status::Infeasible && polish(u0, hs, eps, w) {
        // The primal solution replaces the dual's where it is better (it is unless the dual
        // ended at the wrong rows).
        if soft_objective(u0, hs, eps, &w.trial) < soft_objective(u0, hs, eps, u) {
            u.copy_from_slice(&w.trial);
            return judged(hs, u, steps);
        }
    }
    out
}

/// ½|u − u₀|² + Σ_k max(0, b_k − a_kᵀu)²/(2ε): what the soft program minimises.
fn soft_objective(u0: &[f64], hs: &HalfSpaces, eps: f64, u: &[f64]) -> f64 {
    let near: f64 = u.iter().zip(u0).map(|(a, b)| (a - b).powi(2)).sum();
    let violated: f64 = (0..hs.len())
        .map(|k| (hs.bounds[k] - hs.row_dot(k, u)).max(0.0).powi(2))
        .sum();
    0.5 * near + 0.5 * violated / eps
}

/// The most control entries [`polish`] takes on (its matrix is `[n, n]`, its factor n³/6).
const POLISH_ENTRIES: usize = 512;

/// Where the rows contradict, the dual's multipliers are of size violation/ε and cancel in
/// u = u₀ + Aᵀλ, which then carries their rounding (~1e-4 of the violation). The soft
/// program's solution on the free rows F from the primal side instead,
/// (εI + A_FᵀA_F) u = ε u₀ + A_Fᵀ b_F, into `work.trial` (`[c]`): a Cholesky solve over the n
/// entries the free rows have (the others stay at u₀), its matrix built from the rows'
/// nonzeros. False, where n > [`POLISH_ENTRIES`] or the matrix is not numerically positive
/// definite: then the dual's u stands.
fn polish(u0: &[f64], hs: &HalfSpaces, eps: f64, w: &mut Workspace) -> bool {
    w.local.clear();
    w.local.resize(hs.c, usize::MAX);
    w.entries.clear();
    for &i in &w.free {
        for &e in hs.support(i) {
            if w.local[e] == usize::MAX {
                w.local[e] = w.entries.len();
                w.entries.push(e);
            }
        }
    }
    let n = w.entries.len();
    if n > POLISH_ENTRIES {
        return false;
    }
    w.normal.clear();
    w.normal.resize(n * n, 0.0);
    w.column.clear();
    w.column.extend(w.entries.iter().map(|&e| eps * u0[e]));
    for d in 0..n {
        w.normal[d * n + d] = eps;
    }
    for &i in &w.free {
        let (support, values, b) = (hs.support(i), hs.entries(i), hs.bounds[i]);
        for (&e, &ve) in support.iter().zip(values) {
            let le = w.local[e];
            w.column[le] += ve * b;
            for (&f, &vf) in support.iter().zip(values) {
                w.normal[le * n + w.local[f]] += ve * vf;
            }
        }
    }
    // Cholesky in place (lower triangle), then the two triangular solves.
    let m = &mut w.normal;
    for a in 0..n {
        for b in 0..=a {
            let s = m[a * n + b] - dot(&m[a * n..a * n + b], &m[b * n..b * n + b]);
            if a == b {
                if s <= 0.0 || !s.is_finite() {
                    return false;
                }
                m[a * n + a] = s.sqrt();
            } else {
                m[a * n + b] = s / m[b * n + b];
            }
        }
    }
    let z = &mut w.column;
    for a in 0..n {
        z[a] = (z[a] - dot(&m[a * n..a * n + a], &z[..a])) / m[a * n + a];
    }
    for a in (0..n).rev() {
        let mut s = z[a];
        for q in a + 1..n {
            s -= m[q * n + a] * z[q];
        }
        z[a] = s / m[a * n + a];
    }
    w.trial.clear();
    w.trial.extend_from_slice(u0);
    for (&e, &v) in w.entries.iter().zip(z.iter()) {
        w.trial[e] = v;
    }
    true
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
/// violation of every row at the result ([`Status::Unfinished`] where a group's was), its
/// steps summed over the groups.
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
    let mut unfinished = false;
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
                // A group's entries are in ascending order, so the local indices of a row's
                // ascending entries ascend too.
                for (&e, &v) in hs.support(r).iter().zip(hs.entries(r)) {
                    w.group.nonzeros.push(w.local[e]);
                    w.group.values.push(v);
                }
                w.group.bounds.push(hs.bounds[r]);
                w.group.starts.push(w.group.nonzeros.len());
            }
            w.u.clear();
            w.u.resize(cg, 0.0);
            let out = project(&w.u0, &w.group, &mut w.inner, &mut w.u);
            steps += out.steps;
            unfinished |= out.status == Status::Unfinished;
            for (l, &(_, e)) in group_entries.iter().enumerate() {
                u[e] = w.u[l];
            }
        }
        ri = r_end;
        ei = e_end;
    }
    let mut out = judged(hs, u, steps);
    if unfinished {
        out.status = Status::Unfinished;
    }
    out
}

/// The dual's matrix entry H_ij = a_iᵀa_j + ε δ_ij, over a_i's nonzeros.
fn gram(hs: &HalfSpaces, eps: f64, i: usize, j: usize) -> f64 {
    hs.rows_dot(i, j) + if i == j { eps } else { 0.0 }
}

/// `work.shift` = Aᵀλ, over the free multipliers (the others are 0).
fn shift_from(hs: &HalfSpaces, w: &mut Workspace) {
    w.shift.iter_mut().for_each(|s| *s = 0.0);
    for &i in &w.free {
        let l = w.lambda[i];
        for (&e, &v) in hs.support(i).iter().zip(hs.entries(i)) {
            w.shift[e] += l * v;
        }
    }
}

/// Lawson–Hanson on min ½λᵀHλ − rᵀλ, λ ≥ 0, H = AAᵀ + εI (positive definite), r =
/// `work.residual`; the solution into `work.lambda`. Returns the steps taken, and false where
/// the method stopped at [`WORK_LIMIT`] or its step limit before the end (λ then its last
/// iterate).
///
/// The gradient r − Hλ of a multiplier held at 0 is r_j − a_jᵀ(Aᵀλ), so a pass over the rows
/// costs their nonzeros; the factor of H_FF gains a row when a multiplier is freed and loses
/// one by a rank-one update when one returns to 0, so a step costs O(|F|²), not O(|F|³): an
/// overlapping swarm's group of 1225 rows takes milliseconds, not a third of a second.
fn active_set(hs: &HalfSpaces, eps: f64, w: &mut Workspace) -> (usize, bool) {
    let k = hs.len();
    let mut steps = 0;
    let limit = 10 * k + 10;
    // Multiply-adds, roughly: a gradient pass costs the rows' nonzeros, a step the solve's
    // |F|² and as much again for the factor's row added or removed.
    let mut work = 0u64;
    let work_limit = w.work_limit.unwrap_or(WORK_LIMIT);
    loop {
        work += (hs.nonzeros.len() + hs.c) as u64;
        // The most positive gradient entry r_j − (Hλ)_j among the multipliers held at 0 (and
        // not set aside): row j's violation b_j − a_jᵀu at the current u, counted only where
        // it exceeds the rounding of its sum.
        shift_from(hs, w);
        let mut best = None;
        let mut best_value = 0.0;
        for j in 0..k {
            if w.is_free[j] || w.aside[j] {
                continue;
            }
            let (ashift, size) = hs.row_dot_size(j, &w.shift);
            let g = w.residual[j] - ashift;
            if g > best_value * (1.0 + 1e-12)
                && g > GRADIENT_ROUNDING * (1.0 + w.residual[j].abs() + size)
            {
                best = Some(j);
                best_value = g;
            }
        }
        let Some(j) = best else { return (steps, true) };
        // More to do, and no more allowed.
        if steps >= limit || work >= work_limit {
            return (steps, false);
        }
        if !free_one(hs, eps, j, w) {
            // H_FF would lose positive definiteness to rounding: keep the last iterate.
            return (steps, true);
        }
        let mut first = true;
        loop {
            steps += 1;
            work += 2 * (w.free.len() * w.free.len()) as u64;
            solve_free(w);
            if first {
                first = false;
                if w.trial.last().is_some_and(|&z| z <= 0.0) {
                    // In exact arithmetic the multiplier just freed comes out positive (its
                    // gradient was); where it does not, its row is numerically in the span of
                    // the free ones and its gradient rounding: it goes back to 0, set aside
                    // until λ next changes, rather than freed and dropped again step after
                    // step (the method cycled to its step limit on agents on top of each
                    // other).
                    unfree(w.free.len() - 1, w);
                    w.aside[j] = true;
                    w.set_aside.push(j);
                    break;
                }
                // λ changes now: what was set aside may be freed again.
                for &i in &w.set_aside {
                    w.aside[i] = false;
                }
                w.set_aside.clear();
            }
            if w.trial.iter().all(|&z| z > 0.0) {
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
            // Those at 0 leave the free set, the last first (their places stay valid).
            for p in (0..w.free.len()).rev() {
                let i = w.free[p];
                if w.lambda[i] <= 1e-300 {
                    w.lambda[i] = 0.0;
                    unfree(p, w);
                }
            }
            if steps >= limit || work >= work_limit {
                return (steps, false);
            }
        }
    }
}

/// Frees multiplier `j`: appends it to `work.free` and its row to the factor L of H_FF
/// (L l = H_Fj, then √(H_jj − |l|²)); false, changing nothing, where that root is not of a
/// positive number (H_FF not numerically positive definite).
fn free_one(hs: &HalfSpaces, eps: f64, j: usize, w: &mut Workspace) -> bool {
    let f = w.free.len();
    w.column.clear();
    w.column.extend(w.free.iter().map(|&i| gram(hs, eps, i, j)));
    for a in 0..f {
        let row = &w.chol[tri(a, 0)..tri(a, a)];
        let s = w.column[a] - dot(row, &w.column[..a]);
        w.column[a] = s / w.chol[tri(a, a)];
    }
    let s = gram(hs, eps, j, j) - dot(&w.column, &w.column);
    if s <= 0.0 || !s.is_finite() {
        return false;
    }
    w.chol.extend_from_slice(&w.column);
    w.chol.push(s.sqrt());
    w.free.push(j);
    w.is_free[j] = true;
    true
}

/// Holds the multiplier at place `p` of `work.free` at 0 again: out of the free set, and its
/// row and column out of the factor.
fn unfree(p: usize, w: &mut Workspace) {
    let i = w.free.remove(p);
    w.is_free[i] = false;
    drop_row(p, w);
}

/// Removes row and column `p` from the packed n × n factor L of H_FF (n before the removal):
/// the rows below lose their entry p, and the block below and right of p, which then factors
/// H less that entry's outer product, takes it back by a rank-one update.
fn drop_row(p: usize, w: &mut Workspace) {
    let n = w.free.len() + 1;
    w.column.clear();
    w.column.extend((p + 1..n).map(|a| w.chol[tri(a, p)]));
    // Compact in place: every entry moves to a place at or before its own.
    let mut to = tri(p, 0);
    for a in p..n {
        for b in 0..=a {
            if a != p && b != p {
                w.chol[to] = w.chol[tri(a, b)];
                to += 1;
            }
        }
    }
    w.chol.truncate(to);
    let x = &mut w.column;
    for q in p..n - 1 {
        let lqq = w.chol[tri(q, q)];
        let r = lqq.hypot(x[q - p]);
        let (c, s) = (r / lqq, x[q - p] / lqq);
        w.chol[tri(q, q)] = r;
        for a in q + 1..n - 1 {
            let l = (w.chol[tri(a, q)] + s * x[a - p]) / c;
            x[a - p] = c * x[a - p] - s * l;
            w.chol[tri(a, q)] = l;
        }
    }
}

/// Solves H_FF z = r_F with the factor L into `work.trial` (in the order of `work.free`).
fn solve_free(w: &mut Workspace) {
    let f = w.free.len();
    w.trial.clear();
    w.trial.extend(w.free.iter().map(|&i| w.residual[i]));
    for a in 0..f {
        let s = w.trial[a] - dot(&w.chol[tri(a, 0)..tri(a, a)], &w.trial[..a]);
        w.trial[a] = s / w.chol[tri(a, a)];
    }
    for a in (0..f).rev() {
        let mut s = w.trial[a];
        for q in a + 1..f {
            s -= w.chol[tri(q, a)] * w.trial[q];
        }
        w.trial[a] = s / w.chol[tri(a, a)];
    }
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

#[cfg(test)]
mod tests;
