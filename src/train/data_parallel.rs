//! One training step's rollout and backward pass, split over the cores by samples.
//!
//! J is the batch mean of per-sample costs, so over shards of n_s samples each
//! J = Σ_s (n_s/n) J_s and ∂J/∂θ = Σ_s (n_s/n) ∂J_s/∂θ. Each shard runs its whole rollout and
//! backward pass on a thread of its own (the calling thread and the kernels' pool workers,
//! [`pool::run`]), on a copy of Φ whose parameters are separate autodiff
//! leaves with the same ids ([`ValueFn::leaf_copy`]), with the host kernels serial inside it
//! ([`crate::ops::serially`]). Everything in the step then runs in parallel, not only ∇Φ's kernels
//! (the problem's terms, RK4's combinations, the autodiff bookkeeping), and the threads meet
//! once per step instead of twice per RK4 stage. On one thread, or for a small batch, the
//! step runs whole on the calling thread as before.
//!
//! Across the ranks of a job ([`super::collective`]) the batch is first cut into one slice per
//! rank (as [`shard_rows`] cuts it into shards), each rank splits its slice over its threads
//! with the weights n_s/n of the whole batch, and the ranks' parts are summed in rank order.
//!
//! The shards and the order in which their gradients are added are fixed, so the result does
//! not depend on thread scheduling, nor on whether the shards ran side by side or one after
//! the other, nor on the threads there are: a run is laid out for the threads of the process
//! that started it ([`ShardThreads::layout`], saved in `state.json` and reused on resume), a
//! batch cut into at most that many shards and a single shard's kernels cut as for that many
//! threads ([`crate::ops::cut_for`]), so `NEURAL_OC_THREADS` on resume changes only the speed.
//! Whether the shards run side by side is [`ShardThreads`]'s choice: when another process keeps one of the cores
//! busy, the scheduler spreads it and the shard threads over both cores, every shard gets about
//! two thirds of a core, and the step is slower than one thread doing both shards on the core
//! the other process leaves. A shard thread that ran for well under its wall time (its own CPU
//! clock against the wall clock) shows that; after a few such steps in a row the next
//! [`RETRY_AFTER`] steps run the shards one after the other on the calling thread, and then a
//! parallel step checks whether the cores are free again.

use std::sync::Mutex;
use std::time::Instant;

use burn::optim::GradientsParams;
use burn::tensor::{Tensor, s};

use super::collective::{Collective, gather_f64, sum_in_rank_order};
use crate::problem::{Multipliers, Problem};
use crate::rollout::{CostSummary, RolloutOptions, rollout};
use crate::tensor_io::{matrix, values};
use neural_oc_kernels::Parallelism;
use neural_oc_kernels::pool::{self, thread_cpu_seconds};

use crate::value_fn::ValueFn;

/// Samples below which a shard is not worth its thread.
const MIN_SHARD_ROWS: usize = 64;

/// The number of shards for a batch of `n` samples in a run laid out for `threads` threads: one
/// per thread, each of at least [`MIN_SHARD_ROWS`] samples.
pub fn shard_count(n: usize, threads: usize) -> usize {
    threads.min(n / MIN_SHARD_ROWS).max(1)
}

/// The rows `[start, end)` of shard `i` of `shards` over `n` samples (sizes differ by at most 1).
fn shard_rows(n: usize, shards: usize, i: usize) -> (usize, usize) {
    (i * n / shards, (i + 1) * n / shards)
}

/// What a step's gradients cost: the rollout and backward pass of this process's shards, and
/// the sum over the ranks of a job (zero in one process).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StepTimes {
    pub compute_s: f64,
    /// Seconds from this rank's entry into the sum to its end: waiting for the slowest rank,
    /// the transfers and the additions.
    pub reduce_s: f64,
}

/// The training columns and ∂J/∂θ of `model` on the batch `x` `[n, d]`, over
/// [`shard_count`] shards; with `ranks`, over this rank's slice of `x` and then summed over
/// the ranks (the same on every rank).
pub fn loss_gradients(
    model: &ValueFn,
    problem: &dyn Problem,
    x: Tensor<2>,
    opts: RolloutOptions,
    multipliers: &Multipliers,
    threads: &mut ShardThreads,
    ranks: Option<&dyn Collective>,
) -> (CostSummary, GradientsParams, StepTimes) {
    let started = Instant::now();
    let n = x.dims()[0];
    let x = match ranks {
        Some(r) if r.size() > 1 => {
            let (start, end) = shard_rows(n, r.size(), r.rank());
            x.slice(s![start..end])
        }
        _ => x,
    };
    let layout = threads.layout;
    let shards = shard_count(x.dims()[0], layout);
    let side_by_side = threads.side_by_side();
    let (part, times) = crate::ops::cut_for(layout, || {
        loss_gradients_over(
            model,
            problem,
            x,
            n,
            opts,
            multipliers,
            shards,
            side_by_side,
        )
    });
    if side_by_side {
        threads.observe(&times);
    }
    let compute_s = started.elapsed().as_secs_f64();
    let (summary, grads) = match ranks {
        Some(r) if r.size() > 1 => sum_over_ranks(model, part, r),
        _ => part,
    };
    let times = StepTimes {
        compute_s,
        reduce_s: started.elapsed().as_secs_f64() - compute_s,
    };
    (summary, grads, times)
}

