use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::*;

/// The projection by brute force: for every subset S of the constraints, the nearest point of
/// {a_kᵀu = b_k, k ∈ S} (Gaussian elimination on A_S A_Sᵀ μ = b_S − A_S u₀), kept when it
/// satisfies every constraint; the nearest such point over all subsets.
fn brute_force(u0: &[f64], hs: &HalfSpaces) -> Option<Vec<f64>> {
    let k = hs.len();
    let rows: Vec<Vec<f64>> = (0..k).map(|i| hs.dense_row(i)).collect();
    let mut best: Option<(f64, Vec<f64>)> = None;
    for mask in 0u32..(1 << k) {
        let set: Vec<usize> = (0..k).filter(|i| mask & (1 << i) != 0).collect();
        let s = set.len();
        let mut m = vec![0.0; s * (s + 1)];
        for (a, &i) in set.iter().enumerate() {
            for (b, &j) in set.iter().enumerate() {
                m[a * (s + 1) + b] = dot(&rows[i], &rows[j]);
            }
            m[a * (s + 1) + s] = hs.bounds[i] - dot(&rows[i], u0);
        }
        let Some(mu) = gauss(&mut m, s) else { continue };
        let mut u = u0.to_vec();
        for (a, &i) in set.iter().enumerate() {
            for (uj, aj) in u.iter_mut().zip(&rows[i]) {
                *uj += mu[a] * aj;
            }
        }
        if hs.violation(&u) > 1e-9 {
            continue;
        }
        let dist: f64 = u.iter().zip(u0).map(|(a, b)| (a - b).powi(2)).sum();
        if best.as_ref().is_none_or(|(d, _)| dist < *d) {
            best = Some((dist, u));
        }
    }
    best.map(|(_, u)| u)
}

/// Solves the s × s system in the augmented matrix `m` (`[s, s + 1]`) with partial pivoting;
/// `None` when it is singular.
fn gauss(m: &mut [f64], s: usize) -> Option<Vec<f64>> {
    let w = s + 1;
    for col in 0..s {
        let piv =
            (col..s).max_by(|&a, &b| m[a * w + col].abs().total_cmp(&m[b * w + col].abs()))?;
        if m[piv * w + col].abs() < 1e-10 {
            return None;
        }
        for j in 0..w {
            m.swap(col * w + j, piv * w + j);
        }
        for r in 0..s {
            if r != col {
                let f = m[r * w + col] / m[col * w + col];
                for j in col..w {
                    m[r * w + j] -= f * m[col * w + j];
                }
            }
        }
    }
    Some((0..s).map(|r| m[r * w + s] / m[r * w + r]).collect())
}

fn solve(u0: &[f64], hs: &HalfSpaces) -> (Vec<f64>, Outcome) {
    let mut u = vec![0.0; u0.len()];
    let out = project(u0, hs, &mut Workspace::default(), &mut u);
    (u, out)
}

#[test]
fn matches_brute_force_on_random_feasible_programs() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut checked = 0;
    for _ in 0..400 {
        let c = rng.random_range(1..=4);
        let k = rng.random_range(1..=6);
        // Constraints through a point u_f that satisfies them all: feasible by construction.
        let uf: Vec<f64> = (0..c).map(|_| rng.random_range(-1.0..1.0)).collect();
        let mut hs = HalfSpaces::new(c);
        for _ in 0..k {
            let a: Vec<f64> = (0..c).map(|_| rng.random_range(-2.0..2.0)).collect();
            let b = dot(&a, &uf) - rng.random_range(0.0..0.5);
            hs.push(&a, b);
        }
        let u0: Vec<f64> = (0..c).map(|_| rng.random_range(-3.0..3.0)).collect();
        let (u, out) = solve(&u0, &hs);
        assert_eq!(out.status, Status::Solved, "c {c} k {k}");
        let Some(truth) = brute_force(&u0, &hs) else {
            continue;
        };
        for (a, b) in u.iter().zip(&truth) {
            assert!(
                (a - b).abs() < 1e-6,
                "projection {u:?} brute force {truth:?}"
            );
        }
        checked += 1;
    }
    assert!(checked > 300, "only {checked} programs compared");
}

