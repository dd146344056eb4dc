//! The baseline of the paper (Sec. V-A, SPEC §6): a local trajectory optimiser for a single
//! initial state.
//!
//! For z⁽⁰⁾ = x₀ on [t₀, T], T = 1, with n_t forward-Euler steps of size h = (T − t₀)/n_t and
//! the controls u⁽⁰⁾ … u⁽ⁿᵗ⁻¹⁾ as the unknowns,
//!
//! ```text
//! min  G(z⁽ⁿᵗ⁾) + h Σ_k L(s⁽ᵏ⁾, z⁽ᵏ⁾, u⁽ᵏ⁾)   s.t.  z⁽ᵏ⁺¹⁾ = z⁽ᵏ⁾ + h f(s⁽ᵏ⁾, z⁽ᵏ⁾, u⁽ᵏ⁾),
//! ```
//!
//! s⁽ᵏ⁾ = t₀ + k h. L is taken at the left point of each step and with the problem in evaluation
//! mode: the convention under which the paper's Table I reports the baseline (61.33 for the
//! corridor). f, L and G are the problem's own [`Problem::dynamics`],
//! [`Problem::running_cost`] and [`Problem::terminal_cost`], the code the neural rollout uses.
//! The gradient with respect to the controls comes from burn's autodiff; the solver is L-BFGS
//! with a strong-Wolfe line search ([`lbfgs`]).
//!
//! In evaluation mode the corridor's W is cut off at 2r, so the objective jumps up where two
//! agents come closer than 2r, and its minimum lies on that jump (the agents pass at exactly
//! 2r). Plain L-BFGS stalls soon after the first touch (at 71.65 from the straight line);
//! [`lbfgs::minimize`] treats each jump it meets as a wall and slides along it, which reaches
//! 61.03 from the straight line (the paper's baseline: 61.33).
//! The objective is evaluated in f32, so it resolves about 1e-7 relative.

pub mod lbfgs;

use std::time::Instant;

use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::problem::dynamics::rest_control;
use crate::problem::{Mode, Problem};
use crate::rollout::feedback_control;
use crate::tensor_io::{matrix, row, values};
use crate::value_fn::ValueFn;

pub use lbfgs::{LbfgsSettings, Termination};

/// The discrete problem of SPEC §6 for one initial state.
#[derive(Debug, Clone)]
pub struct DiscreteProblem<'a> {
    problem: &'a dyn Problem,
    x0: Vec<f32>,
    t0: f32,
    nt: usize,
    mode: Mode,
    /// A plain (non-autodiff) device; gradients use its autodiff twin.
    device: Device,
}

/// The two parts of the discrete objective and the Euler states of one control sequence.
#[derive(Debug, Clone, PartialEq)]
pub struct DiscreteCosts {
    /// ℓ = h Σ_k L(s⁽ᵏ⁾, z⁽ᵏ⁾, u⁽ᵏ⁾).
    pub l: f64,
    /// G(z⁽ⁿᵗ⁾).
    pub g: f64,
    /// z⁽⁰⁾ … z⁽ⁿᵗ⁾, n_t + 1 rows of d.
    pub states: Vec<Vec<f32>>,
}

impl<'a> DiscreteProblem<'a> {
    /// The problem from `x0` (length d) on [t0, 1] with `nt` Euler steps, in evaluation mode.
    pub fn new(
        problem: &'a dyn Problem,
        x0: &[f32],
        t0: f32,
        nt: usize,
        device: &Device,
    ) -> Result<Self> {
        if nt == 0 {
            return Err(Error::Invalid("baseline: n_t must be at least 1".into()));
        }
        if !(t0.is_finite() && (0.0..1.0).contains(&t0)) {
            return Err(Error::Invalid(format!(
                "baseline: the start time t0 = {t0} must lie in [0, 1)"
            )));
        }
        let d = problem.state_dim();
        if x0.len() != d {
            return Err(Error::Dimension {
                what: "baseline initial state".into(),
                expected: d,
                found: x0.len(),
            });
        }
        if let Some(v) = x0.iter().find(|v| !v.is_finite()) {
            return Err(Error::NotFinite {
                what: "baseline initial state".into(),
                value: v.to_string(),
            });
        }
        Ok(DiscreteProblem {
            problem,
            x0: x0.to_vec(),
            t0,
            nt,
            mode: Mode::Eval,
            device: device.clone().without_autodiff(),
        })
    }

