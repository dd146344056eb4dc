//! The training batches and the validation set, drawn reproducibly from the seed.
//!
//! Batch b (used for iterations b·sample_freq + 1 … (b+1)·sample_freq) is drawn from its own RNG
//! stream, seeded by (seed, b); the validation set from a stream of its own. The RNG state of a
//! run is therefore (seed, iteration), and a resumed run draws exactly the batches the
//! uninterrupted run would have drawn.

use burn::tensor::{Device, Tensor};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::problem::Problem;
use crate::tensor_io::matrix;

/// The RNG stream of the validation set.
const VALIDATION_STREAM: u64 = u64::MAX;

/// The RNG stream of the certify phase's first pool of candidate starts; round k's is this
/// minus k − 1 (far from the training batches' streams 0, 1, 2, …).
const POOL_STREAM: u64 = u64::MAX - 1;

/// Which batch iteration `iteration` (1-based) trains on.
pub fn batch_index(iteration: usize, sample_freq: usize) -> u64 {
    ((iteration.max(1) - 1) / sample_freq) as u64
}

fn rng(seed: u64, stream: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(stream);
    rng
}

/// Training batch number `index`, `[n, d]`.
pub fn training_batch(
    problem: &dyn Problem,
    n: usize,
    seed: u64,
    index: u64,
    device: &Device,
) -> Tensor<2> {
    let mut rng = rng(seed, index);
    let values = problem.sample_initial_states(n, &mut rng, index == 0);
    matrix(values, n, problem.state_dim(), device)
}

/// The validation set, `[n, d]`.
pub fn validation_set(problem: &dyn Problem, n: usize, seed: u64, device: &Device) -> Tensor<2> {
    let mut rng = rng(seed, VALIDATION_STREAM);
    let values = problem.sample_initial_states(n, &mut rng, false);
    matrix(values, n, problem.state_dim(), device)
}

/// The pool of candidate starts from which certify round `round` (1-based) picks its hard
/// starts, `[n, d]`: draws from ρ₀ like a training batch, from a stream of their own.
pub fn certify_pool(
    problem: &dyn Problem,
    n: usize,
    seed: u64,
    round: usize,
    device: &Device,
) -> Tensor<2> {
    let mut rng = rng(seed, POOL_STREAM - (round.max(1) - 1) as u64);
    let values = problem.sample_initial_states(n, &mut rng, false);
    matrix(values, n, problem.state_dim(), device)
}
