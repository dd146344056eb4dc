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

/// The minimiser of ½xᵀAx − bᵀx over a box by enumerating which side each coordinate is on
/// (free, lo or hi) and keeping the one point that satisfies the KKT conditions: the truth for
/// [`minimize_in_box`].
fn box_qp_by_enumeration(a: &[[f64; 3]; 3], b: &[f64; 3], lo: &[f64], hi: &[f64]) -> [f64; 3] {
    let mut found = None;
    for code in 0..27 {
        let side: Vec<usize> = (0..3).map(|i| code / 3usize.pow(i as u32) % 3).collect();
        let mut x = [0.0; 3];
        for i in 0..3 {
            x[i] = match side[i] {
                1 => lo[i],
                2 => hi[i],
                _ => 0.0,
            };
        }
        let free: Vec<usize> = (0..3).filter(|&i| side[i] == 0).collect();
        // Solve A_ff x_f = b_f − A_fb x_b by Cramer's rule (at most 3 × 3).
        let k = free.len();
        let m: Vec<Vec<f64>> = free
            .iter()
            .map(|&i| free.iter().map(|&j| a[i][j]).collect())
            .collect();
        let r: Vec<f64> = free
            .iter()
            .map(|&i| {
                b[i] - (0..3)
                    .filter(|j| side[*j] != 0)
                    .map(|j| a[i][j] * x[j])
                    .sum::<f64>()
            })
            .collect();
        let det = |m: &Vec<Vec<f64>>| -> f64 {
            match m.len() {
                0 => 1.0,
                1 => m[0][0],
                2 => m[0][0] * m[1][1] - m[0][1] * m[1][0],
                _ => {
                    m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
                        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
                        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
                }
            }
        };
        let d = det(&m);
        for (c, &i) in free.iter().enumerate() {
            let mut mc = m.clone();
            for row in 0..k {
                mc[row][c] = r[row];
            }
            x[i] = det(&mc) / d;
        }
        let g: Vec<f64> = (0..3)
            .map(|i| (0..3).map(|j| a[i][j] * x[j]).sum::<f64>() - b[i])
            .collect();
        let kkt = (0..3).all(|i| match side[i] {
            0 => x[i] >= lo[i] - 1e-12 && x[i] <= hi[i] + 1e-12,
            1 => g[i] >= -1e-12,
            _ => g[i] <= 1e-12,
        });
        if kkt {
            found = Some(x);
        }
    }
    found.expect("a strictly convex QP has one KKT point")
}

#[test]
fn the_box_solver_finds_the_bounded_optimum_of_a_quadratic() {
    let a = [[4.0, 1.0, 0.5], [1.0, 3.0, -1.0], [0.5, -1.0, 2.0]];
    let settings = LbfgsSettings {
        gradient_tolerance: 1e-10,
        function_tolerance: 0.0,
        ..LbfgsSettings::default()
    };
    let mut bounded = 0;
    for (b, lo, hi) in [
        ([10.0, -8.0, 1.0], [-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]),
        (
            [1.0, 1.0, 1.0],
            [0.5, -5.0, f64::NEG_INFINITY],
            [2.0, 5.0, f64::INFINITY],
        ),
        ([-3.0, 6.0, -9.0], [-2.0, 0.0, -1.0], [0.0, 1.0, 3.0]),
    ] {
        let want = box_qp_by_enumeration(&a, &b, &lo, &hi);
        let f = |x: &[f64]| {
            let ax: Vec<f64> = (0..3)
                .map(|i| (0..3).map(|j| a[i][j] * x[j]).sum())
                .collect();
            let v = 0.5 * dot(x, &ax) - dot(&b, x);
            let g = ax.iter().zip(&b).map(|(p, q)| p - q).collect();
            Ok((v, g))
        };
        let out = minimize_in_box(f, vec![0.3, -0.2, 0.1], &lo, &hi, &settings).expect("finite");
        assert!(
            matches!(
                out.termination,
                Termination::Gradient | Termination::Function
            ),
            "{out:?}"
        );
        for i in 0..3 {
            assert!(
                (out.x[i] - want[i]).abs() < 1e-7,
                "x = {:?}, want {want:?}",
                out.x
            );
            assert!(
                out.x[i] >= lo[i] && out.x[i] <= hi[i],
                "{:?} leaves the box",
                out.x
            );
            if want[i] == lo[i] || want[i] == hi[i] {
                bounded += 1;
            }
        }
    }
    assert!(bounded >= 3, "only {bounded} coordinates at a bound");
}

#[test]
fn the_box_solver_finds_rosenbrocks_optimum_on_a_bound() {
    // With x₁ ≤ 0.5 the best is x₂ = x₁² on the curve, f = (1 − x₁)²: (0.5, 0.25).
    let settings = LbfgsSettings {
        gradient_tolerance: 1e-9,
        function_tolerance: 0.0,
        ..LbfgsSettings::default()
    };
    let out = minimize_in_box(
        |x| Ok(rosenbrock(x)),
        vec![-1.2, 1.0],
        &[f64::NEG_INFINITY, f64::NEG_INFINITY],
        &[0.5, f64::INFINITY],
        &settings,
    )
    .expect("finite");
    assert_eq!(out.x[0], 0.5, "{out:?}");
    assert!((out.x[1] - 0.25).abs() < 1e-6, "{out:?}");
}
