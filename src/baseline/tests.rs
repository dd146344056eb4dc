//! Tests of the baseline: its autodiff gradient against central differences, and its discrete
//! optimum on the LQ oracle against the closed form of the discrete problem.

use super::*;
use crate::device::device_by_name;
use crate::problem::{ControlAffine, LinearQuadratic, MultiAgent, Multipliers};

fn device() -> Device {
    device_by_name("ndarray").expect("ndarray is compiled in")
}

/// Controls that are deterministic, small and irregular: u_j = a · sin(1.7 j + 0.3).
fn wiggly(n: usize, a: f32) -> Vec<f32> {
    (0..n).map(|j| a * (1.7 * j as f32 + 0.3).sin()).collect()
}

/// The maximum over j of |FD_j − ∇_j| / tol_j for the central quotient with step `delta`.
fn worst_fd_ratio(discrete: &DiscreteProblem, u: &[f32], delta: f32, tol: f64) -> (f64, f64) {
    let (_, grad) = discrete.value_and_gradient(u).expect("finite");
    let value = |u: &[f32]| discrete.value_and_gradient(u).expect("finite").0;
    let gmax = grad.iter().fold(0.0f64, |m, g| m.max(g.abs() as f64));
    let mut worst = 0.0f64;
    for j in 0..u.len() {
        let mut plus = u.to_vec();
        let mut minus = u.to_vec();
        plus[j] += delta;
        minus[j] -= delta;
        let fd = (value(&plus) - value(&minus)) / (2.0 * delta as f64);
        worst = worst.max((fd - grad[j] as f64).abs() / tol);
    }
    (worst, gmax)
}

#[test]
fn gradient_matches_central_differences_on_the_corridor() {
    // Five steps from a state where both penalties are active: the agents are 0.7 apart (W is
    // on, 0.7 < 2r = 1, and stays on: the controls move each agent by at most 5·0.2·0.3 = 0.3)
    // and 1 above the obstacle centres (Q ≈ 0.1, α₂Q ≈ 1000). The mask of W never switches,
    // so the objective is smooth along every difference.
    let problem = crate::problem::tests::named("corridor");
    let x0 = [-0.35, 1.0, 0.35, 1.1];
    let discrete = DiscreteProblem::new(&problem, &x0, 0.0, 5, &device()).expect("valid");
    let u = wiggly(discrete.unknowns(), 0.3);
    // Error budget of the f32 quotient with δ = 1e-2: roundoff of a value of ~500 (its largest
    // terms) is a few ulps, ~1e-4, i.e. ~5e-3 in the quotient; truncation δ²/6 · |∂³J| with
    // |∂³J| ≲ h · α₂ · |∂³Q| · h³ ~ 0.2 · 1e4 · 30 · 8e-3 ~ 500 gives ~1e-2. So 5e-2 absolute
    // (the gradient is O(10–100) here): a dropped term, a wrong sign or a missing h is O(|∇|).
    let (worst, gmax) = worst_fd_ratio(&discrete, &u, 1e-2, 5e-2);
    assert!(
        gmax > 1.0,
        "the test point is not informative: |∇|∞ = {gmax}"
    );
    assert!(worst <= 1.0, "autodiff vs FD: worst error / tol = {worst}");
}

#[test]
fn gradient_matches_central_differences_on_lq_from_a_later_start() {
    // t₀ = 0.3 checks that h = (1 − t₀)/n_t enters both ℓ and the dynamics.
    let problem = LinearQuadratic::new(3, LinearQuadratic::default_multipliers());
    let discrete =
        DiscreteProblem::new(&problem, &[-1.0, 0.5, 2.0], 0.3, 4, &device()).expect("valid");
    let u = wiggly(discrete.unknowns(), 1.0);
    // J is quadratic, so the central quotient has no truncation error; roundoff of J ≈ 20 is
    // ~1e-5, i.e. ~5e-4 in the quotient with δ = 1e-2.
    let (worst, gmax) = worst_fd_ratio(&discrete, &u, 1e-2, 2e-3);
    assert!(gmax > 0.1, "|∇|∞ = {gmax}");
    assert!(worst <= 1.0, "autodiff vs FD: worst error / tol = {worst}");
}

