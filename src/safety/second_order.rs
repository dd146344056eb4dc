//! Barriers of relative degree two (high-order control barrier functions, Xiao and Belta
//! 2019): for a system whose control moves no position directly (Bᵀ∇ₓh = 0: double
//! integrators, unicycles, quadcopters), ḣ = ∇ₚh · a_p(t, x) does not involve u, and the filter
//! keeps
//!
//! ```text
//! ψ₁ = ḣ + γ₁ h ≥ 0   through   ψ̇₁ + γ₂ ψ₁ ≥ 0,   ψ̇₁ = ∇ₓψ₁ · (a + B u) + ∂ₜψ₁,
//! ```
//!
//! affine in u: the row Bᵀ∇ₓψ₁ and the bound −γ₂ψ₁ − ∇ₓψ₁ · a − ∂ₜψ₁. With g = ∇ₚh and
//! H = ∇²ₚh (both closed forms of the barrier's geometry, in f64),
//!
//! ```text
//! ∇ₓψ₁ = J_pᵀ g + (H a_p + γ₁ g) on the positions,   J_p = ∂a_p/∂x,
//! ```
//!
//! and the only derivative of the system is J_p, the Jacobian of the drift's position rows.
//! It is taken by central differences of the host drift (the trait gives a(t, x) and no
//! derivative), one pair of drift evaluations per entry of an agent's state: each agent's
//! drift depends on its own state only (checked when the filter is built), so the k-th entry of
//! every agent moves at once and 2 · stride evaluations give every agent's J_p. The step is
//! 4·10⁻³ (1 + |x_q|), about ∛ε of f32, in which the host drift computes: the error is about
//! 10⁻⁵ relative for a smooth drift, and none for a drift whose position rows are linear in the
//! state (the double integrator's ṗ = v gives J_p exactly).

use super::{Spread, spread_and_fastest};
use crate::error::{Error, Result};
use crate::problem::ControlAffine;
use crate::problem::geometry::AgentLayout;

/// The finite differences' step over 1 + |x_q| (and over 1 + |t|).
const STEP: f64 = 4e-3;

/// The agents whose drift the separability check perturbs one entry at a time (all of them up
/// to this count).
const CHECKED_AGENTS: usize = 64;

/// γ₁ and γ₂ of the second-order barriers, and their buffers.
#[derive(Debug, Clone)]
pub(super) struct SecondOrder {
    pub gamma1: f64,
    pub gamma2: f64,
    /// a_p of each agent, `[count, dim]`.
    pdot: Vec<f64>,
    /// J_p of each agent, `[count, dim, stride]`: ∂(a_{p_i})_k / ∂x_{i, q}.
    jac: Vec<f64>,
    /// ∂ₜa_p of each agent, `[count, dim]` (zeros for an autonomous system).
    pdot_t: Vec<f64>,
    plus: Vec<f32>,
    minus: Vec<f32>,
    drift_plus: Vec<f32>,
    drift_minus: Vec<f32>,
    /// ψ₁ of each barrier.
    pub psi: Vec<f64>,
    /// ∇ₓψ₁ of each barrier on the states of its agents i and j, `[barriers, 2, stride]`.
    pub grad: Vec<f64>,
    /// ∂ₜψ₁ of each barrier.
    pub dt: Vec<f64>,
}

impl SecondOrder {
    pub fn new(layout: AgentLayout, gamma1: f64, gamma2: f64) -> Self {
        let (n, dim, d) = (layout.count, layout.dim, layout.state_dim());
        SecondOrder {
            gamma1,
            gamma2,
            pdot: vec![0.0; n * dim],
            jac: vec![0.0; n * dim * layout.stride],
            pdot_t: vec![0.0; n * dim],
            plus: vec![0.0; d],
            minus: vec![0.0; d],
            drift_plus: vec![0.0; d],
            drift_minus: vec![0.0; d],
            psi: Vec::new(),
            grad: Vec::new(),
            dt: Vec::new(),
        }
    }

