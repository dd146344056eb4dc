//! Training that ends certified (issue 30): after the schedule, the collision certificate
//! ([`crate::experiments::certificate`], the function `eval` calls) of the best validated
//! parameters — the ones `eval` evaluates — from x₀ and from the first validation starts; where
//! it fails, the multipliers of the violated terms are raised (α₂ where an agent's centre entered
//! a hard obstacle, α₃ where two agents came closer than 2r(1 + margin)) and training goes on for
//! a bounded number of rounds, each ended by a new certificate.
//!
//! The update is the penalty method's continuation, α ← factor · α for each violated term, not
//! the augmented Lagrangian's λ ← λ + ρ·violation: the violations the certificate measures (a
//! distance deficit, a penetration depth) are other quantities than the training penalties Q and
//! W that α₂ and α₃ weigh (smoothed, inflated by the training margins), so an additive step
//! needs a ρ in the units of each scenario's α (10⁴ for the corridor's α₂, 10⁵ for gap8's),
//! where a factor is the same for all. Per term, not per obstacle or pair, because the problem
//! has one α₂ and one α₃.
//!
//! The phase is part of the run's state (`state.json`'s `certify`, [`CertifyState`]): the
//! round, its last iteration and its multipliers, so a resumed run continues it exactly.

use std::time::Instant;

use burn::module::Module;
use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};

use super::{Interrupt, Observer, Trainer, certify_pool, schedule};
use crate::config::{CertifySection, TrainSection};
use crate::controller::Controller;
use crate::error::{Error, Result};
use crate::experiments::certificate::{Certificate, GridPath, certify, certify_each, certify_path};
use crate::experiments::filtered::evaluate_filtered;
use crate::problem::{Geometry, Mode, Multipliers, Problem};
use crate::safety::{FilterOptions, FilterStats, SafetyFilter};
use crate::tensor_io::{matrix, values};
use crate::value_fn::ValueFn;

/// The RK4 steps of `eval`'s default (`neural-oc eval` without `--nt`): x₀ is certified on this
/// grid as well as on the validation grid, so that a run that says "certified" is so in `eval`.
pub const EVAL_NT: usize = 50;

/// Where the certify phase stands, saved in `state.json` from the end of the schedule on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CertifyState {
    /// The schedule's iteration count the phase follows: a run resumed with another `--iters`
    /// trains its schedule on and certifies afresh after it.
    pub schedule_iters: usize,
    /// Rounds begun (0: none yet).
    pub round: usize,
    /// The iteration at which the current round ends and the next certificate is due.
    pub round_end: usize,
    /// The multipliers of the rounds (the schedule's last ones, raised).
    pub multipliers: Multipliers,
    /// The learning rate of the rounds.
    pub lr: f64,
    /// α₁ α₂ α₃ of the schedule's end and of each round begun, in order.
    pub tried: Vec<[f32; 3]>,
    /// Once the phase has ended: whether the last certificate passed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub certified: Option<bool>,
    /// The schedule's best parameters' validation loss, iteration and whether they passed
    /// from x₀, kept with them (`schedule-best.bpk`) for a phase that ends not certified.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub schedule_best: Option<ScheduleBest>,
    /// The current round's hard starts, row-major `[m, d]`: the first m rows of each of its
    /// training batches ([`hardest_starts`]).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub hard_starts: Vec<f32>,
    /// The closest the certificates came to passing so far, and how many rounds in a row
    /// did not come closer (`certify.patience` of them end the phase).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub progress: Option<Progress>,
}

/// How far the checks of the phase are from passing: the largest shortfall of the pairs'
/// distance (bound − min pair distance / 2r, where positive) and the deepest penetration of
/// an obstacle, over x₀ (both grids) and the starts; the least of each so far, and the rounds
/// in a row that lowered neither by more than [`Progress::STEP`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Progress {
    pub pair_shortfall: f64,
    pub penetration: f64,
    pub stalled: usize,
}

impl Progress {
    /// The least decrease (in units of 2r for the pairs, of length for the obstacles) that
    /// counts as coming closer: rounds that move the certificate by less are noise.
    pub const STEP: f64 = 1e-3;

    /// The shortfalls of `check` for the judged `terms`.
    pub fn of(check: &Check, terms: Terms, margin: f64) -> Progress {
        let certs = [
            Some(&check.x0),
            Some(&check.x0_eval_nt),
            check.starts.as_ref(),
        ];
        let (mut pair_shortfall, mut penetration) = (0.0f64, 0.0f64);
        for c in certs.into_iter().flatten() {
            if terms.pairs
                && let Some(p) = c.min_pair_distance_over_2r
            {
                pair_shortfall = pair_shortfall.max(1.0 + margin - p);
            }
            if terms.obstacles {
                penetration = penetration.max(c.max_obstacle_penetration);
            }
        }
        Progress {
            pair_shortfall,
            penetration,
            stalled: 0,
        }
    }

    /// The progress after a round whose check gives `now`: the least shortfalls, and the
    /// stalled count reset where either came down by more than [`Progress::STEP`].
    pub fn after(self, now: Progress) -> Progress {
        let closer = now.pair_shortfall < self.pair_shortfall - Self::STEP
            || now.penetration < self.penetration - Self::STEP;
        Progress {
            pair_shortfall: self.pair_shortfall.min(now.pair_shortfall),
            penetration: self.penetration.min(now.penetration),
            stalled: if closer { 0 } else { self.stalled + 1 },
        }
    }
}

