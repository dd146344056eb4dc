use super::*;

/// The Rosenbrock function in n dimensions and its gradient.
fn rosenbrock(x: &[f64]) -> (f64, Vec<f64>) {
    let n = x.len();
    let mut f = 0.0;
    let mut g = vec![0.0; n];
    for i in 0..n - 1 {
        let a = x[i + 1] - x[i] * x[i];
        let b = 1.0 - x[i];
        f += 100.0 * a * a + b * b;
        g[i] += -400.0 * x[i] * a - 2.0 * b;
        g[i + 1] += 200.0 * a;
    }
    (f, g)
}

#[test]
fn lbfgs_minimises_rosenbrock() {
    let settings = LbfgsSettings {
        gradient_tolerance: 1e-8,
        function_tolerance: 0.0,
        ..LbfgsSettings::default()
    };
    let x0: Vec<f64> = (0..10)
        .map(|i| if i % 2 == 0 { -1.2 } else { 1.0 })
        .collect();
    let out = minimize(|x| Ok(rosenbrock(x)), x0, &settings).expect("finite");
    assert_eq!(out.termination, Termination::Gradient, "{out:?}");
    for xi in &out.x {
        assert!((xi - 1.0).abs() < 1e-6, "{:?}", out.x);
    }
    // L-BFGS needs tens of iterations here, not the thousands of gradient descent.
    assert!(out.iterations < 200, "{} iterations", out.iterations);
}

#[test]
fn lbfgs_reports_the_iteration_limit() {
    let settings = LbfgsSettings {
        max_iterations: 3,
        gradient_tolerance: 1e-12,
        function_tolerance: 0.0,
        ..LbfgsSettings::default()
    };
    let out = minimize(|x| Ok(rosenbrock(x)), vec![-1.2, 1.0], &settings).expect("finite");
    assert_eq!(out.termination, Termination::IterationLimit);
    assert_eq!(out.iterations, 3);
    assert!(out.f < rosenbrock(&[-1.2, 1.0]).0);
}

#[test]
fn line_search_steps_satisfy_the_strong_wolfe_conditions() {
    // A quadratic with very different curvatures: every accepted step must satisfy both
    // conditions, checked here independently of the solver.
    let h = [1.0, 100.0];
    let f = |x: &[f64]| {
        let v = 0.5 * (h[0] * x[0] * x[0] + h[1] * x[1] * x[1]);
        (v, vec![h[0] * x[0], h[1] * x[1]])
    };
    let settings = LbfgsSettings::default();
    let x = vec![3.0, 1.0];
    let (f0, g0) = f(&x);
    let d: Vec<f64> = g0.iter().map(|v| -v).collect();
    let slope0 = dot(&g0, &d);
    let mut evals = 0;
    let mut eval = |x: &[f64]| Ok(f(x));
    let ray = Ray {
        x: &x,
        d: &d,
        f0,
        g0: &g0,
        slope0,
    };
    let step = line_search(&mut eval, &mut evals, &ray, 1.0, &settings).expect("ok");
    let Step::Wolfe(s) = step.step else {
        panic!("no Wolfe point found")
    };
    let (fa, ga) = f(&axpy(&x, s.a, &d));
    assert!(fa <= f0 + settings.c1 * s.a * slope0);
    assert!(dot(&ga, &d).abs() <= -settings.c2 * slope0);
}

/// f = |x − (2, 2)|² outside the half-plane x₁ + x₂ > 2, and that plus a jump
/// 10 + 5(x₁ + x₂ − 2) (growing inwards) inside it: the minimum is (1, 1), f = 2, on the
/// boundary, which is outside.
fn with_wall(x: &[f64]) -> (f64, Vec<f64>) {
    let mut f = (x[0] - 2.0).powi(2) + (x[1] - 2.0).powi(2);
    let mut g = vec![2.0 * (x[0] - 2.0), 2.0 * (x[1] - 2.0)];
    let s = x[0] + x[1] - 2.0;
    if s > 0.0 {
        f += 10.0 + 5.0 * s;
        g[0] += 5.0;
        g[1] += 5.0;
    }
    (f, g)
}

#[test]
fn walls_let_the_solver_slide_along_a_jump() {
    let x0 = vec![-1.0, 0.0];
    let plain = LbfgsSettings {
        bundle_size: 0,
        ..LbfgsSettings::default()
    };
    let stuck = minimize(|x| Ok(with_wall(x)), x0.clone(), &plain).expect("finite");
    // Plain L-BFGS stops where its first direction, towards (2, 2), meets the jump:
    // (0.8, 1.2), f = 2.08.
    assert!(stuck.f > 2.05, "{stuck:?}");
    let out = minimize(|x| Ok(with_wall(x)), x0, &LbfgsSettings::default()).expect("finite");
    assert!(out.f < 2.0 + 1e-4, "{out:?}");
    assert!(
        (out.x[0] - 1.0).abs() < 1e-3 && (out.x[1] - 1.0).abs() < 1e-3,
        "{out:?}"
    );
    assert!(
        out.x[0] + out.x[1] <= 2.0,
        "ended inside the wall: {:?}",
        out.x
    );
}