    /// Whether each agent's position rows of the drift depend on its own state only, at `x`:
    /// the structure [`SecondOrder::prepare`] relies on.
    ///
    /// # Errors
    /// [`Error::Invalid`] naming the agents coupled.
    pub fn check_separable(
        sys: &dyn ControlAffine,
        layout: AgentLayout,
        name: &str,
        x: &[f32],
    ) -> Result<()> {
        let d = layout.state_dim();
        let (mut base, mut moved) = (vec![0.0f32; d], vec![0.0f32; d]);
        sys.drift_host(0.0, x, &mut base);
        let mut z = x.to_vec();
        for j in 0..layout.count.min(CHECKED_AGENTS) {
            for q in 0..layout.stride {
                let o = layout.offset(j) + q;
                z[o] = x[o] + (STEP * (1.0 + x[o].abs() as f64)) as f32;
                sys.drift_host(0.0, &z, &mut moved);
                z[o] = x[o];
                for i in (0..layout.count).filter(|&i| i != j) {
                    let (a, b) = (layout.position(&base, i), layout.position(&moved, i));
                    if a.iter().zip(b).any(|(a, b)| a.to_bits() != b.to_bits()) {
                        return Err(Error::Invalid(format!(
                            "--safety-filter: in problem `{name}` the velocity of agent {i} \
                             depends on the state of agent {j}; the filter's second-order \
                             barriers need each agent's drift to depend on its own state only"
                        )));
                    }
                }
            }
        }
        Ok(())
    }

    /// Each agent's a_p, J_p and ∂ₜa_p at (t, x), `drift` = a(t, x) (`[d]`).
    pub fn prepare(
        &mut self,
        sys: &dyn ControlAffine,
        layout: AgentLayout,
        t: f32,
        x: &[f32],
        drift: &[f32],
    ) {
        let (dim, stride) = (layout.dim, layout.stride);
        for i in 0..layout.count {
            for (k, &v) in layout.position(drift, i).iter().enumerate() {
                self.pdot[i * dim + k] = v as f64;
            }
        }
        for q in 0..stride {
            self.plus.copy_from_slice(x);
            self.minus.copy_from_slice(x);
            for i in 0..layout.count {
                let o = layout.offset(i) + q;
                let step = STEP * (1.0 + x[o].abs() as f64);
                self.plus[o] = (x[o] as f64 + step) as f32;
                self.minus[o] = (x[o] as f64 - step) as f32;
            }
            sys.drift_host(t, &self.plus, &mut self.drift_plus);
            sys.drift_host(t, &self.minus, &mut self.drift_minus);
            for i in 0..layout.count {
                let o = layout.offset(i) + q;
                // The steps as rounded to f32.
                let span = self.plus[o] as f64 - self.minus[o] as f64;
                for k in 0..dim {
                    let (a, b) = (self.drift_plus[o - q + k], self.drift_minus[o - q + k]);
                    self.jac[(i * dim + k) * stride + q] = (a as f64 - b as f64) / span;
                }
            }
        }
        if sys.is_autonomous() {
            self.pdot_t.iter_mut().for_each(|v| *v = 0.0);
        } else {
            let step = STEP * (1.0 + t.abs() as f64);
            let (tp, tm) = ((t as f64 + step) as f32, (t as f64 - step) as f32);
            sys.drift_host(tp, x, &mut self.drift_plus);
            sys.drift_host(tm, x, &mut self.drift_minus);
            for i in 0..layout.count {
                let o = layout.offset(i);
                for k in 0..dim {
                    let (a, b) = (self.drift_plus[o + k], self.drift_minus[o + k]);
                    self.pdot_t[i * dim + k] = (a as f64 - b as f64) / (tp as f64 - tm as f64);
                }
            }
        }
        self.clear_barriers();
    }

