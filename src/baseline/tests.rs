//! Tests of the baseline: its autodiff gradient against central differences, and its discrete
//! optimum on the LQ oracle against the closed form of the discrete problem.

use super::*;
use crate::device::device_by_name;
use crate::problem::{Corridor, LinearQuadratic, Multipliers};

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
    let problem = Corridor::default();
    let x0 = [-0.35, 1.0, 0.35, 1.1];
    let discrete = DiscreteProblem::new(&problem, &x0, 0.0, 5, &device()).expect("valid");
    let u = wiggly(discrete.unknowns(), 0.3);
    // Error budget of the f32 quotient with δ = 1e-2: roundoff of a value of ~500 (its largest
    // terms) is a few ulps, ~1e-4, i.e. ~5e-3 in the quotient; truncation δ²/6 · |∂³J| with
    // |∂³J| ≲ h · α₂ · |∂³Q| · h³ ~ 0.2 · 1e4 · 30 · 8e-3 ~ 500 gives ~1e-2. So 5e-2 absolute
    // (the gradient is O(10–100) here): a dropped term, a wrong sign or a missing h is O(|∇|).
    let (worst, gmax) = worst_fd_ratio(&discrete, &u, 1e-2, 5e-2);
    assert!(gmax > 1.0, "the test point is not informative: |∇|∞ = {gmax}");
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
        .with_function_tolerance(0.0)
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
    assert!(rel(report.l, l_exact) <= 1e-6, "ℓ {} vs {l_exact}", report.l);
    assert!(rel(report.g, g_exact) <= 1e-6, "G {} vs {g_exact}", report.g);
    let value = problem.exact_value(&x0, t0);
    assert!(rel(report.l_plus_g, value) <= 1e-6, "ℓ+G {} vs Φ {value}", report.l_plus_g);
    // The last Euler state is the closed form's z⁽ⁿ⁾.
    let last = report.states.last().expect("n_t + 1 states");
    for j in 0..3 {
        let want = y[j] as f64 + (x0[j] - y[j]) as f64 / denom;
        assert!((last[j] as f64 - want).abs() <= 1e-6, "z_n[{j}] {} vs {want}", last[j]);
    }
    assert_eq!(report.states.len(), nt + 1);
    assert_eq!(report.controls.len(), nt);
}

#[test]
fn the_straight_line_reaches_the_target() {
    // With u = (y − x₀)/(1 − t₀) the Euler states end exactly at y, so G = 0.
    let problem = Corridor::default();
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
    let problem = Corridor::default();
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
    let problem = Corridor::default();
    let discrete =
        DiscreteProblem::new(&problem, problem.initial_state(), 0.0, 3, &device()).expect("ok");
    let mut u = discrete.straight_line_controls();
    u[2] = f32::NAN;
    let err = Baseline::new().solve(&discrete, Some(&u)).unwrap_err();
    assert!(matches!(err, Error::NotFinite { .. }), "{err}");
}

#[test]
fn bad_problem_settings_are_errors() {
    let problem = Corridor::default();
    let dev = device();
    assert!(DiscreteProblem::new(&problem, problem.initial_state(), 0.0, 0, &dev).is_err());
    assert!(DiscreteProblem::new(&problem, problem.initial_state(), 1.0, 5, &dev).is_err());
    assert!(DiscreteProblem::new(&problem, &[0.0; 3], 0.0, 5, &dev).is_err());
}

#[test]
#[ignore]
fn timing_value_and_gradient() {
    let problem = Corridor::default();
    let discrete =
        DiscreteProblem::new(&problem, problem.initial_state(), 0.0, 50, &device()).expect("ok");
    let u = discrete.straight_line_controls();
    for _ in 0..5 {
        discrete.value_and_gradient(&u).unwrap();
    }
    let t = Instant::now();
    for _ in 0..100 {
        discrete.value_and_gradient(&u).unwrap();
    }
    eprintln!("value_and_gradient: {:.3} ms", t.elapsed().as_secs_f64() * 10.0);
    let t = Instant::now();
    for _ in 0..100 {
        discrete.costs(&u).unwrap();
    }
    eprintln!("costs: {:.3} ms", t.elapsed().as_secs_f64() * 10.0);
}

