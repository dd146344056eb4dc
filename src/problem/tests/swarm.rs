//! The swarm's Q, W and ρ₀ against f64 formulas written here from SPEC §5.2 (the boxes, the
//! Gaussians and the cut-offs are typed again, not taken from the library).

use burn::tensor::Tensor;
use rand_chacha::ChaCha8Rng;

use super::named;
use crate::problem::interaction::pairwise_square_distances;

use burn::tensor::{Device, TensorData};
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;

use crate::problem::scenario::canonical_name;
use crate::problem::{Mode, Problem, ProblemSpec, build_problem};

use crate::tensor_io::{matrix, values};

fn device() -> Device {
    #[allow(deprecated)]
    Device::ndarray()
}

const R: f64 = 0.1;

/// SPEC §5.2, in f64: the boxes B₁, B₂ (pushed out by r in training), as (lo, hi) with no floor.
fn boxes(mode: Mode) -> [([f64; 3], [f64; 3]); 2] {
    let m = match mode {
        Mode::Train => R,
        Mode::Eval => 0.0,
    };
    [
        (
            [-2.0 - m, -0.5 - m, f64::NEG_INFINITY],
            [2.0 + m, 0.5 + m, 7.0 + m],
        ),
        (
            [2.0 - m, -1.0 - m, f64::NEG_INFINITY],
            [4.0 + m, 1.0 + m, 4.0 + m],
        ),
    ]
}

fn inside(p: &[f64], mode: Mode) -> bool {
    boxes(mode)
        .iter()
        .any(|(lo, hi)| (0..3).all(|k| lo[k] < p[k] && p[k] < hi[k]))
}

/// N(p; μ, diag(Σ)) = exp(−½ Σ_k (p_k − μ_k)²/Σ_k) / ((2π)^{3/2} √(Π_k Σ_k)).
fn normal(p: &[f64], mu: [f64; 3], var: [f64; 3]) -> f64 {
    let e: f64 = (0..3).map(|k| (p[k] - mu[k]).powi(2) / var[k]).sum();
    (-0.5 * e).exp() / ((2.0 * std::f64::consts::PI).powf(1.5) * (var[0] * var[1] * var[2]).sqrt())
}

/// Q_i(p): training 999 + two Gaussians inside the inflated boxes, evaluation the indicator.
fn q_agent(p: &[f64], mode: Mode) -> f64 {
    if !inside(p, mode) {
        return 0.0;
    }
    match mode {
        Mode::Train => {
            normal(p, [0.0, 0.0, 2.0], [9.0, 3.0, 9.0])
                + normal(p, [2.5, 0.0, 2.0], [9.0, 3.0, 3.0])
                + 999.0
        }
        Mode::Eval => 1.0,
    }
}

fn q_ref(z: &[f64], mode: Mode) -> f64 {
    z.chunks(3).map(|p| q_agent(p, mode)).sum()
}

fn cutoff(mode: Mode) -> f64 {
    match mode {
        Mode::Train => 3.2 * R,
        Mode::Eval => 2.0 * R,
    }
}

/// W = Σ_{i<j, d_ij < cut-off} exp(−d_ij²/(2r²)), a plain double loop.
fn w_ref(z: &[f64], mode: Mode) -> f64 {
    let n = z.len() / 3;
    let mut w = 0.0;
    for i in 0..n {
        for j in i + 1..n {
            let d2: f64 = (0..3).map(|k| (z[3 * i + k] - z[3 * j + k]).powi(2)).sum();
            if d2.sqrt() < cutoff(mode) {
                w += (-d2 / (2.0 * R * R)).exp();
            }
        }
    }
    w
}

/// The terms of W's pairs whose distance is within `rel` (relative) of the mode's cut-off.
fn w_near_cutoff(z: &[f64], mode: Mode, rel: f64) -> f64 {
    let n = z.len() / 3;
    let mut slack = 0.0;
    for i in 0..n {
        for j in i + 1..n {
            let d2: f64 = (0..3).map(|k| (z[3 * i + k] - z[3 * j + k]).powi(2)).sum();
            if (d2.sqrt() / cutoff(mode) - 1.0).abs() < rel {
                slack += (-d2 / (2.0 * R * R)).exp();
            }
        }
    }
    slack
}

