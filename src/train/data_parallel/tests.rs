use super::*;
use crate::problem::Mode;
use crate::problem::tests::named;
use crate::tensor_io::{matrix, values};
use crate::value_fn::ValueFnConfig;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Shards change only the order of float additions: the columns and every parameter's
/// gradient agree with the whole batch's to float32 rounding.
#[test]
fn sharded_steps_give_the_whole_batch_loss_and_gradients() {
    let device = crate::device::device_by_name("ndarray")
        .expect("ndarray is compiled in")
        .autodiff();
    let problem = named("corridor");
    let model = ValueFnConfig {
        d: 4,
        m: 16,
        n_th: 2,
    }
    .init(3, &device);
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let n = 150;
    let x = matrix(
        problem.sample_initial_states(n, &mut rng, false),
        n,
        4,
        &device,
    );
    let opts = RolloutOptions::new(5, Mode::Train);
    let mults = problem.multipliers();
    let ((whole, g1), _) =
        loss_gradients_over(&model, &problem, x.clone(), n, opts, &mults, 1, true);
    for (shards, side_by_side) in [(2, true), (3, true), (2, false)] {
        let over =
            |p: bool| loss_gradients_over(&model, &problem, x.clone(), n, opts, &mults, shards, p);
        let ((sum, gs), _) = over(side_by_side);
        for (a, b) in [
            (whole.loss, sum.loss),
            (whole.l, sum.l),
            (whole.g, sum.g),
            (whole.hjt, sum.hjt),
        ] {
            assert!(
                (a - b).abs() <= 1e-5 * a.abs(),
                "{shards} shards: {b} vs {a}"
            );
        }
        for p in model.params() {
            let a = values(g1.get::<2>(p.id).expect("a gradient"));
            let b = values(gs.get::<2>(p.id).expect("a gradient"));
            let scale = a.iter().fold(1e-12f32, |m, v| m.max(v.abs()));
            let worst = a
                .iter()
                .zip(&b)
                .fold(0.0f32, |m, (x, y)| m.max((x - y).abs()));
            assert!(
                worst <= 1e-4 * scale,
                "{shards} shards: gradient off by {worst} of {scale}"
            );
        }
    }
}

/// K ranks of one shard each (threads standing in for processes) give every rank the columns
/// and gradients of one process with K shards, bit for bit: the same rows, the same weights,
/// the same order of additions.
#[test]
fn ranks_of_one_shard_each_are_bit_identical_to_one_process_with_as_many_shards() {
    use crate::train::collective::tests::on_ranks;
    let device = crate::device::device_by_name("ndarray")
        .expect("ndarray is compiled in")
        .autodiff();
    let problem = named("corridor");
    let model = ValueFnConfig {
        d: 4,
        m: 16,
        n_th: 2,
    }
    .init(3, &device);
    let opts = RolloutOptions::new(5, Mode::Train);
    let mults = problem.multipliers();
    let bits = |g: &GradientsParams| -> Vec<Vec<u32>> {
        model
            .params()
            .map(|p| {
                let v = values(g.get::<2>(p.id).expect("a gradient"));
                v.iter().map(|x| x.to_bits()).collect()
            })
            .collect()
    };
    for k in [2usize, 3] {
        // One shard per rank: at most MIN_SHARD_ROWS rows (shard_count(n) is 1 below twice that).
        let n = k * MIN_SHARD_ROWS;
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let x = matrix(
            problem.sample_initial_states(n, &mut rng, false),
            n,
            4,
            &device,
        );
        let ((whole, g1), _) =
            loss_gradients_over(&model, &problem, x.clone(), n, opts, &mults, k, false);
        let expected = bits(&g1);
        // Each rank its own leaves, as each process of a job has (and as the shards of one
        // process have, `ValueFn::leaf_copy`): threads whose graphs share leaves make burn's
        // autodiff merge them across threads, and a backward on one thread (its graph's lock
        // held, waiting for the locator's) then deadlocks with a merge on another (the
        // locator's lock held, waiting for that graph's): burn-autodiff 0.22.1,
        // runtime/graph.rs, seen here as rank threads hanging. A rank of one thread runs its
        // kernels serially, as the one process's shards do.
        let per_rank = on_ranks(k, |ranks| {
            let own = model.leaf_copy();
            let (sum, grads, times) = crate::ops::serially(|| {
                loss_gradients(
                    &own,
                    &problem,
                    x.clone(),
                    opts,
                    &mults,
                    &mut ShardThreads::default(),
                    Some(ranks),
                )
            });
            assert!(times.compute_s > 0.0 && times.reduce_s >= 0.0);
            (columns(&sum), bits(&grads))
        });
        for (rank, (sum, grads)) in per_rank.into_iter().enumerate() {
            assert_eq!(
                sum.map(f64::to_bits),
                columns(&whole).map(f64::to_bits),
                "k = {k}, rank {rank}"
            );
            assert!(
                grads == expected,
                "k = {k}, rank {rank}: the gradients differ"
            );
        }
    }
}

#[test]
fn shards_cover_the_batch_once() {
    for n in [1usize, 63, 64, 127, 128, 1000, 1024] {
        for shards in 1..=4 {
            let mut next = 0;
            for i in 0..shards {
                let (a, b) = shard_rows(n, shards, i);
                assert_eq!(a, next);
                assert!(b >= a && b - a <= n / shards + 1);
                next = b;
            }
            assert_eq!(next, n);
        }
    }
    assert_eq!(shard_count(10, 2), 1);
    assert_eq!(
        (
            shard_count(128, 1),
            shard_count(128, 2),
            shard_count(1000, 3)
        ),
        (1, 2, 3)
    );
}

#[test]
fn contended_steps_in_a_row_make_the_next_ones_serial_until_the_retry() {
    let mut threads = ShardThreads::default();
    let even = [(0.040, Some(0.040)), (0.042, Some(0.041))];
    let uneven = [(0.080, Some(0.040)), (0.079, Some(0.041))];
    for _ in 0..WARM_UP {
        assert!(threads.side_by_side());
        threads.observe(&uneven);
    }
    assert!(threads.side_by_side(), "the warm-up is not judged");
    threads.observe(&even);
    assert!(
        threads.side_by_side(),
        "shards that had their cores stay side by side"
    );
    threads.observe(&[(0.080, None), (0.080, None)]);
    assert!(
        threads.side_by_side(),
        "without CPU times nothing is judged"
    );
    for _ in 0..CONTENDED_STEPS - 1 {
        threads.observe(&uneven);
        assert!(threads.side_by_side(), "too few contended steps");
    }
    threads.observe(&even);
    for _ in 0..CONTENDED_STEPS - 1 {
        threads.observe(&uneven);
        assert!(threads.side_by_side(), "not in a row");
    }
    threads.observe(&[(0.040, Some(0.040)), (0.081, Some(0.040))]);
    for _ in 0..RETRY_AFTER {
        assert!(!threads.side_by_side());
    }
    assert!(threads.side_by_side(), "then it tries again");
}