/// What the certify phase keeps of the schedule's best parameters besides them.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScheduleBest {
    pub val: f64,
    pub iteration: usize,
    /// Whether their certificate from x₀ (both grids) passed.
    pub x0_certified: bool,
}

impl CertifyState {
    /// Whether the phase still has work (a round to train or a certificate due).
    pub fn pending(&self) -> bool {
        self.certified.is_none()
    }
}

/// Which terms the certificate judges: pairs where the scenario has an interaction term
/// weighed by α₃ > 0, obstacles where it has hard ones weighed by α₂ > 0.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct Terms {
    pub pairs: bool,
    pub obstacles: bool,
}

impl Terms {
    /// The terms of `problem` under `multipliers`; `None` when there are none (the phase is
    /// then skipped without a word).
    pub fn of(problem: &dyn Problem, multipliers: &Multipliers, device: &Device) -> Option<Terms> {
        let geometry = problem.geometry()?;
        let d = problem.state_dim();
        let x0 = matrix(problem.initial_state().to_vec(), 1, d, device);
        let terms = Terms {
            pairs: geometry.layout.count >= 2
                && multipliers.alpha[2] > 0.0
                && problem.interaction(x0, Mode::Eval).is_some(),
            obstacles: !geometry.hard.is_empty() && multipliers.alpha[1] > 0.0,
        };
        (terms.pairs || terms.obstacles).then_some(terms)
    }
}

impl Terms {
    /// The terms as words, with their multipliers.
    pub fn names(self) -> &'static str {
        match (self.pairs, self.obstacles) {
            (true, true) => "pairs (α₃) and obstacles (α₂)",
            (true, false) => "pairs (α₃)",
            (false, true) => "obstacles (α₂)",
            (false, false) => "none",
        }
    }
}

/// `multipliers` with α₂ (obstacles) and α₃ (pairs) multiplied by `factor` where `violated`
/// says so; α₁ and β unchanged.
pub fn raised(multipliers: Multipliers, violated: Terms, factor: f64) -> Multipliers {
    let mut out = multipliers;
    let raise = |a: f32| (f64::from(a) * factor) as f32;
    if violated.obstacles {
        out.alpha[1] = raise(out.alpha[1]);
    }
    if violated.pairs {
        out.alpha[2] = raise(out.alpha[2]);
    }
    out
}

/// The certificates of one check of the best parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Check {
    /// From x₀ on the validation grid (`nt_val` steps).
    pub x0: Certificate,
    /// From x₀ on `eval`'s default grid ([`EVAL_NT`] steps).
    pub x0_eval_nt: Certificate,
    /// The worst over the validation starts checked (`None` when none is).
    pub starts: Option<Certificate>,
    /// Validation starts checked.
    pub n_starts: usize,
    /// Validation starts passed over because they collide at t = 0 already (no law can
    /// certify them), before the `starts` that were checked had been found.
    pub excluded_starts: usize,
}

impl Check {
    /// Certifies `value_fn` from x₀ (with `nt_val` and [`EVAL_NT`] steps) and from the first
    /// `starts` rows of `val_set` (`[n, d]`) that are collision-free themselves (`nt_val`
    /// steps), fewer where the set has fewer; `None` without agent geometry.
    pub fn run(
        value_fn: &ValueFn,
        problem: &dyn Problem,
        val_set: &Tensor<2>,
        starts: usize,
        nt_val: usize,
        margin: f64,
    ) -> Option<Check> {
        let device = val_set.device();
        let d = problem.state_dim();
        Check::run_with(problem, val_set, starts, nt_val, margin, |rows, nt| {
            let n = rows.len() / d;
            certify(
                value_fn,
                problem,
                matrix(rows.to_vec(), n, d, &device),
                nt,
                0.0,
            )
        })
    }

    /// [`Check::run`] of the closed loop of `controller`, with its safety filter if it has
    /// one, rolled out on the host ([`evaluate_filtered`]): the check `eval --certify
    /// --safety-filter` makes. Also returns the filter's counts over the check's rollouts.
    pub fn run_controller(
        controller: &mut Controller,
        problem: &dyn Problem,
        val_set: &Tensor<2>,
        starts: usize,
        nt_val: usize,
        margin: f64,
    ) -> Option<(Check, Option<FilterStats>)> {
        let device = val_set.device();
        let mut total: Option<FilterStats> = None;
        let check = Check::run_with(problem, val_set, starts, nt_val, margin, |rows, nt| {
            let report = evaluate_filtered(controller, problem, rows, nt, 0.0, &device).0;
            if let Some(leg) = controller.safety_stats() {
                total.get_or_insert_default().merge(&leg);
            }
            report.certificate
        })?;
        Some((check, total))
    }

    /// The check with `cert(rows, nt)` the certificate (worst over the row-major states
    /// `rows`) of the closed loop over [0, 1] with `nt` RK4 steps.
    fn run_with(
        problem: &dyn Problem,
        val_set: &Tensor<2>,
        starts: usize,
        nt_val: usize,
        margin: f64,
        mut cert: impl FnMut(&[f32], usize) -> Option<Certificate>,
    ) -> Option<Check> {
        let geometry = problem.geometry()?;
        let [n, d] = val_set.dims();
        let x0 = problem.initial_state();
        let x0_cert = cert(x0, nt_val)?;
        let x0_eval_nt = cert(x0, EVAL_NT)?;
        let (kept, excluded) = collision_free_rows(
            &geometry,
            &values(val_set.clone()),
            d,
            margin,
            starts.min(n),
        );
        let n_starts = kept.len() / d;
        let starts = (n_starts > 0).then(|| cert(&kept, nt_val)).flatten();
        Some(Check {
            x0: x0_cert,
            x0_eval_nt,
            starts,
            n_starts,
            excluded_starts: excluded,
        })
    }

