use super::*;
use crate::config::RunConfig;
use crate::problem::{build_problem, named_problem};
use std::sync::Arc;

/// The `[model]` and `[train]` sections a config needs (only `[problem]` is used here).
const REST: &str = "
[model]
width = 8

[train]
iters = 1
n_train = 4
nt = 2
nt_val = 2
lr = 0.01
lr_freq = 10
sample_freq = 10
val_freq = 10
";

fn problem_from(toml: &str) -> Box<dyn Problem> {
    let cfg = RunConfig::from_toml(&format!("{toml}{REST}"), "test").expect("config");
    build_problem(&cfg.problem).expect("problem")
}

/// One agent in the plane heading for (10, 0) through a hard disc of radius 2 at the origin.
fn disc_problem() -> Box<dyn Problem> {
    problem_from(
        r#"
[problem]
name = "one-disc"
agent_dim = 2
radius = 0.5
initial_std = 0.1
beta = [1.0, 1.0, 1.0]
alpha = [100.0, 1e4, 0.0]
[problem.agents]
starts = [[-10.0, 0.2]]
targets = [[10.0, 0.2]]
[[problem.obstacles]]
kind = "truncated_gaussians"
centres = [[0.0, 0.0]]
variance = [1.0, 1.0]
radius = 2.0
"#,
    )
}

/// The proportional law u = k (y − x) toward the targets, ignoring everything else.
fn straight_law(problem: &dyn Problem, x: &[f32], u: &mut [f32]) {
    for ((u, &y), &x) in u.iter_mut().zip(problem.target()).zip(x) {
        *u = 3.0 * (y - x);
    }
}

/// The smallest pair distance / 2r and the deepest penetration along a closed loop of the
/// straight law, filtered or not, with RK4 steps of `dt` over [0, 1] (stage and step states).
fn closed_loop(problem: &dyn Problem, filtered: bool, dt: f32) -> (f64, f64, FilterStats) {
    let mut filter = SafetyFilter::new(problem, FilterOptions::default()).expect("filter");
    let geometry = filter.geometry().clone();
    let sys = problem.system();
    let d = problem.state_dim();
    let mut x = problem.initial_state().to_vec();
    let mut stats = FilterStats::default();
    let (mut min_dist, mut depth) = (f64::INFINITY, 0.0f64);
    let mut visit = |z: &[f32]| {
        let lay = geometry.layout;
        for i in 0..lay.count {
            let pi: Vec<f64> = lay.position(z, i).iter().map(|&v| v as f64).collect();
            depth = depth.max(geometry.penetration(&pi));
            for j in i + 1..lay.count {
                let d2: f64 = lay
                    .position(z, i)
                    .iter()
                    .zip(lay.position(z, j))
                    .map(|(a, b)| ((a - b) as f64).powi(2))
                    .sum();
                min_dist = min_dist.min(d2.sqrt() / (2.0 * geometry.radius as f64));
            }
        }
    };
    let steps = (1.0 / dt).round() as usize;
    let mut u = vec![0.0f32; problem.control_dim()];
    let mut k = vec![vec![0.0f32; d]; 4];
    for s in 0..steps {
        let t = s as f32 * dt;
        for stage in 0..4 {
            let (ts, w) = [
                (t, 0.0),
                (t + dt / 2.0, dt / 2.0),
                (t + dt / 2.0, dt / 2.0),
                (t + dt, dt),
            ][stage];
            let z: Vec<f32> = if stage == 0 {
                x.clone()
            } else {
                x.iter()
                    .zip(&k[stage - 1])
                    .map(|(a, b)| a + w * b)
                    .collect()
            };
            visit(&z);
            straight_law(problem, &z, &mut u);
            if filtered {
                let norm = u.iter().map(|v| (*v as f64).powi(2)).sum::<f64>().sqrt();
                let i = filter.filter(ts, &z, &mut u);
                stats.record(&i, norm);
            }
            HostClosedLoop::velocity(sys, ts, &z, &u, &mut k[stage]);
        }
        for (i, xi) in x.iter_mut().enumerate() {
            *xi += dt / 6.0 * (k[0][i] + 2.0 * k[1][i] + 2.0 * k[2][i] + k[3][i]);
        }
        visit(&x);
    }
    (min_dist, depth, stats)
}

#[test]
fn the_filter_keeps_two_agents_apart_that_the_straight_law_crashes() {
    // swap2: the agents swap places head-on along y = 0.
    let p = named_problem("swap2").expect("swap2");
    let (dist, _, _) = closed_loop(p.as_ref(), false, 0.01);
    assert!(
        dist < 0.5,
        "the unfiltered law must collide: min distance / 2r {dist}"
    );
    let (dist, depth, stats) = closed_loop(p.as_ref(), true, 0.01);
    assert!(dist >= 1.0, "filtered: min distance / 2r {dist}");
    assert_eq!(depth, 0.0);
    assert!(stats.corrected > 0 && stats.infeasible == 0, "{stats:?}");
}

#[test]
fn the_filter_keeps_an_agent_out_of_a_hard_disc() {
    let p = disc_problem();
    let (_, depth, _) = closed_loop(p.as_ref(), false, 0.01);
    assert!(
        depth > 1.0,
        "the unfiltered law must cross the disc: depth {depth}"
    );
    let (_, depth, stats) = closed_loop(p.as_ref(), true, 0.01);
    assert_eq!(depth, 0.0, "{stats:?}");
}

#[test]
fn the_filter_keeps_the_swarm_out_of_its_boxes_and_apart() {
    let p = named_problem("swarm50").expect("swarm50");
    let (dist, depth, _) = closed_loop(p.as_ref(), false, 0.005);
    assert!(
        dist < 1.0 || depth > 0.0,
        "the unfiltered law must fail somewhere"
    );
    let (dist, depth, stats) = closed_loop(p.as_ref(), true, 0.005);
    assert!(dist >= 1.0 && depth == 0.0, "{dist} {depth} {stats:?}");
}

#[test]
fn far_from_every_barrier_the_control_is_unchanged() {
    let p = named_problem("swap2").expect("swap2");
    let mut f = SafetyFilter::new(p.as_ref(), FilterOptions::default()).expect("filter");
    let x = p.initial_state().to_vec();
    let mut u = vec![1.5f32, -0.25, -2.0, 0.75];
    let before = u.clone();
    let i = f.filter(0.0, &x, &mut u);
    assert_eq!(u, before);
    assert_eq!((i.correction, i.barriers), (0.0, 0));
}

