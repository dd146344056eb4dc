//! The closed-loop rollout and its cost columns (SPEC §3, paper eq. (12)–(14)).
//!
//! From a batch of initial states, RK4 integrates ż = −∇ₚH(s, z, ∇ₓΦ) together with the running
//! cost ℓ, the HJB residual c_HJt = ∫|∂ₜΦ − H| and, for reporting, ∫Q and ∫W. At the final time
//! the terminal penalties c_HJfin and c_HJgrad compare Φ and ∇ₓΦ with G and ∇G. The whole loop
//! is unrolled in the tensor graph, so autodiff differentiates the loss with respect to θ.
//! In evaluation mode the state and the running integrals are compensated sums (see [`rk4`]),
//! so that the reported columns do not drift with n_t; training keeps plain f32 sums, whose
//! tape a compensation would double.

mod combination;
mod costs;
mod rk4;

pub use costs::{CostColumns, CostSummary};
pub use rk4::{CompensatedSum, Derivative, rk4, rk4_step, rk4_step_compensated};

use burn::tensor::Tensor;

use crate::ops::columns;
use crate::problem::{Mode, Problem};
use crate::stage::{STAGE_INTEGRANDS, split_gradient};
use crate::value_fn::{GradientAt, ValueFn};

/// What to integrate: the time span, the number of RK4 steps and the problem's mode.
#[derive(Debug, Clone, Copy)]
pub struct RolloutOptions {
    pub t0: f32,
    pub t1: f32,
    pub nt: usize,
    pub mode: Mode,
    /// Keep the states and controls at every grid point.
    pub record: bool,
    /// Carry the state and the integrals as compensated sums ([`CompensatedSum`]): on in
    /// evaluation mode, where nothing is differentiated.
    pub compensated: bool,
}

impl RolloutOptions {
    /// `nt` steps over [0, 1].
    pub fn new(nt: usize, mode: Mode) -> Self {
        RolloutOptions {
            t0: 0.0,
            t1: 1.0,
            nt,
            mode,
            record: false,
            compensated: mode == Mode::Eval,
        }
    }

    /// Over [t0, t1] instead.
    pub fn span(mut self, t0: f32, t1: f32) -> Self {
        self.t0 = t0;
        self.t1 = t1;
        self
    }

    /// Also keep the trajectory.
    pub fn recording(mut self) -> Self {
        self.record = true;
        self
    }

    /// The step size h = (t1 − t0)/nt.
    pub fn step(&self) -> f32 {
        (self.t1 - self.t0) / self.nt as f32
    }
}

/// The states and controls at the grid points t_k = t0 + k h, k = 0 … nt.
pub struct Trajectory {
    /// t_0 … t_nt.
    pub times: Vec<f32>,
    /// z(t_k), each `[n, d]`.
    pub states: Vec<Tensor<2>>,
    /// u*(t_k, z(t_k)), each `[n, control_dim]`; the last one is at t_nt.
    pub controls: Vec<Tensor<2>>,
}

/// The result of a rollout.
pub struct Rollout {
    pub costs: CostColumns,
    /// z(t1), `[n, d]`.
    pub final_state: Tensor<2>,
    pub trajectory: Option<Trajectory>,
}

/// s = (z, t) as `[n, d+1]`.
pub fn space_time(z: Tensor<2>, t: f32) -> Tensor<2> {
    let n = z.dims()[0];
    let tcol = Tensor::full([n, 1], t, &z.device());
    Tensor::cat(vec![z, tcol], 1)
}

/// The feedback control u*(t, z, ∇ₓΦ(z, t)), `[n, d]` → `[n, control_dim]`.
pub fn feedback_control(
    value_fn: &ValueFn,
    problem: &dyn Problem,
    t: f32,
    z: Tensor<2>,
) -> Tensor<2> {
    let d = problem.state_dim();
    let (p, _) = split_gradient(value_fn.gradient_at(z.clone(), t), d);
    problem.feedback_control(t, z, p)
}

/// Rolls the closed loop out from the states `x` and returns the cost columns.
///
/// # Shapes
/// - `x`: `[n, d]`
pub fn rollout(
    value_fn: &ValueFn,
    problem: &dyn Problem,
    x: Tensor<2>,
    opts: RolloutOptions,
) -> Rollout {
    let d = problem.state_dim();
    let h = opts.step();
    // The integrands [L, HJt, Q, W] are one `[n, 4]` tensor, so that RK4 combines and
    // accumulates all of them in one set of operations.
    let grad_phi = GradientAt::new(value_fn, &x.device());
    let mut stage = |t: f32, z: Tensor<2>| {
        let terms = problem.rollout_stage(t, z.clone(), grad_phi.eval(z, t), opts.mode);
        Derivative {
            dz: terms.velocity,
            integrands: vec![terms.integrands],
        }
    };

    let mut states = Vec::with_capacity(if opts.record { opts.nt + 1 } else { 0 });
    let (z, totals) = if opts.compensated {
        let mut z = CompensatedSum::new(x);
        let mut totals: Option<CompensatedSum> = None;
        for k in 0..opts.nt {
            let t = opts.t0 + k as f32 * h;
            if opts.record {
                states.push(z.value());
            }
            let totals_in = totals.map(|t| vec![t]);
            let (z_next, integrals) = rk4_step_compensated(&mut stage, t, z, h, totals_in);
            z = z_next;
            totals = integrals.into_iter().next();
        }
        (z.value(), totals.map(|t| t.value()))
    } else {
        let mut z = x;
        let mut totals: Option<Tensor<2>> = None;
        for k in 0..opts.nt {
            let t = opts.t0 + k as f32 * h;
            if opts.record {
                states.push(z.clone());
            }
            let (z_next, integrals, _) = rk4_step(&mut stage, t, z, h, totals.map(|t| vec![t]));
            z = z_next;
            totals = integrals.into_iter().next();
        }
        (z, totals)
    };

    // At the final time ∇Φ goes through the same path as at the stages (the host kernel on the
    // CPU devices: its reverse pass is one operation instead of autodiff through the tensor
    // formula's ResNet), Φ through the formula with σ as one host operation; without the kernel
    // both share one forward pass.
    let (phi, grad) = if grad_phi.is_fused() {
        let phi = value_fn.value_fused(space_time(z.clone(), opts.t1));
        (phi, grad_phi.eval(z.clone(), opts.t1))
    } else {
        value_fn.value_and_gradient(space_time(z.clone(), opts.t1))
    };
    let (p, _) = split_gradient(grad, d);
    let g = problem.terminal_cost(z.clone());
    let hjfin = (phi - g.clone()).abs();
    let hjgrad = (p - problem.terminal_gradient(z.clone())).abs().sum_dim(1);

    let n = z.dims()[0];
    let totals = totals.unwrap_or_else(|| Tensor::zeros([n, STAGE_INTEGRANDS], &z.device()));
    let column = |k: usize| columns(totals.clone(), k, 1);
    let (l, hjt, q, w) = (column(0), column(1), column(2), column(3));

    let trajectory = opts.record.then(|| {
        states.push(z.clone());
        let times: Vec<f32> = (0..=opts.nt).map(|k| opts.t0 + k as f32 * h).collect();
        let controls = times
            .iter()
            .zip(&states)
            .map(|(&t, z)| feedback_control(value_fn, problem, t, z.clone()))
            .collect();
        Trajectory {
            times,
            states,
            controls,
        }
    });
    Rollout {
        costs: CostColumns {
            l,
            g,
            hjt,
            hjfin,
            hjgrad,
            q,
            w,
        },
        final_state: z,
        trajectory,
    }
}

#[cfg(test)]
mod tests;