    /// The check's certificates as words: from x₀ (both grids) and the worst start.
    pub fn summary(&self) -> String {
        let passed_over = if self.starts.is_some() && self.excluded_starts > 0 {
            format!(
                " ({} passed over: they collide at t = 0)",
                self.excluded_starts
            )
        } else {
            String::new()
        };
        format!(
            "from x₀ {} (n_t = {EVAL_NT}: {}); {}{passed_over}",
            certificate_words(&self.x0),
            certificate_words(&self.x0_eval_nt),
            self.worst_start_words()
        )
    }

    /// "worst of N validation starts min pair distance / 2r …, penetration …", or that none
    /// was checked.
    pub fn worst_start_words(&self) -> String {
        match &self.starts {
            Some(c) => format!(
                "worst of {} validation starts {}",
                self.n_starts,
                certificate_words(c)
            ),
            None => "no validation start checked".into(),
        }
    }

    /// Whether a certificate from x₀ (either grid) violates a term of `terms`.
    pub fn x0_violated(&self, terms: Terms, margin: f64) -> bool {
        let x0 = Check {
            starts: None,
            ..*self
        };
        let v = x0.violated(terms, margin);
        v.pairs || v.obstacles
    }

    /// The terms of `terms` that some certificate of the check violates.
    pub fn violated(&self, terms: Terms, margin: f64) -> Terms {
        let all = [Some(self.x0), Some(self.x0_eval_nt), self.starts];
        let certs = all.iter().flatten();
        Terms {
            pairs: terms.pairs
                && certs.clone().any(|c| {
                    c.min_pair_distance_over_2r
                        .is_some_and(|p| p < 1.0 + margin)
                }),
            obstacles: terms.obstacles && certs.clone().any(|c| c.max_obstacle_penetration > 0.0),
        }
    }
}

/// The `m` starts of `pool` (`[p, d]`) whose certificates under `value_fn` (`nt` RK4 steps,
/// the fine grid) are worst, worst first, row-major `[m', d]` with m' ≤ m: the starts that
/// collide at t = 0 already (closer than 2r(1 + margin), or in an obstacle) are left out, as in
/// [`Check::run`], and the rest ordered by min pair distance / 2r less the deepest penetration
/// / 2r (ties by their place in the pool). These are where a round's training is needed: a
/// plain batch from ρ₀ holds few of the rare starts that break the certificate, and its mean
/// penalty hardly sees them.
pub fn hardest_starts(
    value_fn: &ValueFn,
    problem: &dyn Problem,
    pool: &Tensor<2>,
    m: usize,
    nt: usize,
    margin: f64,
) -> Vec<f32> {
    let Some(geometry) = problem.geometry() else {
        return Vec::new();
    };
    let device = pool.device();
    let [_, d] = pool.dims();
    let (flat, _) = collision_free_rows(&geometry, &values(pool.clone()), d, margin, usize::MAX);
    let kept: Vec<&[f32]> = flat.chunks(d).collect();
    if kept.is_empty() || m == 0 {
        return Vec::new();
    }
    let rows = matrix(flat.clone(), kept.len(), d, &device);
    let Some(certs) = certify_each(value_fn, problem, rows, nt) else {
        return Vec::new();
    };
    let two_r = 2.0 * geometry.radius as f64;
    let score = |c: &Certificate| {
        c.min_pair_distance_over_2r.unwrap_or(f64::INFINITY) - c.max_obstacle_penetration / two_r
    };
    let mut order: Vec<usize> = (0..kept.len()).collect();
    order.sort_by(|&a, &b| {
        score(&certs[a])
            .total_cmp(&score(&certs[b]))
            .then(a.cmp(&b))
    });
    order
        .iter()
        .take(m)
        .flat_map(|&i| kept[i].iter().copied())
        .collect()
}

/// The first `limit` rows of `rows` (`[n, d]` row-major) that do not collide at t = 0
/// ([`collision_free`]), row-major, and how many rows were passed over before they were found.
fn collision_free_rows(
    geometry: &Geometry,
    rows: &[f32],
    d: usize,
    margin: f64,
    limit: usize,
) -> (Vec<f32>, usize) {
    let (mut kept, mut passed_over) = (Vec::new(), 0);
    for z in rows.chunks(d) {
        if kept.len() / d >= limit {
            break;
        }
        if collision_free(geometry, z, margin) {
            kept.extend_from_slice(z);
        } else {
            passed_over += 1;
        }
    }
    (kept, passed_over)
}

/// Whether the state `z` (length d) itself keeps every pair at 2r(1 + margin) or more and every
/// agent's centre out of the hard obstacles: the certificate of a path that stays at `z`.
fn collision_free(geometry: &Geometry, z: &[f32], margin: f64) -> bool {
    let path = GridPath {
        n: 1,
        d: z.len(),
        times: vec![0.0],
        states: vec![z.to_vec()],
        velocities: vec![vec![0.0; z.len()]],
    };
    let c = certify_path(geometry, &path, 1);
    c.min_pair_distance_over_2r
        .is_none_or(|p| p >= 1.0 + margin)
        && c.max_obstacle_penetration <= 0.0
}