/// The columns of a [`CostSummary`] in a fixed order, for the transport.
fn columns(s: &CostSummary) -> [f64; 9] {
    [
        s.loss, s.l_plus_g, s.l, s.g, s.hjt, s.hjfin, s.hjgrad, s.q, s.w,
    ]
}

fn from_columns(c: &[f64]) -> CostSummary {
    CostSummary {
        loss: c[0],
        l_plus_g: c[1],
        l: c[2],
        g: c[3],
        hjt: c[4],
        hjfin: c[5],
        hjgrad: c[6],
        q: c[7],
        w: c[8],
    }
}

/// Rank 0's `summary` on every rank (`None` elsewhere).
pub fn broadcast_summary(ranks: &dyn Collective, summary: Option<&CostSummary>) -> CostSummary {
    let mine = summary.map_or([f64::NAN; 9], columns);
    from_columns(&super::collective::broadcast_f64(ranks, &mine))
}

/// Σ over the ranks of their (weighted) columns and gradients, in rank order as [`merge`]
/// adds shards: every parameter's gradient flattened in [`ValueFn::params`] order, with one
/// more value per parameter that says whether the rank has a gradient for it (a parameter
/// without one on every rank stays without, as in [`merge`]).
fn sum_over_ranks(model: &ValueFn, part: Part, ranks: &dyn Collective) -> Part {
    let (summary, mut grads) = part;
    let mut summaries = gather_f64(ranks, &columns(&summary)).into_iter();
    let mut total = summaries.next().expect("rank 0's columns");
    for theirs in summaries {
        for (a, b) in total.iter_mut().zip(theirs) {
            *a += b;
        }
    }
    let params: Vec<_> = model.params().collect();
    let mut flat = Vec::new();
    let mut present = Vec::with_capacity(params.len());
    let mut device = None;
    for p in &params {
        let [rows, cols] = p.val().dims();
        match grads.remove::<2>(p.id) {
            Some(g) => {
                device.get_or_insert_with(|| g.device());
                flat.extend(values(g));
                present.push(1.0);
            }
            None => {
                flat.resize(flat.len() + rows * cols, 0.0);
                present.push(0.0);
            }
        }
    }
    let gradients = flat.len();
    flat.extend(present);
    sum_in_rank_order(ranks, &mut flat);
    let device = device.unwrap_or_else(|| params[0].val().device().without_autodiff());
    let (flat, present) = flat.split_at(gradients);
    let mut offset = 0;
    for (p, &had) in params.iter().zip(present) {
        let [rows, cols] = p.val().dims();
        let size = rows * cols;
        if had > 0.0 {
            let g = matrix(flat[offset..offset + size].to_vec(), rows, cols, &device);
            grads.register(p.id, g);
        }
        offset += size;
    }
    (from_columns(&total), grads)
}
/// Steps after which a step whose shards ran one after the other is followed by one that runs
/// them side by side again, to see whether the cores are free.
pub const RETRY_AFTER: u32 = 32;

/// A shard whose thread ran for less than this share of its wall time was kept off its core
/// (by another process: the scheduler then spreads the shards and that process over the cores,
/// and every shard takes about twice as long; on an idle machine the share is above 0.95).
const CONTENDED: f64 = 0.75;

/// The threads a run's steps are laid out for, and whether a step's shards run on one thread
/// per core or one after the other.
#[derive(Debug)]
pub struct ShardThreads {
    /// The threads the run is laid out for (the shards of a batch, and the pieces a single
    /// shard's kernels are cut into): the process's when the run starts, `state.json`'s after.
    layout: usize,
    /// Steps left to run on the calling thread alone.
    serial_for: u32,
    /// Contended side-by-side steps in a row ([`CONTENDED_STEPS`] switch to serial).
    contended: u32,
    /// Side-by-side steps observed (the first [`WARM_UP`] are not judged).
    observed: u32,
}

/// Contended steps in a row that make the shards run one after the other.
const CONTENDED_STEPS: u32 = 3;

/// Steps whose times are not judged: a run's first steps also fault in fresh memory.
const WARM_UP: u32 = 3;

impl Default for ShardThreads {
    /// Laid out for this process's threads ([`pool::cores`]: `NEURAL_OC_THREADS`, else the cores).
    fn default() -> Self {
        ShardThreads::laid_out_for(pool::cores())
    }
}

impl ShardThreads {
    /// For a run laid out for `threads` threads (at least 1).
    pub fn laid_out_for(threads: usize) -> Self {
        ShardThreads {
            layout: threads.max(1),
            serial_for: 0,
            contended: 0,
            observed: 0,
        }
    }