/// A state with every agent parked above the boxes, 1 apart on a 5 × 2 × 5 lattice
/// (x ∈ {−2.5, …, 1.5}, y ∈ {−2.5, −1.5}, z ∈ {8.5, …, 12.5}), to place a few agents in.
fn parked() -> Vec<f64> {
    (0..50)
        .flat_map(|i| {
            let (ix, iy, iz) = (i % 5, (i / 5) % 2, i / 10);
            [-2.5 + ix as f64, -2.5 + iy as f64, 8.5 + iz as f64]
        })
        .collect()
}

fn with_agents(placed: &[(usize, [f64; 3])]) -> Vec<f64> {
    let mut z = parked();
    for &(i, p) in placed {
        z[3 * i..3 * i + 3].copy_from_slice(&p);
    }
    z
}

/// The f32-rounded state, so that references are evaluated where the library is.
fn rounded(z: &[f64]) -> Vec<f64> {
    z.iter().map(|&v| v as f32 as f64).collect()
}

fn as_tensor(zs: &[Vec<f64>], device: &Device) -> Tensor<2> {
    let flat: Vec<f32> = zs.iter().flatten().map(|&v| v as f32).collect();
    matrix(flat, zs.len(), 150, device)
}

fn close(got: f32, want: f64, rel: f64, abs: f64) -> bool {
    ((got as f64) - want).abs() <= rel * want.abs() + abs
}

#[test]
fn metadata_targets_and_starts_match_spec() {
    let p = named("swarm50");
    assert_eq!(p.name(), "swarm50");
    assert_eq!(p.state_dim(), 150);
    assert_eq!(p.control_dim(), 150);
    assert_eq!(p.initial_std(), 0.1);
    let m = p.multipliers();
    assert_eq!(m.alpha, [1800.0, 1e7, 25_000.0]);
    assert_eq!(m.beta, [2.0, 1.0, 3.0]);
    let (y, x0) = (p.target(), p.initial_state());
    assert_eq!((y.len(), x0.len()), (150, 150));
    let agent = |v: &[f32], i: usize| [v[3 * i], v[3 * i + 1], v[3 * i + 2]];
    // Agents 1, 8, 21, 22 and 25 of the list, then the same shifted by (0, −0.5, −3).
    assert_eq!(agent(y, 0), [-2.0, 2.0, 6.0]);
    assert_eq!(agent(y, 7), [-2.5, 3.0, 7.0]);
    assert_eq!(agent(y, 20), [4.0, 4.0, 8.0]);
    assert_eq!(agent(y, 21), [-2.0, 3.0, 5.0]);
    assert_eq!(agent(y, 24), [2.0, 3.0, 5.0]);
    assert_eq!(agent(y, 25), [-2.0, 1.5, 3.0]);
    assert_eq!(agent(y, 49), [2.0, 2.5, 2.0]);
    // Start of agent i: (y_x, −y_y, 10 − y_z).
    assert_eq!(agent(x0, 0), [-2.0, -2.0, 4.0]);
    assert_eq!(agent(x0, 25), [-2.0, -1.5, 7.0]);
    assert_eq!(agent(x0, 49), [2.0, -2.5, 8.0]);
    for i in 0..50 {
        let (t, s) = (agent(y, i), agent(x0, i));
        assert_eq!(s, [t[0], -t[1], 10.0 - t[2]], "agent {i}");
    }
    // The targets are distinct and more than 2r apart.
    let y64: Vec<f64> = y.iter().map(|&v| v as f64).collect();
    assert_eq!(w_ref(&y64, Mode::Train), 0.0);
    // The starts and targets are outside the obstacles.
    let x64: Vec<f64> = x0.iter().map(|&v| v as f64).collect();
    assert_eq!(q_ref(&x64, Mode::Train) + q_ref(&y64, Mode::Train), 0.0);
}