/// "min pair distance / 2r …, penetration …" of one certificate.
fn certificate_words(c: &Certificate) -> String {
    let pair = c
        .min_pair_distance_over_2r
        .map_or("-".to_string(), |p| format!("{p:.4}"));
    format!(
        "min pair distance / 2r {pair}, penetration {:.4}",
        c.max_obstacle_penetration
    )
}

/// What comes after a certificate.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct NextRound {
    /// α₁ α₂ α₃ of the round.
    pub alpha: [f32; 3],
    pub iters: usize,
    pub lr: f64,
}

/// The check of the kept parameters' closed loop with the safety filter (`eval --certify
/// --safety-filter`), made where the phase ends not certified: whether the filter makes up for
/// what the penalties did not.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FilteredCheck {
    pub certified: bool,
    pub check: Check,
    pub interventions: Option<FilterStats>,
}

impl FilteredCheck {
    /// The check of `model`'s closed loop with the safety filter of `options` (`val_set` is
    /// the validation set `[n, d]`); `Ok(None)` where the problem has no agents.
    ///
    /// # Errors
    /// Where the filter does not take the problem (its dynamics), [`SafetyFilter::new`]'s.
    pub fn run(
        model: &ValueFn,
        problem: &dyn Problem,
        val_set: &Tensor<2>,
        settings: &CertifySection,
        options: FilterOptions,
        nt_val: usize,
        terms: Terms,
    ) -> Result<Option<FilteredCheck>> {
        let mut controller = Controller::new(model, problem)?;
        controller.set_safety_filter(Some(SafetyFilter::new(problem, options)?));
        let starts = settings.starts_of(val_set.dims()[0]);
        let Some((check, interventions)) = Check::run_controller(
            &mut controller,
            problem,
            val_set,
            starts,
            nt_val,
            settings.margin,
        ) else {
            return Ok(None);
        };
        let violated = check.violated(terms, settings.margin);
        Ok(Some(FilteredCheck {
            certified: !(violated.pairs || violated.obstacles),
            check,
            interventions,
        }))
    }

    /// The verdict as words for the phase's last line.
    fn words(&self) -> String {
        format!(
            "with the safety filter (eval --certify --safety-filter) it is {}certified: {}",
            if self.certified { "" } else { "not " },
            self.check.worst_start_words()
        )
    }
}

/// One certificate of the phase: a `metrics.jsonl` row of kind `certify` and a console line.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CertifyReport {
    /// `"certify"`, which tells these rows from the iterations' rows.
    pub kind: &'static str,
    /// The iteration whose best parameters were certified.
    pub iteration: usize,
    /// Rounds trained before this certificate.
    pub round: usize,
    /// The most rounds.
    pub rounds: usize,
    /// The terms judged.
    pub terms: Terms,
    /// 1 + margin: the least min pair distance / 2r that counts as certified.
    pub pair_bound: f64,
    pub check: Check,
    /// The terms the check violates.
    pub violated: Terms,
    pub certified: bool,
    /// Whether the round ended early, at a validation point where the parameters of the
    /// moment were certified (they are then the best parameters).
    pub early: bool,
    /// Where the phase ends not certified after rounds: the iteration of the schedule's best
    /// parameters, which the run keeps instead of the rounds'.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub kept_schedule: Option<usize>,
    /// Where the phase ends not certified after rounds whose parameters pass from x₀ and the
    /// schedule's did not: the run keeps the rounds' parameters.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub kept_rounds: bool,
    /// Where the phase ends not certified before its last round: the rounds in a row that
    /// did not bring the certificate closer (`certify.patience`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gave_up_after: Option<usize>,
    /// Where the phase ends not certified: the check of the kept parameters with the
    /// safety filter.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub safety_filter: Option<FilteredCheck>,
    /// α₁ α₂ α₃ the certified parameters were trained with last.
    pub alpha: [f32; 3],
    /// The round that follows, if one does.
    pub next: Option<NextRound>,
    /// Whether this is the phase's last certificate.
    pub finished: bool,
    /// α₁ α₂ α₃ of the schedule's end and of each round trained, in order.
    pub tried: Vec<[f32; 3]>,
    /// Seconds the certificate took.
    pub certificate_s: f64,
    /// Seconds the next round's hard starts took to choose (the certificate of each start of
    /// its pool), where a round follows with `hard` > 0.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub hard_starts_s: Option<f64>,
}

impl CertifyReport {
    /// The console line of this certificate.
    pub fn line(&self) -> String {
        let summary = self.check.summary();
        let tried = self
            .tried
            .iter()
            .map(|a| format!("(α₂ {}, α₃ {})", a[1], a[2]))
            .collect::<Vec<_>>()
            .join(" → ");
        match (&self.next, self.certified) {
            (_, true) => format!(
                "certified after {} round{} (iteration {}{}, bound min pair distance / 2r ≥ {}): \
                 {summary}",
                self.round,
                if self.round == 1 { "" } else { "s" },
                self.iteration,
                if self.early {
                    ", a validation point that ended the round"
                } else {
                    ""
                },
                self.pair_bound
            ),
            (Some(next), false) => format!(
                "certify: not yet after {} of {} rounds (iteration {}): {summary}; violated: \
                 {}; round {} trains {} iterations at lr {:.1e} with α₂ {}, α₃ {}",
                self.round,
                self.rounds,
                self.iteration,
                self.violated.names(),
                self.round + 1,
                next.iters,
                next.lr,
                next.alpha[1],
                next.alpha[2]
            ),
            (None, false) => format!(
                "not certified after {} rounds{} (iteration {}): {summary}; violated: {}; \
                 tried {tried}{}{}",
                self.round,
                self.gave_up_after.map_or(String::new(), |k| format!(
                    " of {}: the last {k} did not bring the certificate closer",
                    self.rounds
                )),
                self.iteration,
                self.violated.names(),
                match (self.kept_schedule, self.kept_rounds) {
                    (Some(i), _) => format!(
                        "; the run keeps the schedule's best parameters (iteration {i}, the \
                         first certificate's)"
                    ),
                    (None, true) => "; the run keeps the rounds' parameters: they pass from \
                                     x₀, the schedule's did not"
                        .to_string(),
                    (None, false) => String::new(),
                },
                self.safety_filter
                    .as_ref()
                    .map_or(String::new(), |f| format!("; {}", f.words()))
            ),
        }
    }
}