    /// The problem's mode for L (evaluation by default, the paper's convention).
    pub fn with_mode(mut self, mode: Mode) -> Self {
        self.mode = mode;
        self
    }

    pub fn problem(&self) -> &dyn Problem {
        self.problem
    }

    pub fn initial_state(&self) -> &[f32] {
        &self.x0
    }

    pub fn start_time(&self) -> f32 {
        self.t0
    }

    pub fn steps(&self) -> usize {
        self.nt
    }

    /// h = (1 − t₀)/n_t.
    pub fn step(&self) -> f32 {
        (1.0 - self.t0) / self.nt as f32
    }

    /// The grid s⁽ᵏ⁾ = t₀ + k h, k = 0 … n_t.
    pub fn times(&self) -> Vec<f32> {
        let h = self.step();
        (0..=self.nt).map(|k| self.t0 + k as f32 * h).collect()
    }

    /// The number of unknowns, n_t · control_dim.
    pub fn unknowns(&self) -> usize {
        self.nt * self.problem.control_dim()
    }

    /// The straight-line guess u⁽ᵏ⁾ = (y − x₀)/(1 − t₀) for every k, row-major
    /// `[n_t, control_dim]`. It is the straight line when f = u; for a problem whose control is
    /// not a velocity of the whole state (control_dim ≠ d) it is the control that holds x₀
    /// still ([`rest_control`]: a quadcopter's hover thrust).
    pub fn straight_line_controls(&self) -> Vec<f32> {
        let m = self.problem.control_dim();
        if m != self.problem.state_dim() {
            return rest_control(self.problem.system(), self.t0, &self.x0).repeat(self.nt);
        }
        let span = 1.0 - self.t0;
        let u: Vec<f32> = self
            .problem
            .target()
            .iter()
            .zip(&self.x0)
            .map(|(y, x)| (y - x) / span)
            .collect();
        u.repeat(self.nt)
    }

    /// ℓ `[1, 1]`, G `[1, 1]` and the states z⁽⁰⁾ … z⁽ⁿᵗ⁾ (`[n_t + 1, d]`) of the controls
    /// `u`, on u's device. For an autonomous problem L is evaluated on all n_t grid points in
    /// one call (the same numbers with one set of operations on the autodiff tape instead of
    /// n_t; see `docs/performance.md`, "Figures that were in code comments"); otherwise step
    /// by step at each s⁽ᵏ⁾.
    ///
    /// # Shapes
    /// - `u`: `[n_t, control_dim]`
    fn forward(&self, u: Tensor<2>) -> (Tensor<2>, Tensor<2>, Tensor<2>) {
        let h = self.step();
        let batched = self.problem.is_autonomous();
        let mut z = row(&self.x0, &u.device()); // [1, d]
        let mut states = Vec::with_capacity(self.nt + 1);
        let mut running = Vec::with_capacity(if batched { 0 } else { self.nt });
        for k in 0..self.nt {
            let t = self.t0 + k as f32 * h;
            let uk = u.clone().narrow(0, k, 1); // [1, control_dim]
            states.push(z.clone());
            if !batched {
                let (cost, _, _) = self
                    .problem
                    .running_cost(t, z.clone(), uk.clone(), self.mode);
                running.push(cost);
            }
            z = z.clone() + self.problem.dynamics(t, z, uk).mul_scalar(h);
        }
        states.push(z.clone());
        let states = Tensor::cat(states, 0); // [n_t + 1, d]
        let running = if batched {
            let left = states.clone().narrow(0, 0, self.nt); // [n_t, d]
            self.problem.running_cost(self.t0, left, u, self.mode).0
        } else {
            Tensor::cat(running, 0)
        }; // [n_t, 1]
        let l = running.sum().reshape([1, 1]).mul_scalar(h); // [1, 1]
        let g = self.problem.terminal_cost(z); // [1, 1]
        (l, g, states)
    }

