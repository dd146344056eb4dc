//! A fork-join over the cores for the kernels, with workers that spin briefly between jobs.
//!
//! The kernel's jobs are short (tens to hundreds of microseconds per RK4 stage) and arrive
//! every few hundred microseconds, between the tensor operations of the rollout. A worker that
//! goes to sleep between them takes longer to wake up on a virtual machine (measured with rayon
//! on the 2-core developer machine: docs/performance.md, "Figures that were in code comments")
//! than the job itself, and then two threads are no faster than one. So each worker here spins for up to [`SPIN`] after a job
//! before it parks; during a training iteration it stays awake, and between runs it sleeps.
//! Only one caller uses the workers at a time; a concurrent caller runs its tasks itself.
//!
//! A busy machine must not turn that into a stall: when another process holds a core, a worker
//! may not run for a whole scheduler slice. So tasks are claimed from a shared counter (the
//! caller takes whatever no worker has started), a job that a worker has not yet entered is
//! withdrawn rather than waited for, and every wait yields the core after [`SPIN_HOT`] so a
//! worker and the caller sharing one core take turns instead of spinning against each other.

use std::cell::UnsafeCell;
use std::panic::{AssertUnwindSafe, catch_unwind, resume_unwind};
use std::sync::atomic::{AtomicBool, AtomicU8, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex, OnceLock, TryLockError};
use std::time::{Duration, Instant};

/// How long a worker waits for the next job, spinning and yielding, before it parks.
const SPIN: Duration = Duration::from_millis(2);
/// How long a wait spins on the CPU before it starts yielding the core between checks.
const SPIN_HOT: Duration = Duration::from_micros(50);

/// A slot's `state`: idle, or a posted job not yet entered, or a job being run.
const IDLE: u8 = 0;
const POSTED: u8 = 1;
const RUNNING: u8 = 2;
/// At most this many threads (the caller and the workers).
const MAX_THREADS: usize = 8;

/// A task of a job: called with the task index.
type Task<'a> = dyn Fn(usize) + Sync + 'a;

/// One worker's mailbox.
struct Slot {
    /// Bumped by the caller for each new job.
    posted: AtomicU64,
    /// Set by the worker to the job's number when it has finished it.
    finished: AtomicU64,
    /// Whether the task panicked.
    panicked: AtomicBool,
    /// [`IDLE`], [`POSTED`] (the caller may still withdraw it) or [`RUNNING`].
    state: AtomicU8,
    /// The current job: the task and the job's counter of claimed task indices.
    job: UnsafeCell<Option<(*const Task<'static>, *const AtomicUsize, usize)>>,
    /// Where a parked worker waits.
    lock: Mutex<()>,
    wake: Condvar,
}

// SAFETY: `job` is written by the caller only while the worker is idle (before `posted` is
// bumped, after `finished` caught up) and read by the worker only in between; the atomics
// order those accesses. The task behind the pointer is `Sync`.
unsafe impl Sync for Slot {}
// SAFETY: the pointers in `job` are only dereferenced under the protocol above, whichever
// thread holds the slot; everything else in it is `Send`.
unsafe impl Send for Slot {}

struct Pool {
    slots: Vec<Arc<Slot>>,
    /// Held by the one caller that uses the workers.
    busy: Mutex<()>,
}

fn pool() -> &'static Pool {
    static POOL: OnceLock<Pool> = OnceLock::new();
    POOL.get_or_init(|| {
        let threads = configured_threads()
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
            .clamp(1, MAX_THREADS);
        let slots = (1..threads)
            .filter_map(|_| {
                let slot = Arc::new(Slot {
                    posted: AtomicU64::new(0),
                    finished: AtomicU64::new(0),
                    panicked: AtomicBool::new(false),
                    state: AtomicU8::new(IDLE),
                    job: UnsafeCell::new(None),
                    lock: Mutex::new(()),
                    wake: Condvar::new(),
                });
                let theirs = slot.clone();
                std::thread::Builder::new()
                    .name("neural-oc-kernel".into())
                    // Training steps' shards run here (train/data_parallel.rs): the backward
                    // pass of a whole rollout recurses deeper than the default 2 MiB allow.
                    .stack_size(64 << 20)
                    .spawn(move || worker(&theirs))
                    .ok()
                    .map(|_| slot)
            })
            .collect();
        Pool {
            slots,
            busy: Mutex::new(()),
        }
    })
}