    /// Forgets the barriers' terms (before they are pushed again, in a new list's order).
    pub fn clear_barriers(&mut self) {
        self.psi.clear();
        self.grad.clear();
        self.dt.clear();
    }

    /// The spread and the largest size ([`Spread`]) of the agents' accelerations p̈_i =
    /// J_{p_i} ẋ_i + ∂ₜa_{p_i} for the state velocity `v` (`[d]`), the accelerations the
    /// barriers' condition sees (after [`SecondOrder::prepare`]); ∞ when one is not finite.
    pub fn acceleration_spread_and_largest(&self, layout: AgentLayout, v: &[f32]) -> Spread {
        let (dim, stride) = (layout.dim, layout.stride);
        spread_and_fastest(
            dim,
            (0..layout.count).map(|i| {
                let o = layout.offset(i);
                let mut a = [0.0f64; 3];
                for (k, ak) in a[..dim].iter_mut().enumerate() {
                    let row = &self.jac[(i * dim + k) * stride..(i * dim + k + 1) * stride];
                    *ak = row
                        .iter()
                        .zip(&v[o..o + stride])
                        .map(|(j, &x)| j * x as f64)
                        .sum::<f64>()
                        + self.pdot_t[i * dim + k];
                }
                a
            }),
        )
    }

    /// The relative position velocity a_{p_i} − a_{p_j} (a_{p_i} for a region's barrier).
    pub fn relative_velocity(&self, dim: usize, i: usize, j: Option<usize>) -> [f64; 3] {
        let mut v = [0.0f64; 3];
        for (k, vk) in v[..dim].iter_mut().enumerate() {
            *vk = self.pdot[i * dim + k] - j.map_or(0.0, |j| self.pdot[j * dim + k]);
        }
        v
    }

    /// Appends ψ₁, ∇ₓψ₁ and ∂ₜψ₁ of the barrier with value `h`, normal g at agent `i` (−g at
    /// `j`) and H (a_{p_i} − a_{p_j}) = `curvature`.
    pub fn push(
        &mut self,
        layout: AgentLayout,
        h: f64,
        normal: &[f64; 3],
        i: usize,
        j: Option<usize>,
        curvature: &[f64; 3],
    ) {
        let (dim, stride) = (layout.dim, layout.stride);
        let rel = self.relative_velocity(dim, i, j);
        let mut psi = self.gamma1 * h;
        let mut dt = 0.0;
        for k in 0..dim {
            psi += normal[k] * rel[k];
            let tk = self.pdot_t[i * dim + k] - j.map_or(0.0, |j| self.pdot_t[j * dim + k]);
            dt += normal[k] * tk;
        }
        for (slot, agent) in [(1.0, Some(i)), (-1.0, j)] {
            let Some(a) = agent else {
                self.grad.extend(std::iter::repeat_n(0.0, stride));
                continue;
            };
            for q in 0..stride {
                let mut g: f64 = (0..dim)
                    .map(|k| normal[k] * self.jac[(a * dim + k) * stride + q])
                    .sum();
                if q < dim {
                    g += curvature[q] + self.gamma1 * normal[q];
                }
                self.grad.push(slot * g);
            }
        }
        self.psi.push(psi);
        self.dt.push(dt);
    }

    /// ∇ₓψ₁ · v + ∂ₜψ₁ of barrier `b` (agents `i`, `j`) for the state velocity `v` (`[d]`).
    pub fn rate(
        &self,
        layout: AgentLayout,
        b: usize,
        i: usize,
        j: Option<usize>,
        v: &[f32],
    ) -> f64 {
        let stride = layout.stride;
        let g = &self.grad[b * 2 * stride..(b + 1) * 2 * stride];
        let mut rate = self.dt[b];
        for (slot, agent) in [(0, Some(i)), (1, j)] {
            if let Some(a) = agent {
                let o = layout.offset(a);
                for q in 0..stride {
                    rate += g[slot * stride + q] * v[o + q] as f64;
                }
            }
        }
        rate
    }
}