/// Single agents placed inside, on the inflated margin (inside in training only) and outside
/// each box; the other 49 parked.
#[test]
fn obstacle_matches_hand_computed_values_in_both_modes() {
    let device = device();
    let p = named("swarm50");
    // (position, inside in training, inside in evaluation)
    let cases: [([f64; 3], bool, bool, &str); 16] = [
        (
            [0.0, 0.0, 2.0],
            true,
            true,
            "B1, on the first Gaussian's mean",
        ),
        ([-1.9, 0.45, 6.9], true, true, "B1, near a corner"),
        ([0.0, 0.0, -50.0], true, true, "B1 has no floor"),
        ([3.0, 0.0, 1.0], true, true, "B2"),
        (
            [2.5, 0.0, 2.0],
            true,
            true,
            "B2, on the second Gaussian's mean",
        ),
        ([0.0, 0.55, 3.0], true, false, "B1 y-margin"),
        ([-2.05, 0.0, 3.0], true, false, "B1 x-margin"),
        ([0.0, 0.0, 7.05], true, false, "B1 top margin"),
        ([2.05, 0.0, 5.0], true, false, "B1 x-margin above B2"),
        ([3.0, -1.05, 1.0], true, false, "B2 y-margin"),
        ([4.05, 0.0, 1.0], true, false, "B2 x-margin"),
        ([3.0, 0.0, 4.05], true, false, "B2 top margin"),
        ([0.0, 0.65, 3.0], false, false, "beyond B1's margin"),
        ([0.0, 0.0, 7.2], false, false, "above B1"),
        ([4.2, 0.0, 1.0], false, false, "beside B2"),
        ([3.0, 0.0, 4.2], false, false, "above B2"),
    ];
    for mode in [Mode::Train, Mode::Eval] {
        let zs: Vec<Vec<f64>> = cases
            .iter()
            .map(|c| rounded(&with_agents(&[(17, c.0)])))
            .collect();
        let q = values(p.obstacle(as_tensor(&zs, &device), mode).expect("Q"));
        assert_eq!(q.len(), cases.len());
        for (i, (pos, in_train, in_eval, what)) in cases.iter().enumerate() {
            let want = q_ref(&zs[i], mode);
            let expect_inside = match mode {
                Mode::Train => *in_train,
                Mode::Eval => *in_eval,
            };
            assert_eq!(
                want > 0.0,
                expect_inside,
                "{what}: the f64 reference disagrees with the case"
            );
            assert!(
                close(q[i], want, 1e-6, 0.0),
                "{mode:?} {what} {pos:?}: Q = {}, f64 {want}",
                q[i]
            );
        }
    }
    // The first case by hand: at (0, 0, 2), N₁ = 1/((2π)^{3/2}·√243) and N₂ has
    // exp(−½ · 6.25/9); Q = 999 + N₁ + N₂ ≈ 999.0052.
    let n1 = 1.0 / ((2.0 * std::f64::consts::PI).powf(1.5) * 243.0f64.sqrt());
    let n2 =
        (-0.5 * 6.25 / 9.0f64).exp() / ((2.0 * std::f64::consts::PI).powf(1.5) * 81.0f64.sqrt());
    let z = with_agents(&[(0, [0.0, 0.0, 2.0])]);
    let q = values(p.obstacle(as_tensor(&[z], &device), Mode::Train).unwrap())[0];
    assert!(close(q, 999.0 + n1 + n2, 1e-7, 0.0), "Q = {q}");
    // Several agents inside at once add up: 3 inside B1/B2 in evaluation, 5 in training.
    let z = with_agents(&[
        (0, [0.0, 0.0, 2.0]),
        (10, [3.0, 0.0, 1.0]),
        (20, [1.0, -0.2, 0.0]),
        (30, [0.0, 0.55, 3.0]),
        (40, [4.05, 0.0, 1.0]),
    ]);
    let zr = rounded(&z);
    let eval = values(
        p.obstacle(as_tensor(std::slice::from_ref(&zr), &device), Mode::Eval)
            .unwrap(),
    )[0];
    assert_eq!(eval, 3.0);
    let train = values(
        p.obstacle(as_tensor(std::slice::from_ref(&zr), &device), Mode::Train)
            .unwrap(),
    )[0];
    assert!(
        close(train, q_ref(&zr, Mode::Train), 1e-6, 0.0),
        "Q = {train}"
    );
    assert!(train > 5.0 * 999.0);
}