/// Which parameters a phase that ends not certified after its rounds keeps.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kept {
    /// The schedule's best parameters, as if the phase had not trained.
    Schedule,
    /// The rounds' best parameters.
    Rounds,
}

/// The rule for a phase that ends not certified: the schedule's parameters, unless only the
/// rounds' pass from x₀ (`rounds_pass_x0` and the schedule's did not).
fn kept_at_the_end(schedule: ScheduleBest, rounds_pass_x0: bool) -> Kept {
    if schedule.x0_certified || !rounds_pass_x0 {
        Kept::Schedule
    } else {
        Kept::Rounds
    }
}

/// The learning rate of the rounds: the config's, else the rate one decay above the schedule's
/// last (the last divided by `lr_decay`, at most the first rate), or `[train.refine]`'s fixed
/// rate where that phase holds the end. A round changes the objective (its α are raised) and
/// has a few hundred iterations to follow it: at the schedule's last, finest rate three rounds
/// brought gap8's worst validation start from 0.57 · 2r to 0.70 instead of 0.91, the ring
/// around a disc's from 0.37 to 0.75 instead of 0.87 (docs/performance.md, "Over the
/// validation starts").
pub fn round_lr(t: &TrainSection, settings: &CertifySection) -> Result<f64> {
    if let Some(lr) = settings.lr {
        return Ok(lr);
    }
    let mut last = t.iters;
    if let Some(r) = t.refine_at(t.iters) {
        match r.lr {
            Some(lr) => return Ok(lr),
            None => last = r.iter,
        }
    }
    let mut s = schedule(t)?;
    let mut lr = t.lr;
    for _ in 0..last {
        lr = s.step().base();
    }
    if t.lr_decay > 0.0 && t.lr_decay < 1.0 {
        lr = (lr / t.lr_decay).min(t.lr);
    }
    Ok(lr)
}

impl Trainer {
    /// The multipliers of the certify phase's rounds at iteration `iteration`, if it is one of
    /// theirs.
    pub(super) fn certify_multipliers(&self, iteration: usize) -> Option<Multipliers> {
        self.certify
            .as_ref()
            .filter(|_| iteration > self.config.train.iters)
            .map(|c| c.multipliers)
    }

    /// The last iteration of the phase iteration `iteration` is in: the schedule's, or the
    /// certify round's.
    pub(super) fn phase_end(&self, iteration: usize) -> usize {
        match self.certify_multipliers(iteration) {
            Some(_) => self.certify.as_ref().map_or(0, |c| c.round_end),
            None => self.config.train.iters,
        }
    }

    /// The learning rate of iteration `iteration` if it is in a certify round.
    pub(super) fn certify_lr(&self, iteration: usize) -> Option<f64> {
        self.certify
            .as_ref()
            .filter(|_| iteration > self.config.train.iters)
            .map(|c| c.lr)
    }

    /// The RK4 steps of iteration `iteration`'s training rollout if it is in a certify round.
    pub(super) fn certify_nt(&self, iteration: usize) -> Option<usize> {
        self.certify_lr(iteration)?;
        self.config.train.certify.settings()?.nt
    }

    /// The hard starts of round `round` ([`hardest_starts`] of its pool, under the best
    /// parameters), `[m, d]` row-major with m = ⌊hard · n_train⌋ at most.
    fn round_hard_starts(&self, settings: &CertifySection, round: usize) -> Vec<f32> {
        let t = &self.config.train;
        let n = t.batch_size_at(t.iters);
        let m = (settings.hard * n as f64).floor() as usize;
        if m == 0 {
            return Vec::new();
        }
        let device = self.val_set.device();
        let pool = certify_pool(self.problem.as_ref(), 4 * n, t.seed, round, &device);
        hardest_starts(
            &self.best,
            self.problem.as_ref(),
            &pool,
            m,
            t.nt_val,
            settings.margin,
        )
    }

    /// The training batch of iteration `iteration` given its plain batch `x` (`[n, d]`): in a
    /// certify round with hard starts `[m, d]`, those followed by the first n − m rows of `x`.
    pub(super) fn with_hard_starts(&self, iteration: usize, x: Tensor<2>) -> Tensor<2> {
        let Some(state) = self
            .certify
            .as_ref()
            .filter(|_| iteration > self.config.train.iters)
        else {
            return x;
        };
        let [n, d] = x.dims();
        let m = (state.hard_starts.len() / d.max(1)).min(n);
        if m == 0 {
            return x;
        }
        let hard = matrix(state.hard_starts[..m * d].to_vec(), m, d, &x.device());
        if m == n {
            return hard;
        }
        Tensor::cat(vec![hard, x.narrow(0, 0, n - m)], 0)
    }