#[test]
fn leaves_a_feasible_control_alone() {
    let mut hs = HalfSpaces::new(2);
    hs.push(&[1.0, 0.0], -1.0);
    hs.push(&[0.0, 1.0], 0.5);
    let (u, out) = solve(&[0.3, 0.7], &hs);
    assert_eq!(u, vec![0.3, 0.7]);
    assert_eq!((out.status, out.steps), (Status::Solved, 0));
}

/// A row given by its entries is the dense row with those entries, zeros left out.
#[test]
fn a_row_from_its_entries_is_the_dense_row() {
    let mut hs = HalfSpaces::new(5);
    hs.push_entries([(0, 0.0), (1, 2.0), (4, -3.0)], 1.5);
    hs.push_entries([], -1.0);
    assert_eq!(hs.len(), 2);
    assert_eq!(hs.dense_row(0), [0.0, 2.0, 0.0, 0.0, -3.0]);
    assert_eq!(hs.dense_row(1), [0.0; 5]);
    assert_eq!(
        (hs.support(0), hs.entries(0)),
        (&[1, 4][..], &[2.0, -3.0][..])
    );
}

#[test]
#[should_panic(expected = "ascend below c")]
fn a_row_whose_indices_do_not_ascend_is_refused() {
    HalfSpaces::new(5).push_entries([(3, 1.0), (1, 1.0)], 0.0);
}

#[test]
#[should_panic(expected = "ascend below c")]
fn a_row_with_an_index_past_c_is_refused() {
    HalfSpaces::new(5).push_entries([(5, 1.0)], 0.0);
}

#[test]
fn one_half_space_is_the_textbook_projection() {
    // u₀ = 0 onto {u₁ + u₂ ≥ 2}: (1, 1).
    let mut hs = HalfSpaces::new(2);
    hs.push(&[1.0, 1.0], 2.0);
    let (u, out) = solve(&[0.0, 0.0], &hs);
    assert_eq!(out.status, Status::Solved);
    assert!(
        (u[0] - 1.0).abs() < 1e-9 && (u[1] - 1.0).abs() < 1e-9,
        "{u:?}"
    );
}

#[test]
fn contradictory_constraints_give_the_least_violating_control() {
    // u ≥ 1 and −u ≥ 1 (u ≤ −1): no solution; the least squared violation is at u = 0.
    let mut hs = HalfSpaces::new(1);
    hs.push(&[1.0], 1.0);
    hs.push(&[-1.0], 1.0);
    let (u, out) = solve(&[0.4], &hs);
    assert_eq!(out.status, Status::Infeasible);
    assert!(u[0].is_finite() && u[0].abs() < 1e-6, "{u:?}");
    assert!((out.violation - 1.0).abs() < 1e-6, "{out:?}");
    // A row the control cannot move (a = 0) that is violated.
    let mut hs = HalfSpaces::new(2);
    hs.push(&[0.0, 0.0], 1.0);
    hs.push(&[1.0, 0.0], 0.5);
    let (u, out) = solve(&[0.0, 0.2], &hs);
    assert_eq!(out.status, Status::Infeasible);
    assert!(
        (u[0] - 0.5).abs() < 1e-6 && (u[1] - 0.2).abs() < 1e-9,
        "{u:?}"
    );
}

#[test]
fn non_finite_input_returns_the_nominal_control() {
    let mut hs = HalfSpaces::new(2);
    hs.push(&[f64::NAN, 1.0], 1.0);
    let (u, out) = solve(&[0.1, 0.2], &hs);
    assert_eq!(out.status, Status::NonFinite);
    assert_eq!(u, vec![0.1, 0.2]);
}

