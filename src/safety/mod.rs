//! The safety filter: a minimal correction of the feedback control at run time that keeps
//! every pair of agents at least 2r apart and every agent's centre out of the hard obstacles.
//!
//! Each barrier is a signed distance h(x) of the agents' positions, positive where the state
//! is safe:
//!
//! ```text
//! pair i < j:        h = |p_i − p_j| − (1 + margin) · 2r
//! agent i, region O: h = sd_O(p_i) − margin · 2r      (sd: the signed distance to O's boundary)
//! ```
//!
//! For a control-affine system ḣ = ∇ₓh · (a(t, x) + B(t, x) u) is affine in u, so the
//! control-barrier-function condition ḣ + γ h ≥ 0 of every barrier near the state is a
//! half-space, and the filtered control is the projection
//!
//! ```text
//! u = argmin |u − u*|²   subject to   (Bᵀ∇ₓh)ᵀ u ≥ −γ h − ∇ₓh · a   for the barriers taken
//! ```
//!
//! ([`qp`]). A barrier is taken when it is within `reach` of its boundary or when the nominal
//! control u* breaks its condition; after solving, every barrier is checked at the filtered
//! control and a broken one joins the program (a few rounds at most), so barriers far away
//! never cost a solve and no barrier is left broken because it was not looked at. Where
//! nothing is near, u = u* exactly.
//!
//! The condition involves u only where the control moves the positions directly (relative
//! degree one: point agents ż = u); [`SafetyFilter::new`] refuses a system whose positions it
//! does not (a quadcopter's position is moved through its attitude and velocity). A system with
//! control bounds has them as rows of every program that has a barrier (u* itself is within
//! them).
//!
//! [`crate::controller::Controller::set_safety_filter`] puts a filter on the real-time
//! controller; [`crate::experiments::filtered`] evaluates the filtered closed loop.

pub mod qp;

use std::sync::Arc;

use serde::Serialize;

use crate::error::{Error, Result};
use crate::problem::dynamics::HostClosedLoop;
use crate::problem::{ControlAffine, Geometry, HardRegion, Problem};

/// The filter's settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FilterOptions {
    /// γ of ḣ + γh ≥ 0 (1/time): how fast a barrier may be approached, γh.
    pub gamma: f64,
    /// The extra clearance, as a fraction of 2r, that the barriers keep (the discrete RK4
    /// steps and the fine-grid certificate see the path between the filtered stages).
    pub margin: f64,
    /// Barriers within this distance (in position units) of their boundary always enter the
    /// program.
    pub reach: f64,
}

impl Default for FilterOptions {
    fn default() -> Self {
        FilterOptions {
            gamma: 20.0,
            margin: 0.05,
            reach: 0.0,
        }
    }
}

/// What one call of [`SafetyFilter::filter`] did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intervention {
    pub status: qp::Status,
    /// |u − u*|.
    pub correction: f64,
    /// The rows of the program: the barriers taken, and the control bounds when any was.
    pub barriers: usize,
}

/// Counts over many calls, for `eval`'s report.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct FilterStats {
    /// Filtered controls (one per RK4 stage and state).
    pub calls: u64,
    /// Calls that changed u* (by more than 1e-6 relative).
    pub corrected: u64,
    /// Calls whose barriers contradicted each other (the least-violating control was used).
    pub infeasible: u64,
    /// The largest |u − u*|.
    pub max_correction: f64,
    /// The mean |u − u*| over the calls that changed it.
    pub mean_correction: f64,
}

impl FilterStats {
    /// Adds one call.
    pub fn record(&mut self, i: &Intervention, nominal_norm: f64) {
        self.calls += 1;
        if i.correction > 1e-6 * (1.0 + nominal_norm) {
            self.mean_correction = (self.mean_correction * self.corrected as f64 + i.correction)
                / (self.corrected + 1) as f64;
            self.corrected += 1;
        }
        if i.status == qp::Status::Infeasible {
            self.infeasible += 1;
        }
        self.max_correction = self.max_correction.max(i.correction);
    }
}