#[test]
fn one_active_pair_gives_the_closed_form_projection() {
    // Two agents 2r(1 + margin) + 0.1 apart on the x axis, closing at speed 10 each: only the
    // pair barrier is broken, and the projection onto one half-space aᵀu ≥ b is
    // u* + (b − aᵀu*)/|a|² a.
    let p = named_problem("swap2").expect("swap2");
    let opts = FilterOptions::default();
    let mut f = SafetyFilter::new(p.as_ref(), opts).expect("filter");
    let h = 0.1f64;
    let gap = 2.0 * (1.0 + opts.margin) + h;
    let x = [-(gap as f32) / 2.0, 0.0, gap as f32 / 2.0, 0.0];
    let mut u = [10.0f32, 1.0, -10.0, 2.0];
    let nominal = u;
    f.filter(0.0, &x, &mut u);
    // h = |p1 − p2| − 2r(1 + margin), n = (p1 − p2)/|p1 − p2| = (−1, 0); ḣ = n·(u1 − u2).
    let a = [-1.0f64, 0.0, 1.0, 0.0];
    let b = -opts.gamma * h;
    let au: f64 = a.iter().zip(&nominal).map(|(a, u)| a * *u as f64).sum();
    let step = (b - au) / 2.0;
    for k in 0..4 {
        let want = nominal[k] as f64 + step * a[k];
        assert!((u[k] as f64 - want).abs() < 1e-4, "{u:?} vs {want} at {k}");
    }
}

#[test]
fn a_system_moving_some_positions_directly_and_others_not_is_refused() {
    // ẋ = u_x but ÿ = u_y: neither relative degree one nor two for every position.
    let p = problem_from(
        r#"
[problem]
name = "mixed"
agent_dim = 2
radius = 0.5
initial_std = 0.1
alpha = [100.0, 0.0, 0.0]
beta = [1.0, 1.0, 1.0]
[problem.agents]
starts = [[-5.0, 0.0, 0.0], [5.0, 0.1, 0.0]]
targets = [[5.0, 0.0], [-5.0, 0.1]]
[problem.dynamics]
state = ["px", "py", "vy"]
control = ["ux", "ay"]
drift = ["0", "vy", "0"]
input = [[1, 0], [0, 0], [0, 1]]
control_weight = [1.0, 1.0]
"#,
    );
    let err = SafetyFilter::new(p.as_ref(), FilterOptions::default()).unwrap_err();
    assert!(err.to_string().contains("others not"), "{err}");
}

#[test]
fn a_bounded_custom_system_is_filtered_within_its_bounds() {
    // Two custom single integrators (ẋ = u, written as expressions) with |u_k| ≤ 30 heading
    // head-on: the filtered control keeps them apart and inside the box.
    let p = problem_from(
        r#"
[problem]
name = "bounded-pair"
agent_dim = 2
radius = 0.5
initial_std = 0.1
alpha = [100.0, 0.0, 0.0]
beta = [1.0, 1.0, 1.0]
[problem.agents]
starts = [[-5.0, 0.0], [5.0, 0.1]]
targets = [[5.0, 0.0], [-5.0, 0.1]]
[problem.dynamics]
state = ["px", "py"]
control = ["ux", "uy"]
drift = ["0", "0"]
input = [[1, 0], [0, 1]]
control_weight = [1.0, 1.0]
control_bounds = [[-30.0, 30.0], [-30.0, 30.0]]
"#,
    );
    let mut f = SafetyFilter::new(p.as_ref(), FilterOptions::default()).expect("filter");
    // Nearly touching and closing at the bounds' speed.
    let x = [-0.56f32, 0.0, 0.56, 0.05];
    let mut u = [30.0f32, 0.0, -30.0, 0.0];
    let i = f.filter(0.0, &x, &mut u);
    assert_eq!(i.status, qp::Status::Solved);
    assert!(u.iter().all(|v| v.abs() <= 30.0 + 1e-4), "{u:?}");
    assert!(i.correction > 1.0, "the filter acted: {i:?}");
    let (dist, _, _) = closed_loop(p.as_ref(), true, 0.01);
    assert!(dist >= 1.0, "filtered: min distance / 2r {dist}");
}

/// The hard ball of radius 1.5 at (−1, −1(, −1)) as a `[[problem.obstacles]]` table, when `ball`.
fn ball_toml(dim: usize, ball: bool) -> String {
    if !ball {
        return String::new();
    }
    format!(
        "[[problem.obstacles]]\nkind = \"truncated_gaussians\"\ncentres = [[{}]]\nvariance = [{}]\nradius = 1.5\n",
        vec!["-1.0"; dim].join(", "),
        vec!["1.0"; dim].join(", ")
    )
}

/// `count` point agents (radius 0.5) in the plane or in space, with a hard ball at
/// (−1, −1(, −1)) when `ball`.
fn cloud_problem(count: usize, dim: usize, ball: bool) -> Box<dyn Problem> {
    cloud_problem_with(count, dim, ball, "")
}

/// [`cloud_problem`] with `dynamics` (a `[problem.dynamics]` table, or nothing) after the
/// agents.
fn cloud_problem_with(count: usize, dim: usize, ball: bool, dynamics: &str) -> Box<dyn Problem> {
    let starts: Vec<String> = (0..count)
        .map(|i| {
            let c: Vec<String> = (0..dim).map(|k| format!("{}.0", i * 3 + k)).collect();
            format!("[{}]", c.join(", "))
        })
        .collect();
    let obstacle = ball_toml(dim, ball);
    problem_from(&format!(
        r#"
[problem]
name = "cloud"
agent_dim = {dim}
radius = 0.5
initial_std = 0.1
alpha = [100.0, 1e4, 0.0]
beta = [1.0, 1.0, 1.0]
[problem.agents]
starts = [{s}]
targets = [{s}]
{dynamics}
{obstacle}"#,
        s = starts.join(", "),
    ))
}

