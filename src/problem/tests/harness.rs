//! One harness over every problem: every shipped scenario, the LQ oracle and the problem of
//! every config file in `configs/`. At random (t, x, p) the derived optimal control maximises
//! −p·f − L (its u-derivative, by burn's autodiff, vanishes at an interior u* and points out of
//! the box at a bounded one) and the Hamiltonian's
//! p-gradient is −f(t, x, u*) (central differences of H).

use std::path::Path;

use burn::tensor::{Device, Tensor};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::config::RunConfig;
use crate::problem::scenario::builtin;
use crate::problem::{Mode, Problem, named_problem};
use crate::tensor_io::{matrix, values};

fn device() -> Device {
    #[allow(deprecated)]
    Device::ndarray()
}

/// Every problem the tool ships: by name, and from each config file.
fn every_problem() -> Vec<(String, Box<dyn Problem>)> {
    let mut out: Vec<(String, Box<dyn Problem>)> = builtin::names()
        .into_iter()
        .chain(["lq"])
        .map(|n| {
            (
                n.to_string(),
                named_problem(n).expect("a shipped problem builds"),
            )
        })
        .collect();
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs");
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .expect("configs/")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    files.sort();
    assert!(!files.is_empty(), "no config in {}", dir.display());
    for f in files {
        let c = RunConfig::from_file(&f).unwrap_or_else(|e| panic!("{}: {e}", f.display()));
        let p = crate::problem::build_problem(&c.problem_spec()).expect("builds");
        out.push((f.display().to_string(), p));
    }
    out
}

/// States near x₀ (outside every obstacle) and random co-states, `[n, d]` each.
fn random_point(p: &dyn Problem, n: usize, rng: &mut ChaCha8Rng) -> (Vec<f32>, Vec<f32>) {
    let x0 = p.initial_state();
    let x: Vec<f32> = (0..n)
        .flat_map(|_| {
            x0.iter()
                .map(|&v| v + rng.random_range(-0.01..0.01f32))
                .collect::<Vec<_>>()
        })
        .collect();
    let q: Vec<f32> = (0..n * x0.len())
        .map(|_| rng.random_range(-2.0..2.0f32))
        .collect();
    (x, q)
}

#[test]
fn optimal_control_maximises_the_pre_hamiltonian() {
    let ad = device().autodiff();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for (what, p) in every_problem() {
        let (n, d) = (4, p.state_dim());
        let (x, q) = random_point(p.as_ref(), n, &mut rng);
        let t = rng.random_range(0.0..1.0f32);
        let (xt, pt) = (matrix(x, n, d, &ad), matrix(q, n, d, &ad));
        let u = p
            .feedback_control(t, xt.clone(), pt.clone())
            .detach()
            .require_grad();
        // −p·f(t, x, u) − L(t, x, u), summed over the batch.
        let f = p.dynamics(t, xt.clone(), u.clone());
        let (l, _, _) = p.running_cost(t, xt, u.clone(), Mode::Eval);
        let pre = (-(pt * f).sum_dim(1) - l).sum();
        let grads = pre.backward();
        let du = values(u.grad(&grads).expect("∂/∂u"));
        let scale = values(u.clone().abs().max())
            .first()
            .copied()
            .unwrap_or(1.0)
            .max(1.0);
        let uv = values(u.clone());
        let bounds = p.system().control_bounds();
        let c = p.control_dim();
        for (i, g) in du.iter().enumerate() {
            // On a bound the maximiser over the box has the derivative pointing outwards (KKT).
            let [lo, hi] = bounds.map_or([f32::NEG_INFINITY, f32::INFINITY], |b| b[i % c]);
            let tol = 1e-4 * scale;
            let ok = if uv[i] >= hi {
                *g >= -tol
            } else if uv[i] <= lo {
                *g <= tol
            } else {
                g.abs() <= tol
            };
            assert!(
                ok,
                "{what}: ∂(−p·f − L)/∂u[{i}] = {g} at u* = {} in [{lo}, {hi}]: not a maximiser",
                uv[i]
            );
        }
    }
}

