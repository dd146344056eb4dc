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
//! Only barriers that can be taken are looked at. A pair's ḣ = n · (v_i − v_j) depends on the
//! two agents' relative velocity alone, which is at most 2S for S the spread of the agents'
//! velocities (the largest distance of one from the centre of their bounding box, or the
//! fastest agent's speed V where that is less), so a pair with h ≥ max(reach, 2S / γ) is
//! neither within reach nor broken at those velocities; an agent–region barrier's ḣ = n · v_i
//! is at least −V, so one with h ≥ max(reach, V / γ) is not either. A swarm that moves as one
//! has a small spread however fast it goes: the pairs closer than the search radius
//! 2r(1 + margin) + max(reach, 2S / γ) are all that can enter the program. From [`GRID_FROM`] agents a cell grid
//! of that side lists them in O(N) at bounded density ([`PairSearch`]); the limits are
//! recomputed from the filtered control's velocities before each check, and the search
//! widened where they grew. The barriers found are those of the loop over every pair, in its
//! order, so the filtered control is the same bit for bit.
//!
//! The condition involves u where the control moves the positions directly (relative degree
//! one: point agents ż = u). Where it moves none of them (double integrators, unicycles,
//! quadcopters: the position moves through velocity, heading or attitude) ḣ has no u, and the
//! filter keeps ψ₁ = ḣ + γ₁h ≥ 0 through ψ̇₁ + γ₂ψ₁ ≥ 0 instead, affine in u again
//! ([`second_order`]); [`SafetyFilter::new`] decides which at x₀ and at two other states, and
//! refuses a system that moves some positions directly and others not. A row without u (a
//! quadcopter's barrier whose normal is across its thrust axis) that the state breaks makes
//! the program infeasible: the least-violating control, [`qp::Status::Infeasible`]. There the
//! search radius bounds ψ̇₁ + γ₂ψ₁ = gᵀp̈ + ṗᵀHṗ + (γ₁ + γ₂)gᵀṗ + γ₁γ₂h over the relative motion
//! (H ⪰ 0 for pairs, balls and boxes from outside) by γ₁γ₂h − 2S_A − 2(γ₁ + γ₂)S_V for a pair,
//! with S_V and S_A the spreads of the agents' velocities and accelerations p̈ = J_p ẋ + ∂ₜa_p
//! (the terms the condition itself uses), and by γ₁γ₂h − A − (γ₁ + γ₂)V for a region, with V and
//! A the fastest agent's: a pair with h ≥ max(reach, 2(S_A + (γ₁ + γ₂)S_V)/(γ₁γ₂)) or a region's
//! barrier with h ≥ max(reach, (A + (γ₁ + γ₂)V)/(γ₁γ₂)) cannot be taken. A system
//! with control bounds has them as rows of every program that has a barrier (u* itself is
//! within them).
//!
//! The condition bounds how fast each h may fall, in continuous time. One RK4 step of filtered
//! stage controls can still step over a boundary that the continuous path keeps: the filtered
//! control has kinks where a barrier becomes active, and RK4's later stages see states the
//! earlier ones overshot to. So the controller checks each filtered step's dense output
//! against the barriers ([`SafetyFilter::keeps_barriers`]: no barrier that held at the step's
//! start is broken, none broken there is deeper) and does a step that fails again as two half
//! steps, up to [`FilterOptions::max_splits`] halvings ([`FilterStats::split_steps`] counts
//! them). Where no barrier is near, no step is split.
//!
//! [`crate::controller::Controller::set_safety_filter`] puts a filter on the real-time
//! controller; [`crate::experiments::filtered`] evaluates the filtered closed loop.

pub mod qp;
mod second_order;

use std::sync::Arc;

use neural_oc_kernels::pairs::CellGrid;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::problem::dynamics::HostClosedLoop;
use crate::problem::{ControlAffine, Geometry, HardRegion, Problem};
use second_order::SecondOrder;

/// The filter's settings: the run config's `[safety_filter]` table (every key optional) and
/// `--filter` on `eval`, `plot` and `compare`. A system of relative degree two (see the module
/// docs) uses γ₁ = γ₂ = `gamma` unless [`SafetyFilter::with_second_order_gammas`] sets them.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FilterOptions {
    /// γ of ḣ + γh ≥ 0 (1/time): how fast a barrier may be approached, γh.
    pub gamma: f64,
    /// The extra clearance, as a fraction of 2r, that the barriers keep (the discrete RK4
    /// steps and the fine-grid certificate see the path between the filtered stages).
    pub margin: f64,
    /// Barriers within this distance (in position units) of their boundary always enter the
    /// program.
    pub reach: f64,
    /// How many times a closed-loop RK4 step may be halved where it broke a barrier
    /// ([`SafetyFilter::keeps_barriers`]; up to 2^`max_splits` steps in its place).
    pub max_splits: u32,
}

impl Default for FilterOptions {
    fn default() -> Self {
        FilterOptions {
            gamma: 20.0,
            margin: 0.05,
            reach: 0.0,
            max_splits: 4,
        }
    }
}

/// The keys of [`FilterOptions`], for error messages.
pub const FILTER_KEYS: &str = "gamma, margin, reach, max_splits";

