use super::*;
use crate::config::RunConfig;
use crate::problem::{build_problem, named_problem};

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
fn a_quadcopter_is_refused() {
    let p = named_problem("quad4").expect("quad4");
    let err = SafetyFilter::new(p.as_ref(), FilterOptions::default()).unwrap_err();
    assert!(err.to_string().contains("relative degree one"), "{err}");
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
