//! The host kernel of Q and W against the tensor formulas (themselves tested against hand values
//! and a double loop in `tests/`), for every obstacle kind and agent dimension: values in both
//! modes, and the hand-derived derivative against burn's autodiff of the formulas, on states that
//! put agents inside, near and outside the obstacles and pairs on both sides of each cut-off.

use std::sync::Arc;

use burn::tensor::{Device, Tensor};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::*;
use crate::problem::interaction::{PairInteraction, pair_interaction, pairwise_square_distances};
use crate::problem::obstacles::ObstacleTerm;
use crate::problem::tests::named;
use crate::problem::{Mode, MultiAgent, Problem};
use crate::tensor_io::{matrix, values};

fn device() -> Device {
    #[allow(deprecated)]
    Device::ndarray()
}

/// A scenario and the box its agents are sampled in (covering its obstacles).
fn cases() -> Vec<(MultiAgent, [[f32; 2]; 3])> {
    vec![
        (named("corridor"), [[-3.0, 3.0], [-0.8, 0.8], [0.0, 0.0]]),
        (named("swap2"), [[-3.5, 3.5], [-6.5, 7.0], [0.0, 0.0]]),
        (named("swarm50"), [[-3.0, 5.0], [-1.5, 1.5], [0.0, 8.0]]),
    ]
}

/// `n` states of `problem`: agents spread over `region`, some pairs placed at distances
/// straddling the cut-offs of both modes.
fn states(problem: &MultiAgent, region: [[f32; 2]; 3], n: usize, seed: u64) -> Vec<f32> {
    let lay = problem.layout();
    let s = problem.scenario();
    let cut = s.interaction.expect("W");
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut z = Vec::with_capacity(n * lay.state_dim());
    for _ in 0..n {
        let mut x: Vec<f32> = (0..lay.count)
            .flat_map(|_| {
                (0..lay.dim)
                    .map(|k| rng.random_range(region[k][0]..=region[k][1]))
                    .collect::<Vec<f32>>()
            })
            .collect();
        // Agent 2a+1 next to agent 2a, at a distance around one of the cut-offs.
        for a in (0..lay.count.saturating_sub(1)).step_by(2).take(10) {
            let c = if rng.random::<bool>() {
                cut.cutoff(Mode::Eval, s.radius)
            } else {
                cut.cutoff(Mode::Train, s.radius)
            };
            let dist = c * rng.random_range(0.9..1.1f32);
            let dir: Vec<f32> = (0..lay.dim).map(|_| rng.random_range(-1.0..1.0)).collect();
            let norm = dir.iter().map(|v| v * v).sum::<f32>().sqrt().max(1e-3);
            for k in 0..lay.dim {
                x[(a + 1) * lay.dim + k] = x[a * lay.dim + k] + dist * dir[k] / norm;
            }
        }
        z.extend(x);
    }
    z
}

/// The host penalties of Q and W of a mode with their names.
fn terms(p: &MultiAgent, mode: Mode) -> Vec<(Arc<dyn SamplePenalty>, &'static str)> {
    let s = p.scenario();
    let obstacles = s
        .obstacles
        .iter()
        .map(|o| o.build(s.agent_dim, s.radius))
        .collect();
    vec![
        (
            Arc::new(ObstacleTerm {
                layout: p.layout(),
                obstacles,
                mode,
            }),
            "Q",
        ),
        (
            Arc::new(PairInteraction {
                layout: p.layout(),
                radius: s.radius,
                cutoff: s.interaction.expect("W").cutoff(mode, s.radius),
            }),
            "W",
        ),
    ]
}