/// One barrier near the state: h, and its gradient in the positions (a unit normal n at
/// agent `i`, and −n at agent `j` for a pair).
#[derive(Debug, Clone, Copy)]
struct Barrier {
    h: f64,
    i: usize,
    j: Option<usize>,
    normal: [f64; 3],
}

/// The safety filter of one problem (see the module docs). Holds its buffers: one filter per
/// thread.
#[derive(Debug, Clone)]
pub struct SafetyFilter {
    geometry: Geometry,
    system: Arc<dyn ControlAffine>,
    options: FilterOptions,
    // Buffers: a(t, x), f(t, x, u), the positions, a gradient in x, Bᵀ∇ₓh, the program.
    drift: Vec<f32>,
    velocity: Vec<f32>,
    positions: Vec<f64>,
    grad: Vec<f32>,
    row_f32: Vec<f32>,
    row: Vec<f64>,
    barriers: Vec<Barrier>,
    taken: Vec<bool>,
    in_program: Vec<bool>,
    program: qp::HalfSpaces,
    work: qp::Workspace,
    nominal: Vec<f64>,
    filtered: Vec<f64>,
    filtered_f32: Vec<f32>,
}

impl SafetyFilter {
    /// The filter for `problem`'s agents and hard obstacles.
    ///
    /// # Errors
    /// [`Error::Invalid`] when the problem has no agents, or when its control does not move the
    /// agents' positions directly (checked at the problem's x₀).
    pub fn new(problem: &dyn Problem, options: FilterOptions) -> Result<Self> {
        let geometry = problem.geometry().ok_or_else(|| {
            Error::Invalid(format!(
                "--safety-filter: problem `{}` has no agents to keep apart",
                problem.name()
            ))
        })?;
        let system: Arc<dyn ControlAffine> = Arc::from(problem.system().clone_box());
        let (d, c) = (system.state_dim(), system.control_dim());
        let lay = geometry.layout;
        let x0 = problem.initial_state();
        // Relative degree one: Bᵀ e moves every position coordinate e at x₀.
        let mut e = vec![0.0f32; d];
        let mut out = vec![0.0f32; c];
        for i in 0..lay.count {
            for k in 0..lay.dim {
                e[lay.offset(i) + k] = 1.0;
                system.input_transpose_host(0.0, x0, &e, &mut out);
                e[lay.offset(i) + k] = 0.0;
                if out.iter().all(|&v| v == 0.0) {
                    return Err(Error::Invalid(format!(
                        "--safety-filter: the control of problem `{}` does not move its agents' \
                         positions directly (the filter needs relative degree one, as point \
                         agents ż = u have); it is not available for this problem",
                        problem.name()
                    )));
                }
            }
        }
        Ok(SafetyFilter {
            geometry,
            system,
            options,
            drift: vec![0.0; d],
            velocity: vec![0.0; d],
            positions: vec![0.0; lay.count * lay.dim],
            grad: vec![0.0; d],
            row_f32: vec![0.0; c],
            row: vec![0.0; c],
            barriers: Vec::new(),
            taken: Vec::new(),
            in_program: Vec::new(),
            program: qp::HalfSpaces::new(c),
            work: qp::Workspace::default(),
            nominal: vec![0.0; c],
            filtered: vec![0.0; c],
            filtered_f32: vec![0.0; c],
        })
    }

    /// The problem's geometry (agents, radius, hard regions).
    pub fn geometry(&self) -> &Geometry {
        &self.geometry
    }