/// The point agents of [`cloud_problem`] with ẋ = u written as expressions
/// (`[problem.dynamics]`): B's rows then come through the expression system's agent blocks,
/// the built-in agents' through the identity.
fn expression_cloud_problem(count: usize, dim: usize, ball: bool) -> Box<dyn Problem> {
    let quoted = |v: &[&str]| {
        v[..dim]
            .iter()
            .map(|n| format!("\"{n}\""))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let input: Vec<String> = (0..dim)
        .map(|r| {
            let row: Vec<&str> = (0..dim).map(|c| if r == c { "1" } else { "0" }).collect();
            format!("[{}]", row.join(", "))
        })
        .collect();
    let dynamics = format!(
        "[problem.dynamics]\nstate = [{}]\ncontrol = [{}]\ndrift = [{}]\ninput = [{}]\n\
         control_weight = [{}]\n",
        quoted(&["px", "py", "pz"]),
        quoted(&["ux", "uy", "uz"]),
        vec!["\"0\""; dim].join(", "),
        input.join(", "),
        vec!["1.0"; dim].join(", "),
    );
    cloud_problem_with(count, dim, ball, &dynamics)
}

/// The filter's rows come from the agents each barrier touches
/// ([`ControlAffine::input_transpose_host_sparse`]): the same agents as built-in point agents
/// (the support itself) and as expressions (agent blocks) give the same filtered control, bit
/// for bit, on crowded, sparse, fast and coincident clouds with and without a hard ball.
#[test]
fn point_agents_as_expressions_are_filtered_as_the_built_in_ones() {
    for (count, dim) in [(40, 2), (70, 3)] {
        for ball in [false, true] {
            let built_in = cloud_problem(count, dim, ball);
            let expressions = expression_cloud_problem(count, dim, ball);
            let mut fa =
                SafetyFilter::new(built_in.as_ref(), FilterOptions::default()).expect("filter");
            let mut fb =
                SafetyFilter::new(expressions.as_ref(), FilterOptions::default()).expect("filter");
            let mut corrected = 0;
            for (name, x, u) in clouds(count, dim, 11 + count as u64) {
                let (mut ua, mut ub) = (u.clone(), u.clone());
                let ia = fa.filter(0.0, &x, &mut ua);
                let ib = fb.filter(0.0, &x, &mut ub);
                let what = format!("{count} agents in {dim}D, ball {ball}, {name}");
                assert_eq!(ia.status, ib.status, "{what}: status");
                assert_eq!(ia.barriers, ib.barriers, "{what}: rows");
                assert_eq!(ua, ub, "{what}: filtered control");
                corrected += usize::from(ia.correction > 0.0);
            }
            assert!(
                corrected >= 2,
                "{count} agents in {dim}D: the filter acted ({corrected})"
            );
        }
    }
}

/// A small deterministic generator (the tests must not depend on a crate's stream).
struct Lcg(u64);

impl Lcg {
    fn next(&mut self) -> f32 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((self.0 >> 40) as f32) / (1u64 << 24) as f32
    }
}

/// Clouds to search: (name, positions, controls), `count` agents in `dim` dimensions.
fn clouds(count: usize, dim: usize, seed: u64) -> Vec<(String, Vec<f32>, Vec<f32>)> {
    let mut rng = Lcg(seed);
    let mut out = Vec::new();
    for (name, spread, speed) in [
        ("dense", 0.6 * (count as f32).powf(1.0 / dim as f32), 3.0),
        ("sparse", 10.0 * (count as f32).powf(1.0 / dim as f32), 1.0),
        ("fast", 10.0 * (count as f32).powf(1.0 / dim as f32), 400.0),
    ] {
        let x: Vec<f32> = (0..count * dim)
            .map(|_| spread * (rng.next() - 0.5))
            .collect();
        let u: Vec<f32> = (0..count * dim)
            .map(|_| speed * (rng.next() - 0.5))
            .collect();
        out.push((name.to_string(), x, u));
    }
    // Coincident agents: every agent on one of three points.
    let points: Vec<f32> = (0..3 * dim).map(|_| 2.0 * (rng.next() - 0.5)).collect();
    let x: Vec<f32> = (0..count)
        .flat_map(|i| points[(i % 3) * dim..(i % 3 + 1) * dim].to_vec())
        .collect();
    let u: Vec<f32> = (0..count * dim).map(|_| 4.0 * (rng.next() - 0.5)).collect();
    out.push(("coincident".to_string(), x, u));
    out
}

/// The barriers of `f` after collecting at `limit`, as (key, h bits, normal bits).
fn barrier_set(f: &SafetyFilter) -> Vec<(u64, u64, [u64; 3])> {
    f.barriers
        .iter()
        .map(|b| (b.key, b.h.to_bits(), b.normal.map(f64::to_bits)))
        .collect()
}

fn load_positions(f: &mut SafetyFilter, x: &[f32]) {
    let lay = f.geometry.layout;
    for i in 0..lay.count {
        for (k, &v) in lay.position(x, i).iter().enumerate() {
            f.positions[i * lay.dim + k] = v as f64;
        }
    }
}

#[test]
fn the_grid_finds_the_barriers_of_every_pair() {
    for (count, dim) in [(1, 2), (2, 2), (40, 2), (150, 2), (120, 3)] {
        let p = cloud_problem(count, dim, true);
        let base = SafetyFilter::new(p.as_ref(), FilterOptions::default()).expect("filter");
        let mut grid = base.clone().with_pair_search(PairSearch::Grid);
        let mut brute = base.with_pair_search(PairSearch::AllPairs);
        for (name, x, _) in clouds(count, dim, 3 + count as u64) {
            for limit in [0.0, 0.01, 0.5, 3.0, 1e3] {
                load_positions(&mut grid, &x);
                load_positions(&mut brute, &x);
                grid.collect_barriers(Limits::both(limit));
                brute.collect_barriers(Limits::both(limit));
                assert_eq!(
                    barrier_set(&grid),
                    barrier_set(&brute),
                    "{count} agents in {dim}D, {name} cloud, limit {limit}"
                );
                let all = brute.barriers.iter().filter(|b| b.j.is_some()).count();
                let unpruned = (0..count)
                    .flat_map(|i| (i + 1..count).map(move |j| (i, j)))
                    .filter(|&(i, j)| {
                        let d: f64 = (0..dim)
                            .map(|k| ((x[i * dim + k] - x[j * dim + k]) as f64).powi(2))
                            .sum::<f64>()
                            .sqrt();
                        d - 1.05 < limit
                    })
                    .count();
                assert_eq!(all, unpruned, "{name}: the pairs with h < limit");
            }
        }
    }
}

#[test]
fn pairs_exactly_at_the_search_radius_are_found_by_both() {
    // Agents on a line, each the search radius 2r(1 + margin) + limit from the next: on the
    // boundary of the grid's cells and of the h < limit test.
    let p = cloud_problem(70, 2, false);
    let base = SafetyFilter::new(p.as_ref(), FilterOptions::default()).expect("filter");
    let mut grid = base.clone().with_pair_search(PairSearch::Grid);
    let mut brute = base.with_pair_search(PairSearch::AllPairs);
    for limit in [0.25f64, 0.5, 1.0] {
        let step = (1.05 + limit) as f32;
        for shift in [0.0f32, 0.5 * step, -3.0 * step] {
            let x: Vec<f32> = (0..70)
                .flat_map(|i| [shift + i as f32 * step, (i % 2) as f32 * 1e-7])
                .collect();
            load_positions(&mut grid, &x);
            load_positions(&mut brute, &x);
            grid.collect_barriers(Limits::both(limit));
            brute.collect_barriers(Limits::both(limit));
            assert_eq!(barrier_set(&grid), barrier_set(&brute), "limit {limit}");
        }
    }
}