#[test]
fn hamiltonian_gradient_is_minus_the_closed_loop_velocity() {
    let dev = device();
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let eps = 1e-2f32;
    for (what, p) in every_problem() {
        let (n, d) = (3, p.state_dim());
        let (x, q) = random_point(p.as_ref(), n, &mut rng);
        let t = rng.random_range(0.0..1.0f32);
        // H and which controls sit on a bound (a kink of H between p ± ε spoils the difference).
        let bounds = p.system().control_bounds();
        let c = p.control_dim();
        let h_at = |q: &[f32]| -> (Vec<f32>, Vec<bool>) {
            let cl = p.closed_loop(
                t,
                matrix(x.clone(), n, d, &dev),
                matrix(q.to_vec(), n, d, &dev),
                Mode::Eval,
            );
            let u = values(cl.control);
            let on_bound = u
                .iter()
                .enumerate()
                .map(|(i, &v)| bounds.is_some_and(|b| v <= b[i % c][0] || v >= b[i % c][1]))
                .collect();
            (values(cl.hamiltonian), on_bound)
        };
        let cl = p.closed_loop(
            t,
            matrix(x.clone(), n, d, &dev),
            matrix(q.clone(), n, d, &dev),
            Mode::Eval,
        );
        let f = values(cl.velocity);
        // Check a few coordinates of each sample (all of them for the small problems).
        let coords: Vec<usize> = if d <= 24 {
            (0..d).collect()
        } else {
            vec![0, 1, d / 2, d - 1]
        };
        for &j in &coords {
            let (mut up, mut down) = (q.clone(), q.clone());
            for s in 0..n {
                up[s * d + j] += eps;
                down[s * d + j] -= eps;
            }
            let ((hu, bu), (hd, bd)) = (h_at(&up), h_at(&down));
            for s in 0..n {
                if bu[s * c..][..c] != bd[s * c..][..c] {
                    continue;
                }
                let grad = (hu[s] - hd[s]) / (2.0 * eps);
                let want = -f[s * d + j];
                // Plus what f32's rounding of H itself leaves in the quotient: with d = 3000
                // (swarm1000) H sums thousands of terms.
                let rounding = 4.0 * f32::EPSILON * hu[s].abs().max(hd[s].abs()) / eps;
                assert!(
                    (grad - want).abs() <= 2e-3 * want.abs().max(1.0) + rounding,
                    "{what}: ∂H/∂p[{j}] = {grad} by differences, −f = {want} (sample {s})"
                );
            }
        }
    }
}

/// The generic H equals ½|p|² − α₂Q − α₃W for the ż = u problems (SPEC §2): those with d = c
/// and unit weights R = I (the quadcopters are checked by the first two tests only).
#[test]
fn hamiltonian_of_the_integrator_problems_is_the_spec_formula() {
    let dev = device();
    let mut rng = ChaCha8Rng::seed_from_u64(13);
    let mut checked = 0;
    for (what, p) in every_problem() {
        let sys = p.system();
        let unit = sys.control_weights().iter().all(|&r| r == 1.0);
        if !(unit && sys.control_dim() == sys.state_dim()) {
            continue;
        }
        checked += 1;
        let (n, d) = (3, p.state_dim());
        let (x, q) = random_point(p.as_ref(), n, &mut rng);
        let cl = p.closed_loop(
            0.5,
            matrix(x.clone(), n, d, &dev),
            matrix(q.clone(), n, d, &dev),
            Mode::Eval,
        );
        let a = p.multipliers().alpha;
        let zeros = || Tensor::<2>::zeros([n, 1], &dev);
        let qv = values(cl.obstacle.unwrap_or_else(zeros));
        let wv = values(cl.interaction.unwrap_or_else(zeros));
        let h = values(cl.hamiltonian);
        for s in 0..n {
            let half: f32 = q[s * d..(s + 1) * d].iter().map(|v| 0.5 * v * v).sum();
            let want = half - a[1] * qv[s] - a[2] * wv[s];
            assert!(
                (h[s] - want).abs() <= 1e-4 * want.abs().max(1.0),
                "{what}: H = {} but ½|p|² − α₂Q − α₃W = {want}",
                h[s]
            );
        }
    }
    assert!(checked >= 2, "only {checked} ż = u problems checked");
}