    /// Replaces the nominal control `u` (`[c]`) at (t, x) (`x` `[d]`) by the filtered one.
    pub fn filter(&mut self, t: f32, x: &[f32], u: &mut [f32]) -> Intervention {
        let lay = self.geometry.layout;
        let system = Arc::clone(&self.system);
        let sys = system.as_ref();
        for i in 0..lay.count {
            for (k, &v) in lay.position(x, i).iter().enumerate() {
                self.positions[i * lay.dim + k] = v as f64;
            }
        }
        sys.drift_host(t, x, &mut self.drift);
        HostClosedLoop::velocity(sys, t, x, u, &mut self.velocity);
        self.collect_barriers();
        for (n, &v) in self.nominal.iter_mut().zip(u.iter()) {
            *n = v as f64;
        }
        let gamma = self.options.gamma;
        let reach = self.options.reach;
        self.taken.clear();
        self.taken.resize(self.barriers.len(), false);
        for b in 0..self.barriers.len() {
            let bar = self.barriers[b];
            self.taken[b] = bar.h < reach || self.rate(&bar) + gamma * bar.h < 0.0;
        }
        self.program.clear();
        // The control bounds, when the system has them, hold in every program.
        if let Some(bounds) = self.system.control_bounds() {
            let c = bounds.len();
            for (k, &[lo, hi]) in bounds.iter().enumerate() {
                self.row.iter_mut().for_each(|r| *r = 0.0);
                if lo.is_finite() {
                    self.row[k] = 1.0;
                    self.program.push(&self.row[..c], lo as f64);
                }
                if hi.is_finite() {
                    self.row[k] = -1.0;
                    self.program.push(&self.row[..c], -hi as f64);
                }
            }
        }
        let bound_rows = self.program.len();
        let mut outcome = qp::Outcome {
            status: qp::Status::Solved,
            violation: 0.0,
            steps: 0,
        };
        self.filtered.copy_from_slice(&self.nominal);
        self.in_program.clear();
        self.in_program.resize(self.barriers.len(), false);
        for _round in 0..4 {
            self.add_taken_rows(t, x);
            if self.program.len() == bound_rows {
                break;
            }
            outcome = qp::project(
                &self.nominal,
                &self.program,
                &mut self.work,
                &mut self.filtered,
            );
            if outcome.status == qp::Status::NonFinite {
                self.filtered.copy_from_slice(&self.nominal);
                break;
            }
            // Every barrier left out must hold at the filtered control too.
            for (f, &v) in self.filtered_f32.iter_mut().zip(&self.filtered) {
                *f = v as f32;
            }
            HostClosedLoop::velocity(sys, t, x, &self.filtered_f32, &mut self.velocity);
            let mut broken = false;
            for b in 0..self.barriers.len() {
                if !self.taken[b] {
                    let bar = self.barriers[b];
                    if self.rate(&bar) + gamma * bar.h < -qp::TOLERANCE {
                        self.taken[b] = true;
                        broken = true;
                    }
                }
            }
            if !broken {
                break;
            }
        }
        let correction = self
            .filtered
            .iter()
            .zip(&self.nominal)
            .map(|(a, b)| (a - b) * (a - b))
            .sum::<f64>()
            .sqrt();
        for (ui, &v) in u.iter_mut().zip(&self.filtered) {
            *ui = v as f32;
        }
        Intervention {
            status: outcome.status,
            correction,
            barriers: self.program.len(),
        }
    }

    /// ḣ of a barrier at the velocity in `self.velocity`.
    fn rate(&self, bar: &Barrier) -> f64 {
        let lay = self.geometry.layout;
        let vel = |i: usize| lay.position(&self.velocity, i);
        let mut rate = 0.0;
        for (k, &n) in bar.normal[..lay.dim].iter().enumerate() {
            let rel = match bar.j {
                Some(j) => vel(bar.i)[k] - vel(j)[k],
                None => vel(bar.i)[k],
            };
            rate += n * rel as f64;
        }
        rate
    }