/// Pairs just inside and outside each cut-off (2r = 0.2, 3.2r = 0.32), at a distance along a
/// diagonal, placed far from the origin (so that cancellation would show).
#[test]
fn interaction_matches_hand_computed_pairs_in_both_modes() {
    let device = device();
    let p = named("swarm50");
    let base = [3.0, -3.0, 8.0];
    let dir = [2.0 / 3.0, -1.0 / 3.0, 2.0 / 3.0]; // unit
    let pair = |dist: f64| {
        let q = [0, 1, 2].map(|k| base[k] + dist * dir[k]);
        rounded(&with_agents(&[(4, base), (33, q)]))
    };
    // (distance, W ≠ 0 in training, W ≠ 0 in evaluation)
    let cases = [
        (0.05, true, true),
        (0.19, true, true),
        (0.199, true, true),
        (0.201, true, false),
        (0.21, true, false),
        (0.31, true, false),
        (0.319, true, false),
        (0.321, false, false),
        (0.33, false, false),
        (0.5, false, false),
    ];
    for mode in [Mode::Train, Mode::Eval] {
        let zs: Vec<Vec<f64>> = cases.iter().map(|c| pair(c.0)).collect();
        let w = values(p.interaction(as_tensor(&zs, &device), mode).expect("W"));
        for (i, &(dist, in_train, in_eval)) in cases.iter().enumerate() {
            let want = w_ref(&zs[i], mode);
            let expect = match mode {
                Mode::Train => in_train,
                Mode::Eval => in_eval,
            };
            assert_eq!(
                want > 0.0,
                expect,
                "d = {dist}: the f64 reference disagrees"
            );
            if expect {
                let by_hand = (-dist * dist / (2.0 * R * R)).exp();
                assert!((want - by_hand).abs() < 1e-5 * by_hand + 1e-7, "d = {dist}");
            }
            assert!(
                close(w[i], want, 1e-5, 1e-7),
                "{mode:?} d = {dist}: W = {}, f64 {want}",
                w[i]
            );
        }
    }
    // Three agents, pairwise 0.15 apart (an equilateral triangle): three unordered pairs,
    // W = 3 exp(−0.15²/(2r²)) = 3 exp(−1.125) in both modes; coincident agents add exp(0) = 1
    // per pair (SPEC §5.2; the reference drops pairs whose term rounds to exactly 1).
    let s = 0.15;
    let tri = with_agents(&[
        (1, [0.0, -3.5, 7.5]),
        (2, [s, -3.5, 7.5]),
        (3, [s / 2.0, -3.5 + s * 3f64.sqrt() / 2.0, 7.5]),
    ]);
    let twins = with_agents(&[(7, [1.0, 1.0, 9.0]), (8, [1.0, 1.0, 9.0])]);
    for mode in [Mode::Train, Mode::Eval] {
        let w = values(
            p.interaction(as_tensor(&[rounded(&tri), twins.clone()], &device), mode)
                .unwrap(),
        );
        let want = 3.0 * (-1.125f64).exp();
        assert!(
            close(w[0], want, 1e-5, 0.0),
            "{mode:?}: W = {}, want {want}",
            w[0]
        );
        assert!(
            close(w[1], 1.0, 1e-6, 0.0),
            "{mode:?}: coincident W = {}",
            w[1]
        );
    }
    // The parked swarm has no close pair.
    let w = values(
        p.interaction(as_tensor(&[parked()], &device), Mode::Train)
            .unwrap(),
    );
    assert_eq!(w, vec![0.0]);
}