/// Waits until `done()` holds: spins for [`SPIN_HOT`], then yields the core between checks, and
/// after `park_after` (if any) returns `false` so that the caller can park instead.
fn wait_until(done: impl Fn() -> bool, park_after: Option<Duration>) -> bool {
    let since = Instant::now();
    let mut spins = 0u32;
    while !done() {
        spins = spins.wrapping_add(1);
        if spins.is_multiple_of(64) {
            let waited = since.elapsed();
            if park_after.is_some_and(|p| waited > p) {
                return false;
            }
            if waited > SPIN_HOT {
                std::thread::yield_now();
                continue;
            }
        }
        std::hint::spin_loop();
    }
    true
}

fn worker(slot: &Slot) {
    let mut seen = 0u64;
    loop {
        let posted = || slot.posted.load(Ordering::Acquire) != seen;
        if !wait_until(posted, Some(SPIN)) {
            let mut guard = slot.lock.lock().unwrap_or_else(|e| e.into_inner());
            while !posted() {
                guard = slot.wake.wait(guard).unwrap_or_else(|e| e.into_inner());
            }
        }
        seen = slot.posted.load(Ordering::Acquire);
        // Enter the job unless the caller has withdrawn it meanwhile (it then ran our share).
        let entered = slot
            .state
            .compare_exchange(POSTED, RUNNING, Ordering::AcqRel, Ordering::Acquire)
            .is_ok();
        if entered {
            // SAFETY: the caller wrote the job before setting POSTED and bumping `posted`, and
            // keeps the task and its counter alive until this worker sets the state back to
            // IDLE; a withdrawn job (state not POSTED) is never read.
            if let Some((task, next, tasks)) = unsafe { *slot.job.get() } {
                // SAFETY: as just said: `run` made both pointers from references it keeps alive
                // until this worker is back to IDLE.
                let (task, next) = unsafe { (&*task, &*next) };
                loop {
                    let index = next.fetch_add(1, Ordering::AcqRel);
                    if index >= tasks {
                        break;
                    }
                    if catch_unwind(AssertUnwindSafe(|| task(index))).is_err() {
                        slot.panicked.store(true, Ordering::Relaxed);
                    }
                }
            }
            slot.state.store(IDLE, Ordering::Release);
        }
        slot.finished.store(seen, Ordering::Release);
    }
}

/// `NEURAL_OC_THREADS`, when set to a positive number: the threads to use instead of one per
/// core (for trainings side by side, which should not both spin on every core).
fn configured_threads() -> Option<usize> {
    let value = std::env::var("NEURAL_OC_THREADS").ok()?;
    value.trim().parse().ok().filter(|&n: &usize| n > 0)
}

/// How a job's tasks are spread: a caller that already keeps every core busy with threads of
/// its own (the data-parallel shards of a training step) runs its kernels [`Serial`], so that
/// a kernel job never waits for a worker that another shard uses.
///
/// [`Serial`]: Parallelism::Serial
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Parallelism {
    /// Every task on the calling thread.
    Serial,
    /// The pool's workers and the calling thread together.
    #[default]
    Pool,
    /// The pool, with the work cut as for this many threads whatever the pool's size: a
    /// caller whose results must not depend on the machine's threads (a training run, whose
    /// sums over the pieces are then the same wherever it resumes).
    PoolCutFor(usize),
}

impl Parallelism {
    /// The number of threads a job is cut for: 1 for [`Parallelism::Serial`], [`cores`] for
    /// [`Parallelism::Pool`], `n` for [`Parallelism::PoolCutFor`]`(n)`.
    pub fn threads(self) -> usize {
        match self {
            Parallelism::Serial => 1,
            Parallelism::Pool => cores(),
            Parallelism::PoolCutFor(n) => n.max(1),
        }
    }
}

