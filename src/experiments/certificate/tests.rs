//! The certificate against straight-line motions whose closest approach (or obstacle crossing)
//! falls between RK4 grid points, worked out by hand.

use super::*;

use burn::module::Param;
use burn::tensor::Device;

use crate::problem::{AgentLayout, AxisBox, Geometry, HardRegion};
use crate::tensor_io::matrix;
use crate::value_fn::ValueFnConfig;

fn device() -> Device {
    #[allow(deprecated)]
    Device::ndarray()
}

/// A grid path of constant velocities: z(t) = z0 + t v, sampled at the `nt + 1` grid times of
/// [0, 1].
fn straight_path(z0: &[f32], v: &[f32], nt: usize) -> GridPath {
    let times: Vec<f32> = (0..=nt).map(|k| k as f32 / nt as f32).collect();
    let states = times
        .iter()
        .map(|&t| z0.iter().zip(v).map(|(a, b)| a + t * b).collect())
        .collect();
    GridPath {
        n: 1,
        d: z0.len(),
        times,
        states,
        velocities: vec![v.to_vec(); nt + 1],
    }
}

fn corridor_geometry() -> Geometry {
    Geometry {
        layout: AgentLayout::points(2, 2),
        radius: 0.5,
        hard: Vec::new(),
    }
}

/// Agent 1 at (−1 + 4t, 0), agent 2 at (1 − 4t, 0.3): 2 steps (t = 0, ½, 1), at the grid points
/// both are |Δ| = √(2² + 0.3²) ≈ 2.02 apart, but at t = ¼ (mid-step) they pass 0.3 apart.
#[test]
fn closest_approach_between_grid_points_is_caught() {
    let g = corridor_geometry();
    let path = straight_path(&[-1.0, 0.0, 1.0, 0.3], &[4.0, 0.0, -4.0, 0.0], 2);
    // The grid points alone (one point per step) miss it.
    let coarse = certify_path(&g, &path, 1);
    let grid_only = (4.0f64 + 0.09).sqrt() / 1.0;
    let got = coarse.min_pair_distance_over_2r.expect("two agents");
    assert!((got - grid_only).abs() < 1e-6, "grid only: {got}");
    // The fine grid has t = 0.25 among its points: the true minimum 0.3 / (2r) = 0.3.
    let fine = certify_path(&g, &path, POINTS_PER_STEP);
    let got = fine.min_pair_distance_over_2r.expect("two agents");
    assert!((got - 0.3).abs() < 1e-6, "fine grid: {got}");
    assert_eq!(fine.max_obstacle_penetration, 0.0);
}

/// A closest approach off the fine grid: agent 2 at (1.2 − 4t, 0.3) meets agent 1 closest at
/// t = 0.275, 0.3 apart (Δx = 2.2 − 8t); the nearest fine points t = 0.25 and 0.3 see
/// |Δx| = 0.2, so the certificate reports √(0.2² + 0.3²) — within O(h/10) of the truth.
#[test]
fn closest_approach_off_the_fine_grid_is_bounded() {
    let g = corridor_geometry();
    let path = straight_path(&[-1.0, 0.0, 1.2, 0.3], &[4.0, 0.0, -4.0, 0.0], 2);
    let got = certify_path(&g, &path, POINTS_PER_STEP)
        .min_pair_distance_over_2r
        .unwrap();
    assert!((got - 0.2f64.hypot(0.3)).abs() < 1e-6, "fine grid: {got}");
}

/// The Hermite interpolant is exact for a curved (cubic) path too: z(t) = t³ has z(0) = 0,
/// z(1) = 1, ż(0) = 0, ż(1) = 3, and z(½) = ⅛.
#[test]
fn hermite_interpolant_reproduces_cubics() {
    let path = GridPath {
        n: 1,
        d: 1,
        times: vec![0.0, 1.0],
        states: vec![vec![0.0], vec![1.0]],
        velocities: vec![vec![0.0], vec![3.0]],
    };
    let mut z = [0.0];
    for s in [0.1, 0.5, 0.9] {
        path.interpolate(0, s, 0, &mut z);
        assert!((z[0] - s * s * s).abs() < 1e-12, "z({s}) = {}", z[0]);
    }
}