/// The most halvings of one step that [`FilterOptions::max_splits`] allows (2^12 steps in its
/// place).
pub const MAX_SPLITS: u32 = 12;

impl FilterOptions {
    /// Whether these are the defaults (the run config then leaves `[safety_filter]` out).
    pub fn is_default(&self) -> bool {
        *self == FilterOptions::default()
    }

    /// Checks every value's range: `Err((key, message))`.
    pub fn check(&self) -> std::result::Result<(), (&'static str, String)> {
        if !(self.gamma.is_finite() && self.gamma > 0.0) {
            return Err(("gamma", format!("must be a number > 0, got {}", self.gamma)));
        }
        if !(self.margin.is_finite() && (0.0..1.0).contains(&self.margin)) {
            return Err(("margin", format!("must be in [0, 1), got {}", self.margin)));
        }
        if !(self.reach.is_finite() && self.reach >= 0.0) {
            return Err(("reach", format!("must be a number ≥ 0, got {}", self.reach)));
        }
        if self.max_splits > MAX_SPLITS {
            return Err((
                "max_splits",
                format!(
                    "must be a whole number in 0..={MAX_SPLITS}, got {}",
                    self.max_splits
                ),
            ));
        }
        Ok(())
    }

    /// These options with the keys of `text` replaced: `KEY=VALUE` pairs separated by commas
    /// (`gamma=10,max_splits=6`), as `--filter` takes them; `origin` names the text in errors.
    ///
    /// # Errors
    /// [`Error::ConfigKey`] naming an unknown key (with the allowed ones) or a value out of
    /// range; [`Error::Config`] where a pair is not `KEY=VALUE`.
    pub fn with_overrides(&self, text: &str, origin: &str) -> Result<FilterOptions> {
        let mut table = toml::Table::try_from(self).expect("the options serialise");
        for pair in text.split(',').map(str::trim).filter(|p| !p.is_empty()) {
            let Some((key, value)) = pair.split_once('=') else {
                return Err(Error::Config {
                    path: origin.to_string(),
                    message: format!(
                        "`{pair}` is not KEY=VALUE (keys: {FILTER_KEYS}; e.g. gamma=10,max_splits=6)"
                    ),
                });
            };
            let key = key.trim();
            let value = value
                .trim()
                .parse::<toml::Value>()
                .map_err(|_| Error::ConfigKey {
                    path: origin.to_string(),
                    key: key.to_string(),
                    message: format!("`{}` is not a number", value.trim()),
                });
            table.insert(key.to_string(), value?);
        }
        let options: FilterOptions = table.try_into().map_err(|e: toml::de::Error| {
            let message = e.message().trim_end();
            Error::Config {
                path: origin.to_string(),
                message: if message.contains("expected one of") {
                    message.to_string()
                } else {
                    format!("{message} (keys: {FILTER_KEYS})")
                },
            }
        })?;
        options.check().map_err(|(key, message)| Error::ConfigKey {
            path: origin.to_string(),
            key: key.to_string(),
            message,
        })?;
        Ok(options)
    }
}

/// Agents from which [`PairSearch::Auto`] finds the pairs by the cell grid: about where the two
/// cost the same (docs/performance.md, "Safety filter at scale").
pub const GRID_FROM: usize = 64;

/// How [`SafetyFilter`] finds the pairs within the search radius (see the module docs); every
/// choice gives the same barriers in the same order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PairSearch {
    /// Every pair below [`GRID_FROM`] agents, the cell grid from there on.
    #[default]
    Auto,
    /// Every pair i < j, one by one: O(N²).
    AllPairs,
    /// The candidates of a cell grid whose side is the search radius: O(N) at bounded density.
    Grid,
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
    /// Filtered controls (one per RK4 stage tried, the stages of steps done again as two
    /// half steps included).
    pub calls: u64,
    /// Calls that changed u* (by more than 1e-6 relative).
    pub corrected: u64,
    /// Calls whose barriers contradicted each other (the least-violating control was used).
    pub infeasible: u64,
    /// Calls whose program reached the work bound [`qp::WORK_LIMIT`] (the method's last
    /// iterate was used: hundreds of agents on top of each other).
    pub unfinished: u64,
    /// Closed-loop RK4 steps that broke a barrier and were done again as two half steps
    /// ([`SafetyFilter::keeps_barriers`]).
    pub split_steps: u64,
    /// Steps kept although they broke a barrier: the parts of a step still breaking one after
    /// [`FilterOptions::max_splits`] halvings.
    pub broken_steps: u64,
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
        match i.status {
            qp::Status::Infeasible => self.infeasible += 1,
            qp::Status::Unfinished => self.unfinished += 1,
            qp::Status::Solved | qp::Status::NonFinite => {}
        }
        self.max_correction = self.max_correction.max(i.correction);
    }

    /// The counts as words: "changed C of N controls (max |u − u*| …, mean … where changed),
    /// I infeasible, S steps split", ", U unfinished …" where U > 0 and ", B steps kept
    /// breaking a barrier" where B > 0.
    pub fn summary(&self) -> String {
        // ", N what" where N > 0, else nothing.
        let counted = |n: u64, what: &str| {
            if n > 0 {
                format!(", {n} {what}")
            } else {
                String::new()
            }
        };
        let unfinished = counted(
            self.unfinished,
            "unfinished (the program's work bound: the last iterate used)",
        );
        let broken = counted(
            self.broken_steps,
            "steps kept breaking a barrier after the halvings",
        );
        format!(
            "changed {} of {} controls (max |u − u*| {:.4}, mean {:.4} where changed), {} \
             infeasible{unfinished}, {} steps split{broken}",
            self.corrected,
            self.calls,
            self.max_correction,
            self.mean_correction,
            self.infeasible,
            self.split_steps
        )
    }

    /// Adds the counts of `other`, as if its calls had been recorded here.
    pub fn merge(&mut self, other: &FilterStats) {
        let corrected = self.corrected + other.corrected;
        if corrected > 0 {
            self.mean_correction = (self.mean_correction * self.corrected as f64
                + other.mean_correction * other.corrected as f64)
                / corrected as f64;
        }
        self.calls += other.calls;
        self.corrected = corrected;
        self.infeasible += other.infeasible;
        self.unfinished += other.unfinished;
        self.split_steps += other.split_steps;
        self.broken_steps += other.broken_steps;
        self.max_correction = self.max_correction.max(other.max_correction);
    }
}