    /// Whether the certify phase still has work (`train --resume` continues it).
    pub fn certify_pending(&self) -> bool {
        self.certify.as_ref().is_some_and(CertifyState::pending)
    }

    /// The certify phase's state (`None` before the end of the schedule, and where the phase
    /// does not apply).
    pub fn certify_state(&self) -> Option<&CertifyState> {
        self.certify.as_ref()
    }

    /// The phase's check of `model`: x₀ and the first collision-free validation starts.
    fn check_of(&self, model: &ValueFn, settings: &CertifySection) -> Result<Check> {
        let n_val = self.val_set.dims()[0];
        Check::run(
            model,
            self.problem.as_ref(),
            &self.val_set,
            settings.starts_of(n_val),
            self.config.train.nt_val,
            settings.margin,
        )
        .ok_or_else(|| Error::Invalid("the certificate needs agent geometry".into()))
    }

    /// Trains the current round (if one is under way) to its end or to the first validation
    /// point within it whose parameters, those of the moment, pass the certificate: they then
    /// become the best parameters and the round ends there (`round_end` moves to it). Returns
    /// whether it ended early. The check at a validation point is a function of the parameters
    /// alone, so a resumed run makes the same decisions.
    fn train_round(
        &mut self,
        state: &CertifyState,
        settings: &CertifySection,
        terms: Terms,
        observers: &mut [Box<dyn Observer>],
        interrupt: &Interrupt,
    ) -> Result<bool> {
        let t = self.config.train.clone();
        while self.iteration < state.round_end {
            // At a validation point inside the round (a resumed run may start at one): the
            // parameters of the moment, certified?
            if state.round > 0
                && self.iteration > state.schedule_iters
                && self.iteration.is_multiple_of(t.val_freq)
                && self.last_val.is_some_and(|(i, _)| i == self.iteration)
            {
                let current = self.model.valid();
                let check = self.check_of(&current, settings)?;
                let violated = check.violated(terms, settings.margin);
                if !(violated.pairs || violated.obstacles) {
                    self.best = current;
                    self.best_iteration = self.iteration;
                    self.best_val = self.last_val.map_or(f64::INFINITY, |(_, v)| v);
                    let mut ended = state.clone();
                    ended.round_end = self.iteration;
                    self.certify = Some(ended);
                    return Ok(true);
                }
            }
            let next = (self.iteration / t.val_freq + 1) * t.val_freq;
            self.train_to(next.min(state.round_end), observers, interrupt)?;
        }
        Ok(false)
    }