#[test]
fn duplicate_and_dependent_constraints_are_solved() {
    let mut hs = HalfSpaces::new(3);
    for _ in 0..3 {
        hs.push(&[1.0, 2.0, 0.0], 3.0);
    }
    hs.push(&[2.0, 4.0, 0.0], 6.0);
    hs.push(&[0.0, 0.0, 1.0], -1.0);
    let (u, out) = solve(&[0.0, 0.0, 0.0], &hs);
    assert_eq!(out.status, Status::Solved);
    // The projection of 0 onto u₁ + 2u₂ ≥ 3: (3/5, 6/5, 0).
    assert!((u[0] - 0.6).abs() < 1e-6 && (u[1] - 1.2).abs() < 1e-6 && u[2].abs() < 1e-9);
}

fn solve_split(u0: &[f64], hs: &HalfSpaces) -> (Vec<f64>, Outcome) {
    let mut u = vec![0.0; u0.len()];
    let out = project_split(u0, hs, &mut SplitWorkspace::default(), &mut u);
    (u, out)
}

/// A program shaped like the filter's: `agents` agents of two control entries each, rows on one
/// agent (an obstacle, a control bound) or two (a pair), through a point `uf` that satisfies
/// them all when `feasible`; rows are drawn on a few agents only, so that some agents are in
/// no row and the rest fall into several groups.
fn agent_program(
    rng: &mut ChaCha8Rng,
    agents: usize,
    rows: usize,
    feasible: bool,
) -> (Vec<f64>, HalfSpaces) {
    let c = 2 * agents;
    let uf: Vec<f64> = (0..c).map(|_| rng.random_range(-1.0..1.0)).collect();
    let u0: Vec<f64> = (0..c).map(|_| rng.random_range(-2.0..2.0)).collect();
    let mut hs = HalfSpaces::new(c);
    let used = rng.random_range(1..=agents);
    for _ in 0..rows {
        let mut a = vec![0.0; c];
        let i = rng.random_range(0..used);
        for v in &mut a[2 * i..2 * i + 2] {
            *v = rng.random_range(-1.0..1.0);
        }
        if rng.random_bool(0.6) {
            let j = rng.random_range(0..used);
            if j != i {
                a.copy_within(2 * i..2 * i + 2, 2 * j);
                for v in &mut a[2 * j..2 * j + 2] {
                    *v = -*v;
                }
            }
        }
        let slack = if feasible {
            rng.random_range(0.0..0.5)
        } else {
            rng.random_range(-0.5..0.5)
        };
        hs.push(&a, dot(&a, &uf) - slack);
    }
    (u0, hs)
}

#[test]
fn the_split_program_is_the_whole_one_and_the_brute_force_projection() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let (mut compared, mut brute, mut several) = (0, 0, 0);
    for _ in 0..300 {
        let agents = rng.random_range(1..=6);
        let rows = rng.random_range(1..=9);
        let (u0, hs) = agent_program(&mut rng, agents, rows, true);
        let (whole, whole_out) = solve(&u0, &hs);
        let (split, out) = solve_split(&u0, &hs);
        assert_eq!(out.status, Status::Solved, "{out:?}");
        assert_eq!(whole_out.status, Status::Solved);
        for (a, b) in split.iter().zip(&whole) {
            assert!(
                (a - b).abs() < 1e-9 * (1.0 + b.abs()),
                "{split:?} vs {whole:?}"
            );
        }
        // Entries that no row has, and groups u₀ satisfies, are u₀ exactly.
        for e in 0..u0.len() {
            if (0..hs.len()).all(|r| hs.dense_row(r)[e] == 0.0) {
                assert_eq!(split[e], u0[e]);
            }
        }
        if let Some(truth) = brute_force(&u0, &hs) {
            for (a, b) in split.iter().zip(&truth) {
                assert!(
                    (a - b).abs() < 1e-6 * (1.0 + b.abs()),
                    "{split:?} vs brute force {truth:?}"
                );
            }
            brute += 1;
        }
        let mut ws = SplitWorkspace::default();
        let mut u = vec![0.0; u0.len()];
        project_split(&u0, &hs, &mut ws, &mut u);
        let roots: std::collections::BTreeSet<usize> = ws.rows.iter().map(|&(g, _)| g).collect();
        several += usize::from(roots.len() > 1);
        compared += 1;
    }
    assert!(
        compared == 300 && brute > 250 && several > 30,
        "{compared} {brute} {several}"
    );
}