/// The LQ oracle's discrete problem has a closed-form optimum.
///
/// With f = u, L = ½|u|², G = (α/2)|z − y|² and forward Euler z⁽ᵏ⁺¹⁾ = z⁽ᵏ⁾ + h u⁽ᵏ⁾ on
/// [t₀, 1], T′ = 1 − t₀ = n h, the objective is
///
/// ```text
/// J(u) = (h/2) Σ_k |u⁽ᵏ⁾|² + (α/2) |x₀ + h Σ_k u⁽ᵏ⁾ − y|²,
/// ```
///
/// a convex quadratic. ∂J/∂u⁽ᵏ⁾ = h u⁽ᵏ⁾ + α h (z⁽ⁿ⁾ − y) = 0 gives u⁽ᵏ⁾ = −α(z⁽ⁿ⁾ − y) for
/// every k: all controls are equal, u. Then z⁽ⁿ⁾ = x₀ + T′u, and the linear system
/// u = −α(x₀ + T′u − y) has the solution
///
/// ```text
/// u = α (y − x₀) / (1 + α T′),   z⁽ⁿ⁾ − y = (x₀ − y) / (1 + α T′),
/// ```
///
/// ℓ = (T′/2)|u|² = T′α²|y − x₀|² / (2(1 + αT′)²), G = α|x₀ − y|² / (2(1 + αT′)²),
/// ℓ + G = α|x₀ − y|² / (2(1 + αT′)), which is also the continuous value Φ(x₀, t₀).
#[test]
fn lq_discrete_optimum_matches_the_closed_form() {
    let alpha = 2.0f64;
    let multipliers = Multipliers {
        alpha: [alpha as f32, 0.0, 0.0],
        beta: [0.0; 3],
    };
    let problem = LinearQuadratic::new(3, multipliers);
    let (t0, nt) = (0.2f32, 8);
    let x0 = [-1.0f32, 0.25, 0.5];
    let y = problem.target().to_vec();
    let discrete = DiscreteProblem::new(&problem, &x0, t0, nt, &device()).expect("valid");
    // Start away from the answer (the straight line is not optimal for α < ∞) and with unequal
    // controls, so the solver has to find the equal ones.
    let start = wiggly(discrete.unknowns(), 0.5);
    let report = Baseline::new()
        .with_gradient_tolerance(1e-7)
        .with_function_tolerance(0.0, 1)
        .solve(&discrete, Some(&start))
        .expect("finite");

    let span = 1.0 - t0 as f64;
    let denom = 1.0 + alpha * span;
    let u_exact: Vec<f64> = y
        .iter()
        .zip(&x0)
        .map(|(&yi, &xi)| alpha * (yi - xi) as f64 / denom)
        .collect();
    let r2: f64 = y
        .iter()
        .zip(&x0)
        .map(|(&yi, &xi)| ((xi - yi) as f64).powi(2))
        .sum();
    let l_exact = span * alpha * alpha * r2 / (2.0 * denom * denom);
    let g_exact = alpha * r2 / (2.0 * denom * denom);
    let u_norm = u_exact.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    for (k, uk) in report.controls.iter().enumerate() {
        for (j, (&got, &want)) in uk.iter().zip(&u_exact).enumerate() {
            let err = (got as f64 - want).abs() / u_norm;
            assert!(
                err <= 1e-6,
                "u[{k}][{j}] = {got}, closed form {want}: relative error {err:.2e} ({:?})",
                report.status
            );
        }
    }
    let rel = |got: f64, want: f64| (got - want).abs() / want.abs();
    assert!(
        rel(report.l, l_exact) <= 1e-6,
        "ℓ {} vs {l_exact}",
        report.l
    );
    assert!(
        rel(report.g, g_exact) <= 1e-6,
        "G {} vs {g_exact}",
        report.g
    );
    let value = problem.exact_value(&x0, t0);
    assert!(
        rel(report.l_plus_g, value) <= 1e-6,
        "ℓ+G {} vs Φ {value}",
        report.l_plus_g
    );
    // The last Euler state is the closed form's z⁽ⁿ⁾.
    let last = report.states.last().expect("n_t + 1 states");
    for j in 0..3 {
        let want = y[j] as f64 + (x0[j] - y[j]) as f64 / denom;
        assert!(
            (last[j] as f64 - want).abs() <= 1e-6,
            "z_n[{j}] {} vs {want}",
            last[j]
        );
    }
    assert_eq!(report.states.len(), nt + 1);
    assert_eq!(report.controls.len(), nt);
}

#[test]
fn the_straight_line_reaches_the_target() {
    // With u = (y − x₀)/(1 − t₀) the Euler states end exactly at y, so G = 0.
    let problem = crate::problem::tests::named("corridor");
    let x0 = [-1.0, -1.5, 1.5, -1.0];
    let discrete = DiscreteProblem::new(&problem, &x0, 0.4, 7, &device()).expect("valid");
    let costs = discrete
        .costs(&discrete.straight_line_controls())
        .expect("right length");
    let last = costs.states.last().expect("states");
    for (z, y) in last.iter().zip(problem.target()) {
        assert!((z - y).abs() < 1e-5, "{last:?}");
    }
    assert!(costs.g < 1e-6);
}