    /// The certify phase, after the schedule: certificates, and rounds while they fail.
    pub(super) fn certify_phase(
        &mut self,
        observers: &mut [Box<dyn Observer>],
        interrupt: &Interrupt,
    ) -> Result<()> {
        let Some(settings) = self.config.train.certify.settings().cloned() else {
            return Ok(());
        };
        let t = self.config.train.clone();
        let base = self.config.multipliers_at(t.iters);
        let device = self.val_set.device();
        let Some(terms) = Terms::of(self.problem.as_ref(), &base, &device) else {
            return Ok(());
        };
        if self.certify.is_none() {
            self.certify = Some(CertifyState {
                schedule_iters: t.iters,
                round: 0,
                round_end: self.iteration,
                multipliers: base,
                lr: round_lr(&t, &settings)?,
                tried: vec![base.alpha],
                certified: None,
                schedule_best: None,
                hard_starts: Vec::new(),
                progress: None,
            });
        }
        loop {
            let state = self.certify.clone().expect("the phase's state");
            if !state.pending() {
                return Ok(());
            }
            let early = self.train_round(&state, &settings, terms, observers, interrupt)?;
            let state = self.certify.clone().expect("the phase's state");
            let clock = Instant::now();
            let check = self.check_of(&self.best, &settings)?;
            let certificate_s = clock.elapsed().as_secs_f64();
            let violated = check.violated(terms, settings.margin);
            let certified = !(violated.pairs || violated.obstacles);
            let now = Progress::of(&check, terms, settings.margin);
            let progress = state.progress.map_or(now, |p| p.after(now));
            let stalled = settings.patience > 0 && progress.stalled >= settings.patience;
            let mut next_state = state.clone();
            next_state.progress = Some(progress);
            let mut next = None;
            let mut kept_schedule = None;
            let mut kept_rounds = false;
            let mut safety_filter = None;
            let mut hard_starts_s = None;
            if certified {
                next_state.certified = Some(true);
                self.schedule_best = None;
            } else if state.round >= settings.rounds || stalled {
                next_state.certified = Some(false);
                // The rounds did not certify: the run ends with the schedule's parameters, as
                // if the phase had not trained (they are what `eval` then reads), unless only
                // the rounds' pass from x₀. Rounds that fail over the starts can cost ℓ + G
                // many times over for no gain (swap12, docs/performance.md).
                let kept = self.schedule_best.take();
                let rounds_pass_x0 = !check.x0_violated(terms, settings.margin);
                // Without a round (`rounds = 0`) the best parameters are the schedule's.
                if let (Some(kept), Some(b)) = (kept, state.schedule_best) {
                    match kept_at_the_end(b, rounds_pass_x0) {
                        Kept::Schedule => {
                            self.best = kept;
                            self.best_val = b.val;
                            self.best_iteration = b.iteration;
                            kept_schedule = Some(b.iteration);
                        }
                        Kept::Rounds => kept_rounds = true,
                    }
                }
                // A problem the filter does not take gets no filtered check.
                safety_filter = FilteredCheck::run(
                    &self.best,
                    self.problem.as_ref(),
                    &self.val_set,
                    &settings,
                    self.config.safety_filter,
                    t.nt_val,
                    terms,
                )
                .ok()
                .flatten();
            } else {
                if state.round == 0 {
                    self.schedule_best = Some(self.best.clone());
                    next_state.schedule_best = Some(ScheduleBest {
                        val: self.best_val,
                        iteration: self.best_iteration,
                        x0_certified: !check.x0_violated(terms, settings.margin),
                    });
                }
                let iters = settings.round_iters(t.iters);
                next_state.round += 1;
                next_state.round_end = self.iteration + iters;
                next_state.multipliers = raised(state.multipliers, violated, settings.factor);
                next_state.tried.push(next_state.multipliers.alpha);
                let clock = Instant::now();
                next_state.hard_starts = self.round_hard_starts(&settings, next_state.round);
                hard_starts_s = (settings.hard > 0.0).then(|| clock.elapsed().as_secs_f64());
                next = Some(NextRound {
                    alpha: next_state.multipliers.alpha,
                    iters,
                    lr: state.lr,
                });
                // The validation loss changes scale with the multipliers, as at a switch.
                self.best_val = f64::INFINITY;
            }
            let report = CertifyReport {
                kind: "certify",
                iteration: self.iteration,
                round: state.round,
                rounds: settings.rounds,
                terms,
                pair_bound: 1.0 + settings.margin,
                check,
                violated,
                certified,
                early,
                kept_schedule,
                kept_rounds,
                gave_up_after: (!certified && stalled && state.round < settings.rounds)
                    .then_some(progress.stalled),
                safety_filter,
                alpha: state.multipliers.alpha,
                next,
                finished: !next_state.pending(),
                tried: state.tried.clone(),
                certificate_s,
                hard_starts_s,
            };
            self.certify = Some(next_state);
            for obs in observers.iter_mut() {
                obs.on_certify(self, &report)?;
            }
            if report.finished {
                return Ok(());
            }
            if self.any_rank(interrupt.is_raised()) {
                for obs in observers.iter_mut() {
                    obs.on_interrupt(self)?;
                }
                return Err(Error::Interrupted {
                    iteration: self.iteration,
                    message: "stopped by a signal".into(),
                });
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The hard starts are the pool's collision-free starts with the worst certificates, worst
    /// first, and none of the starts left out is worse than the best of them.
    #[test]
    fn the_hard_starts_are_the_worst_certified_starts_of_the_pool() {
        #[allow(deprecated)]
        let device = Device::ndarray();
        let problem = crate::problem::tests::named("swarm50");
        let d = problem.state_dim();
        let phi = crate::value_fn::ValueFnConfig { d, m: 16, n_th: 2 }.init(5, &device);
        let pool = certify_pool(&problem, 24, 3, 1, &device);
        assert_eq!(pool.dims(), [24, d]);
        // Another round draws another pool; the same round the same one.
        assert_ne!(
            values(pool.clone()),
            values(certify_pool(&problem, 24, 3, 2, &device))
        );
        assert_eq!(
            values(pool.clone()),
            values(certify_pool(&problem, 24, 3, 1, &device))
        );
        let geometry = problem.geometry().unwrap();
        let rows = values(pool.clone());
        let kept: Vec<&[f32]> = rows
            .chunks(d)
            .filter(|z| collision_free(&geometry, z, 0.01))
            .collect();
        assert!(kept.len() >= 8, "{} collision-free starts", kept.len());
        let hard = hardest_starts(&phi, &problem, &pool, 6, 4, 0.01);
        assert_eq!(hard.len(), 6 * d);
        let flat: Vec<f32> = kept.iter().flat_map(|z| z.iter().copied()).collect();
        let certs = certify_each(&phi, &problem, matrix(flat, kept.len(), d, &device), 4).unwrap();
        let two_r = 2.0 * geometry.radius as f64;
        let score = |c: &Certificate| {
            c.min_pair_distance_over_2r.unwrap() - c.max_obstacle_penetration / two_r
        };
        let chosen: Vec<usize> = hard
            .chunks(d)
            .map(|h| {
                kept.iter()
                    .position(|z| *z == h)
                    .expect("a start of the pool")
            })
            .collect();
        for w in chosen.windows(2) {
            assert!(score(&certs[w[0]]) <= score(&certs[w[1]]), "worst first");
        }
        let best_chosen = score(&certs[*chosen.last().unwrap()]);
        for (k, c) in certs.iter().enumerate() {
            if !chosen.contains(&k) {
                assert!(
                    score(c) >= best_chosen,
                    "start {k} is worse than a chosen one"
                );
            }
        }
        // Fewer collision-free starts than asked for: all of them; none asked: none.
        assert_eq!(
            hardest_starts(&phi, &problem, &pool, 1000, 4, 0.01).len(),
            kept.len() * d
        );
        assert!(hardest_starts(&phi, &problem, &pool, 0, 4, 0.01).is_empty());
    }

    #[test]
    fn a_phase_that_does_not_certify_keeps_the_schedule_unless_only_the_rounds_pass_from_x0() {
        let schedule = |x0_certified| ScheduleBest {
            val: 1.0,
            iteration: 10,
            x0_certified,
        };
        assert_eq!(kept_at_the_end(schedule(true), true), Kept::Schedule);
        assert_eq!(kept_at_the_end(schedule(true), false), Kept::Schedule);
        assert_eq!(kept_at_the_end(schedule(false), false), Kept::Schedule);
        assert_eq!(kept_at_the_end(schedule(false), true), Kept::Rounds);
    }

    fn m(a2: f32, a3: f32) -> Multipliers {
        Multipliers {
            alpha: [100.0, a2, a3],
            beta: [0.02, 0.03, 0.04],
        }
    }

    #[test]
    fn a_round_raises_only_the_violated_terms_by_the_factor() {
        let base = m(1e4, 300.0);
        let none = Terms::default();
        assert_eq!(raised(base, none, 3.0), base);
        let pairs = Terms {
            pairs: true,
            obstacles: false,
        };
        assert_eq!(raised(base, pairs, 3.0), m(1e4, 900.0));
        let obstacles = Terms {
            pairs: false,
            obstacles: true,
        };
        assert_eq!(raised(base, obstacles, 2.0), m(2e4, 300.0));
        let both = Terms {
            pairs: true,
            obstacles: true,
        };
        let twice = raised(raised(base, both, 3.0), pairs, 3.0);
        assert_eq!(twice, m(3e4, 2700.0));
        assert_eq!(twice.beta, base.beta, "β is never touched");
    }

    fn cert(pair: Option<f64>, depth: f64) -> Certificate {
        Certificate {
            min_pair_distance_over_2r: pair,
            max_obstacle_penetration: depth,
            max_target_distance_over_2r: None,
        }
    }

    #[test]
    fn progress_is_the_worst_shortfall_and_counts_the_rounds_that_did_not_lower_it() {
        let check = |x0: Certificate, starts: Option<Certificate>| Check {
            x0,
            x0_eval_nt: x0,
            starts,
            n_starts: usize::from(starts.is_some()),
            excluded_starts: 0,
        };
        let both = Terms {
            pairs: true,
            obstacles: true,
        };
        // The worst of x₀ and the starts, per quantity; passing ones count 0.
        let p = Progress::of(
            &check(cert(Some(1.2), 0.0), Some(cert(Some(0.61), 0.3))),
            both,
            0.01,
        );
        assert!((p.pair_shortfall - 0.4).abs() < 1e-12 && p.penetration == 0.3);
        let p = Progress::of(&check(cert(Some(1.2), 0.0), None), both, 0.01);
        assert_eq!((p.pair_shortfall, p.penetration), (0.0, 0.0));
        // Terms not judged do not count.
        let pairs = Terms {
            pairs: true,
            obstacles: false,
        };
        let p = Progress::of(&check(cert(Some(0.5), 0.3), None), pairs, 0.01);
        assert!((p.pair_shortfall - 0.51).abs() < 1e-12 && p.penetration == 0.0);

        let at = |pair: f64, pen: f64| Progress {
            pair_shortfall: pair,
            penetration: pen,
            stalled: 0,
        };
        let start = at(0.4, 0.3);
        // Either quantity coming down by more than STEP is progress; the bests are kept.
        let a = start.after(at(0.35, 0.5));
        assert_eq!((a.pair_shortfall, a.penetration, a.stalled), (0.35, 0.3, 0));
        let b = start.after(at(0.5, 0.2));
        assert_eq!((b.pair_shortfall, b.penetration, b.stalled), (0.4, 0.2, 0));
        // Worse, equal, or better by less than STEP: stalled, counted in a row.
        let c = start.after(at(0.5, 0.4));
        assert_eq!(c.stalled, 1);
        let d = c.after(at(0.4 - Progress::STEP / 2.0, 0.3));
        assert_eq!(d.stalled, 2);
        assert_eq!(d.after(at(0.1, 0.3)).stalled, 0);
    }

    #[test]
    fn a_check_fails_below_the_margin_or_inside_an_obstacle_and_only_for_judged_terms() {
        let ok = cert(Some(1.2), 0.0);
        let check = |x0, eval, starts| Check {
            x0,
            x0_eval_nt: eval,
            starts,
            n_starts: 1,
            excluded_starts: 0,
        };
        let both = Terms {
            pairs: true,
            obstacles: true,
        };
        assert_eq!(
            check(ok, ok, Some(ok)).violated(both, 0.01),
            Terms::default()
        );
        // 1.005 · 2r: no overlap, but inside the 1 % margin.
        let close = cert(Some(1.005), 0.0);
        let v = check(ok, ok, Some(close)).violated(both, 0.01);
        assert!(v.pairs && !v.obstacles);
        assert_eq!(
            check(ok, ok, Some(close)).violated(both, 0.0),
            Terms::default()
        );
        // Only on eval's grid.
        let inside = cert(Some(1.2), 1e-6);
        let v = check(ok, inside, None).violated(both, 0.01);
        assert!(!v.pairs && v.obstacles);
        // Not judged: α₂ = 0 or no hard obstacle.
        let pairs_only = Terms {
            pairs: true,
            obstacles: false,
        };
        assert_eq!(
            check(ok, inside, None).violated(pairs_only, 0.01),
            Terms::default()
        );
        // One agent: no pair to judge.
        let single = cert(None, 0.0);
        assert_eq!(
            check(single, single, None).violated(both, 0.01),
            Terms::default()
        );
    }
}
