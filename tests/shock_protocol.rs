//! The shock protocol of SPEC §5.1 (`experiments::shock`) against plain rollouts: the first leg
//! is the n_t-grid rollout's first ⌊t_s n_t⌋ steps, the second a plain rollout over [t_s, 1]
//! with 1 + n_t − ⌊t_s n_t⌋ steps from z(t_s) + ξ; with ξ = 0 the two legs together are the
//! unshocked rollout up to the step-count difference of the second leg.

use burn::tensor::{Device, Tensor};
use neural_oc::device::device_by_name;
use neural_oc::experiments::shock::{Shock, shocked_rollout};
use neural_oc::problem::{Mode, named_problem};
use neural_oc::rollout::{RolloutOptions, rollout};
use neural_oc::tensor_io::{matrix, row, values};
use neural_oc::value_fn::{ValueFn, ValueFnConfig};

fn device() -> Device {
    device_by_name("ndarray").expect("ndarray is compiled in")
}

/// An untrained Φ for the corridor: the protocol's bookkeeping does not depend on training.
fn network() -> ValueFn {
    ValueFnConfig {
        d: 4,
        m: 16,
        n_th: 2,
    }
    .init(11, &device())
}

/// Two initial states around x₀, `[2, 4]`.
fn initial_states() -> Tensor<2> {
    matrix(
        vec![-2.0, -2.0, 2.0, -2.0, -1.7, -2.3, 2.2, -1.6],
        2,
        4,
        &device(),
    )
}

fn max_diff(a: Tensor<2>, b: Tensor<2>) -> f32 {
    values(a)
        .iter()
        .zip(values(b))
        .fold(0.0, |m, (x, y)| m.max((x - y).abs()))
}

#[test]
fn the_legs_are_plain_rollouts() {
    let (phi, problem) = (network(), named_problem("corridor").expect("corridor"));
    let nt = 50;
    let shock = Shock {
        time: 0.1,
        xi: vec![-0.2, -0.7, 0.0, -0.6],
    };
    assert_eq!(shock.steps_before(nt), 5);
    assert_eq!(shock.steps_after(nt), 46);
    let legs = shocked_rollout(
        &phi,
        problem.as_ref(),
        initial_states(),
        nt,
        &shock,
        Mode::Eval,
        true,
    );

    // First leg: the n_t = 50 rollout over [0, 1], its first five steps.
    let plain = rollout(
        &phi,
        problem.as_ref(),
        initial_states(),
        RolloutOptions::new(nt, Mode::Eval).recording(),
    );
    let plain_states = &plain.trajectory.as_ref().expect("recorded").states;
    let before = legs.before.trajectory.as_ref().expect("recorded");
    assert_eq!(before.states.len(), 6);
    for (k, z) in before.states.iter().enumerate() {
        let diff = max_diff(z.clone(), plain_states[k].clone());
        assert!(diff < 1e-6, "step {k}: {diff}");
        assert!((before.times[k] - k as f32 / nt as f32).abs() < 1e-6);
    }

    // Second leg: a plain rollout over [0.1, 1] with 46 steps from z(0.1) + ξ.
    let start = legs.before.final_state.clone() + row(&shock.xi, &device());
    let opts = RolloutOptions::new(46, Mode::Eval)
        .span(0.1, 1.0)
        .recording();
    let again = rollout(&phi, problem.as_ref(), start.clone(), opts);
    let after = legs.after.trajectory.as_ref().expect("recorded");
    assert_eq!(after.states.len(), 47);
    assert!(max_diff(after.states[0].clone(), start) < 1e-6);
    assert!(max_diff(legs.after.final_state.clone(), again.final_state.clone()) < 1e-6);
    let ours = legs.after.costs.summary(&problem.multipliers());
    let theirs = again.costs.summary(&problem.multipliers());
    assert_eq!(ours, theirs);
}

#[test]
fn a_zero_shock_splits_the_unshocked_rollout() {
    let (phi, problem) = (network(), named_problem("corridor").expect("corridor"));
    let nt = 50;
    let shock = Shock {
        time: 0.1,
        xi: vec![0.0; 4],
    };
    let legs = shocked_rollout(
        &phi,
        problem.as_ref(),
        initial_states(),
        nt,
        &shock,
        Mode::Eval,
        false,
    );
    let plain = rollout(
        &phi,
        problem.as_ref(),
        initial_states(),
        RolloutOptions::new(nt, Mode::Eval),
    );
    // With ξ = 0 the second leg continues the same path, on a grid of 46 instead of 45 steps:
    // the final states and the total ℓ agree up to RK4's discretisation error, which is far
    // below what a wrong shock time or a lost step would change.
    let diff = max_diff(legs.after.final_state.clone(), plain.final_state.clone());
    assert!(diff < 1e-4, "final states differ by {diff}");
    let m = problem.multipliers();
    let (a, b, p) = (
        legs.before.costs.summary(&m),
        legs.after.costs.summary(&m),
        plain.costs.summary(&m),
    );
    assert!(
        (a.l + b.l - p.l).abs() < 1e-4 * p.l,
        "{} + {} vs {}",
        a.l,
        b.l,
        p.l
    );
    assert!(
        (b.g - p.g).abs() < 1e-3 * p.g.max(1.0),
        "{} vs {}",
        b.g,
        p.g
    );
    // A shock applied one step late would not: the state after step 5 and after step 6 differ.
    let late = Shock {
        time: 0.12,
        xi: vec![0.0; 4],
    };
    assert_eq!(late.steps_before(nt), 6);
    let shifted = shocked_rollout(
        &phi,
        problem.as_ref(),
        initial_states(),
        nt,
        &late,
        Mode::Eval,
        false,
    );
    assert!(max_diff(shifted.before.final_state, legs.before.final_state) > 1e-2);
}