/// The tensor formula of a penalty, `[n, d]` → `[n, 1]`.
fn formula(p: &MultiAgent, name: &str, z: Tensor<2>, mode: Mode) -> Tensor<2> {
    let s = p.scenario();
    match name {
        "W" => pair_interaction(
            p.layout().positions(z),
            s.radius,
            s.interaction.expect("W").cutoff(mode, s.radius),
        ),
        _ => ObstacleTerm {
            layout: p.layout(),
            obstacles: s
                .obstacles
                .iter()
                .map(|o| o.build(s.agent_dim, s.radius))
                .collect(),
            mode,
        }
        .formula(z),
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
    // Without agents inside the obstacles and pairs within the cut-offs the tests below prove
    // little.
    for (p, region) in cases() {
        let n = 64;
        let z = states(&p, region, n, 1);
        let d = p.state_dim();
        for mode in [Mode::Train, Mode::Eval] {
            let (q, _) = penalty(terms(&p, mode)[0].0.as_ref(), &z, false);
            let hit = q.iter().filter(|&&v| v > 0.0).count();
            assert!(
                hit > n / 4,
                "{}: {hit} of {n} samples meet an obstacle",
                p.name()
            );
        }
        let lay = p.layout();
        let d2 = values(pairwise_square_distances(
            matrix(z, n, d, &device()).reshape([n, lay.count, lay.dim]),
        ));
        let s = p.scenario();
        let cut = s.interaction.expect("W");
        for c in [
            cut.cutoff(Mode::Eval, s.radius),
            cut.cutoff(Mode::Train, s.radius),
        ] {
            let below = d2.iter().filter(|&&v| v > 0.0 && v < c * c).count();
            let above = d2
                .iter()
                .filter(|&&v| v >= c * c && v < 1.44 * c * c)
                .count();
            assert!(
                below > 8 && above > 8,
                "{} cut-off {c}: {below} below, {above} just above",
                p.name()
            );
        }
    }
}

#[test]
fn kernel_values_match_the_tensor_formulas() {
    let n = 64;
    for (p, region) in cases() {
        let z = states(&p, region, n, 2);
        let d = p.state_dim();
        for mode in [Mode::Train, Mode::Eval] {
            for (term, name) in terms(&p, mode) {
                let what = format!("{} {name} {mode:?}", p.name());
                let (kernel, _) = penalty(term.as_ref(), &z, false);
                let want = values(formula(&p, name, matrix(z.clone(), n, d, &device()), mode));
                assert_close(&kernel, &want, 1e-5, &what);
                // The same through the tensor operation, on the plain device.
                let op = values(host_penalty(matrix(z.clone(), n, d, &device()), term));
                assert_close(&op, &want, 1e-5, &format!("{what} (operation)"));
            }
        }
    }
}

#[test]
fn kernel_derivative_matches_autodiff_of_the_tensor_formulas() {
    let ad = device().autodiff();
    let n = 48;
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let weights: Vec<f32> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
    for (p, region) in cases() {
        let z = states(&p, region, n, 3);
        let d = p.state_dim();
        for mode in [Mode::Train, Mode::Eval] {
            for (term, name) in terms(&p, mode) {
                let grad_of = |through_kernel: bool| {
                    let zt = matrix(z.clone(), n, d, &ad).require_grad();
                    let q = if through_kernel {
                        host_penalty(zt.clone(), term.clone())
                    } else {
                        formula(&p, name, zt.clone(), mode)
                    };
                    // Plus a term that keeps z in the graph when the penalty has no derivative.
                    let j = (q * matrix(weights.clone(), n, 1, &ad)).sum() + zt.clone().sum();
                    let grads = j.backward();
                    values(zt.grad(&grads).expect("z gradient"))
                };
                let (kernel, formula) = (grad_of(true), grad_of(false));
                let what = format!("∂{name}/∂z {} {mode:?}", p.name());
                assert!(
                    kernel.iter().any(|&g| (g - 1.0).abs() > 1e-3) || mode == Mode::Eval,
                    "{what}: the derivative is never non-zero"
                );
                assert_close(&kernel, &formula, 2e-4, &what);
            }
        }
    }
}

/// Q of every obstacle kind across a block of states (the hills in vector lanes) against the
/// same penalty state by state, bit for bit: a corridor and a swarm batch, the hills also in
/// space, with a row count that leaves a partial block.
#[test]
fn samples_across_a_block_match_one_state_at_a_time_bit_for_bit() {
    use crate::problem::geometry::AgentLayout;
    use crate::problem::obstacles::gaussian_hills::GaussianHills;
    let hills_in_space: Arc<dyn SamplePenalty> = Arc::new(ObstacleTerm {
        layout: AgentLayout {
            count: 4,
            dim: 3,
            stride: 3,
        },
        obstacles: vec![Arc::new(GaussianHills::new(
            &[
                vec![0.5, -0.5, 1.0],
                vec![-1.0, 0.0, 0.5],
                vec![0.0, 1.0, -0.5],
            ],
            &[0.3, 0.5, 0.2],
        ))],
        mode: Mode::Train,
    });
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let space_states: Vec<f32> = (0..150 * 12)
        .map(|_| rng.random_range(-1.5..1.5f32))
        .collect();
    let mut kinds = vec![(hills_in_space, space_states, "hills in space")];
    for (p, region) in cases() {
        for mode in [Mode::Train, Mode::Eval] {
            for (kind, name) in terms(&p, mode) {
                kinds.push((kind, states(&p, region, 150, 3), name));
            }
        }
    }
    for (kind, z, name) in kinds {
        let d = kind.state_dim();
        let n = z.len() / d;
        let mut want = vec![0.0f32; n];
        let mut want_grad = vec![0.0f32; n * d];
        for s in 0..n {
            let g = &mut want_grad[s * d..(s + 1) * d];
            want[s] = kind.sample(&z[s * d..(s + 1) * d], Some(g));
        }
        let mut got = vec![f32::NAN; n];
        let mut got_grad = vec![0.0f32; n * d];
        kind.samples(&z, &mut got, Some(&mut got_grad));
        let mut values_only = vec![f32::NAN; n];
        kind.samples(&z, &mut values_only, None);
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&got), bits(&want), "{name}: values");
        assert_eq!(
            bits(&values_only),
            bits(&want),
            "{name}: values without derivative"
        );
        assert_eq!(bits(&got_grad), bits(&want_grad), "{name}: derivative");
    }
}
