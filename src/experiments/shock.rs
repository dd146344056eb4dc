//! Shocks (paper Sec. V-C, SPEC §5.1): the feedback law absorbs a sudden change of the state.
//!
//! Roll out on the n_t-step grid to the shock time t_s (⌊t_s·n_t⌋ steps), add ξ to the state,
//! and continue from (t_s, z + ξ) to T = 1 with the feedback law, taking 1 + n_t − ⌊t_s·n_t⌋
//! steps for [t_s, 1] as the reference does. The reported columns are those of [t_s, 1].

use burn::tensor::Tensor;

use crate::error::{Error, Result};
use crate::problem::{Mode, Problem};
use crate::rollout::{Rollout, RolloutOptions, rollout};
use crate::tensor_io::row;
use crate::value_fn::ValueFn;

/// A shock: at time `time`, the state jumps by `xi`.
#[derive(Debug, Clone, PartialEq)]
pub struct Shock {
    pub time: f32,
    pub xi: Vec<f32>,
}

impl Shock {
    /// Parses `T:ξ₁,…,ξ_d`, e.g. `0.1:-0.2,-0.7,0,-0.6`.
    pub fn parse(text: &str, d: usize) -> Result<Self> {
        let (time, xi) = text.split_once(':').ok_or_else(|| {
            Error::Invalid(format!(
                "--shock `{text}`: expected TIME:xi1,…,xi{d}, e.g. 0.1:{}",
                vec!["0"; d].join(",")
            ))
        })?;
        let time: f32 = time
            .trim()
            .parse()
            .ok()
            .filter(|t: &f32| t.is_finite() && *t > 0.0 && *t < 1.0)
            .ok_or_else(|| {
                Error::Invalid(format!(
                    "--shock: the time `{time}` must be a number in (0, 1)"
                ))
            })?;
        let xi = crate::eval::parse_vector(xi, d, "--shock ξ")?;
        Ok(Shock { time, xi })
    }

    /// Refuses a shock time before the first grid point 1/n_t (it would be moved to that point,
    /// a different experiment); returns the grid time the shock is applied at, which differs
    /// from `time` when `time` is off the grid.
    pub fn grid_time(&self, nt: usize) -> Result<f32> {
        let steps = ((self.time as f64) * nt as f64 + 1e-6).floor();
        if steps < 1.0 {
            return Err(Error::Invalid(format!(
                "--shock: the time {} is before the first point 1/{nt} of the --nt {nt} grid; \
                 use a later time or --nt ≥ {}",
                self.time,
                (1.0 / self.time as f64).ceil()
            )));
        }
        Ok(self.start_time(nt))
    }

    /// [`Shock::grid_time`], with what a command says when the time is off the grid: the note
    /// names the time asked for and the grid time used (`None` on the grid).
    pub fn placed_on_grid(&self, nt: usize) -> Result<(f32, Option<String>)> {
        let ts = self.grid_time(nt)?;
        let note = ((ts - self.time).abs() > 1e-6).then(|| {
            format!(
                "note: the shock at t = {} is applied at t = {ts}, the grid point ⌊t·n_t⌋/n_t \
                 of --nt {nt}",
                self.time
            )
        });
        Ok((ts, note))
    }

    /// The RK4 steps before the shock on the n_t-step grid, ⌊t_s·n_t⌋ (at least 1).
    pub fn steps_before(&self, nt: usize) -> usize {
        (((self.time as f64) * nt as f64 + 1e-6).floor() as usize).clamp(1, nt)
    }

    /// The RK4 steps after the shock, 1 + n_t − ⌊t_s·n_t⌋ (the reference's count).
    pub fn steps_after(&self, nt: usize) -> usize {
        1 + nt - self.steps_before(nt)
    }

    /// The time the continuation starts from: the grid point ⌊t_s·n_t⌋/n_t.
    pub fn start_time(&self, nt: usize) -> f32 {
        self.steps_before(nt) as f32 / nt as f32
    }
}

/// The two legs of a shocked rollout.
pub struct ShockedRollout {
    /// [0, t_s] from x.
    pub before: Rollout,
    /// [t_s, 1] from z(t_s) + ξ; its costs are the reported ones.
    pub after: Rollout,
}

/// Rolls out from `x` (`[n, d]`) to the shock, applies it, and continues to T = 1, in `mode`,
/// recording both legs' trajectories when `record` is set.
pub fn shocked_rollout(
    value_fn: &ValueFn,
    problem: &dyn Problem,
    x: Tensor<2>,
    nt: usize,
    shock: &Shock,
    mode: Mode,
    record: bool,
) -> ShockedRollout {
    let ts = shock.start_time(nt);
    let mut opts = RolloutOptions::new(shock.steps_before(nt), mode).span(0.0, ts);
    opts.record = record;
    let before = rollout(value_fn, problem, x, opts);
    let xi = row(&shock.xi, &before.final_state.device());
    let z = before.final_state.clone() + xi;
    let mut opts = RolloutOptions::new(shock.steps_after(nt), mode).span(ts, 1.0);
    opts.record = record;
    let after = rollout(value_fn, problem, z, opts);
    ShockedRollout { before, after }
}