    /// The threads the run is laid out for.
    pub fn layout(&self) -> usize {
        self.layout
    }

    fn side_by_side(&mut self) -> bool {
        if self.serial_for == 0 {
            return true;
        }
        self.serial_for -= 1;
        false
    }

    /// Learns from the shards' (wall, CPU) seconds of a step that ran them side by side.
    fn observe(&mut self, seconds: &[(f64, Option<f64>)]) {
        self.observed = self.observed.saturating_add(1);
        let contended = seconds
            .iter()
            .any(|&(wall, cpu)| cpu.is_some_and(|cpu| cpu < CONTENDED * wall));
        self.contended = if contended && self.observed > WARM_UP {
            self.contended + 1
        } else {
            0
        };
        if self.contended >= CONTENDED_STEPS {
            self.serial_for = RETRY_AFTER;
            self.contended = 0;
        }
    }
}

/// A shard's gradients with its wall and CPU seconds.
type Timed = (Part, (f64, Option<f64>));

/// [`loss_gradients`] over a given number of shards of `x` (`total` rows make the whole batch,
/// `x` is all of it or a rank's slice), side by side (one thread each) or one after the other;
/// also returns each shard's wall and CPU seconds.
#[allow(clippy::too_many_arguments)]
fn loss_gradients_over(
    model: &ValueFn,
    problem: &dyn Problem,
    x: Tensor<2>,
    total: usize,
    opts: RolloutOptions,
    multipliers: &Multipliers,
    shards: usize,
    side_by_side: bool,
) -> (Part, Vec<(f64, Option<f64>)>) {
    let n = x.dims()[0];
    if shards <= 1 {
        let weight = n as f64 / total as f64;
        return (
            shard(model, problem, x, opts, multipliers, weight),
            Vec::new(),
        );
    }
    let run = |i: usize| {
        let started = Instant::now();
        let cpu_started = thread_cpu_seconds();
        let (start, end) = shard_rows(n, shards, i);
        let rows = x.clone().slice(s![start..end]);
        let weight = (end - start) as f64 / total as f64;
        let part = crate::ops::serially(|| {
            shard(&model.leaf_copy(), problem, rows, opts, multipliers, weight)
        });
        let cpu = cpu_started.zip(thread_cpu_seconds()).map(|(a, b)| b - a);
        (part, (started.elapsed().as_secs_f64(), cpu))
    };
    let timed: Vec<Timed> = if side_by_side {
        // On the kernels' pool: its workers are started once and keep their buffers
        // (value_fn/buffers.rs) from step to step; a shard no worker has begun when the
        // calling thread is free runs there (a busy core holds back nothing).
        let results: Vec<Mutex<Option<Timed>>> = (0..shards).map(|_| Mutex::new(None)).collect();
        pool::run(Parallelism::Pool, shards, &|i| {
            let value = run(i);
            *results[i].lock().unwrap_or_else(|e| e.into_inner()) = Some(value);
        });
        results
            .into_iter()
            .map(|r| {
                r.into_inner()
                    .unwrap_or_else(|e| e.into_inner())
                    .expect("every shard ran")
            })
            .collect()
    } else {
        (0..shards).map(run).collect()
    };
    let (parts, times): (Vec<Part>, Vec<(f64, Option<f64>)>) = timed.into_iter().unzip();
    (merge(model, parts), times)
}

/// A shard's weighted columns and gradients.
type Part = (CostSummary, GradientsParams);

/// One shard: its columns, weighted by `weight` = n_s/n, and the gradient of weight · J_s.
fn shard(
    model: &ValueFn,
    problem: &dyn Problem,
    x: Tensor<2>,
    opts: RolloutOptions,
    multipliers: &Multipliers,
    weight: f64,
) -> Part {
    let out = rollout(model, problem, x, opts);
    let summary = out.costs.summary(multipliers);
    let loss = out.costs.loss(multipliers);
    let loss = if weight == 1.0 {
        loss
    } else {
        loss.mul_scalar(weight as f32)
    };
    let grads = GradientsParams::from_grads(loss.backward(), model);
    (summary.scaled(weight), grads)
}

/// Σ of the shards' (already weighted) columns and gradients, in shard order.
fn merge(
    model: &ValueFn,
    parts: Vec<(CostSummary, GradientsParams)>,
) -> (CostSummary, GradientsParams) {
    let mut parts = parts.into_iter();
    let (mut summary, mut grads) = parts.next().expect("at least one shard");
    for (s, mut g) in parts {
        summary = summary.plus(&s);
        for param in model.params() {
            let theirs = g.remove::<2>(param.id);
            let mine = grads.remove::<2>(param.id);
            let sum = match (mine, theirs) {
                (Some(a), Some(b)) => Some(a + b),
                (a, b) => a.or(b),
            };
            if let Some(sum) = sum {
                grads.register(param.id, sum);
            }
        }
    }
    (summary, grads)
}

#[cfg(test)]
mod tests;