#[test]
#[ignore]
fn timing_batched_variant() {
    let problem = Corridor::default();
    let dev = device().autodiff();
    let nt = 50;
    let h = 0.02f32;
    let discrete =
        DiscreteProblem::new(&problem, problem.initial_state(), 0.0, 50, &device()).expect("ok");
    let uv = discrete.straight_line_controls();
    let run = || {
        let u = matrix(uv.clone(), nt, 4, &dev).require_grad();
        let mut z = row(problem.initial_state(), &dev);
        let mut states = Vec::new();
        for k in 0..nt {
            states.push(z.clone());
            let uk = u.clone().narrow(0, k, 1);
            z = z.clone() + problem.dynamics(k as f32 * h, z, uk).mul_scalar(h);
        }
        let zs = Tensor::cat(states, 0);
        let (l, _, _) = problem.running_cost(0.0, zs, u.clone(), Mode::Eval);
        let total = l.sum().mul_scalar(h) + problem.terminal_cost(z).reshape([1]);
        let grads = total.backward();
        values(u.grad(&grads).unwrap())
    };
    for _ in 0..5 {
        run();
    }
    let t = Instant::now();
    for _ in 0..100 {
        run();
    }
    eprintln!("batched L: {:.3} ms", t.elapsed().as_secs_f64() * 10.0);
    // f = u: states by a cumulative sum as a matrix product with a lower-triangular matrix.
    let run2 = || {
        let u = matrix(uv.clone(), nt, 4, &dev).require_grad();
        let mut tri = vec![0.0f32; (nt + 1) * nt];
        for i in 0..=nt { for j in 0..i.min(nt) { tri[i * nt + j] = h; } }
        let tri = matrix(tri, nt + 1, nt, &dev);
        let zs = tri.matmul(u.clone()) + row(problem.initial_state(), &dev);
        let (l, _, _) = problem.running_cost(0.0, zs.clone().narrow(0, 0, nt), u.clone(), Mode::Eval);
        let total = l.sum().mul_scalar(h) + problem.terminal_cost(zs.narrow(0, nt, 1)).reshape([1]);
        let grads = total.backward();
        values(u.grad(&grads).unwrap())
    };
    let t = Instant::now();
    for _ in 0..100 {
        run2();
    }
    eprintln!("batched L + matmul states: {:.3} ms", t.elapsed().as_secs_f64() * 10.0);
}

#[test]
#[ignore]
fn timing_leaves_variant() {
    let problem = Corridor::default();
    let dev = device().autodiff();
    let nt = 50;
    let h = 0.02f32;
    let discrete =
        DiscreteProblem::new(&problem, problem.initial_state(), 0.0, 50, &device()).expect("ok");
    let uv = discrete.straight_line_controls();
    let run = |batched: bool| {
        let leaves: Vec<Tensor<2>> = (0..nt).map(|k| row(&uv[k*4..k*4+4], &dev).require_grad()).collect();
        let mut z = row(problem.initial_state(), &dev);
        let mut states = Vec::new();
        let mut ls = Vec::new();
        for k in 0..nt {
            states.push(z.clone());
            let uk = leaves[k].clone();
            if !batched {
                ls.push(problem.running_cost(k as f32 * h, z.clone(), uk.clone(), Mode::Eval).0);
            }
            z = z.clone() + problem.dynamics(k as f32 * h, z, uk).mul_scalar(h);
        }
        let l = if batched {
            let zs = Tensor::cat(states, 0);
            problem.running_cost(0.0, zs, Tensor::cat(leaves.clone(), 0), Mode::Eval).0
        } else { Tensor::cat(ls, 0) };
        let total = l.sum().mul_scalar(h) + problem.terminal_cost(z).reshape([1]);
        let grads = total.backward();
        leaves.iter().map(|u| values(u.grad(&grads).unwrap())).count()
    };
    for b in [false, true] {
        for _ in 0..5 { run(b); }
        let t = Instant::now();
        for _ in 0..100 { run(b); }
        eprintln!("leaves batched={b}: {:.3} ms", t.elapsed().as_secs_f64() * 10.0);
    }
}
