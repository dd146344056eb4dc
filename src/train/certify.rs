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

use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};

use super::{Interrupt, Observer, Trainer, schedule};
use crate::config::{CertifySection, TrainSection};
use crate::error::{Error, Result};
use crate::experiments::certificate::{Certificate, GridPath, certify, certify_path};
use crate::problem::{Geometry, Mode, Multipliers, Problem};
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
    /// Validation starts left out because they collide at t = 0 already (no law can certify
    /// them).
    pub excluded_starts: usize,
}

impl Check {
    /// Certifies `value_fn` from x₀ (with `nt_val` and [`EVAL_NT`] steps) and from the first
    /// `starts` rows of `val_set` (`[n, d]`) that are collision-free themselves (`nt_val`
    /// steps); `None` without agent geometry.
    pub fn run(
        value_fn: &ValueFn,
        problem: &dyn Problem,
        val_set: &Tensor<2>,
        starts: usize,
        nt_val: usize,
        margin: f64,
    ) -> Option<Check> {
        let geometry = problem.geometry()?;
        let device = val_set.device();
        let [n, d] = val_set.dims();
        let x0 = || matrix(problem.initial_state().to_vec(), 1, d, &device);
        let x0_cert = certify(value_fn, problem, x0(), nt_val, 0.0)?;
        let x0_eval_nt = certify(value_fn, problem, x0(), EVAL_NT, 0.0)?;
        let rows = values(val_set.clone());
        let mut kept = Vec::new();
        let mut excluded = 0;
        for z in rows.chunks(d).take(starts.min(n)) {
            if collision_free(&geometry, z, margin) {
                kept.extend_from_slice(z);
            } else {
                excluded += 1;
            }
        }
        let n_starts = kept.len() / d;
        let starts = (n_starts > 0)
            .then(|| {
                certify(
                    value_fn,
                    problem,
                    matrix(kept, n_starts, d, &device),
                    nt_val,
                    0.0,
                )
            })
            .flatten();
        Some(Check {
            x0: x0_cert,
            x0_eval_nt,
            starts,
            n_starts,
            excluded_starts: excluded,
        })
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

/// What comes after a certificate.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct NextRound {
    /// α₁ α₂ α₃ of the round.
    pub alpha: [f32; 3],
    pub iters: usize,
    pub lr: f64,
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
}

impl CertifyReport {
    /// The console line of this certificate.
    pub fn line(&self) -> String {
        let cert = |c: &Certificate| {
            let pair = c
                .min_pair_distance_over_2r
                .map_or("-".to_string(), |p| format!("{p:.4}"));
            format!(
                "min pair distance / 2r {pair}, penetration {:.4}",
                c.max_obstacle_penetration
            )
        };
        let starts = match &self.check.starts {
            Some(c) => format!(
                "worst of {} validation starts {}{}",
                self.check.n_starts,
                cert(c),
                if self.check.excluded_starts > 0 {
                    format!(
                        " ({} more left out: they collide at t = 0)",
                        self.check.excluded_starts
                    )
                } else {
                    String::new()
                }
            ),
            None => "no validation start checked".into(),
        };
        let summary = format!(
            "from x₀ {} (n_t = {EVAL_NT}: {}); {starts}",
            cert(&self.check.x0),
            cert(&self.check.x0_eval_nt)
        );
        let tried = self
            .tried
            .iter()
            .map(|a| format!("(α₂ {}, α₃ {})", a[1], a[2]))
            .collect::<Vec<_>>()
            .join(" → ");
        match (&self.next, self.certified) {
            (_, true) => format!(
                "certified after {} round{} (iteration {}, bound min pair distance / 2r ≥ {}): \
                 {summary}",
                self.round,
                if self.round == 1 { "" } else { "s" },
                self.iteration,
                self.pair_bound
            ),
            (Some(next), false) => format!(
                "certify: not yet after {} of {} rounds (iteration {}): {summary}; violated: \
                 {}; round {} trains {} iterations at lr {:.1e} with α₂ {}, α₃ {}",
                self.round,
                self.rounds,
                self.iteration,
                violated_names(self.violated),
                self.round + 1,
                next.iters,
                next.lr,
                next.alpha[1],
                next.alpha[2]
            ),
            (None, false) => format!(
                "not certified after {} rounds (iteration {}): {summary}; violated: {}; tried \
                 {tried}",
                self.round,
                self.iteration,
                violated_names(self.violated)
            ),
        }
    }
}

fn violated_names(t: Terms) -> &'static str {
    match (t.pairs, t.obstacles) {
        (true, true) => "pairs (α₃) and obstacles (α₂)",
        (true, false) => "pairs (α₃)",
        (false, true) => "obstacles (α₂)",
        (false, false) => "none",
    }
}

/// The learning rate of the rounds: the config's, else the rate of the schedule's last
/// iteration (`[train.refine]`'s where that phase holds it).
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

    /// Whether the certify phase still has work (`train --resume` continues it).
    pub fn certify_pending(&self) -> bool {
        self.certify.as_ref().is_some_and(CertifyState::pending)
    }

    /// The certify phase's state (`None` before the end of the schedule, and where the phase
    /// does not apply).
    pub fn certify_state(&self) -> Option<&CertifyState> {
        self.certify.as_ref()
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
            });
        }
        let n_val = self.val_set.dims()[0];
        loop {
            let state = self.certify.clone().expect("the phase's state");
            if !state.pending() {
                return Ok(());
            }
            if self.iteration < state.round_end {
                self.train_to(state.round_end, observers, interrupt)?;
            }
            let clock = Instant::now();
            let check = Check::run(
                &self.best,
                self.problem.as_ref(),
                &self.val_set,
                settings.starts_of(n_val),
                t.nt_val,
                settings.margin,
            )
            .ok_or_else(|| Error::Invalid("the certificate needs agent geometry".into()))?;
            let certificate_s = clock.elapsed().as_secs_f64();
            let violated = check.violated(terms, settings.margin);
            let certified = !(violated.pairs || violated.obstacles);
            let mut next_state = state.clone();
            let mut next = None;
            if certified {
                next_state.certified = Some(true);
            } else if state.round >= settings.rounds {
                next_state.certified = Some(false);
            } else {
                let iters = settings.round_iters(t.iters);
                next_state.round += 1;
                next_state.round_end = self.iteration + iters;
                next_state.multipliers = raised(state.multipliers, violated, settings.factor);
                next_state.tried.push(next_state.multipliers.alpha);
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
                alpha: state.multipliers.alpha,
                next,
                finished: !next_state.pending(),
                tried: state.tried.clone(),
                certificate_s,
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
