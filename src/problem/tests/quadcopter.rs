//! The quadcopter scenarios (SPEC §5.3): the shipped `singlequad` against the reference's
//! `initProb.py` and `Quadcopter.py`, and quadcopter agents in a user's scenario.

use burn::tensor::Device;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::named;
use crate::config::RunConfig;
use crate::problem::dynamics::quadcopter::{GRAVITY, MASS, Quadcopter};
use crate::problem::{Mode, Problem, build_problem};
use crate::tensor_io::{matrix, values};

fn device() -> Device {
    #[allow(deprecated)]
    Device::ndarray()
}

#[test]
fn singlequad_is_the_references_problem() {
    let p = named("singlequad");
    assert_eq!((p.state_dim(), p.control_dim()), (12, 4));
    let mut x0 = [0.0f32; 12];
    x0[..3].copy_from_slice(&[-1.5; 3]);
    let mut y = [0.0f32; 12];
    y[..3].copy_from_slice(&[2.0; 3]);
    assert_eq!(p.initial_state(), x0);
    assert_eq!(p.target(), y);
    assert_eq!(p.multipliers().alpha, [5000.0, 0.0, 0.0]);
    assert_eq!(p.multipliers().beta, [0.1, 0.0, 0.0]);
    assert_eq!(p.initial_std(), 0.1);
    let g = p.geometry().expect("a geometry");
    assert_eq!((g.layout.count, g.layout.dim, g.layout.stride), (1, 3, 12));
    assert!(g.hard.is_empty());
    let z = matrix(x0.to_vec(), 1, 12, &device());
    assert!(p.obstacle(z.clone(), Mode::Eval).is_none());
    assert!(p.interaction(z, Mode::Eval).is_none());
}

/// ρ₀ spreads the position only: the reference pads x₀ + σ N(0, I₃) with nine zeros.
#[test]
fn initial_states_spread_the_position_only() {
    let p = named("singlequad");
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let xs = p.sample_initial_states(400, &mut rng, true);
    assert_eq!(xs.len(), 400 * 12);
    let mut var = 0.0f64;
    for s in xs.chunks_exact(12) {
        assert!(s[3..].iter().all(|&v| v == 0.0), "{s:?}");
        var += s[..3]
            .iter()
            .map(|&v| ((v + 1.5) as f64).powi(2))
            .sum::<f64>();
    }
    let std = (var / 1200.0).sqrt();
    assert!((std - 0.1).abs() < 0.01, "spread {std}");
}

/// The generic H = −p·f − L at u* is the reference's `calcLHQW` for one quadcopter, written out:
/// H = −(2 + u² + ¼|p_ω|²) − v·p_x − ω·p_angles − (u/m) f·p_v + g p₉ + ½|p_ω|²,
/// u = −(f·p_v)/(2m).
#[test]
fn singlequad_hamiltonian_is_the_reference_formula() {
    let dev = device();
    let p = named("singlequad");
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let n = 6;
    let random = |rng: &mut ChaCha8Rng| -> Vec<f32> {
        (0..n * 12)
            .map(|_| rng.random_range(-2.0..2.0f32))
            .collect()
    };
    let (x, q) = (random(&mut rng), random(&mut rng));
    let cl = p.closed_loop(
        0.4,
        matrix(x.clone(), n, 12, &dev),
        matrix(q.clone(), n, 12, &dev),
        Mode::Eval,
    );
    let (h, l) = (values(cl.hamiltonian), values(cl.running_cost));
    for s in 0..n {
        let (x, q) = (&x[s * 12..][..12], &q[s * 12..][..12]);
        let f = Quadcopter::thrust_axis(&x[3..6]);
        let fp = f[0] * q[6] + f[1] * q[7] + f[2] * q[8];
        let u = -fp / (2.0 * MASS);
        let sum_sqr: f32 = q[9..].iter().map(|v| v * v).sum();
        let want_l = 2.0 + u * u + 0.25 * sum_sqr;
        let dot = |a: &[f32], b: &[f32]| a.iter().zip(b).map(|(a, b)| a * b).sum::<f32>();
        let want_h = -want_l - dot(&x[6..9], &q[0..3]) - dot(&x[9..12], &q[3..6]) - (u / MASS) * fp
            + GRAVITY * q[8]
            + 0.5 * sum_sqr;
        assert!(
            (l[s] - want_l).abs() <= 1e-4 * want_l.abs(),
            "L {} vs {want_l}",
            l[s]
        );
        assert!(
            (h[s] - want_h).abs() <= 1e-4 * want_h.abs().max(1.0),
            "H {} vs {want_h}",
            h[s]
        );
    }
}

const QUADS: &str = r#"
[problem]
name = "two-quads"
agent_kind = "quadcopter"
agent_dim = 3
radius = 0.3
initial_std = 0.1
alpha = [100.0, 0.0, 50.0]
beta = [0.1, 0.0, 0.0]

[problem.agents]
starts = [[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0]]
targets = [[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]]

[[problem.shocks]]
name = "push"
time = 0.5
xi = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
      0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]

[model]
width = 8
depth = 2

[train]
iters = 10
n_train = 8
nt = 4
nt_val = 4
lr = 0.01
lr_freq = 10
sample_freq = 10
val_freq = 10
"#;

/// W of two quadcopters is the point agents' W of their positions: the other entries of the
/// state do not enter it.
#[test]
fn quadcopter_interaction_reads_the_positions() {
    let dev = device();
    let c = RunConfig::from_toml(QUADS, "<test>").expect("parses");
    let p = build_problem(&c.problem_spec()).expect("builds");
    assert_eq!((p.state_dim(), p.control_dim()), (24, 8));
    let mut x = vec![0.0f32; 24];
    x[..3].copy_from_slice(&[0.0, 0.0, 0.0]);
    x[12..15].copy_from_slice(&[0.4, 0.0, 0.0]);
    let w = |x: &[f32]| {
        values(
            p.interaction(matrix(x.to_vec(), 1, 24, &dev), Mode::Eval)
                .expect("W"),
        )[0]
    };
    let want = (-0.4f32 * 0.4 / (2.0 * 0.3 * 0.3)).exp();
    assert!((w(&x) - want).abs() < 1e-6, "{} vs {want}", w(&x));
    let mut moved = x.clone();
    for (i, v) in moved.iter_mut().enumerate() {
        if i % 12 >= 3 {
            *v = 0.7;
        }
    }
    assert_eq!(w(&moved), w(&x));
    // Beyond 2r = 0.6 apart, no interaction.
    x[12] = 0.61;
    assert_eq!(w(&x), 0.0);
}

#[test]
fn a_quadcopter_needs_three_coordinates() {
    let text = QUADS
        .replace("agent_dim = 3", "agent_dim = 2")
        .replace(
            "[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0]]",
            "[-1.0, 0.0], [1.0, 0.0]]",
        )
        .replace(
            "[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]]",
            "[1.0, 0.0], [-1.0, 0.0]]",
        );
    let err = RunConfig::from_toml(&text, "<test>")
        .err()
        .map(|e| e.to_string())
        .expect("agent_dim 2 is an error for quadcopters");
    assert!(
        err.contains("agent_dim") && err.contains("quadcopter"),
        "{err}"
    );
    // A shock of a quadcopter scenario moves the whole state: 12 entries per agent.
    let short = QUADS.replace(
        "      0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]",
        "]",
    );
    let err = RunConfig::from_toml(&short, "<test>")
        .err()
        .map(|e| e.to_string())
        .expect("a short ξ is an error");
    assert!(err.contains("xi") && err.contains("24"), "{err}");
}