/// States where the filter works but solves programs of tens of rows: (name, positions,
/// controls) of `count` agents jittered about a lattice 1.1 apart (2r(1 + margin) = 1.05),
/// closing at speeds about 3 (and 400), one cloud with agents 2k and 2k + 1 coincident.
fn lattices(count: usize, dim: usize, seed: u64) -> Vec<(String, Vec<f32>, Vec<f32>)> {
    let mut rng = Lcg(seed);
    let side = (count as f64).powf(1.0 / dim as f64).ceil() as usize;
    let site = |i: usize, k: usize| ((i / side.pow(k as u32)) % side) as f32 * 1.1;
    let mut out = Vec::new();
    for (name, jitter, speed, coincide) in [
        ("lattice", 0.04, 3.0, false),
        ("lattice, fast", 0.04, 400.0, false),
        ("lattice, coincident pairs", 0.04, 3.0, true),
    ] {
        let mut x: Vec<f32> = (0..count * dim)
            .map(|q| 5.0 + site(q / dim, q % dim) + jitter * (rng.next() - 0.5))
            .collect();
        if coincide {
            for i in (1..count).step_by(2) {
                for k in 0..dim {
                    x[i * dim + k] = x[(i - 1) * dim + k];
                }
            }
        }
        let u: Vec<f32> = (0..count * dim)
            .map(|_| speed * (rng.next() - 0.5))
            .collect();
        out.push((name.to_string(), x, u));
    }
    out
}

/// Filters the nominal control `u` at (0.25, `x`) with `f` and with `everything` (the filter
/// that collects every barrier): asserts the same control bit for bit and the same
/// intervention, and returns it.
fn filters_alike(
    f: &mut SafetyFilter,
    everything: &mut SafetyFilter,
    x: &[f32],
    u: &[f32],
    what: &str,
) -> Intervention {
    let (mut a, mut b) = (u.to_vec(), u.to_vec());
    let ia = f.filter(0.25, x, &mut a);
    let ib = everything.filter(0.25, x, &mut b);
    assert_eq!(
        a.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
        b.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
        "{what}"
    );
    assert_eq!(ia, ib, "{what}");
    ia
}

#[test]
fn the_search_radius_leaves_the_filtered_control_as_every_pair_gives_it() {
    // Against the filter that collects every barrier (no search radius, as before it): the
    // same control bit for bit, the same status and rows, by either search.
    for (count, dim) in [(1, 2), (2, 3), (20, 2), (70, 2), (64, 3)] {
        let p = cloud_problem(count, dim, true);
        let base = SafetyFilter::new(p.as_ref(), FilterOptions::default()).expect("filter");
        let mut everything = base.clone().with_pair_search(PairSearch::AllPairs);
        everything.unpruned = true;
        let mut states = lattices(count, dim, 11 + count as u64);
        states.extend(clouds(count, dim, 5 + count as u64));
        for search in [PairSearch::AllPairs, PairSearch::Grid, PairSearch::Auto] {
            let mut f = base.clone().with_pair_search(search);
            for (name, x, u) in &states {
                let what = format!("{count} agents, {dim}D, {name}, {search:?}");
                let ia = filters_alike(&mut f, &mut everything, x, u, &what);
                if count >= 20 && name.starts_with("lattice") {
                    assert!(ia.barriers > 0, "{name}: the filter acts: {ia:?}");
                }
            }
        }
    }
}

/// The double integrators of configs/double-integrators.toml: ṗ = v, v̇ = −0.5 v + u.
fn double_integrators() -> Box<dyn Problem> {
    problem_from(
        r#"
[problem]
name = "double-integrators"
agent_dim = 2
radius = 0.2
initial_std = 0.1
alpha = [100.0, 0.0, 300.0]
beta = [0.02, 0.02, 0.02]
[problem.agents]
starts = [[-2.0, 0.0, 0.0, 1.0], [2.0, 0.0, 0.0, -1.0], [0.0, -2.0, -1.0, 0.0], [0.0, 2.0, 1.0, 0.0]]
targets = [[2.0, 0.0], [-2.0, 0.0], [0.0, 2.0], [0.0, -2.0]]
[problem.dynamics]
state = ["px", "py", "vx", "vy"]
control = ["ax", "ay"]
parameters = { drag = 0.5 }
drift = ["vx", "vy", "-drag*vx", "-drag*vy"]
input = [[0, 0], [0, 0], [1, 0], [0, 1]]
control_weight = [1.0, 2.0]
"#,
    )
}

/// Every barrier's second-order terms at (t, x): (key, ψ₁, row Bᵀ∇ₓψ₁, ∇ₓψ₁ · a + ∂ₜψ₁).
fn second_order_terms(f: &mut SafetyFilter, t: f32, x: &[f32]) -> Vec<(u64, f64, Vec<f64>, f64)> {
    load_positions(f, x);
    let system = Arc::clone(&f.system);
    system.drift_host(t, x, &mut f.drift);
    f.prepare_second_order(t, x);
    f.collect_barriers(Limits::ALL);
    f.push_second_order();
    let gamma2 = f.second.as_ref().expect("degree two").gamma2;
    let mut out = Vec::new();
    for b in 0..f.barriers.len() {
        f.program.clear();
        f.add_second_order_row(t, x, b);
        let psi = f.second.as_ref().unwrap().psi[b];
        let row = f.program.dense_row(0);
        out.push((
            f.barriers[b].key,
            psi,
            row,
            -f.program.bound(0) - gamma2 * psi,
        ));
    }
    out
}

/// ψ₁ and ψ̇₁'s terms of the pair (i, j) of the double integrators by hand: d = p_i − p_j,
/// w = v_i − v_j, n = d/|d|, h = |d| − 2r(1 + margin); ḣ = n·w and
/// ḧ = (|w|² − (n·w)²)/|d| + n·(−0.5 w + u_i − u_j): (ψ₁, the u_i coefficient n,
/// ψ̇₁ − n·(u_i − u_j)).
fn by_hand(x: &[f64], i: usize, j: usize, gamma1: f64) -> (f64, [f64; 2], f64) {
    let (pi, pj) = (&x[4 * i..4 * i + 4], &x[4 * j..4 * j + 4]);
    let d = [pi[0] - pj[0], pi[1] - pj[1]];
    let w = [pi[2] - pj[2], pi[3] - pj[3]];
    let dist = (d[0] * d[0] + d[1] * d[1]).sqrt();
    let n = [d[0] / dist, d[1] / dist];
    // 2r from the problem's f32 radius, as the filter takes it.
    let h = dist - 2.0 * 0.2f32 as f64 * 1.05;
    let hdot = n[0] * w[0] + n[1] * w[1];
    let w2 = w[0] * w[0] + w[1] * w[1];
    let drift_part = (w2 - hdot * hdot) / dist - 0.5 * hdot;
    (hdot + gamma1 * h, n, drift_part + gamma1 * hdot)
}