    /// The controls as a `[n_t, control_dim]` tensor, after checking their number.
    fn controls_tensor(&self, controls: &[f32], device: &Device) -> Result<Tensor<2>> {
        if controls.len() != self.unknowns() {
            return Err(Error::Dimension {
                what: "baseline controls".into(),
                expected: self.unknowns(),
                found: controls.len(),
            });
        }
        let m = self.problem.control_dim();
        Ok(matrix(controls.to_vec(), self.nt, m, device))
    }

    /// The objective G(z⁽ⁿᵗ⁾) + h Σ_k L and its gradient with respect to the controls
    /// (row-major `[n_t, control_dim]`), from burn's autodiff.
    pub fn value_and_gradient(&self, controls: &[f32]) -> Result<(f64, Vec<f32>)> {
        let device = self.device.clone().autodiff();
        let u = self.controls_tensor(controls, &device)?.require_grad();
        let (l, g, _) = self.forward(u.clone());
        let total = l + g;
        let grads = total.backward();
        let value = values(total.detach())[0] as f64;
        let gradient = u
            .grad(&grads)
            .map(values)
            .unwrap_or_else(|| vec![0.0; controls.len()]);
        Ok((value, gradient))
    }

    /// ℓ, G and the Euler states of the controls (row-major `[n_t, control_dim]`).
    pub fn costs(&self, controls: &[f32]) -> Result<DiscreteCosts> {
        let u = self.controls_tensor(controls, &self.device)?;
        let (l, g, states) = self.forward(u);
        let d = self.problem.state_dim();
        Ok(DiscreteCosts {
            l: values(l)[0] as f64,
            g: values(g)[0] as f64,
            states: values(states).chunks(d).map(<[f32]>::to_vec).collect(),
        })
    }

    /// The network's own controls along its forward-Euler closed loop,
    /// u⁽ᵏ⁾ = u*(s⁽ᵏ⁾, z⁽ᵏ⁾, ∇ₓΦ(z⁽ᵏ⁾, s⁽ᵏ⁾)), z⁽ᵏ⁺¹⁾ = z⁽ᵏ⁾ + h f(s⁽ᵏ⁾, z⁽ᵏ⁾, u⁽ᵏ⁾): a feasible
    /// warm start on this problem's grid. Row-major `[n_t, control_dim]`.
    pub fn feedback_controls(&self, value_fn: &ValueFn) -> Vec<f32> {
        let device = value_fn.w.val().device();
        let h = self.step();
        let mut z = row(&self.x0, &device);
        let mut out = Vec::with_capacity(self.unknowns());
        for k in 0..self.nt {
            let t = self.t0 + k as f32 * h;
            let u = feedback_control(value_fn, self.problem, t, z.clone());
            out.extend(values(u.clone()));
            z = z.clone() + self.problem.dynamics(t, z, u).mul_scalar(h);
        }
        out
    }
}

/// How the baseline's solve ended. Neither is an error: the report holds the best controls.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BaselineStatus {
    /// The stationarity measure (the gradient, projected along the walls at a jump of the
    /// objective) or the decrease of the objective over the last steps fell below its
    /// tolerance.
    Converged,
    /// The iteration limit was reached first.
    IterationLimit,
    /// The line search found no lower point, not even along −∇: the objective has a kink or a
    /// jump there (the evaluation-mode mask of W is one) or is at its rounding floor.
    Stalled,
}

impl std::fmt::Display for BaselineStatus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            BaselineStatus::Converged => "converged",
            BaselineStatus::IterationLimit => "iteration_limit",
            BaselineStatus::Stalled => "stalled",
        })
    }
}