#[test]
fn the_split_program_reports_infeasible_groups_with_the_least_violating_control() {
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let mut infeasible = 0;
    for _ in 0..300 {
        let agents = rng.random_range(1..=5);
        let rows = rng.random_range(2..=10);
        let (u0, hs) = agent_program(&mut rng, agents, rows, false);
        let (whole, whole_out) = solve(&u0, &hs);
        let (split, out) = solve_split(&u0, &hs);
        assert!(split.iter().all(|v| v.is_finite()));
        assert_eq!(out.status, whole_out.status, "{out:?} vs {whole_out:?}");
        // The soft program has one solution: the least-violating control, split or whole (where
        // the rows contradict, from the primal side: the dual's u₀ + Aᵀλ carries the rounding
        // of multipliers of size violation/ε), and its least violation.
        for (a, b) in split.iter().zip(&whole) {
            assert!(
                (a - b).abs() < 1e-6 * (1.0 + b.abs()),
                "{split:?} vs {whole:?}"
            );
        }
        if out.status == Status::Infeasible {
            assert!(
                (out.violation - whole_out.violation).abs() < 1e-9 * (1.0 + whole_out.violation),
                "{out:?} vs {whole_out:?}"
            );
        }
        assert!((out.violation - hs.violation(&split)).abs() < 1e-15);
        infeasible += usize::from(out.status == Status::Infeasible);
    }
    assert!(infeasible > 20, "only {infeasible} infeasible programs");
    // Two groups, one contradictory (u₀ ≥ 1 and u₀ ≤ −1), one solvable: the first ends at the
    // least violation, the second at its projection; the status is the whole program's.
    let mut hs = HalfSpaces::new(3);
    hs.push(&[1.0, 0.0, 0.0], 1.0);
    hs.push(&[-1.0, 0.0, 0.0], 1.0);
    hs.push(&[0.0, 1.0, 1.0], 2.0);
    let (u, out) = solve_split(&[0.4, 0.0, 0.0], &hs);
    assert_eq!(out.status, Status::Infeasible);
    assert!(
        u[0].abs() < 1e-6 && (u[1] - 1.0).abs() < 1e-9 && (u[2] - 1.0).abs() < 1e-9,
        "{u:?}"
    );
    // A violated row of zeros belongs to no group and still makes the program infeasible.
    let mut hs = HalfSpaces::new(2);
    hs.push(&[0.0, 0.0], 1.0);
    hs.push(&[1.0, 0.0], 0.5);
    let (u, out) = solve_split(&[0.0, 0.2], &hs);
    assert_eq!(out.status, Status::Infeasible);
    assert!((u[0] - 0.5).abs() < 1e-6 && u[1] == 0.2, "{u:?}");
    // Non-finite input: u₀ unchanged.
    let mut hs = HalfSpaces::new(2);
    hs.push(&[f64::NAN, 1.0], 1.0);
    let (u, out) = solve_split(&[0.1, 0.2], &hs);
    assert_eq!((out.status, u), (Status::NonFinite, vec![0.1, 0.2]));
}

/// The projection by Hildreth's method, an independent algorithm: cyclic coordinate descent
/// on the dual, λ_k ← max(0, λ_k + (b_k − a_kᵀu)/|a_k|²) with u = u₀ + Aᵀλ kept, until a sweep
/// changes u by less than 1e-14 (it converges to the projection where the program is feasible).
fn hildreth(u0: &[f64], hs: &HalfSpaces) -> Vec<f64> {
    let k = hs.len();
    let mut lambda = vec![0.0; k];
    let mut u = u0.to_vec();
    let rows: Vec<Vec<f64>> = (0..k).map(|i| hs.dense_row(i)).collect();
    let norms: Vec<f64> = rows.iter().map(|r| dot(r, r)).collect();
    for _ in 0..200_000 {
        let mut moved = 0.0f64;
        for i in 0..k {
            if norms[i] == 0.0 {
                continue;
            }
            let step = (hs.bounds[i] - dot(&rows[i], &u)) / norms[i];
            let next = (lambda[i] + step).max(0.0);
            let delta = next - lambda[i];
            if delta != 0.0 {
                lambda[i] = next;
                for (uj, aj) in u.iter_mut().zip(&rows[i]) {
                    *uj += delta * aj;
                }
                moved = moved.max(delta.abs() * norms[i].sqrt());
            }
        }
        if moved < 1e-14 {
            return u;
        }
    }
    panic!("Hildreth's method did not converge");
}