#[test]
fn the_iteration_limit_is_a_status_not_an_error() {
    let problem = crate::problem::tests::named("corridor");
    let discrete =
        DiscreteProblem::new(&problem, problem.initial_state(), 0.0, 10, &device()).expect("ok");
    let report = Baseline::new()
        .with_max_iterations(2)
        .solve(&discrete, None)
        .expect("finite");
    assert_eq!(report.status, BaselineStatus::IterationLimit);
    assert_eq!(report.iterations, 2);
}

#[test]
fn non_finite_initial_controls_are_an_error() {
    let problem = crate::problem::tests::named("corridor");
    let discrete =
        DiscreteProblem::new(&problem, problem.initial_state(), 0.0, 3, &device()).expect("ok");
    let mut u = discrete.straight_line_controls();
    u[2] = f32::NAN;
    let err = Baseline::new().solve(&discrete, Some(&u)).unwrap_err();
    assert!(matches!(err, Error::NotFinite { .. }), "{err}");
}

#[test]
fn bad_problem_settings_are_errors() {
    let problem = crate::problem::tests::named("corridor");
    let dev = device();
    assert!(DiscreteProblem::new(&problem, problem.initial_state(), 0.0, 0, &dev).is_err());
    assert!(DiscreteProblem::new(&problem, problem.initial_state(), 1.0, 5, &dev).is_err());
    assert!(DiscreteProblem::new(&problem, &[0.0; 3], 0.0, 5, &dev).is_err());
}

/// SPEC §5.1's corridor L and G in f64, written out here as the oracle of the discrete
/// objective's convention: L at the left point z⁽ᵏ⁾ with u⁽ᵏ⁾, W cut off at 2r (evaluation
/// mode), forward Euler.
fn corridor_objective_f64(x0: &[f32], t0: f64, controls: &[f32], nt: usize) -> (f64, f64) {
    let (a1, a2, a3, r) = (100.0, 10_000.0, 300.0, 0.5f64);
    let centres = [(-2.5, 0.0), (2.5, 0.0), (-1.5, 0.0), (1.5, 0.0)];
    let var = 0.2f64;
    let y = [2.0, 2.0, -2.0, 2.0];
    let h = (1.0 - t0) / nt as f64;
    let mut z: Vec<f64> = x0.iter().map(|&v| v as f64).collect();
    let mut l = 0.0;
    for k in 0..nt {
        let u: Vec<f64> = controls[4 * k..4 * k + 4]
            .iter()
            .map(|&v| v as f64)
            .collect();
        let mut q = 0.0;
        for agent in 0..2 {
            for (cx, cy) in centres {
                let d2 = (z[2 * agent] - cx).powi(2) + (z[2 * agent + 1] - cy).powi(2);
                q += (-0.5 * d2 / var).exp() / (2.0 * std::f64::consts::PI * var);
            }
        }
        let d2 = (z[0] - z[2]).powi(2) + (z[1] - z[3]).powi(2);
        let w = if d2 < (2.0 * r).powi(2) {
            (-d2 / (2.0 * r * r)).exp()
        } else {
            0.0
        };
        let control: f64 = 0.5 * u.iter().map(|v| v * v).sum::<f64>();
        l += h * (control + a2 * q + a3 * w);
        for j in 0..4 {
            z[j] += h * u[j];
        }
    }
    let g = 0.5 * a1 * z.iter().zip(y).map(|(a, b)| (a - b).powi(2)).sum::<f64>();
    (l, g)
}