/// Random swarms: dense clusters (many pairs inside the cut-offs) around x₀, the targets and
/// far from the origin. The vectorised squared distances and W equal plain double loops.
#[test]
fn vectorised_pairwise_term_equals_double_loop() {
    let device = device();
    let p = named("swarm50");
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut zs = Vec::new();
    for (centre, spread) in [
        ([0.0, 0.0, 0.0], 0.4),
        ([2.0, -3.0, 8.0], 0.5),
        ([-40.0, 30.0, 60.0], 0.6),
        ([1.0, 1.0, 1.0], 0.25),
    ] {
        let z: Vec<f64> = (0..50)
            .flat_map(|_| {
                [0, 1, 2].map(|k: usize| {
                    let e: f64 = rng.random_range(-1.0..1.0);
                    centre[k] + spread * e
                })
            })
            .collect();
        zs.push(rounded(&z));
    }
    // Perturbations of x₀ and of y, as ρ₀ draws them (few close pairs).
    for center in [p.initial_state(), p.target()] {
        let z: Vec<f64> = center
            .iter()
            .map(|&c| {
                let e: f64 = rng.sample(StandardNormal);
                c as f64 + 0.1 * e
            })
            .collect();
        zs.push(rounded(&z));
    }
    let n = zs.len();
    let x = as_tensor(&zs, &device);
    let d2 = values(pairwise_square_distances(x.clone().reshape([n, 50, 3])));
    let mut pairs_inside = 0;
    for (s, z) in zs.iter().enumerate() {
        for i in 0..50 {
            for j in 0..50 {
                let want: f64 = (0..3).map(|k| (z[3 * i + k] - z[3 * j + k]).powi(2)).sum();
                let got = d2[s * 2500 + i * 50 + j] as f64;
                assert!(
                    (got - want).abs() <= 1e-6 * want,
                    "sample {s} pair ({i}, {j}): d² = {got}, f64 {want}"
                );
                if i < j && want.sqrt() < 0.32 {
                    pairs_inside += 1;
                }
            }
        }
    }
    assert!(pairs_inside > 500, "only {pairs_inside} close pairs");
    for mode in [Mode::Train, Mode::Eval] {
        let w = values(p.interaction(x.clone(), mode).unwrap());
        for (s, z) in zs.iter().enumerate() {
            let want = w_ref(z, mode);
            // A pair within 1e-5 (relative) of the cut-off may fall on either side in f32.
            let slack = w_near_cutoff(z, mode, 1e-5);
            assert!(
                ((w[s] as f64) - want).abs() <= 1e-5 * want + 1e-6 + slack,
                "{mode:?} sample {s}: W = {}, double loop {want} (slack {slack})",
                w[s]
            );
        }
    }
}

/// Autodiff through W and the training Q gives the analytic gradients:
/// ∇_{p_i} W = −Σ_{j: d_ij < cut} (p_i − p_j)/r² · exp(−d_ij²/(2r²)), and inside the boxes
/// ∇Q_i = −Σ_k N_k (p − μ_k)/Σ_k.
#[test]
fn autodiff_gradients_of_q_and_w() {
    let ad = device().autodiff();
    let p = named("swarm50");
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    // A tight cluster inside B1 (both terms active), placed around (0.5, 0, 3).
    let z: Vec<f64> = (0..50)
        .flat_map(|_| {
            let e: [f64; 3] = [0, 1, 2].map(|_| rng.random_range(-1.0..1.0));
            [0.5 + 1.2 * e[0], 0.3 * e[1], 3.0 + 0.8 * e[2]]
        })
        .collect();
    let z = rounded(&z);
    let flat: Vec<f32> = z.iter().map(|&v| v as f32).collect();
    let x: Tensor<2> = Tensor::from_data(TensorData::new(flat, [1, 150]), &ad).require_grad();
    let w = p.interaction(x.clone(), Mode::Train).unwrap();
    let q = p.obstacle(x.clone(), Mode::Train).unwrap();
    let grads = (w + q).sum().backward();
    let got = values(x.grad(&grads).expect("x requires grad"));
    let mut want = vec![0.0f64; 150];
    for i in 0..50 {
        let pi = &z[3 * i..3 * i + 3];
        for j in 0..50 {
            if i == j {
                continue;
            }
            let pj = &z[3 * j..3 * j + 3];
            let d2: f64 = (0..3).map(|k| (pi[k] - pj[k]).powi(2)).sum();
            if d2.sqrt() < 0.32 {
                let e = (-d2 / (2.0 * R * R)).exp();
                for k in 0..3 {
                    want[3 * i + k] -= (pi[k] - pj[k]) / (R * R) * e;
                }
            }
        }
        if inside(pi, Mode::Train) {
            for (mu, var) in [
                ([0.0, 0.0, 2.0], [9.0, 3.0, 9.0]),
                ([2.5, 0.0, 2.0], [9.0, 3.0, 3.0]),
            ] {
                let nk = normal(pi, mu, var);
                for k in 0..3 {
                    want[3 * i + k] -= nk * (pi[k] - mu[k]) / var[k];
                }
            }
        }
    }
    let scale = want.iter().fold(0.0f64, |a, b| a.max(b.abs()));
    assert!(scale > 1.0, "the cluster should interact");
    for k in 0..150 {
        assert!(
            ((got[k] as f64) - want[k]).abs() <= 1e-3 * scale,
            "∂/∂x_{k}: autodiff {}, analytic {}",
            got[k],
            want[k]
        );
    }
}