/// The baseline's result for one initial state.
#[derive(Debug, Clone)]
pub struct BaselineReport {
    /// ℓ + G of the returned controls.
    pub l_plus_g: f64,
    pub l: f64,
    pub g: f64,
    /// Accepted L-BFGS steps.
    pub iterations: usize,
    /// Evaluations of the objective and its gradient.
    pub evaluations: usize,
    /// Wall time of the solve, from the initial guess (given, or the straight line) to the
    /// report, seconds.
    pub seconds: f64,
    pub status: BaselineStatus,
    /// ‖∇‖∞ at the returned controls.
    pub gradient_norm: f64,
    /// s⁽⁰⁾ … s⁽ⁿᵗ⁾.
    pub times: Vec<f32>,
    /// u⁽⁰⁾ … u⁽ⁿᵗ⁻¹⁾, n_t rows of control_dim.
    pub controls: Vec<Vec<f32>>,
    /// z⁽⁰⁾ … z⁽ⁿᵗ⁾, n_t + 1 rows of d.
    pub states: Vec<Vec<f32>>,
}

/// The JSON form of a report (`baseline --json`): the columns and the solve's statistics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BaselineSummary {
    #[serde(rename = "l_plus_G")]
    pub l_plus_g: f64,
    pub l: f64,
    #[serde(rename = "G")]
    pub g: f64,
    pub iterations: usize,
    pub evaluations: usize,
    pub seconds: f64,
    pub status: BaselineStatus,
}

impl BaselineReport {
    pub fn summary(&self) -> BaselineSummary {
        BaselineSummary {
            l_plus_g: self.l_plus_g,
            l: self.l,
            g: self.g,
            iterations: self.iterations,
            evaluations: self.evaluations,
            seconds: self.seconds,
            status: self.status,
        }
    }
}

/// The baseline solver: L-BFGS with a strong-Wolfe line search on the controls.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Baseline {
    settings: LbfgsSettings,
}

impl Default for Baseline {
    fn default() -> Self {
        Baseline::new()
    }
}

impl Baseline {
    /// Up to 1000 iterations; converged when the stationarity measure is ≤ 1e-5 or when ten
    /// steps together lowered the objective by ≤ 1e-5 relative (its f32 evaluation resolves
    /// about 1e-7); memory 10.
    pub fn new() -> Self {
        Baseline {
            settings: LbfgsSettings {
                max_iterations: 1000,
                function_tolerance: 1e-5,
                function_window: 10,
                ..LbfgsSettings::default()
            },
        }
    }

    pub fn with_max_iterations(mut self, n: usize) -> Self {
        self.settings.max_iterations = n;
        self
    }

    /// Converged when ‖∇‖∞ ≤ `tol`.
    pub fn with_gradient_tolerance(mut self, tol: f64) -> Self {
        self.settings.gradient_tolerance = tol;
        self
    }

    /// Converged when the last `window` steps together lowered the objective by at most
    /// `tol` · max(|f|, 1) (0 turns the test off).
    pub fn with_function_tolerance(mut self, tol: f64, window: usize) -> Self {
        self.settings.function_tolerance = tol;
        self.settings.function_window = window.max(1);
        self
    }

    /// The number of L-BFGS pairs kept.
    pub fn with_memory(mut self, memory: usize) -> Self {
        self.settings.memory = memory;
        self
    }

    pub fn settings(&self) -> &LbfgsSettings {
        &self.settings
    }

