use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::*;

/// The projection by brute force: for every subset S of the constraints, the nearest point of
/// {a_kᵀu = b_k, k ∈ S} (Gaussian elimination on A_S A_Sᵀ μ = b_S − A_S u₀), kept when it
/// satisfies every constraint; the nearest such point over all subsets.
fn brute_force(u0: &[f64], hs: &HalfSpaces) -> Option<Vec<f64>> {
    let k = hs.len();
    let mut best: Option<(f64, Vec<f64>)> = None;
    for mask in 0u32..(1 << k) {
        let set: Vec<usize> = (0..k).filter(|i| mask & (1 << i) != 0).collect();
        let s = set.len();
        let mut m = vec![0.0; s * (s + 1)];
        for (a, &i) in set.iter().enumerate() {
            for (b, &j) in set.iter().enumerate() {
                m[a * (s + 1) + b] = dot(hs.row(i), hs.row(j));
            }
            m[a * (s + 1) + s] = hs.bounds[i] - dot(hs.row(i), u0);
        }
        let Some(mu) = gauss(&mut m, s) else { continue };
        let mut u = u0.to_vec();
        for (a, &i) in set.iter().enumerate() {
            for (uj, aj) in u.iter_mut().zip(hs.row(i)) {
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