/// One barrier near the state: h, and its gradient in the positions (a unit normal n at
/// agent `i`, and −n at agent `j` for a pair).
#[derive(Debug, Clone, Copy)]
struct Barrier {
    /// The barrier's place in the loop over every pair i < j, then every agent and region:
    /// i · 2³² + j for a pair, (n + i) · 2³² + region for an agent and a region.
    key: u64,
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
    // Buffers: a(t, x), f(t, x, u), the positions, a gradient in x and its support, Bᵀ∇ₓh
    // and the entries written, the program.
    drift: Vec<f32>,
    velocity: Vec<f32>,
    positions: Vec<f64>,
    grad: Vec<f32>,
    row_f32: Vec<f32>,
    support: Vec<usize>,
    written: Vec<usize>,
    barriers: Vec<Barrier>,
    taken: Vec<bool>,
    in_program: Vec<bool>,
    // The pair search: the largest h the barriers collected cover, and the previous list
    // with its flags while the search widens.
    search: PairSearch,
    limit: Limits,
    grid: CellGrid,
    candidates: Vec<u64>,
    previous: Vec<Barrier>,
    previous_taken: Vec<bool>,
    previous_in_program: Vec<bool>,
    /// Tests only: every barrier collected, as before the search radius.
    #[cfg(test)]
    unpruned: bool,
    /// The second-order barriers' terms, for a system of relative degree two.
    second: Option<SecondOrder>,
    /// A barrier row without u that the state breaks (degree two): the program is infeasible.
    stuck: bool,
    program: qp::HalfSpaces,
    work: qp::SplitWorkspace,
    nominal: Vec<f64>,
    filtered: Vec<f64>,
    filtered_f32: Vec<f32>,
}

