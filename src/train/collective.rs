//! The processes of a data-parallel job (the ranks of an MPI job) as the training loop sees
//! them: a rank, a size, and the two data movements a step needs. The transport is not known
//! here; `src/distributed.rs` (the `mpi` feature) provides one over MPI, the tests one over
//! threads.
//!
//! Every rank draws the same batch from the run's seed, takes its slice of it and sums its
//! shards' gradients as in one process ([`super::data_parallel`]); the ranks' parts are then
//! added by [`sum_in_rank_order`], in rank order, on every rank, so that every rank holds the
//! same sum, the run does not depend on MPI's choice of reduction algorithm, and a run of K
//! ranks with one shard each is bit-identical to one process with K shards.

/// The ranks of a job. Every rank must make the same calls in the same order (collective
/// operations); a transport that fails ends the job (MPI's default error handler aborts).
pub trait Collective {
    /// This process's index in the job, `0 ≤ rank < size`.
    fn rank(&self) -> usize;

    /// The number of ranks.
    fn size(&self) -> usize;

    /// Block `j` of `send` (`send.len() / size` values) goes to rank `j`, and block `j` of
    /// `recv` (as long as `send`) comes from rank `j`.
    fn all_to_all(&self, send: &[f32], recv: &mut [f32]);

    /// Every rank's `send` (all of one length) in rank order into `recv` (`size` times as long).
    fn all_gather(&self, send: &[f32], recv: &mut [f32]);

    /// [`Collective::all_gather`] of `f64`s.
    fn all_gather_f64(&self, send: &[f64], recv: &mut [f64]);
}

/// Σ over the ranks of `values` (one length on every rank), added in rank order
/// (`((v₀ + v₁) + v₂) + …`, element by element), written back into `values` on every rank.
///
/// A reduce-scatter then an all-gather, each moving (K − 1)/K of the values per rank, as a ring
/// all-reduce does: rank r receives block r of every rank's values (an all-to-all), adds the
/// blocks in rank order, and the sums are gathered. An MPI reduction would move as much but
/// add in an order of its own choosing (docs/performance.md, "Over MPI").
pub fn sum_in_rank_order(ranks: &dyn Collective, values: &mut [f32]) {
    let k = ranks.size();
    if k <= 1 {
        return;
    }
    let n = values.len();
    let block = n.div_ceil(k);
    let mut send = vec![0.0f32; block * k];
    send[..n].copy_from_slice(values);
    let mut blocks = vec![0.0f32; block * k];
    ranks.all_to_all(&send, &mut blocks);
    let (mine, rest) = blocks.split_at_mut(block);
    for theirs in rest.chunks_exact(block) {
        for (a, b) in mine.iter_mut().zip(theirs) {
            *a += *b;
        }
    }
    ranks.all_gather(mine, &mut send);
    values.copy_from_slice(&send[..n]);
}

/// Each rank's `values` (one length on every rank), in rank order.
pub fn gather_f64(ranks: &dyn Collective, values: &[f64]) -> Vec<Vec<f64>> {
    let mut all = vec![0.0; values.len() * ranks.size()];
    ranks.all_gather_f64(values, &mut all);
    all.chunks_exact(values.len().max(1))
        .map(<[f64]>::to_vec)
        .collect()
}

/// Whether `flag` holds on any rank.
pub fn any(ranks: &dyn Collective, flag: bool) -> bool {
    gather_f64(ranks, &[f64::from(u8::from(flag))])
        .iter()
        .any(|v| v[0] != 0.0)
}

/// Rank 0's `values` on every rank (`values` is ignored elsewhere, but must be as long).
pub fn broadcast_f64(ranks: &dyn Collective, values: &[f64]) -> Vec<f64> {
    gather_f64(ranks, values).swap_remove(0)
}

#[cfg(test)]
pub(crate) mod tests;
