//! The host kernels of Q and W against the tensor formulas of `swarm.rs` (themselves tested
//! against hand values and a double loop in `swarm_tests.rs`): values in both modes, and the
//! hand-derived derivative against burn's autodiff of the formulas, on states that put agents
//! inside, near and outside the boxes and pairs on both sides of each cut-off.

use burn::tensor::{Device, Tensor};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::*;
use crate::problem::Mode;
use crate::problem::swarm::{
    RADIUS, Swarm, obstacle_formula, pair_interaction, pairwise_square_distances,
};
use crate::tensor_io::{matrix, values};

fn device() -> Device {
    #[allow(deprecated)]
    Device::ndarray()
}

const D: usize = AGENTS * AGENT_DIM;

/// `n` swarm states: agents spread over the obstacles' region, some pairs placed at distances
/// straddling the cut-offs 2r and 3.2r.
fn states(n: usize, seed: u64) -> Vec<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut z = Vec::with_capacity(n * D);
    for _ in 0..n {
        let mut x: Vec<f32> = (0..AGENTS)
            .flat_map(|_| {
                [
                    rng.random_range(-3.0..5.0f32),
                    rng.random_range(-1.5..1.5f32),
                    rng.random_range(0.0..8.0f32),
                ]
            })
            .collect();
        // Agent 2a+1 next to agent 2a, at a distance around one of the cut-offs.
        for a in (0..AGENTS).step_by(2).take(10) {
            let c = if a % 4 == 0 { 2.0 } else { 3.2 } * RADIUS;
            let dist = c * rng.random_range(0.9..1.1f32);
            let dir: [f32; 3] = [rng.random(), rng.random(), rng.random()];
            let norm = dir.iter().map(|v| v * v).sum::<f32>().sqrt().max(1e-3);
            for k in 0..3 {
                x[(a + 1) * 3 + k] = x[a * 3 + k] + dist * dir[k] / norm;
            }
        }
        z.extend(x);
    }
    z
}

fn kinds(mode: Mode) -> [(Penalty, &'static str); 2] {
    let boxes = Swarm::obstacle_boxes(mode);
    let obstacle = match mode {
        Mode::Train => Penalty::ObstacleTrain(boxes),
        Mode::Eval => Penalty::ObstacleEval(boxes),
    };
    let cutoff = Swarm::interaction_cutoff(mode);
    [
        (obstacle, "Q"),
        (
            Penalty::Interaction {
                radius: RADIUS,
                cutoff,
            },
            "W",
        ),
    ]
}

/// The tensor formula of a penalty, `[n, D]` → `[n, 1]`.
fn formula(kind: Penalty, z: Tensor<2>, mode: Mode) -> Tensor<2> {
    let n = z.dims()[0];
    match kind {
        Penalty::Interaction { radius, cutoff } => {
            pair_interaction(z.reshape([n, AGENTS, AGENT_DIM]), radius, cutoff)
        }
        _ => obstacle_formula(z, mode),
    }
}

fn assert_close(got: &[f32], want: &[f32], rel: f32, what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: lengths");
    let scale = want.iter().fold(1e-6f32, |m, v| m.max(v.abs()));
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert!(
            (g - w).abs() <= rel * scale.max(w.abs()),
            "{what}[{i}]: kernel {g} vs formula {w} (scale {scale})"
        );
    }
}

#[test]
fn states_exercise_every_branch() {
    // Without agents inside the boxes and pairs within the cut-offs the tests below prove little.
    let z = states(64, 1);
    for mode in [Mode::Train, Mode::Eval] {
        let boxes = Swarm::obstacle_boxes(mode);
        let inside = z.chunks_exact(3).filter(|p| inside_any(&boxes, p)).count();
        assert!(inside > 100, "{inside} agents inside the boxes");
    }
    let d2 = values(pairwise_square_distances(
        matrix(z, 64, D, &device()).reshape([64, AGENTS, AGENT_DIM]),
    ));
    for c in [2.0 * RADIUS, 3.2 * RADIUS] {
        let below = d2.iter().filter(|&&v| v > 0.0 && v < c * c).count();
        let above = d2
            .iter()
            .filter(|&&v| v >= c * c && v < 1.44 * c * c)
            .count();
        assert!(
            below > 50 && above > 50,
            "cut-off {c}: {below} below, {above} just above"
        );
    }
}

#[test]
fn kernel_values_match_the_tensor_formulas() {
    let n = 64;
    let z = states(n, 2);
    for mode in [Mode::Train, Mode::Eval] {
        for (kind, name) in kinds(mode) {
            let (kernel, _) = penalty(kind, &z, false);
            let want = values(formula(kind, matrix(z.clone(), n, D, &device()), mode));
            assert_close(&kernel, &want, 1e-5, &format!("{name} {mode:?}"));
            // The same through the tensor operation, on the plain device.
            let op = values(swarm_penalty(matrix(z.clone(), n, D, &device()), kind));
            assert_close(&op, &want, 1e-5, &format!("{name} {mode:?} (operation)"));
        }
    }
}

#[test]
fn kernel_derivative_matches_autodiff_of_the_tensor_formulas() {
    let ad = device().autodiff();
    let n = 48;
    let z = states(n, 3);
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let weights: Vec<f32> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
    for mode in [Mode::Train, Mode::Eval] {
        for (kind, name) in kinds(mode) {
            let grad_of = |through_kernel: bool| {
                let zt = matrix(z.clone(), n, D, &ad).require_grad();
                let p = if through_kernel {
                    swarm_penalty(zt.clone(), kind)
                } else {
                    formula(kind, zt.clone(), mode)
                };
                // Plus a term that keeps z in the graph when the penalty has no derivative.
                let j = (p * matrix(weights.clone(), n, 1, &ad)).sum() + zt.clone().sum();
                let grads = j.backward();
                values(zt.grad(&grads).expect("z gradient"))
            };
            let (kernel, formula) = (grad_of(true), grad_of(false));
            assert!(
                kernel.iter().any(|&g| (g - 1.0).abs() > 1e-3) || mode == Mode::Eval,
                "{name} {mode:?}: the derivative is never non-zero"
            );
            assert_close(&kernel, &formula, 2e-4, &format!("∂{name}/∂z {mode:?}"));
        }
    }
}