impl SafetyFilter {
    /// The filter for `problem`'s agents and hard obstacles.
    ///
    /// # Errors
    /// [`Error::Invalid`] when the problem has no agents, when its control moves some of the
    /// agents' positions directly and others not (at x₀ or at two other states), or, at relative
    /// degree two, when an agent's drift depends on another agent's state.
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
        // Relative degree one: Bᵀ e moves every position coordinate e at x₀; two: none at x₀
        // and at two other states.
        let moved = |x: &[f32]| {
            let mut e = vec![0.0f32; d];
            let mut out = vec![0.0f32; c];
            let mut moved = 0;
            for i in 0..lay.count {
                for k in 0..lay.dim {
                    e[lay.offset(i) + k] = 1.0;
                    system.input_transpose_host(0.0, x, &e, &mut out);
                    e[lay.offset(i) + k] = 0.0;
                    moved += usize::from(out.iter().any(|&v| v != 0.0));
                }
            }
            moved
        };
        let others: Vec<Vec<f32>> = [0.3f32, 1.1]
            .iter()
            .map(|&s| {
                x0.iter()
                    .enumerate()
                    .map(|(q, &v)| v + s * (1.0 + v.abs()) * (1.7 * q as f32 + s).sin())
                    .collect()
            })
            .collect();
        let second = match moved(x0) {
            m if m == lay.count * lay.dim => None,
            0 if others.iter().all(|x| moved(x) == 0) => {
                SecondOrder::check_separable(system.as_ref(), lay, problem.name(), &others[0])?;
                Some(SecondOrder::new(lay, options.gamma, options.gamma))
            }
            _ => {
                return Err(Error::Invalid(format!(
                    "--safety-filter: the control of problem `{}` moves some of its agents' \
                     position coordinates directly and others not; the filter needs relative \
                     degree one (every position moved by u, as point agents ż = u) or two \
                     (none: double integrators, unicycles, quadcopters)",
                    problem.name()
                )));
            }
        };
        Ok(SafetyFilter {
            geometry,
            system,
            options,
            drift: vec![0.0; d],
            velocity: vec![0.0; d],
            positions: vec![0.0; lay.count * lay.dim],
            grad: vec![0.0; d],
            row_f32: vec![0.0; c],
            support: Vec::new(),
            written: Vec::new(),
            barriers: Vec::new(),
            taken: Vec::new(),
            in_program: Vec::new(),
            search: PairSearch::Auto,
            limit: Limits::ALL,
            grid: CellGrid::new(),
            candidates: Vec::new(),
            previous: Vec::new(),
            previous_taken: Vec::new(),
            previous_in_program: Vec::new(),
            #[cfg(test)]
            unpruned: false,
            second,
            stuck: false,
            program: qp::HalfSpaces::new(c),
            work: qp::SplitWorkspace::default(),
            nominal: vec![0.0; c],
            filtered: vec![0.0; c],
            filtered_f32: vec![0.0; c],
        })
    }

    /// The filter with the pairs found by `search` (the default is [`PairSearch::Auto`]).
    pub fn with_pair_search(mut self, search: PairSearch) -> Self {
        self.search = search;
        self
    }

    /// Sets γ₁ and γ₂ of the second-order barriers (no effect at relative degree one).
    pub fn with_second_order_gammas(mut self, gamma1: f64, gamma2: f64) -> Self {
        if let Some(s) = &mut self.second {
            (s.gamma1, s.gamma2) = (gamma1, gamma2);
        }
        self
    }

    /// The relative degree of the barriers: 1 where u moves the positions, 2 where it moves
    /// them through the drift.
    pub fn relative_degree(&self) -> usize {
        if self.second.is_some() { 2 } else { 1 }
    }

    /// The problem's geometry (agents, radius, hard regions).
    pub fn geometry(&self) -> &Geometry {
        &self.geometry
    }

    /// How many times a closed-loop step may be halved ([`FilterOptions::max_splits`]).
    pub fn max_splits(&self) -> u32 {
        self.options.max_splits
    }

    /// Whether a step of the closed loop from `before` to `after` (states `[d]`) keeps the
    /// barriers as the condition ḣ + γh ≥ 0 does in continuous time: every barrier that holds
    /// at `before` (h ≥ 0) holds at `after`, and none that is broken at `before` (a start
    /// inside the margin) is deeper at `after` (to f32 rounding of the positions). Per barrier
    /// the condition only bounds how fast h may fall, so a discrete RK4 step of filtered stage
    /// controls can step over a boundary that the continuous path keeps; where this is false
    /// the step is to be done again as two half steps ([`crate::controller::Controller::step`]).
    pub fn keeps_barriers(&mut self, before: &[f32], after: &[f32]) -> bool {
        let lay = self.geometry.layout;
        let dim = lay.dim;
        for i in 0..lay.count {
            for (k, &v) in lay.position(after, i).iter().enumerate() {
                self.positions[i * dim + k] = v as f64;
            }
        }
        // The barriers broken at `after` (h < 0), each against its h at `before`.
        self.collect_barriers(Limits::BROKEN);
        let two_r = 2.0 * self.geometry.radius as f64;
        let clearance = self.options.margin * two_r;
        let p = |z: &[f32], i: usize| -> [f64; 3] {
            let mut q = [0.0f64; 3];
            for (qk, &v) in q.iter_mut().zip(lay.position(z, i)) {
                *qk = v as f64;
            }
            q
        };
        self.barriers.iter().all(|bar| {
            let pi = p(before, bar.i);
            let h_before = match bar.j {
                Some(j) => {
                    let pj = p(before, j);
                    let dist2: f64 = (0..dim).map(|k| (pi[k] - pj[k]).powi(2)).sum();
                    pair_h(dist2.sqrt(), two_r, clearance)
                }
                None => {
                    let region = &self.geometry.hard[(bar.key & 0xffff_ffff) as usize];
                    match signed_distance(region, &pi[..dim]) {
                        Some((sd, _)) => region_h(sd, clearance),
                        None => f64::INFINITY,
                    }
                }
            };
            // f32 positions: rounding of a coordinate of size |p| is about 6e-8 |p|.
            let scale = (0..dim)
                .map(|k| self.positions[bar.i * dim + k].abs())
                .fold(two_r, f64::max);
            bar.h >= h_before.min(0.0) - 1e-6 * scale
        })
    }

    /// A lower bound on h of every barrier at the state of the last [`SafetyFilter::filter`]
    /// call: the least h of the barriers it collected, or its search limits where it collected
    /// none (the pairs it did not collect have h ≥ the pairs' limit, the agent–region barriers
    /// h ≥ the regions'). +∞ before the first call.
    pub fn least_h(&self) -> f64 {
        let mut bound = f64::INFINITY;
        if self.geometry.layout.count >= 2 {
            bound = bound.min(self.limit.pair);
        }
        if !self.geometry.hard.is_empty() {
            bound = bound.min(self.limit.region);
        }
        self.barriers.iter().map(|b| b.h).fold(bound, f64::min)
    }

    /// Whether no barrier can be broken at `after` (`[d]`) for the agents' displacement from
    /// `before` (`[d]`), where every barrier had h ≥ `least_h` at `before`
    /// ([`SafetyFilter::least_h`] of the filter's call there): a pair's h falls by at most the
    /// two agents' displacements, an agent–region barrier's by at most the agent's (a signed
    /// distance is 1-Lipschitz), so 2 · the largest displacement < `least_h` keeps every h
    /// positive. Then [`SafetyFilter::keeps_barriers`] holds and need not look at the pairs.
    pub fn cannot_break(&self, before: &[f32], after: &[f32], least_h: f64) -> bool {
        let lay = self.geometry.layout;
        let mut largest2 = 0.0f64;
        for i in 0..lay.count {
            let d2: f64 = lay
                .position(before, i)
                .iter()
                .zip(lay.position(after, i))
                .map(|(&a, &b)| (b as f64 - a as f64).powi(2))
                .sum();
            largest2 = largest2.max(d2);
        }
        // NaN compares false: a non-finite displacement is checked barrier by barrier.
        2.0 * largest2.sqrt() * (1.0 + 1e-9) < least_h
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
        self.prepare_second_order(t, x);
        let limits = self.search_limits();
        self.collect_barriers(limits);
        self.push_second_order();
        for (n, &v) in self.nominal.iter_mut().zip(u.iter()) {
            *n = v as f64;
        }
        let reach = self.options.reach;
        self.taken.clear();
        self.taken.resize(self.barriers.len(), false);
        self.stuck = false;
        for b in 0..self.barriers.len() {
            self.taken[b] = self.barriers[b].h < reach || self.condition(b) < 0.0;
        }
        self.program.clear();
        // The control bounds, when the system has them, hold in every program.
        if let Some(bounds) = self.system.control_bounds() {
            for (k, &[lo, hi]) in bounds.iter().enumerate() {
                if lo.is_finite() {
                    self.program.push_entries([(k, 1.0)], lo as f64);
                }
                if hi.is_finite() {
                    self.program.push_entries([(k, -1.0)], -hi as f64);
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
            outcome = qp::project_split(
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
            let limits = self.search_limits();
            if !self.limit.covers(limits) {
                self.widen(self.limit.max(limits));
                self.push_second_order();
            }
            let mut broken = false;
            for b in 0..self.barriers.len() {
                if !self.taken[b] && self.condition(b) < -qp::TOLERANCE {
                    self.taken[b] = true;
                    broken = true;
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
            status: if self.stuck && outcome.status == qp::Status::Solved {
                qp::Status::Infeasible
            } else {
                outcome.status
            },
            correction,
            barriers: self.program.len(),
        }
    }

    /// The barrier condition of barrier `b` at the velocity in `self.velocity`, ≥ 0 where it
    /// holds: ḣ + γh, or ψ̇₁ + γ₂ψ₁ at relative degree two.
    fn condition(&self, b: usize) -> f64 {
        let bar = self.barriers[b];
        match &self.second {
            None => self.rate(&bar) + self.options.gamma * bar.h,
            Some(s) => {
                let lay = self.geometry.layout;
                s.rate(lay, b, bar.i, bar.j, &self.velocity) + s.gamma2 * s.psi[b]
            }
        }
    }

    /// At relative degree two, each agent's a_p, J_p and ∂ₜa_p at (t, x) (the drift in
    /// `self.drift`).
    fn prepare_second_order(&mut self, t: f32, x: &[f32]) {
        if let Some(s) = &mut self.second {
            s.prepare(
                self.system.as_ref(),
                self.geometry.layout,
                t,
                x,
                &self.drift,
            );
        }
    }

    /// ψ₁, ∇ₓψ₁ and ∂ₜψ₁ of every barrier collected, at relative degree two (after
    /// [`SafetyFilter::prepare_second_order`]).
    fn push_second_order(&mut self) {
        let Some(mut s) = self.second.take() else {
            return;
        };
        let lay = self.geometry.layout;
        s.clear_barriers();
        for bar in &self.barriers {
            let v = s.relative_velocity(lay.dim, bar.i, bar.j);
            let curvature = self.curvature(bar, &v);
            s.push(lay, bar.h, &bar.normal, bar.i, bar.j, &curvature);
        }
        self.second = Some(s);
    }

    /// H v for the Hessian H of barrier `bar`'s h in the relative position (p_i − p_j, or
    /// p_i): (P − n nᵀ) v / ρ with ρ the distance whose gradient n is (P = I for a pair and a
    /// ball, the axes outside the box for a box; 0 on a face, inside a box, and where ρ = 0).
    fn curvature(&self, bar: &Barrier, v: &[f64; 3]) -> [f64; 3] {
        let lay = self.geometry.layout;
        let dim = lay.dim;
        let p = |i: usize| &self.positions[i * dim..(i + 1) * dim];
        let mut axes = [true; 3];
        let rho = match bar.j {
            Some(j) => p(bar.i)
                .iter()
                .zip(p(j))
                .map(|(a, b)| (a - b) * (a - b))
                .sum::<f64>()
                .sqrt(),
            None => {
                let region = (bar.key & 0xffff_ffff) as usize;
                match &self.geometry.hard[region] {
                    HardRegion::Ball(b) => p(bar.i)
                        .iter()
                        .zip(&b.centre)
                        .map(|(a, c)| (a - *c as f64) * (a - *c as f64))
                        .sum::<f64>()
                        .sqrt(),
                    HardRegion::Box(b) => {
                        let mut out2 = 0.0;
                        for (k, &pk) in p(bar.i).iter().enumerate() {
                            let q = pk.clamp(b.lo[k] as f64, b.hi[k] as f64);
                            axes[k] = pk != q;
                            out2 += (pk - q) * (pk - q);
                        }
                        out2.sqrt()
                    }
                }
            }
        };
        let mut hv = [0.0f64; 3];
        if rho > 0.0 && rho.is_finite() {
            let nv: f64 = (0..dim).map(|k| bar.normal[k] * v[k]).sum();
            for k in 0..dim {
                let pv = if axes[k] { v[k] } else { 0.0 };
                hv[k] = (pv - bar.normal[k] * nv) / rho;
            }
        }
        hv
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
            if self.second.is_some() {
                self.add_second_order_row(t, x, b);
                continue;
            }
            // ∇ₓh (+n on agent i's position, −n on agent j's: its support, ascending), then
            // ∇ₓh · a and Bᵀ∇ₓh.
            let mut agents = [Some((bar.i, 1.0f32)), bar.j.map(|j| (j, -1.0))];
            if let [Some((i, _)), Some((j, _))] = agents
                && lay.offset(j) < lay.offset(i)
            {
                agents.swap(0, 1);
            }
            self.support.clear();
            for (a, sign) in agents.into_iter().flatten() {
                for (k, &n) in bar.normal[..lay.dim].iter().enumerate() {
                    self.grad[lay.offset(a) + k] = sign * n as f32;
                    self.support.push(lay.offset(a) + k);
                }
            }
            let lf: f64 = self.support.iter().fold(0.0, |lf, &o| {
                lf + self.grad[o] as f64 * self.drift[o] as f64
            });
            // A row of zeros too: the program is then infeasible where its bound is > 0.
            self.transpose_gradient(t, x);
            self.push_row(-self.options.gamma * bar.h - lf);
        }
    }

    /// Bᵀg for the gradient g in `self.grad` (zero outside `self.support`) into
    /// `self.row_f32` at the entries `self.written`, and `self.grad` zeroed again; returns
    /// whether Bᵀg has a nonzero entry.
    fn transpose_gradient(&mut self, t: f32, x: &[f32]) -> bool {
        self.system.input_transpose_host_sparse(
            t,
            x,
            &self.grad,
            &self.support,
            &mut self.row_f32,
            &mut self.written,
        );
        for &o in &self.support {
            self.grad[o] = 0.0;
        }
        let row = &self.row_f32;
        self.written.iter().any(|&e| row[e] != 0.0)
    }

    /// Adds the row of [`Self::transpose_gradient`] with its bound to the program.
    fn push_row(&mut self, bound: f64) {
        let row = &self.row_f32;
        self.program
            .push_entries(self.written.iter().map(|&e| (e, row[e] as f64)), bound);
    }

    /// The row Bᵀ∇ₓψ₁ ≥ −γ₂ψ₁ − ∇ₓψ₁ · a − ∂ₜψ₁ of barrier `b` at relative degree two; a row
    /// without u is left out, and marks the program infeasible when the state breaks it.
    fn add_second_order_row(&mut self, t: f32, x: &[f32], b: usize) {
        let Some(s) = self.second.take() else { return };
        self.second_order_row(&s, t, x, b);
        self.second = Some(s);
    }

    fn second_order_row(&mut self, s: &SecondOrder, t: f32, x: &[f32], b: usize) {
        let lay = self.geometry.layout;
        let stride = lay.stride;
        let bar = self.barriers[b];
        let g = &s.grad[b * 2 * stride..(b + 1) * 2 * stride];
        let mut lf = s.dt[b];
        for (slot, agent) in [(0, Some(bar.i)), (1, bar.j)] {
            if let Some(a) = agent {
                let o = lay.offset(a);
                for q in 0..stride {
                    self.grad[o + q] = g[slot * stride + q] as f32;
                    lf += g[slot * stride + q] * self.drift[o + q] as f64;
                }
            }
        }
        let bound = -s.gamma2 * s.psi[b] - lf;
        let mut blocks = [Some(lay.offset(bar.i)), bar.j.map(|j| lay.offset(j))];
        if let [Some(oi), Some(oj)] = blocks
            && oj < oi
        {
            blocks.swap(0, 1);
        }
        self.support.clear();
        for o in blocks.into_iter().flatten() {
            self.support.extend(o..o + stride);
        }
        if self.transpose_gradient(t, x) {
            self.push_row(bound);
        } else {
            self.stuck |= bound > qp::TOLERANCE * (1.0 + bound.abs());
        }
    }

    /// The h from which no barrier can be taken at the velocities in `self.velocity` (module
    /// docs): for the pairs max(reach, 2S/γ) with S the spread of the agents' velocities or
    /// the fastest speed where that is less ([`Spread::half_difference`]: a pair's ḣ sees only
    /// the two agents' relative velocity), for the agent–region barriers max(reach, V/γ) with
    /// V the fastest speed; at relative degree two max(reach, 2(S_A + (γ₁ + γ₂)S_V)/(γ₁γ₂)) and max(reach, (A + (γ₁ + γ₂)V)/(γ₁γ₂)) with
    /// the spreads and largest sizes of the accelerations and velocities. With a margin over
    /// the rounding of ḣ (f32 velocity differences, and sums of the absolute terms); infinite
    /// when a γ ≤ 0 or a velocity or acceleration is not finite.
    fn search_limits(&self) -> Limits {
        #[cfg(test)]
        if self.unpruned {
            return Limits::ALL;
        }
        let lay = self.geometry.layout;
        let velocity = spread_and_fastest(
            lay.dim,
            (0..lay.count).map(|i| {
                let mut v = [0.0f64; 3];
                for (vk, &x) in v.iter_mut().zip(lay.position(&self.velocity, i)) {
                    *vk = x as f64;
                }
                v
            }),
        );
        // Over the rounding of ḣ: relative to the bound, and to the absolute terms summed.
        let (relative, absolute) = (1.0 + 1e-6, 1e-9);
        let (pair, region) = match &self.second {
            None => {
                let gamma = self.options.gamma;
                if gamma > 0.0 {
                    let slack = absolute * velocity.fastest;
                    (
                        (2.0 * velocity.half_difference() * relative + slack) / gamma,
                        (velocity.fastest * relative + slack) / gamma,
                    )
                } else {
                    (f64::INFINITY, f64::INFINITY)
                }
            }
            // ψ̇₁ + γ₂ψ₁ = gᵀ(p̈_i − p̈_j) + ṗᵀHṗ + (γ₁ + γ₂) gᵀṗ + γ₁γ₂h over the relative
            // motion, with H ⪰ 0 (module docs of `second_order`): at least
            // γ₁γ₂h − 2 S_A − 2(γ₁ + γ₂) S_V for a pair, γ₁γ₂h − A − (γ₁ + γ₂) V for a region.
            Some(s) => {
                let (g1, g2) = (s.gamma1, s.gamma2);
                let accel = s.acceleration_spread_and_largest(lay, &self.velocity);
                if g1 > 0.0 && g2 > 0.0 {
                    let scale = g1 * g2;
                    let slack = absolute * (accel.fastest + (g1 + g2) * velocity.fastest);
                    (
                        (2.0 * (accel.half_difference() + (g1 + g2) * velocity.half_difference())
                            * relative
                            + slack)
                            / scale,
                        ((accel.fastest + (g1 + g2) * velocity.fastest) * relative + slack) / scale,
                    )
                } else {
                    (f64::INFINITY, f64::INFINITY)
                }
            }
        };
        let limit = |bound: f64| {
            let l = self.options.reach.max(bound);
            if l.is_nan() { f64::INFINITY } else { l }
        };
        Limits {
            pair: limit(pair),
            region: limit(region),
        }
    }

    /// The pair barriers of the state in `self.positions` with h < `limits.pair` and its
    /// agent–region barriers with h < `limits.region`, in the order of their keys (the others
    /// cannot be taken, see [`SafetyFilter::search_limits`]).
    fn collect_barriers(&mut self, limits: Limits) {
        let lay = self.geometry.layout;
        let dim = lay.dim;
        let two_r = 2.0 * self.geometry.radius as f64;
        let margin = self.options.margin * two_r;
        self.barriers.clear();
        self.limit = limits;
        let limit = limits.pair;
        // Pairs closer than this have h < limit; no pair is when it is ≤ 0.
        let radius = two_r + margin + limit;
        let grid = match self.search {
            PairSearch::Auto => lay.count >= GRID_FROM,
            PairSearch::Grid => true,
            PairSearch::AllPairs => false,
        };
        let side = radius * (1.0 + 1e-9);
        let positions = &self.positions;
        let p = |i: usize| &positions[i * dim..(i + 1) * dim];
        let pair = |i: usize, j: usize| {
            let mut normal = [0.0f64; 3];
            let mut dist2 = 0.0;
            for ((n, a), b) in normal.iter_mut().zip(p(i)).zip(p(j)) {
                *n = a - b;
                dist2 += *n * *n;
            }
            let dist = dist2.sqrt();
            unit(&mut normal, dist);
            Barrier {
                key: ((i as u64) << 32) | j as u64,
                h: pair_h(dist, two_r, margin),
                i,
                j: Some(j),
                normal,
            }
        };
        if grid && side.is_finite() && side > 0.0 {
            self.grid.build(lay.count, side, |i| {
                let mut q = [0.0f64; 3];
                q[..dim].copy_from_slice(p(i));
                q
            });
            let candidates = &mut self.candidates;
            candidates.clear();
            // The candidates inside the limit, then in the order of a loop over i < j (the
            // grid's come cell by cell, most of them farther: only those inside are sorted).
            self.grid.candidates(|i, j| {
                if pair(i, j).h < limit {
                    candidates.push(((i as u64) << 32) | j as u64);
                }
            });
            candidates.sort_unstable();
            for &c in candidates.iter() {
                self.barriers
                    .push(pair((c >> 32) as usize, (c & 0xffff_ffff) as usize));
            }
        } else if radius > 0.0 || radius.is_nan() {
            for i in 0..lay.count {
                for j in i + 1..lay.count {
                    let bar = pair(i, j);
                    if bar.h < limit {
                        self.barriers.push(bar);
                    }
                }
            }
        }
        // An agent surely farther from a region than the margin and the limit has h ≥ limit
        // there (with a margin far above the rounding of its signed distance).
        let limit = limits.region;
        let reach = (margin + limit) * (1.0 + 1e-9);
        for i in 0..lay.count {
            for (r, region) in self.geometry.hard.iter().enumerate() {
                if surely_farther(region, p(i), reach) {
                    continue;
                }
                if let Some((sd, normal)) = signed_distance(region, p(i)) {
                    let h = region_h(sd, margin);
                    if h < limit {
                        self.barriers.push(Barrier {
                            key: (((lay.count + i) as u64) << 32) | r as u64,
                            h,
                            i,
                            j: None,
                            normal,
                        });
                    }
                }
            }
        }
    }

    /// Collects the barriers again with the larger `limits`, keeping the flags of those
    /// collected before (a subsequence of the new list, in the same order).
    fn widen(&mut self, limits: Limits) {
        std::mem::swap(&mut self.barriers, &mut self.previous);
        std::mem::swap(&mut self.taken, &mut self.previous_taken);
        std::mem::swap(&mut self.in_program, &mut self.previous_in_program);
        self.collect_barriers(limits);
        self.taken.clear();
        self.in_program.clear();
        let mut old = 0;
        for bar in &self.barriers {
            let same = self.previous.get(old).is_some_and(|b| b.key == bar.key);
            self.taken.push(same && self.previous_taken[old]);
            self.in_program.push(same && self.previous_in_program[old]);
            if same {
                old += 1;
            }
        }
        debug_assert_eq!(
            old,
            self.previous.len(),
            "the wider search keeps every barrier"
        );
    }
}

/// The h up to which the pair search collects barriers: those of pairs with h < `pair`, those
/// of an agent and a region with h < `region` ([`SafetyFilter::search_limits`]).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Limits {
    pair: f64,
    region: f64,
}

impl Limits {
    /// Every barrier.
    const ALL: Limits = Limits {
        pair: f64::INFINITY,
        region: f64::INFINITY,
    };
    /// The barriers broken (h < 0).
    const BROKEN: Limits = Limits {
        pair: 0.0,
        region: 0.0,
    };

    /// The same limit for both.
    #[cfg(test)]
    fn both(limit: f64) -> Limits {
        Limits {
            pair: limit,
            region: limit,
        }
    }

    /// Whether the barriers collected at `self` include those of `other`.
    fn covers(self, other: Limits) -> bool {
        other.pair <= self.pair && other.region <= self.region
    }

    /// The larger of each.
    fn max(self, other: Limits) -> Limits {
        Limits {
            pair: self.pair.max(other.pair),
            region: self.region.max(other.region),
        }
    }
}

/// The spread and the largest size of a set of vectors: S = max_i |v_i − c| about the centre c
/// of their bounding box (so |v_i − v_j| ≤ 2S for every two), and max_i |v_i|; both 0 for no
/// vectors, ∞ where one is not finite.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Spread {
    pub spread: f64,
    pub fastest: f64,
}

impl Spread {
    /// A bound on |v_i − v_j| / 2 for every two: the spread, or the largest size where that
    /// is less (|v_i − v_j| ≤ |v_i| + |v_j|).
    pub fn half_difference(&self) -> f64 {
        self.spread.min(self.fastest)
    }
}

/// [`Spread`] of `vectors`, of which the first `dim` entries count (the iterator is cloned for
/// a second pass).
pub(crate) fn spread_and_fastest(
    dim: usize,
    vectors: impl Iterator<Item = [f64; 3]> + Clone,
) -> Spread {
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    let mut fastest = 0.0f64;
    for v in vectors.clone() {
        let mut n2 = 0.0;
        for k in 0..dim {
            lo[k] = lo[k].min(v[k]);
            hi[k] = hi[k].max(v[k]);
            n2 += v[k] * v[k];
        }
        if !n2.is_finite() {
            return Spread {
                spread: f64::INFINITY,
                fastest: f64::INFINITY,
            };
        }
        fastest = fastest.max(n2);
    }
    let mut spread = 0.0f64;
    for v in vectors {
        let d2: f64 = (0..dim)
            .map(|k| (v[k] - 0.5 * (lo[k] + hi[k])).powi(2))
            .sum();
        spread = spread.max(d2);
    }
    Spread {
        spread: spread.sqrt(),
        fastest: fastest.sqrt(),
    }
}

/// A pair's barrier at distance `dist`: h = dist − 2r − `clearance` (module docs; the
/// clearance is the margin times 2r).
fn pair_h(dist: f64, two_r: f64, clearance: f64) -> f64 {
    dist - two_r - clearance
}

/// An agent's barrier at signed distance `sd` from a hard region: h = sd − `clearance`.
fn region_h(sd: f64, clearance: f64) -> f64 {
    sd - clearance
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

/// Whether `p` (length 2 or 3) lies outside `region` farther than `reach` ≥ 0, told from the
/// squared distance alone (no square root, no normal): false where that is not sure, NaN
/// included, so that [`signed_distance`] decides.
fn surely_farther(region: &HardRegion, p: &[f64], reach: f64) -> bool {
    match region {
        HardRegion::Ball(b) => {
            let dist2: f64 = p
                .iter()
                .zip(&b.centre)
                .map(|(&pk, &c)| (pk - c as f64) * (pk - c as f64))
                .sum();
            let far = (reach + b.radius as f64) * (1.0 + 1e-9);
            dist2 > far * far
        }
        HardRegion::Box(b) => {
            let out2: f64 = p
                .iter()
                .enumerate()
                .map(|(k, &pk)| {
                    let gap = pk - pk.clamp(b.lo[k] as f64, b.hi[k] as f64);
                    gap * gap
                })
                .sum();
            out2 > reach * reach
        }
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