#[test]
fn a_group_of_hundreds_of_rows_is_the_projection_hildreths_method_finds() {
    // Crowded programs: up to 400 rows on a few agents, one or two groups of hundreds of rows,
    // where multipliers enter and leave the free set many times (the factor's rank-one
    // updates) and the whole program is far past what brute force can check.
    let mut rng = ChaCha8Rng::seed_from_u64(23);
    let mut largest = 0;
    for case in 0..40 {
        let agents = rng.random_range(3..=30);
        let rows = rng.random_range(20..=400);
        let (u0, hs) = agent_program(&mut rng, agents, rows, true);
        let (whole, out) = solve(&u0, &hs);
        assert_eq!(out.status, Status::Solved, "case {case}: {out:?}");
        let (split, split_out) = solve_split(&u0, &hs);
        assert_eq!(
            split_out.status,
            Status::Solved,
            "case {case}: {split_out:?}"
        );
        let truth = hildreth(&u0, &hs);
        for ((a, s), b) in whole.iter().zip(&split).zip(&truth) {
            assert!(
                (a - b).abs() < 1e-6 * (1.0 + b.abs()) && (s - b).abs() < 1e-6 * (1.0 + b.abs()),
                "case {case} ({agents} agents, {rows} rows): {a} and split {s} vs Hildreth {b}"
            );
        }
        largest = largest.max(out.steps);
    }
    // Some programs took dozens of active-set steps.
    assert!(largest > 50, "at most {largest} steps");
}

#[test]
fn a_contradictory_group_too_large_for_the_primal_solve_keeps_the_duals_control() {
    // 300 agents chained by pair rows into one group of 600 entries (more than the primal
    // solve takes), agent 0 asked for u ≥ 1 and u ≤ −1: the dual's least-violating control,
    // finite, its violation 1 to the rounding of multipliers of size 1/ε.
    let agents = 300;
    let c = 2 * agents;
    let mut hs = HalfSpaces::new(c);
    for i in 0..agents - 1 {
        let mut a = vec![0.0; c];
        a[2 * i] = -1.0;
        a[2 * i + 2] = 1.0;
        hs.push(&a, 0.5);
    }
    let mut a = vec![0.0; c];
    a[0] = 1.0;
    hs.push(&a, 1.0);
    a[0] = -1.0;
    hs.push(&a, 1.0);
    let u0 = vec![0.0; c];
    let (u, out) = solve_split(&u0, &hs);
    assert_eq!(out.status, Status::Infeasible, "{out:?}");
    assert!(u.iter().all(|v| v.is_finite()));
    assert!((out.violation - 1.0).abs() < 1e-3, "{out:?}");
    // The chain's rows hold: each agent 0.5 ahead of the one before.
    for i in 0..agents - 1 {
        assert!(u[2 * i + 2] - u[2 * i] >= 0.5 - 1e-3, "agent {i}: {u:?}");
    }
}