/// ρ₀: the first batch is half around x₀ and half around y, later ones around x₀, std 0.1.
#[test]
fn first_batch_is_half_around_the_targets() {
    let p = named("swarm50");
    let n = 400;
    let mean_offset = |v: &[f32], rows: std::ops::Range<usize>, centre: &[f32]| {
        let mut worst = 0.0f64;
        let count = rows.len() as f64;
        for k in 0..150 {
            let m: f64 = rows
                .clone()
                .map(|r| (v[r * 150 + k] - centre[k]) as f64)
                .sum::<f64>()
                / count;
            worst = worst.max(m.abs());
        }
        worst
    };
    let std_of = |v: &[f32], rows: std::ops::Range<usize>, centre: &[f32]| {
        let count = (rows.len() * 150) as f64;
        let ss: f64 = rows
            .flat_map(|r| (0..150).map(move |k| (r, k)))
            .map(|(r, k)| ((v[r * 150 + k] - centre[k]) as f64).powi(2))
            .sum();
        (ss / count).sqrt()
    };
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let first = p.sample_initial_states(n, &mut rng, true);
    assert_eq!(first.len(), n * 150);
    let (x0, y) = (p.initial_state(), p.target());
    // Means of 200 draws of std 0.1: within 5 standard errors (0.035) of the centre.
    assert!(mean_offset(&first, 0..200, x0) < 0.035);
    assert!(mean_offset(&first, 200..400, y) < 0.035);
    assert!((std_of(&first, 0..200, x0) - 0.1).abs() < 0.005);
    assert!((std_of(&first, 200..400, y) - 0.1).abs() < 0.005);
    let later = p.sample_initial_states(n, &mut rng, false);
    assert!(mean_offset(&later, 0..400, x0) < 0.03);
    assert!((std_of(&later, 0..400, x0) - 0.1).abs() < 0.005);
    // An odd batch size still gives n rows.
    assert_eq!(p.sample_initial_states(5, &mut rng, true).len(), 5 * 150);
}

#[test]
fn registered_as_swarm50() {
    assert_eq!(canonical_name("swarm50").as_deref(), Some("swarm50"));
    let spec = ProblemSpec {
        name: "swarm50".into(),
        alpha: Some([900.0, 1e7, 25_000.0]),
        beta: Some([0.0; 3]),
        ..Default::default()
    };
    let problem = build_problem(&spec).expect("swarm50 builds");
    assert_eq!(problem.state_dim(), 150);
    assert_eq!(problem.multipliers().alpha, [900.0, 1e7, 25_000.0]);
    let g = problem.geometry().expect("the swarm has agents");
    assert_eq!((g.agent_dim(), g.radius, g.hard.len()), (3, 0.1, 2));
}