#[test]
fn the_corridor_objective_uses_left_points_and_evaluation_mode() {
    // The agents start 1.05 apart, inside the training cut-off 2.2r = 1.1 but outside the
    // evaluation one 2r = 1, and then approach to 0.46: the first step tells the modes apart,
    // the others the left point from the right one.
    let problem = crate::problem::tests::named("corridor");
    let x0 = [-0.5, 0.5, 0.55, 0.5];
    let (t0, nt) = (0.4, 6);
    let u = wiggly(4 * nt, 0.8);
    let eval = DiscreteProblem::new(&problem, &x0, t0, nt, &device()).expect("valid");
    let costs = eval.costs(&u).expect("right length");
    let (l, g) = corridor_objective_f64(&x0, t0 as f64, &u, nt);
    let rel = |a: f64, b: f64| (a - b).abs() / b.abs().max(1.0);
    assert!(rel(costs.l, l) < 1e-5, "ℓ {} vs f64 {l}", costs.l);
    assert!(rel(costs.g, g) < 1e-5, "G {} vs f64 {g}", costs.g);
    let (value, _) = eval.value_and_gradient(&u).expect("finite");
    assert!(
        rel(value, l + g) < 1e-5,
        "objective {value} vs f64 {}",
        l + g
    );
    // In training mode the first step's W counts too, so the value differs.
    let train = eval.clone().with_mode(Mode::Train);
    let w0 = (-(1.05f64.powi(2)) / 0.5).exp() * 300.0 * 0.1;
    let shift = train.costs(&u).expect("ok").l - costs.l;
    assert!(
        (shift - w0).abs() < 1e-3 * w0,
        "train − eval = {shift}, expected {w0}"
    );
}

#[test]
fn the_corridor_baseline_beats_the_papers_value_from_x0() {
    // Table I: the paper's baseline reaches 61.33 (n_t = 50, evaluation convention).
    let problem = crate::problem::tests::named("corridor");
    let discrete =
        DiscreteProblem::new(&problem, problem.initial_state(), 0.0, 50, &device()).expect("ok");
    let report = Baseline::new().solve(&discrete, None).expect("finite");
    assert!(
        report.l_plus_g <= 61.33,
        "ℓ + G = {} ({})",
        report.l_plus_g,
        report.status
    );
    assert_eq!(report.status, BaselineStatus::Converged);
    // The solution is a real one: the agents never come closer than 2r at a grid point (so
    // W = 0), and the reported value is the objective of the returned controls.
    let flat: Vec<f32> = report.controls.concat();
    let (l, g) = corridor_objective_f64(problem.initial_state(), 0.0, &flat, 50);
    assert!(
        (l + g - report.l_plus_g).abs() < 1e-4 * l,
        "{} vs f64 {}",
        report.l_plus_g,
        l + g
    );
    for z in &report.states {
        let d = ((z[0] - z[2]).powi(2) + (z[1] - z[3]).powi(2)).sqrt();
        assert!(d >= 1.0 - 1e-6, "agents {d} apart");
    }
}

/// The corridor, but claiming to depend on t: the baseline then takes L step by step.
#[derive(Debug)]
struct StepByStep(MultiAgent);

impl Problem for StepByStep {
    fn name(&self) -> &str {
        self.0.name()
    }
    fn system(&self) -> &dyn ControlAffine {
        self.0.system()
    }
    fn is_autonomous(&self) -> bool {
        false
    }
    fn initial_state(&self) -> &[f32] {
        self.0.initial_state()
    }
    fn target(&self) -> &[f32] {
        self.0.target()
    }
    fn initial_std(&self) -> f32 {
        self.0.initial_std()
    }
    fn multipliers(&self) -> Multipliers {
        self.0.multipliers()
    }
    fn set_multipliers(&mut self, multipliers: Multipliers) {
        self.0.set_multipliers(multipliers)
    }
    fn obstacle(&self, z: Tensor<2>, mode: Mode) -> Option<Tensor<2>> {
        self.0.obstacle(z, mode)
    }
    fn interaction(&self, z: Tensor<2>, mode: Mode) -> Option<Tensor<2>> {
        self.0.interaction(z, mode)
    }
}

#[test]
fn batched_and_step_by_step_running_costs_agree() {
    let batched = crate::problem::tests::named("corridor");
    let stepwise = StepByStep(crate::problem::tests::named("corridor"));
    assert!(batched.is_autonomous() && !stepwise.is_autonomous());
    let x0 = [-0.5, 0.5, 0.55, 0.5];
    let u = wiggly(4 * 6, 0.8);
    let a = DiscreteProblem::new(&batched, &x0, 0.4, 6, &device()).expect("ok");
    let b = DiscreteProblem::new(&stepwise, &x0, 0.4, 6, &device()).expect("ok");
    let (fa, ga) = a.value_and_gradient(&u).expect("finite");
    let (fb, gb) = b.value_and_gradient(&u).expect("finite");
    assert!((fa - fb).abs() < 1e-5 * fa.abs(), "{fa} vs {fb}");
    for (x, y) in ga.iter().zip(&gb) {
        assert!((x - y).abs() < 1e-4 * (1.0 + x.abs()), "{x} vs {y}");
    }
    assert_eq!(
        a.costs(&u).expect("ok").states,
        b.costs(&u).expect("ok").states
    );
}
