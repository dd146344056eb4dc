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

/// The constraints a_kᵀ u ≥ b_k on a control of `c` entries, row-major `[K, c]`.
#[derive(Debug, Clone, Default)]
pub struct HalfSpaces {
    c: usize,
    rows: Vec<f64>,
    bounds: Vec<f64>,
}

impl HalfSpaces {
    /// No constraint yet, on controls of `c` entries.
    pub fn new(c: usize) -> Self {
        HalfSpaces {
            c,
            rows: Vec::new(),
            bounds: Vec::new(),
        }
    }

    /// Removes every constraint (keeping the allocations).
    pub fn clear(&mut self) {
        self.rows.clear();
        self.bounds.clear();
    }

    /// Adds aᵀ u ≥ b; `a` has `c` entries.
    pub fn push(&mut self, a: &[f64], b: f64) {
        assert_eq!(a.len(), self.c, "a constraint row has c entries");
        self.rows.extend_from_slice(a);
        self.bounds.push(b);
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

    /// b_k.
    #[cfg(test)]
    pub(crate) fn bound(&self, k: usize) -> f64 {
        self.bounds[k]
    }

    /// max_k (b_k − a_kᵀ u), at least 0: how far `u` is from satisfying every constraint.
    pub fn violation(&self, u: &[f64]) -> f64 {
        (0..self.len())
            .map(|k| self.bounds[k] - dot(self.row(k), u))
            .fold(0.0, f64::max)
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

/// The control nearest `u0` with every constraint of `hs` satisfied, into `u` (both `[c]`).
pub fn project(u0: &[f64], hs: &HalfSpaces, work: &mut Workspace, u: &mut [f64]) -> Outcome {
    let (c, k) = (hs.c, hs.len());
    assert!(u0.len() == c && u.len() == c, "u0 and u have c entries");
    u.copy_from_slice(u0);
    let finite = u0
        .iter()
        .chain(&hs.rows)
        .chain(&hs.bounds)
        .all(|v| v.is_finite());
    if !finite {
        return Outcome {
            status: Status::NonFinite,
            violation: f64::INFINITY,
            steps: 0,
        };
    }
    if hs.violation(u0) == 0.0 {
        return Outcome {
            status: Status::Solved,
            violation: 0.0,
            steps: 0,
        };
    }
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
        .extend((0..k).map(|i| hs.bounds[i] - dot(hs.row(i), u0)));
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