#[test]
fn second_order_terms_of_the_double_integrators_match_the_closed_form() {
    let p = double_integrators();
    let mut f = SafetyFilter::new(p.as_ref(), FilterOptions::default()).expect("filter");
    assert_eq!(f.relative_degree(), 2);
    let gamma1 = FilterOptions::default().gamma;
    let x: Vec<f32> = vec![
        -0.3, 0.1, 1.5, -0.2, 0.25, -0.05, -1.0, 0.4, 0.1, 0.9, 0.3, -1.2, -1.4, 1.3, 2.0, 0.5,
    ];
    let xf: Vec<f64> = x.iter().map(|&v| v as f64).collect();
    let terms = second_order_terms(&mut f, 0.3, &x);
    let pairs: Vec<_> = terms.iter().filter(|t| (t.0 >> 32) < 4).collect();
    assert_eq!(pairs.len(), 6);
    for (key, psi, row, rest) in pairs {
        let (i, j) = ((key >> 32) as usize, (key & 0xffff_ffff) as usize);
        let (want_psi, n, want_rest) = by_hand(&xf, i, j, gamma1);
        assert!(
            (psi - want_psi).abs() < 1e-9 * (1.0 + want_psi.abs()),
            "ψ₁ {psi} vs {want_psi}"
        );
        for (k, &r) in row.iter().enumerate() {
            let want = match k / 2 {
                a if a == i => n[k % 2],
                a if a == j => -n[k % 2],
                _ => 0.0,
            };
            assert!((r - want).abs() < 1e-6, "({i}, {j}) row[{k}] {r} vs {want}");
        }
        assert!(
            (rest - want_rest).abs() < 1e-5 * (1.0 + want_rest.abs()),
            "({i}, {j}): ∇ψ₁·a {rest} vs {want_rest}"
        );
    }
}

#[test]
fn second_order_rate_matches_finite_differences_along_a_trajectory() {
    // The exact path of the double integrators under constant controls u (v̇ = −0.5 v + u):
    // ψ₁(t) along it in f64, differenced centrally, against the filter's row · u + ∇ψ₁·a.
    let p = double_integrators();
    let mut f = SafetyFilter::new(p.as_ref(), FilterOptions::default()).expect("filter");
    let gamma1 = FilterOptions::default().gamma;
    let x0 = [
        -1.0f64, 0.2, 2.0, 0.0, 1.0, -0.1, -2.0, 0.3, 0.0, -1.5, 0.2, 1.0, 0.3, 1.2, -0.5, -1.0,
    ];
    let u = [1.0f64, -2.0, 0.5, 3.0, -1.0, 0.0, 2.0, -0.5];
    let state = |t: f64| {
        let mut x = [0.0f64; 16];
        for a in 0..4 {
            for k in 0..2 {
                let (p0, v0, uk) = (x0[4 * a + k], x0[4 * a + 2 + k], u[2 * a + k]);
                let e = (-0.5 * t).exp();
                x[4 * a + 2 + k] = uk / 0.5 + (v0 - uk / 0.5) * e;
                x[4 * a + k] = p0 + uk * t / 0.5 + (v0 - uk / 0.5) * (1.0 - e) / 0.5;
            }
        }
        x
    };
    for t in [0.0, 0.1, 0.25, 0.4] {
        let x = state(t);
        let xf: Vec<f32> = x.iter().map(|&v| v as f32).collect();
        let terms = second_order_terms(&mut f, t as f32, &xf);
        for (key, _, row, rest) in terms.iter().filter(|t| (t.0 >> 32) < 4) {
            let (i, j) = ((key >> 32) as usize, (key & 0xffff_ffff) as usize);
            let psi = |s: f64| by_hand(&state(s), i, j, gamma1).0;
            let delta = 1e-5;
            let fd = (psi(t + delta) - psi(t - delta)) / (2.0 * delta);
            let rate: f64 = row.iter().zip(&u).map(|(r, u)| r * u).sum::<f64>() + rest;
            assert!(
                (rate - fd).abs() < 1e-4 * (1.0 + fd.abs()),
                "t {t}, ({i}, {j}): ψ̇₁ {rate} vs finite differences {fd}"
            );
        }
    }
}

#[test]
fn far_from_every_barrier_a_second_order_control_is_unchanged() {
    let p = double_integrators();
    let mut f = SafetyFilter::new(p.as_ref(), FilterOptions::default()).expect("filter");
    let x = p.initial_state().to_vec();
    let mut u = vec![0.5f32, -1.0, 2.0, 0.25, -0.75, 1.5, 0.0, -2.0];
    let before = u.clone();
    let i = f.filter(0.0, &x, &mut u);
    for (a, b) in u.iter().zip(&before) {
        assert!((a - b).abs() <= 1e-6, "{u:?} vs {before:?}");
    }
    assert_eq!((i.correction, i.status), (0.0, qp::Status::Solved));
}

#[test]
fn the_filter_keeps_double_integrators_apart_that_the_straight_law_crashes() {
    // Two double integrators head-on at speed 4 each, the nominal control pushing them on.
    let p = problem_from(
        r#"
[problem]
name = "two-double-integrators"
agent_dim = 2
radius = 0.2
initial_std = 0.1
alpha = [100.0, 0.0, 0.0]
beta = [0.02, 0.02, 0.02]
[problem.agents]
starts = [[-2.0, 0.0, 4.0, 0.0], [2.0, 0.05, -4.0, 0.0]]
targets = [[2.0, 0.0], [-2.0, 0.05]]
[problem.dynamics]
state = ["px", "py", "vx", "vy"]
control = ["ax", "ay"]
drift = ["vx", "vy", "0", "0"]
input = [[0, 0], [0, 0], [1, 0], [0, 1]]
control_weight = [1.0, 1.0]
"#,
    );
    let mut f = SafetyFilter::new(p.as_ref(), FilterOptions::default()).expect("filter");
    let sys = p.system();
    let lay = f.geometry().layout;
    let dt = 0.005f32;
    for filtered in [false, true] {
        let mut x = p.initial_state().to_vec();
        let mut min_dist = f64::INFINITY;
        let mut k = vec![vec![0.0f32; 8]; 4];
        let mut u = vec![0.0f32; 4];
        for s in 0..200 {
            let t = s as f32 * dt;
            for stage in 0..4 {
                let w = [0.0, dt / 2.0, dt / 2.0, dt][stage];
                let z: Vec<f32> = if stage == 0 {
                    x.clone()
                } else {
                    x.iter()
                        .zip(&k[stage - 1])
                        .map(|(a, b)| a + w * b)
                        .collect()
                };
                // Keep the approach speed: the nominal acceleration pushes each agent on.
                for a in 0..2 {
                    u[2 * a] = if a == 0 { 1.0 } else { -1.0 };
                    u[2 * a + 1] = 0.0;
                }
                if filtered {
                    let i = f.filter(t + w, &z, &mut u);
                    assert!(u.iter().all(|v| v.is_finite()), "{i:?}");
                }
                HostClosedLoop::velocity(sys, t + w, &z, &u, &mut k[stage]);
            }
            for (q, xq) in x.iter_mut().enumerate() {
                *xq += dt / 6.0 * (k[0][q] + 2.0 * k[1][q] + 2.0 * k[2][q] + k[3][q]);
            }
            let d: f64 = lay
                .position(&x, 0)
                .iter()
                .zip(lay.position(&x, 1))
                .map(|(a, b)| ((a - b) as f64).powi(2))
                .sum::<f64>()
                .sqrt();
            min_dist = min_dist.min(d / 0.4);
        }
        if filtered {
            assert!(min_dist >= 1.0, "filtered: min distance / 2r {min_dist}");
        } else {
            assert!(min_dist < 0.5, "unfiltered must collide: {min_dist}");
        }
    }
}