/// One agent in R³ crosses the slab −0.1 < x < 0.1 between two grid points: outside at both,
/// 0.1 deep (the slab's half-width) at the crossing; the fine grid catches it.
#[test]
fn obstacle_crossing_between_grid_points_is_caught() {
    let g = Geometry {
        layout: AgentLayout::points(2, 3),
        radius: 0.1,
        hard: vec![HardRegion::Box(AxisBox {
            lo: [-0.1, -5.0, f32::NEG_INFINITY],
            hi: [0.1, 5.0, 5.0],
        })],
    };
    // x from −1 to 1 in one step; a second agent far away.
    let path = straight_path(
        &[-1.0, 0.0, 0.0, 10.0, 10.0, 10.0],
        &[2.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        1,
    );
    assert_eq!(certify_path(&g, &path, 1).max_obstacle_penetration, 0.0);
    let fine = certify_path(&g, &path, POINTS_PER_STEP);
    assert!(
        (fine.max_obstacle_penetration - 0.1).abs() < 1e-6,
        "depth {}",
        fine.max_obstacle_penetration
    );
    // The box has no floor: the depth below is limited by the x faces, not by z.
    let low = straight_path(
        &[-1.0, 0.0, -100.0, 10.0, 10.0, 10.0],
        &[2.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        1,
    );
    let depth = certify_path(&g, &low, POINTS_PER_STEP).max_obstacle_penetration;
    assert!((depth - 0.1).abs() < 1e-6, "depth {depth}");
}

/// The worst case over several samples: the second sample comes closer.
#[test]
fn worst_case_over_samples() {
    let g = corridor_geometry();
    let a = straight_path(&[-1.0, 0.0, 1.0, 0.8], &[4.0, 0.0, -4.0, 0.0], 2);
    let b = straight_path(&[-1.0, 0.0, 1.0, 0.4], &[4.0, 0.0, -4.0, 0.0], 2);
    let both = GridPath {
        n: 2,
        d: 4,
        times: a.times.clone(),
        states: a
            .states
            .iter()
            .zip(&b.states)
            .map(|(x, y)| [x.as_slice(), y.as_slice()].concat())
            .collect(),
        velocities: a
            .velocities
            .iter()
            .zip(&b.velocities)
            .map(|(x, y)| [x.as_slice(), y.as_slice()].concat())
            .collect(),
    };
    let got = certify_path(&g, &both, POINTS_PER_STEP)
        .min_pair_distance_over_2r
        .unwrap();
    assert!((got - 0.4).abs() < 1e-6, "{got}");
}

/// End to end through the rollout: a Φ whose gradient is the constant b = (−v, 0) (w = 0, A = 0)
/// gives u* = −∇ₓΦ = v, straight lines from x; the corridor's certificate finds the mid-step
/// approach of the first test with n_t = 2.
#[test]
fn certify_rolls_out_the_feedback_law() {
    let device = device();
    let problem = crate::problem::tests::named("corridor");
    let mut phi = ValueFnConfig {
        d: 4,
        m: 3,
        n_th: 2,
    }
    .init(7, &device);
    phi.w = Param::from_tensor(matrix(vec![0.0; 3], 1, 3, &device));
    let r = phi.rank();
    phi.a = Param::from_tensor(matrix(vec![0.0; 5 * r], 5, r, &device));
    phi.b = Param::from_tensor(matrix(vec![-4.0, 0.0, 4.0, 0.0, 0.0], 1, 5, &device));
    let x = matrix(vec![-1.0, 0.0, 1.0, 0.3], 1, 4, &device);
    let cert = certify(&phi, &problem, x, 2, 0.0).expect("the corridor has agents");
    let got = cert.min_pair_distance_over_2r.unwrap();
    assert!((got - 0.3).abs() < 1e-5, "min distance / 2r = {got}");
    assert_eq!(cert.max_obstacle_penetration, 0.0);
}

/// The grid's smallest pair distance is the double loop's, bit for bit, on random clouds:
/// dense, sparse (no pair within the first search radius), coincident agents, one agent,
/// clusters with empty cells between, agents exactly at the search radius, huge and NaN
/// coordinates, in the plane and in space.
#[test]
fn min_pair_distance_is_the_all_pairs_minimum() {
    use rand::{Rng, SeedableRng};

    fn all_pairs(lay: AgentLayout, z: &[f64]) -> f64 {
        let mut min_d2 = f64::INFINITY;
        for i in 0..lay.count {
            for j in i + 1..lay.count {
                let (pi, pj) = (lay.position(z, i), lay.position(z, j));
                let d2: f64 = pi.iter().zip(pj).map(|(a, b)| (a - b) * (a - b)).sum();
                min_d2 = min_d2.min(d2);
            }
        }
        min_d2.sqrt()
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(8);
    let mut grid = neural_oc_kernels::pairs::CellGrid::new();
    let start = 0.4;
    for (count, dim) in [(1, 3), (2, 2), (40, 2), (300, 3), (1000, 3)] {
        let lay = AgentLayout {
            count,
            dim,
            stride: dim,
        };
        for case in 0..7 {
            let half = match case {
                0 => 1.0,                          // dense
                1 => 50.0 * (count as f64).cbrt(), // sparse: doublings needed
                _ => 3.0,
            };
            let mut z: Vec<f64> = (0..count * dim)
                .map(|_| rng.random_range(-half..half))
                .collect();
            match case {
                2 if count > 3 => z.copy_within(0..dim, dim), // agents 0 and 1 coincide
                3 => z.iter_mut().filter(|v| **v > 0.0).for_each(|v| *v += 1e4), // clusters
                4 if count > 3 => {
                    z.copy_within(0..dim, dim);
                    z[dim] += start; // exactly the search radius apart
                }
                5 if count > 3 => z[..dim].iter_mut().for_each(|v| *v = 1e30),
                6 if count > 3 => z[2] = f64::NAN,
                _ => {}
            }
            let want = all_pairs(lay, &z);
            let got = min_pair_distance(lay, &z, start, &mut grid);
            assert_eq!(
                got.to_bits(),
                want.to_bits(),
                "{count} agents in {dim}-d, case {case}: {got} vs {want}"
            );
        }
    }
}

/// The end's distance to the target is the farthest agent's, over every sample: agent 1 ends
/// (3, 4) from its target (5), agent 2 exactly on it; a second sample puts agent 2 at 6.
#[test]
fn the_farthest_agent_sets_the_distance_to_target() {
    let g = corridor_geometry(); // r = 0.5, so 2r = 1
    let target = [1.0f32, 1.0, -1.0, 0.0];
    let one = [4.0f32, 5.0, -1.0, 0.0];
    assert!((max_target_distance_over_2r(&g, &one, &target) - 5.0).abs() < 1e-12);
    let two = [4.0f32, 5.0, -1.0, 0.0, 1.0, 1.0, -1.0, 6.0];
    assert!((max_target_distance_over_2r(&g, &two, &target) - 6.0).abs() < 1e-12);
    // Through a path: its last state is the end.
    let path = straight_path(&[0.0, 0.0, 0.0, 0.0], &[1.0, 1.0, -1.0, 0.0], 4);
    let cert = certify_path_to(&g, &path, &target);
    let got = cert.max_target_distance_over_2r.expect("measured");
    assert!(
        got.abs() < 1e-6,
        "the straight path ends on the target: {got}"
    );
    assert_eq!(certify_path(&g, &path, 1).max_target_distance_over_2r, None);
}

/// Each row's certificate from one rollout of all of them is that row's own rollout's, and the
/// worst of the rows is the batch's certificate.
#[test]
fn certify_each_is_the_certificate_of_each_state_alone() {
    let device = device();
    let problem = crate::problem::tests::named("swarm50");
    let d = problem.state_dim();
    let phi = ValueFnConfig { d, m: 16, n_th: 2 }.init(3, &device);
    let x0 = problem.initial_state();
    let rows: Vec<f32> = (0..5)
        .flat_map(|k| {
            x0.iter()
                .enumerate()
                .map(move |(q, &v)| v + 0.3 * ((q * 7 + k * 13) as f32).sin())
        })
        .collect();
    let each = certify_each(&phi, &problem, matrix(rows.clone(), 5, d, &device), 6).unwrap();
    assert_eq!(each.len(), 5);
    for (k, got) in each.iter().enumerate() {
        let one = matrix(rows[k * d..(k + 1) * d].to_vec(), 1, d, &device);
        let alone = certify(&phi, &problem, one, 6, 0.0).unwrap();
        let (a, b) = (
            got.min_pair_distance_over_2r.unwrap(),
            alone.min_pair_distance_over_2r.unwrap(),
        );
        assert!((a - b).abs() < 1e-5 * b, "row {k}: {a} vs {b}");
        assert!((got.max_obstacle_penetration - alone.max_obstacle_penetration).abs() < 1e-5);
        assert_eq!(got.max_target_distance_over_2r, None);
    }
    let all = certify(&phi, &problem, matrix(rows, 5, d, &device), 6, 0.0).unwrap();
    let worst = each
        .iter()
        .filter_map(|c| c.min_pair_distance_over_2r)
        .fold(f64::INFINITY, f64::min);
    assert_eq!(all.min_pair_distance_over_2r, Some(worst));
}