/// The number of threads the pool was sized to (the caller and the workers): how many shards
/// a data-parallel caller can run side by side.
pub fn cores() -> usize {
    pool().slots.len() + 1
}

/// Runs `task(0) … task(tasks − 1)` and returns when all have finished: with
/// [`Parallelism::Pool`] or [`Parallelism::PoolCutFor`] on the workers and the calling thread
/// together (with more tasks than
/// threads, or while another caller uses the workers, the calling thread runs the rest
/// itself), with [`Parallelism::Serial`] in order on the calling thread.
///
/// # Panics
/// If a task panics (after all tasks have finished).
pub fn run(par: Parallelism, tasks: usize, task: &(dyn Fn(usize) + Sync)) {
    if par == Parallelism::Serial {
        (0..tasks).for_each(task);
        return;
    }
    let pool = pool();
    let guard = match pool.busy.try_lock() {
        Ok(g) => Some(g),
        Err(TryLockError::Poisoned(e)) => Some(e.into_inner()),
        Err(TryLockError::WouldBlock) => None,
    };
    let helpers = if guard.is_some() {
        pool.slots.len().min(tasks.saturating_sub(1))
    } else {
        0
    };
    // SAFETY: the `'static` is a lie the loop below makes true: every worker that entered this
    // job has left it (state back to IDLE) before `run` returns, and the others never will.
    let erased: *const Task<'static> = unsafe { std::mem::transmute(task as *const Task<'_>) };
    let next = AtomicUsize::new(0);
    let mut posted = Vec::with_capacity(helpers);
    for slot in pool.slots.iter().take(helpers) {
        // Only slots whose previous job is over are reused (a worker that never entered a
        // withdrawn job may not have acknowledged it yet).
        if slot.finished.load(Ordering::Acquire) != slot.posted.load(Ordering::Acquire) {
            continue;
        }
        // SAFETY: the worker is idle (its `finished` equals `posted`, state IDLE), so nothing
        // reads `job`.
        unsafe { *slot.job.get() = Some((erased, &next as *const AtomicUsize, tasks)) };
        slot.state.store(POSTED, Ordering::Release);
        slot.posted.fetch_add(1, Ordering::AcqRel);
        {
            let _g = slot.lock.lock().unwrap_or_else(|e| e.into_inner());
            slot.wake.notify_one();
        }
        posted.push(slot);
    }
    let mut panicked = None;
    loop {
        let index = next.fetch_add(1, Ordering::AcqRel);
        if index >= tasks {
            break;
        }
        if let Err(payload) = catch_unwind(AssertUnwindSafe(|| task(index))) {
            panicked.get_or_insert(payload);
        }
    }
    let mut worker_panicked = false;
    for slot in posted {
        // Withdraw the job from a worker that has not entered it; wait for one that has.
        let withdrawn = slot
            .state
            .compare_exchange(POSTED, IDLE, Ordering::AcqRel, Ordering::Acquire)
            .is_ok();
        if !withdrawn {
            wait_until(|| slot.state.load(Ordering::Acquire) == IDLE, None);
        }
        worker_panicked |= slot.panicked.swap(false, Ordering::Relaxed);
    }
    drop(guard);
    if let Some(payload) = panicked {
        resume_unwind(payload);
    }
    assert!(
        !worker_panicked,
        "a kernel task panicked on a worker thread"
    );
}

/// The CPU time the calling thread has used, in seconds (where the platform says): a caller
/// compares it with the wall clock to notice that another process shares its core.
pub fn thread_cpu_seconds() -> Option<f64> {
    #[cfg(unix)]
    {
        let mut ts = libc::timespec {
            tv_sec: 0,
            tv_nsec: 0,
        };
        // SAFETY: `ts` is a valid, writable timespec; the call only writes it.
        let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
        (rc == 0).then_some(ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9)
    }
    #[cfg(not(unix))]
    {
        None
    }
}

#[cfg(test)]
mod tests;