#[test]
fn a_quadcopter_row_without_thrust_reports_infeasible_not_nan() {
    // quad4 is of relative degree two (thrust moves v, v moves p). Two quadcopters level
    // (thrust axis vertical) closing fast along x: ψ̇₁'s row has no u (the normal is across the
    // thrust axis), the condition is broken: infeasible, the least-violating control u*.
    let p = named_problem("quad4").expect("quad4");
    let mut f = SafetyFilter::new(p.as_ref(), FilterOptions::default()).expect("filter");
    assert_eq!(f.relative_degree(), 2);
    let d = p.state_dim();
    let mut x = vec![0.0f32; d];
    for a in 0..d / 12 {
        x[12 * a] = 10.0 * a as f32;
        x[12 * a + 1] = 5.0 * a as f32;
    }
    // Quadcopters 0 and 1 side by side along x, clear of the column, closing at 5 each.
    (x[0], x[1], x[12], x[13]) = (3.0, 3.0, 3.5, 3.0);
    x[6] = 5.0;
    x[12 + 6] = -5.0;
    let mut u = [9.81f32, 0.1, -0.2, 0.0].repeat(d / 12);
    let nominal = u.clone();
    let i = f.filter(0.0, &x, &mut u);
    assert_eq!(i.status, qp::Status::Infeasible, "{i:?}");
    assert!(u.iter().all(|v| v.is_finite()));
    assert_eq!(u, nominal, "no control helps: u* stays");
}

/// `count` double integrators with drag (ṗ = v, v̇ = −0.5 v + u) in the plane or in space,
/// radius 0.5, with a hard ball at (−1, −1(, −1)) when `ball`.
fn double_integrator_cloud(count: usize, dim: usize, ball: bool) -> Box<dyn Problem> {
    let agent = |i: usize| {
        let c: Vec<String> = (0..2 * dim)
            .map(|k| format!("{}.0", if k < dim { i * 3 + k } else { 0 }))
            .collect();
        format!("[{}]", c.join(", "))
    };
    let target = |i: usize| {
        let c: Vec<String> = (0..dim).map(|k| format!("{}.0", i * 3 + k)).collect();
        format!("[{}]", c.join(", "))
    };
    let names = ["x", "y", "z"];
    let state: Vec<String> = (0..2 * dim)
        .map(|k| {
            let (kind, axis) = if k < dim { ("p", k) } else { ("v", k - dim) };
            format!("\"{kind}{}\"", names[axis])
        })
        .collect();
    let control: Vec<String> = (0..dim).map(|k| format!("\"a{}\"", names[k])).collect();
    let drift: Vec<String> = (0..2 * dim)
        .map(|k| {
            if k < dim {
                format!("\"v{}\"", names[k])
            } else {
                format!("\"-drag*v{}\"", names[k - dim])
            }
        })
        .collect();
    let input: Vec<String> = (0..2 * dim)
        .map(|k| {
            let row: Vec<&str> = (0..dim)
                .map(|c| if k >= dim && k - dim == c { "1" } else { "0" })
                .collect();
            format!("[{}]", row.join(", "))
        })
        .collect();
    let obstacle = ball_toml(dim, ball);
    problem_from(&format!(
        r#"
[problem]
name = "double-integrator-cloud"
agent_dim = {dim}
radius = 0.5
initial_std = 0.1
alpha = [100.0, 1e4, 300.0]
beta = [0.02, 0.02, 0.02]
[problem.agents]
starts = [{starts}]
targets = [{targets}]
[problem.dynamics]
state = [{state}]
control = [{control}]
parameters = {{ drag = 0.5 }}
drift = [{drift}]
input = [{input}]
control_weight = [{weights}]
{obstacle}"#,
        weights = vec!["1.0"; dim].join(", "),
        starts = (0..count).map(agent).collect::<Vec<_>>().join(", "),
        targets = (0..count).map(target).collect::<Vec<_>>().join(", "),
        state = state.join(", "),
        control = control.join(", "),
        drift = drift.join(", "),
        input = input.join(", "),
    ))
}

#[test]
fn the_second_order_search_radius_leaves_the_filtered_control_as_every_pair_gives_it() {
    // Relative degree two: only pairs with h below 2(S_A + (γ₁ + γ₂)S_V)/(γ₁γ₂) can be taken
    // (S_A, S_V the spreads of the accelerations and velocities), and region barriers below
    // (A + (γ₁ + γ₂)V)/(γ₁γ₂) (A, V the largest). Against the filter that collects every
    // barrier: the same control bit for bit, status and rows, by either search, on clouds whose
    // velocities and nominal accelerations range from slow to fast.
    for (count, dim) in [(2, 2), (20, 2), (70, 2), (64, 3)] {
        let p = double_integrator_cloud(count, dim, true);
        let base = SafetyFilter::new(p.as_ref(), FilterOptions::default()).expect("filter");
        assert_eq!(base.relative_degree(), 2);
        let mut everything = base.clone().with_pair_search(PairSearch::AllPairs);
        everything.unpruned = true;
        let mut rng = Lcg(17 + count as u64);
        let mut fewer = 0;
        // The dense and coincident clouds of more agents make programs of hundreds of rows.
        let states = clouds(count, dim, 3 + count as u64);
        for (name, x, u) in states {
            // Velocities of about `speed`, and the same moving as one at 40 along the first
            // axis (which the pairs' search limit does not see, the obstacle's does).
            for (speed, common) in [(0.0f32, 0.0f32), (1.0, 0.0), (30.0, 0.0), (1.0, 40.0)] {
                let mut state = vec![0.0f32; 2 * dim * count];
                for i in 0..count {
                    for k in 0..dim {
                        state[2 * dim * i + k] = x[dim * i + k];
                        let along = if k == 0 { common } else { 0.0 };
                        state[2 * dim * i + dim + k] = along + speed * (rng.next() - 0.5);
                    }
                }
                for search in [PairSearch::AllPairs, PairSearch::Grid, PairSearch::Auto] {
                    let mut f = base.clone().with_pair_search(search);
                    let what = format!("{count} agents, {dim}D, {name}, speed {speed}, {search:?}");
                    filters_alike(&mut f, &mut everything, &state, &u, &what);
                    fewer += usize::from(f.barriers.len() < everything.barriers.len());
                }
            }
        }
        if count >= 20 {
            assert!(
                fewer > 0,
                "{count} agents: the radius never left a barrier out"
            );
        }
    }
}