    /// Solves `discrete` from `initial` controls (row-major `[n_t, control_dim]`; the straight
    /// line when `None`). A non-finite objective or gradient at the initial guess is
    /// `Err(NotFinite)`; not converging is a [`BaselineStatus`].
    ///
    /// With hard obstacles (a problem whose geometry has hard regions: the swarm's boxes,
    /// swap2's discs) the evaluation-mode Q is an indicator, flat inside: from a straight line
    /// through an obstacle L-BFGS sees no gradient and stalls at once. Then the problem is first
    /// solved in training mode (the obstacles' bumps and margins give the way out) and the
    /// result polished in evaluation mode; the report counts both solves. Problems without hard
    /// regions (the corridor) are solved once, as the paper does.
    pub fn solve(
        &self,
        discrete: &DiscreteProblem,
        initial: Option<&[f32]>,
    ) -> Result<BaselineReport> {
        let hard = discrete
            .problem()
            .geometry()
            .is_some_and(|g| !g.hard.is_empty());
        if !hard || discrete.mode == Mode::Train {
            return self.solve_once(discrete, initial);
        }
        let start = Instant::now();
        let first = self.solve_once(&discrete.clone().with_mode(Mode::Train), initial)?;
        let controls = first.controls.concat();
        let mut report = self.solve_once(discrete, Some(&controls))?;
        report.iterations += first.iterations;
        report.evaluations += first.evaluations;
        report.seconds = start.elapsed().as_secs_f64();
        Ok(report)
    }

    fn solve_once(
        &self,
        discrete: &DiscreteProblem,
        initial: Option<&[f32]>,
    ) -> Result<BaselineReport> {
        let start = Instant::now();
        let x0: Vec<f64> = match initial {
            Some(u) => u.iter().map(|&v| v as f64).collect(),
            None => discrete
                .straight_line_controls()
                .into_iter()
                .map(f64::from)
                .collect(),
        };
        let mut evaluation = 0usize;
        let eval = |x: &[f64]| -> Result<(f64, Vec<f64>)> {
            let u: Vec<f32> = x.iter().map(|&v| v as f32).collect();
            let (f, g) = discrete.value_and_gradient(&u)?;
            let finite = f.is_finite() && g.iter().all(|v| v.is_finite());
            if !finite && evaluation == 0 {
                return Err(Error::NotFinite {
                    what: "baseline objective at the initial guess".into(),
                    value: f.to_string(),
                });
            }
            evaluation += 1;
            // Inside the line search a non-finite value means "step too long".
            let f = if finite { f } else { f64::INFINITY };
            Ok((f, g.into_iter().map(f64::from).collect()))
        };
        // Bounded controls (a custom system's control_bounds) by projection onto the box.
        let out = match discrete.problem().system().control_bounds() {
            Some(bounds) => {
                let (lo, hi): (Vec<f64>, Vec<f64>) = bounds
                    .iter()
                    .map(|[lo, hi]| (*lo as f64, *hi as f64))
                    .unzip();
                let (lo, hi) = (lo.repeat(discrete.steps()), hi.repeat(discrete.steps()));
                lbfgs::minimize_in_box(eval, x0, &lo, &hi, &self.settings)?
            }
            None => lbfgs::minimize(eval, x0, &self.settings)?,
        };
        let controls: Vec<f32> = out.x.iter().map(|&v| v as f32).collect();
        let costs = discrete.costs(&controls)?;
        let l_plus_g = costs.l + costs.g;
        if !l_plus_g.is_finite() {
            return Err(Error::NotFinite {
                what: "baseline objective at the solution".into(),
                value: l_plus_g.to_string(),
            });
        }
        let status = match out.termination {
            Termination::Gradient | Termination::Function => BaselineStatus::Converged,
            Termination::IterationLimit => BaselineStatus::IterationLimit,
            Termination::LineSearch => BaselineStatus::Stalled,
        };
        let m = discrete.problem().control_dim();
        Ok(BaselineReport {
            l_plus_g,
            l: costs.l,
            g: costs.g,
            iterations: out.iterations,
            evaluations: out.evaluations,
            seconds: start.elapsed().as_secs_f64(),
            status,
            gradient_norm: out.gradient.iter().fold(0.0, |a, v| a.max(v.abs())),
            times: discrete.times(),
            controls: controls.chunks(m).map(<[f32]>::to_vec).collect(),
            states: costs.states,
        })
    }
}

#[cfg(test)]
mod tests;