/// The filter's program of `agents` single integrators in space on top of each other, a third
/// of them on each of three points: a pair on one point has the first axis as its normal (a
/// coincident pair has no direction) and asks (u_i − u_j)ᵀn ≥ γ(2r + margin), a pair across
/// points (u_i − u_j)ᵀn ≥ −γh along the points' direction n. Rows of a few directions over
/// many agents: numerically dependent by the hundred.
fn stacked_program(rng: &mut ChaCha8Rng, agents: usize) -> (Vec<f64>, HalfSpaces) {
    let c = 3 * agents;
    let points: Vec<[f64; 3]> = (0..3)
        .map(|_| std::array::from_fn(|_| rng.random_range(-1.0..1.0)))
        .collect();
    let u0: Vec<f64> = (0..c).map(|_| rng.random_range(-2.0..2.0)).collect();
    let (two_r, margin, gamma) = (1.0, 0.05, 1.0);
    let mut hs = HalfSpaces::new(c);
    for i in 0..agents {
        for j in i + 1..agents {
            let (p, q) = (points[i % 3], points[j % 3]);
            let d: Vec<f64> = (0..3).map(|k| p[k] - q[k]).collect();
            let dist = dot(&d, &d).sqrt();
            let n: Vec<f64> = if dist > 0.0 {
                d.iter().map(|v| v / dist).collect()
            } else {
                vec![1.0, 0.0, 0.0]
            };
            let h = dist - two_r - margin;
            if h >= 2.0 {
                continue;
            }
            let mut a = vec![0.0; c];
            for k in 0..3 {
                a[3 * i + k] = n[k];
                a[3 * j + k] = -n[k];
            }
            hs.push(&a, -gamma * h);
        }
    }
    (u0, hs)
}

#[test]
fn agents_on_top_of_each_other_are_projected_without_cycling() {
    // Freeing a multiplier whose row is numerically in the span of the free ones gives it a
    // trial value ≤ 0 by rounding; the method freed and dropped such rows again and again
    // until its step limit of 10 K + 10 (90 agents here: 40060 steps for 4005 rows, 12 s).
    // Now: the projection Hildreth's method finds, in fewer steps than rows.
    let mut rng = ChaCha8Rng::seed_from_u64(31);
    for agents in [24, 60, 90] {
        let (u0, hs) = stacked_program(&mut rng, agents);
        let (u, out) = solve_split(&u0, &hs);
        assert_eq!(out.status, Status::Solved, "{agents} agents: {out:?}");
        assert!(
            out.steps < hs.len(),
            "{agents} agents: {} steps for {} rows",
            out.steps,
            hs.len()
        );
        if agents != 60 {
            // (Hildreth's sweeps on 4005 dependent rows: most of the test's 9 s.)
            let truth = hildreth(&u0, &hs);
            for (a, b) in u.iter().zip(&truth) {
                assert!(
                    (a - b).abs() < 1e-6 * (1.0 + b.abs()),
                    "{agents} agents: {a} vs Hildreth {b}"
                );
            }
        }
    }
}

#[test]
fn a_program_past_the_work_bound_reports_unfinished_with_its_last_iterate() {
    // The stacked program of 60 agents under a bound it cannot finish within: status
    // Unfinished (through the split and whole), a finite control with the violation it leaves;
    // under the default bound the same program is solved.
    let mut rng = ChaCha8Rng::seed_from_u64(37);
    let (u0, hs) = stacked_program(&mut rng, 60);
    let (_, out) = solve_split(&u0, &hs);
    assert_eq!(out.status, Status::Solved, "{out:?}");
    let mut work = SplitWorkspace::default();
    work.inner.work_limit = Some(200_000);
    let mut u = vec![0.0; u0.len()];
    let cut = project_split(&u0, &hs, &mut work, &mut u);
    assert_eq!(cut.status, Status::Unfinished, "{cut:?}");
    assert!(cut.steps < out.steps, "{cut:?} against {out:?}");
    assert!(u.iter().all(|v| v.is_finite()) && cut.violation.is_finite());
    assert!((cut.violation - hs.violation(&u)).abs() <= 1e-12 * (1.0 + cut.violation));
    assert!(cut.violation > TOLERANCE, "{cut:?}");
    // The same through `project` on the whole program.
    let mut whole = Workspace {
        work_limit: Some(200_000),
        ..Workspace::default()
    };
    let cut = project(&u0, &hs, &mut whole, &mut u);
    assert_eq!(cut.status, Status::Unfinished, "{cut:?}");
}
