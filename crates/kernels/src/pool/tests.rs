use super::*;
use std::sync::atomic::AtomicUsize;

#[test]
fn every_task_runs_once() {
    for tasks in [0usize, 1, 2, 3, 17] {
        let counts: Vec<AtomicUsize> = (0..tasks).map(|_| AtomicUsize::new(0)).collect();
        for _ in 0..50 {
            run(Parallelism::Pool, tasks, &|i| {
                counts[i].fetch_add(1, Ordering::Relaxed);
            });
        }
        for (i, c) in counts.iter().enumerate() {
            assert_eq!(c.load(Ordering::Relaxed), 50, "task {i} of {tasks}");
        }
    }
}

#[test]
fn concurrent_callers_and_panics() {
    let handles: Vec<_> = (0..4)
        .map(|_| {
            std::thread::spawn(|| {
                let sum = AtomicUsize::new(0);
                for _ in 0..200 {
                    run(Parallelism::Pool, 3, &|i| {
                        sum.fetch_add(i + 1, Ordering::Relaxed);
                    });
                }
                sum.load(Ordering::Relaxed)
            })
        })
        .collect();
    for h in handles {
        assert_eq!(h.join().expect("no panic"), 200 * 6);
    }
    let result = std::panic::catch_unwind(|| {
        run(Parallelism::Pool, 2, &|i| assert!(i != 1, "task 1 fails"))
    });
    assert!(result.is_err());
    // The workers survive a panicking task.
    let sum = AtomicUsize::new(0);
    run(Parallelism::Pool, 2, &|i| {
        sum.fetch_add(i + 1, Ordering::Relaxed);
    });
    assert_eq!(sum.load(Ordering::Relaxed), 3);
}

/// Serial runs every task on the calling thread, in order; the pool runs each once whatever
/// the thread count.
#[test]
fn serial_runs_in_order_on_the_caller() {
    let caller = std::thread::current().id();
    let seen = std::sync::Mutex::new(Vec::new());
    run(Parallelism::Serial, 5, &|i| {
        assert_eq!(
            std::thread::current().id(),
            caller,
            "task {i} ran elsewhere"
        );
        seen.lock().expect("not poisoned").push(i);
    });
    assert_eq!(*seen.lock().expect("not poisoned"), vec![0, 1, 2, 3, 4]);
    assert_eq!(Parallelism::Serial.threads(), 1);
    assert_eq!(Parallelism::Pool.threads(), cores());
    assert!((1..=MAX_THREADS).contains(&cores()));
}

/// The thread's CPU clock moves forward while the thread works.
#[test]
fn thread_cpu_clock_advances() {
    let Some(before) = thread_cpu_seconds() else {
        eprintln!("skipped: this platform has no per-thread CPU clock");
        return;
    };
    let mut x = 0u64;
    while thread_cpu_seconds().is_some_and(|t| t - before < 0.01) {
        x = x.wrapping_mul(6364136223846793005).wrapping_add(1);
    }
    std::hint::black_box(x);
    assert!(thread_cpu_seconds().expect("clock") >= before + 0.01);
}