#[test]
fn merged_counts_are_those_of_recording_every_call_in_one() {
    let call = |correction: f64, status| Intervention {
        status,
        correction,
        barriers: 1,
    };
    let calls = [
        call(0.0, qp::Status::Solved),
        call(0.5, qp::Status::Solved),
        call(2.0, qp::Status::Infeasible),
        call(0.0, qp::Status::Solved),
        call(1.25, qp::Status::Solved),
        call(0.75, qp::Status::Solved),
        call(3.0, qp::Status::Unfinished),
    ];
    let mut all = FilterStats::default();
    for c in &calls {
        all.record(c, 1.0);
    }
    assert_eq!((all.infeasible, all.unfinished), (1, 1));
    assert!(all.summary().contains("1 unfinished"), "{}", all.summary());
    assert!(!FilterStats::default().summary().contains("unfinished"));
    for split in 0..=calls.len() {
        let (mut a, mut b) = (FilterStats::default(), FilterStats::default());
        calls[..split].iter().for_each(|c| a.record(c, 1.0));
        calls[split..].iter().for_each(|c| b.record(c, 1.0));
        a.merge(&b);
        assert_eq!(
            (
                a.calls,
                a.corrected,
                a.infeasible,
                a.unfinished,
                a.max_correction
            ),
            (
                all.calls,
                all.corrected,
                all.infeasible,
                all.unfinished,
                all.max_correction
            ),
            "split at {split}"
        );
        assert!(
            (a.mean_correction - all.mean_correction).abs() < 1e-12,
            "split at {split}: {} against {}",
            a.mean_correction,
            all.mean_correction
        );
    }
}

#[test]
fn a_step_keeps_the_barriers_unless_it_crosses_one_or_goes_deeper() {
    // swap2: r = 1, so the pair barrier is at 2r (1 + margin) = 2.1; the disc problem's agent
    // (r = 0.5) against its hard disc of radius 2 at the origin, barrier at 2 + 0.05.
    let p = named_problem("swap2").expect("swap2");
    let mut f = SafetyFilter::new(p.as_ref(), FilterOptions::default()).expect("filter");
    let pair = |dist: f32| [-dist / 2.0, 0.0, dist / 2.0, 0.0];
    let cases = [
        (3.0, 2.2, true, "stays outside"),
        (3.0, 2.09, false, "crosses the barrier"),
        (2.05, 2.08, true, "starts inside the margin and leaves it"),
        (
            2.05,
            2.04,
            false,
            "starts inside the margin and goes deeper",
        ),
        (2.05, 2.05, true, "stays where it started inside"),
    ];
    for (before, after, keeps, what) in cases {
        assert_eq!(
            f.keeps_barriers(&pair(before), &pair(after)),
            keeps,
            "pair {what}"
        );
    }
    let disc = disc_problem();
    let mut f = SafetyFilter::new(disc.as_ref(), FilterOptions::default()).expect("filter");
    let cases = [
        (-3.0, -2.1, true, "stays outside"),
        (-3.0, -2.0, false, "crosses the barrier"),
        (-2.03, -2.04, true, "starts inside the margin and leaves it"),
        (
            -2.03,
            -2.02,
            false,
            "starts inside the margin and goes deeper",
        ),
    ];
    for (before, after, keeps, what) in cases {
        assert_eq!(
            f.keeps_barriers(&[before, 0.0], &[after, 0.0]),
            keeps,
            "disc {what}"
        );
    }
}

#[test]
fn least_h_bounds_every_barrier_and_cannot_break_is_never_wrong() {
    let (mut spared, mut broken) = (0, 0);
    for (count, dim) in [(20, 2), (70, 2), (64, 3)] {
        let p = cloud_problem(count, dim, true);
        let mut f = SafetyFilter::new(p.as_ref(), FilterOptions::default()).expect("filter");
        let mut brute = f.clone().with_pair_search(PairSearch::AllPairs);
        // The filter's states of the search test, and crowded clouds whose programs tie every
        // agent into one group of thousands of rows.
        let mut states = lattices(count, dim, 11 + count as u64);
        states.extend(clouds(count, dim, 5 + count as u64));
        // And the same moving as one (the pairs' limit from the velocities' spread).
        states.extend(moving_as_one(&states, dim, [40.0, -25.0, 10.0]));
        for (name, x, u) in states {
            let mut filtered = u.clone();
            f.filter(0.0, &x, &mut filtered);
            let least_h = f.least_h();
            // Every barrier, however far: its least h is at least the bound.
            load_positions(&mut brute, &x);
            brute.collect_barriers(Limits::ALL);
            let truth = brute
                .barriers
                .iter()
                .map(|b| b.h)
                .fold(f64::INFINITY, f64::min);
            assert!(least_h <= truth, "{name}: bound {least_h}, least h {truth}");
            let mut rng = Lcg(7 + count as u64);
            for scale in [1e-4f32, 1e-2, 0.1, 0.5, 3.0] {
                let after: Vec<f32> = x
                    .iter()
                    .map(|&v| v + scale * (2.0 * rng.next() - 1.0))
                    .collect();
                let keeps = f.keeps_barriers(&x, &after);
                if f.cannot_break(&x, &after, least_h) {
                    assert!(keeps, "{name}, displacement {scale}: spared but broken");
                    spared += 1;
                }
                broken += usize::from(!keeps);
            }
        }
    }
    // Both branches were met: searches spared, and steps that do break a barrier.
    assert!(spared > 0 && broken > 0, "spared {spared}, broken {broken}");
}

