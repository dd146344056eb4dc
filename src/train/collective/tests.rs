use std::sync::{Arc, Barrier, Mutex};

use super::*;

/// A job of `k` ranks as threads of this process, exchanging through shared slots.
struct Exchange {
    barrier: Barrier,
    f32s: Mutex<Vec<Vec<f32>>>,
    f64s: Mutex<Vec<Vec<f64>>>,
}

/// One rank of a job of threads ([`on_ranks`]).
pub(crate) struct ThreadRanks {
    rank: usize,
    size: usize,
    exchange: Arc<Exchange>,
}

impl ThreadRanks {
    /// Another handle on the same rank, to be owned (by a trainer).
    pub(crate) fn handle(&self) -> ThreadRanks {
        ThreadRanks {
            rank: self.rank,
            size: self.size,
            exchange: self.exchange.clone(),
        }
    }

    /// Posts `send` as this rank's, waits for every rank's, reads, and waits again so that no
    /// rank overwrites a slot another is still reading.
    fn exchange<T: Clone>(
        &self,
        slots: &Mutex<Vec<Vec<T>>>,
        send: &[T],
        read: impl FnOnce(&[Vec<T>]),
    ) {
        slots.lock().expect("slots")[self.rank] = send.to_vec();
        self.exchange.barrier.wait();
        read(&slots.lock().expect("slots"));
        self.exchange.barrier.wait();
    }
}

impl Collective for ThreadRanks {
    fn rank(&self) -> usize {
        self.rank
    }

    fn size(&self) -> usize {
        self.size
    }

    fn all_to_all(&self, send: &[f32], recv: &mut [f32]) {
        let block = send.len() / self.size;
        let me = self.rank;
        self.exchange(&self.exchange.f32s, send, |all| {
            for (j, theirs) in all.iter().enumerate() {
                recv[j * block..(j + 1) * block]
                    .copy_from_slice(&theirs[me * block..(me + 1) * block]);
            }
        });
    }

    fn all_gather(&self, send: &[f32], recv: &mut [f32]) {
        self.exchange(&self.exchange.f32s, send, |all| {
            recv.copy_from_slice(&all.concat());
        });
    }

    fn all_gather_f64(&self, send: &[f64], recv: &mut [f64]) {
        self.exchange(&self.exchange.f64s, send, |all| {
            recv.copy_from_slice(&all.concat());
        });
    }
}

/// `job(rank)` on each of `k` ranks (threads), the results in rank order.
pub(crate) fn on_ranks<T: Send>(k: usize, job: impl Fn(&ThreadRanks) -> T + Sync) -> Vec<T> {
    let exchange = Arc::new(Exchange {
        barrier: Barrier::new(k),
        f32s: Mutex::new(vec![Vec::new(); k]),
        f64s: Mutex::new(vec![Vec::new(); k]),
    });
    std::thread::scope(|scope| {
        let handles: Vec<_> = (0..k)
            .map(|rank| {
                let ranks = ThreadRanks {
                    rank,
                    size: k,
                    exchange: exchange.clone(),
                };
                let job = &job;
                // Each rank's kernels serial, as the shards of one process run them: ranks
                // stand for processes, each with a pool of its own. The job must not share
                // autodiff leaves between ranks (see data_parallel's rank test: burn's graph
                // merge across threads can deadlock).
                scope.spawn(move || crate::ops::serially(|| job(&ranks)))
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("a rank panicked"))
            .collect()
    })
}

/// Values whose sum depends on the order of the additions in float32.
fn values_of(rank: usize, n: usize) -> Vec<f32> {
    (0..n)
        .map(|i| ((i * 7 + rank * 13) % 11) as f32 * 10f32.powi((rank % 3) as i32 * 4 - 4) + 0.1)
        .collect()
}

#[test]
fn the_sum_is_the_left_fold_in_rank_order_bit_for_bit_on_every_rank() {
    for k in 1..=5 {
        // Lengths below, at and above a multiple of k (the last block is padded).
        for n in [1usize, 4, 5, 17, 64] {
            let mut expected = values_of(0, n);
            for r in 1..k {
                for (a, b) in expected.iter_mut().zip(values_of(r, n)) {
                    *a += b;
                }
            }
            let sums = on_ranks(k, |ranks| {
                let mut v = values_of(ranks.rank(), n);
                sum_in_rank_order(ranks, &mut v);
                v
            });
            for (rank, sum) in sums.iter().enumerate() {
                let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(sum), bits(&expected), "k = {k}, n = {n}, rank {rank}");
            }
        }
    }
}

#[test]
fn gather_any_and_broadcast_agree_on_every_rank() {
    let seen = on_ranks(3, |ranks| {
        let r = ranks.rank();
        (
            gather_f64(ranks, &[r as f64, -(r as f64)]),
            any(ranks, r == 2),
            any(ranks, false),
            broadcast_f64(ranks, &[r as f64 + 0.5]),
        )
    });
    for (gathered, some, none, root) in seen {
        assert_eq!(
            gathered,
            vec![vec![0.0, -0.0], vec![1.0, -1.0], vec![2.0, -2.0]]
        );
        assert!(some);
        assert!(!none);
        assert_eq!(root, vec![0.5]);
    }
}