    /// Adds the program rows of the barriers taken and not yet in it.
    fn add_taken_rows(&mut self, t: f32, x: &[f32]) {
        let lay = self.geometry.layout;
        for b in 0..self.barriers.len() {
            if !self.taken[b] || self.in_program[b] {
                continue;
            }
            self.in_program[b] = true;
            let bar = self.barriers[b];
            // ∇ₓh, then Bᵀ∇ₓh and ∇ₓh · a.
            let mut lf = 0.0f64;
            for (k, &n) in bar.normal[..lay.dim].iter().enumerate() {
                let oi = lay.offset(bar.i) + k;
                self.grad[oi] += n as f32;
                if let Some(j) = bar.j {
                    self.grad[lay.offset(j) + k] -= n as f32;
                }
            }
            for (g, a) in self.grad.iter().zip(&self.drift) {
                lf += *g as f64 * *a as f64;
            }
            self.system
                .input_transpose_host(t, x, &self.grad, &mut self.row_f32);
            for (r, &v) in self.row.iter_mut().zip(&self.row_f32) {
                *r = v as f64;
            }
            self.grad.iter_mut().for_each(|g| *g = 0.0);
            self.program
                .push(&self.row, -self.options.gamma * bar.h - lf);
        }
    }

    /// Every pair and agent–region barrier of the state in `self.positions`.
    fn collect_barriers(&mut self) {
        let lay = self.geometry.layout;
        let dim = lay.dim;
        let two_r = 2.0 * self.geometry.radius as f64;
        let margin = self.options.margin * two_r;
        self.barriers.clear();
        let p = |i: usize| &self.positions[i * dim..(i + 1) * dim];
        for i in 0..lay.count {
            for j in i + 1..lay.count {
                let mut normal = [0.0f64; 3];
                let mut dist2 = 0.0;
                for ((n, a), b) in normal.iter_mut().zip(p(i)).zip(p(j)) {
                    *n = a - b;
                    dist2 += *n * *n;
                }
                let dist = dist2.sqrt();
                unit(&mut normal, dist);
                self.barriers.push(Barrier {
                    h: dist - two_r - margin,
                    i,
                    j: Some(j),
                    normal,
                });
            }
        }
        for i in 0..lay.count {
            for region in &self.geometry.hard {
                if let Some((sd, normal)) = signed_distance(region, p(i)) {
                    self.barriers.push(Barrier {
                        h: sd - margin,
                        i,
                        j: None,
                        normal,
                    });
                }
            }
        }
    }
}

/// Scales `v` (length ≤ 3) to unit length given its length `len`; the first axis when `len` is 0
/// (coincident points have no direction).
fn unit(v: &mut [f64; 3], len: f64) {
    if len > 0.0 {
        v.iter_mut().for_each(|x| *x /= len);
    } else {
        *v = [1.0, 0.0, 0.0];
    }
}

/// The signed distance from `p` (length 2 or 3) to the boundary of `region` (positive
/// outside) and the outward unit normal there; `None` for a region without a finite face.
fn signed_distance(region: &HardRegion, p: &[f64]) -> Option<(f64, [f64; 3])> {
    let mut normal = [0.0f64; 3];
    match region {
        HardRegion::Ball(b) => {
            let mut dist2 = 0.0;
            for (k, &pk) in p.iter().enumerate() {
                normal[k] = pk - b.centre[k] as f64;
                dist2 += normal[k] * normal[k];
            }
            let dist = dist2.sqrt();
            unit(&mut normal, dist);
            Some((dist - b.radius as f64, normal))
        }
        HardRegion::Box(b) => {
            let mut out2 = 0.0;
            for (k, &pk) in p.iter().enumerate() {
                let q = pk.clamp(b.lo[k] as f64, b.hi[k] as f64);
                normal[k] = pk - q;
                out2 += normal[k] * normal[k];
            }
            if out2 > 0.0 {
                let dist = out2.sqrt();
                unit(&mut normal, dist);
                return Some((dist, normal));
            }
            // Inside (or on the boundary): the nearest finite face.
            let mut depth = f64::INFINITY;
            for (k, &pk) in p.iter().enumerate() {
                for (gap, sign) in [(pk - b.lo[k] as f64, -1.0), (b.hi[k] as f64 - pk, 1.0)] {
                    if gap.is_finite() && gap < depth {
                        depth = gap;
                        normal = [0.0; 3];
                        normal[k] = sign;
                    }
                }
            }
            depth.is_finite().then_some((-depth, normal))
        }
    }
}

#[cfg(test)]
mod tests;