/// The obstacles' pre-test: where it says an agent is farther than `reach`, the signed distance
/// is at least `reach` (so the barrier it skips would have been left out: h ≥ limit), on points
/// drawn around a ball and a box unbounded along one axis, those exactly at `reach` included;
/// and it does skip the points well beyond.
#[test]
fn the_obstacles_pre_test_skips_only_agents_beyond_the_reach() {
    use crate::problem::geometry::{AxisBox, Ball};
    let regions = [
        HardRegion::Ball(Ball {
            centre: vec![0.5, -1.0, 2.0],
            radius: 1.5,
        }),
        HardRegion::Box(AxisBox {
            lo: [-1.0, f32::NEG_INFINITY, 0.0],
            hi: [1.0, f32::INFINITY, 0.5],
        }),
    ];
    let mut rng = Lcg(5);
    let (mut skipped, mut far_kept) = (0, 0);
    for region in &regions {
        for reach in [0.0, 0.05, 0.3, 2.0] {
            for n in 0..4000 {
                let p: Vec<f64> = (0..3).map(|_| 8.0 * (rng.next() as f64 - 0.5)).collect();
                // Every fourth point exactly at `reach` from a face or the sphere, along an axis.
                let p = if n % 4 == 0 {
                    match region {
                        HardRegion::Ball(b) => {
                            vec![b.centre[0] as f64 + b.radius as f64 + reach, -1.0, 2.0]
                        }
                        HardRegion::Box(b) => vec![b.hi[0] as f64 + reach, p[1], 0.25],
                    }
                } else {
                    p
                };
                let (sd, _) = signed_distance(region, &p).expect("finite faces");
                if surely_farther(region, &p, reach) {
                    skipped += 1;
                    assert!(sd >= reach, "{region:?} at {p:?}: sd {sd} < reach {reach}");
                } else if sd > 2.0 * reach + 1e-6 {
                    far_kept += 1;
                }
            }
        }
    }
    assert!(skipped > 10_000, "the pre-test skipped {skipped}");
    assert_eq!(
        far_kept, 0,
        "points beyond twice the reach left to the exact test"
    );
}

/// `states` with `common` added to every agent's control (`dim` entries an agent): for point
/// agents ż = u, the same cloud moving as one at that velocity besides its own.
fn moving_as_one(
    states: &[(String, Vec<f32>, Vec<f32>)],
    dim: usize,
    common: [f32; 3],
) -> Vec<(String, Vec<f32>, Vec<f32>)> {
    states
        .iter()
        .map(|(name, x, u)| {
            let u = u.iter().enumerate().map(|(e, &v)| v + common[e % dim]);
            (
                format!("{name} moving at {common:?}"),
                x.clone(),
                u.collect(),
            )
        })
        .collect()
}

#[test]
fn a_swarm_moving_as_one_is_searched_by_its_relative_velocities() {
    // A common velocity added to every agent changes no pair's ḣ: the pairs' search limit
    // (from the velocities' spread) is the same whichever fast common velocity the cloud
    // moves at, while a limit from the fastest agent's speed would take in nearly every pair.
    // The filtered control is still the one of the filter that collects every barrier, bit
    // for bit, by every search (the obstacle's barriers do see the common velocity).
    let (one, other) = ([40.0f32, -25.0, 10.0], [-30.0f32, 45.0, -5.0]);
    for (count, dim) in [(20, 2), (70, 2), (64, 3)] {
        let p = cloud_problem(count, dim, true);
        let base = SafetyFilter::new(p.as_ref(), FilterOptions::default()).expect("filter");
        let mut everything = base.clone().with_pair_search(PairSearch::AllPairs);
        everything.unpruned = true;
        let mut still = lattices(count, dim, 11 + count as u64);
        still.extend(clouds(count, dim, 5 + count as u64));
        let (moving, moving_otherwise) = (
            moving_as_one(&still, dim, one),
            moving_as_one(&still, dim, other),
        );
        for search in [PairSearch::AllPairs, PairSearch::Grid, PairSearch::Auto] {
            let mut f = base.clone().with_pair_search(search);
            let mut g = base.clone().with_pair_search(search);
            for ((name, x, u), (_, _, u_other)) in moving.iter().zip(&moving_otherwise) {
                let what = format!("{count} agents, {dim}D, {name}, {search:?}");
                for control in [u, u_other] {
                    filters_alike(&mut f, &mut everything, x, control, &what);
                }
                // The pairs looked at before the program: as many at either velocity.
                let pairs = |f: &SafetyFilter| f.barriers.iter().filter(|b| b.j.is_some()).count();
                load_positions(&mut f, x);
                load_positions(&mut g, x);
                let system = Arc::clone(&f.system);
                for (filter, control) in [(&mut f, u), (&mut g, u_other)] {
                    HostClosedLoop::velocity(
                        system.as_ref(),
                        0.25,
                        x,
                        control,
                        &mut filter.velocity,
                    );
                    let limits = filter.search_limits();
                    filter.collect_barriers(limits);
                }
                assert_eq!(pairs(&f), pairs(&g), "{what}: the pairs searched");
                let all = count * (count - 1) / 2;
                // The lattice's own speeds of about 3 leave most pairs out.
                if name.starts_with("lattice moving") {
                    assert!(2 * pairs(&f) < all, "{what}: {} of {all} pairs", pairs(&f));
                }
            }
        }
    }
}

#[test]
fn the_spread_bounds_every_difference_and_is_about_the_box_centre() {
    let mut rng = Lcg(3);
    for dim in [1, 2, 3] {
        for n in [1usize, 2, 7, 40] {
            let shift = [100.0, -50.0, 3.0];
            let v: Vec<[f64; 3]> = (0..n)
                .map(|_| {
                    let mut a = [0.0; 3];
                    for (k, ak) in a[..dim].iter_mut().enumerate() {
                        *ak = shift[k] + 4.0 * (rng.next() as f64 - 0.5);
                    }
                    a
                })
                .collect();
            let s = spread_and_fastest(dim, v.iter().copied());
            let mut widest = 0.0f64;
            for a in &v {
                for b in &v {
                    let d: f64 = (0..dim).map(|k| (a[k] - b[k]).powi(2)).sum::<f64>().sqrt();
                    widest = widest.max(d);
                }
            }
            // |v_i − v_j| ≤ 2S, and S is no more than the box's half diagonal (< √dim · 2).
            assert!(
                widest <= 2.0 * s.half_difference() * (1.0 + 1e-12),
                "{dim}D, {n}: {widest} > 2 · {s:?}"
            );
            assert!(s.spread <= (dim as f64).sqrt() * 2.0, "{dim}D, {n}: {s:?}");
            let fastest = v
                .iter()
                .map(|a| (0..dim).map(|k| a[k] * a[k]).sum::<f64>().sqrt())
                .fold(0.0, f64::max);
            assert_eq!(s.fastest, fastest, "{dim}D, {n}");
            if n == 1 {
                assert_eq!(s.spread, 0.0);
            }
        }
    }
    let none = spread_and_fastest(2, std::iter::empty());
    assert_eq!((none.spread, none.fastest), (0.0, 0.0));
    let bad = spread_and_fastest(2, [[0.0, 1.0, 0.0], [f64::NAN, 0.0, 0.0]].into_iter());
    assert_eq!((bad.spread, bad.fastest), (f64::INFINITY, f64::INFINITY));
}
