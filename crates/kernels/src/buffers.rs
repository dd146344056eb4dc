//! Host buffers recycled across the kernel's calls instead of allocated and zero-filled each
//! time.
//!
//! A training iteration evaluates ∇Φ at every RK4 stage and keeps each stage's intermediate
//! values (the tape) until the backward pass: thousands of buffers of a few sizes, allocated,
//! zero-filled by `vec![0.0; n]` and freed again every iteration (a tenth of a corridor
//! iteration went to `memset`, `malloc` and `free`). Here a buffer that is dropped goes back to
//! a free list by length, and the next request of that length takes it as it is.
//!
//! [`take`] hands out a buffer whose contents are unspecified (old values, always initialised):
//! the caller overwrites every entry. [`zeroed`] is for buffers that are accumulated into.
//!
//! Each thread keeps what it gives back on a list of its own first (up to [`LOCAL_KEPT`]) and
//! takes from it first, then from the shared list: a training step's shards each run on a
//! thread of their own (`train/data_parallel.rs`), and a buffer that goes back to the thread
//! that last wrote it is in that core's caches and memory. Through one shared list the two
//! shards' buffers changed threads every step, and each shard ran measurably slower beside the
//! other than alone (docs/performance.md, "Figures that were in code comments").

use std::cell::RefCell;
use std::collections::HashMap;
use std::sync::Mutex;

/// At most this many `f32`s are kept on the shared free lists (1 GiB); beyond it, buffers are
/// freed.
const MAX_KEPT: usize = 1 << 28;
/// At most this many `f32`s (256 MiB) are kept on a thread's own lists; beyond it, what a
/// thread gives back goes to the shared lists (where threads that take more than they give,
/// like the kernel's chunk workers, find it).
const LOCAL_KEPT: usize = 1 << 26;

#[derive(Default)]
struct FreeLists {
    by_len: HashMap<usize, Vec<Vec<f32>>>,
    kept: usize,
}

impl FreeLists {
    fn pop(&mut self, len: usize) -> Option<Vec<f32>> {
        let v = self.by_len.get_mut(&len)?.pop()?;
        self.kept -= len;
        Some(v)
    }

    /// Keeps `v` unless that would pass `limit`; else hands it back.
    fn push(&mut self, v: Vec<f32>, limit: usize) -> Option<Vec<f32>> {
        let len = v.len();
        if self.kept + len > limit {
            return Some(v);
        }
        self.kept += len;
        self.by_len.entry(len).or_default().push(v);
        None
    }
}

static FREE: Mutex<Option<FreeLists>> = Mutex::new(None);

thread_local! {
    static LOCAL: RefCell<FreeLists> = RefCell::new(FreeLists::default());
}

/// A buffer of `len` values, every one of which the caller overwrites.
pub fn take(len: usize) -> Vec<f32> {
    if len == 0 {
        return Vec::new();
    }
    // `try_with`: a thread's lists are gone while it exits (buffers dropped then are freed).
    let local = LOCAL.try_with(|l| l.borrow_mut().pop(len)).ok().flatten();
    let recycled = local.or_else(|| {
        let mut free = FREE.lock().unwrap_or_else(|e| e.into_inner());
        free.as_mut().and_then(|f| f.pop(len))
    });
    recycled.unwrap_or_else(|| vec![0.0; len])
}

/// A buffer of `len` zeros.
pub fn zeroed(len: usize) -> Vec<f32> {
    let mut v = take(len);
    v.fill(0.0);
    v
}

/// Returns a buffer to the free list of its length.
pub fn give(v: Vec<f32>) {
    let len = v.len();
    if len == 0 || v.capacity() != len {
        return;
    }
    // The thread's own lists first; what they cannot keep goes to the shared lists. A thread
    // that is exiting has no lists, and its buffers are freed.
    let rest = match LOCAL.try_with(move |l| l.borrow_mut().push(v, LOCAL_KEPT)) {
        Ok(rest) => rest,
        Err(_) => return,
    };
    if let Some(v) = rest {
        let mut free = FREE.lock().unwrap_or_else(|e| e.into_inner());
        let _ = free
            .get_or_insert_with(FreeLists::default)
            .push(v, MAX_KEPT);
    }
}

/// Asks the C allocator (glibc's malloc, where it is the one) to keep memory that is freed
/// for the next allocations instead of handing it back to the kernel at once: below 32 MiB
/// an allocation comes from the heap, whose top is trimmed only past 256 MiB free, and grows
/// 64 MiB at a time. The tensors a training step allocates and frees outside these lists
/// otherwise moved the heap's top down and up again hundreds of times per swarm step (each
/// fall a TLB shootdown across the cores, each rise page faults on zeroed pages), a few per
/// cent of swarm-train (docs/performance.md, round six). Peak memory is unchanged (what is kept is reused by the next step). Called
/// once by the command line; `MALLOC_*` or `GLIBC_TUNABLES` in the environment still
/// override it (they are read first, and a setting given there is left alone).
pub fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        let variables = [
            "MALLOC_MMAP_THRESHOLD_",
            "MALLOC_TRIM_THRESHOLD_",
            "MALLOC_TOP_PAD_",
        ];
        let tuned = variables.iter().any(|v| std::env::var_os(v).is_some())
            || std::env::var("GLIBC_TUNABLES").is_ok_and(|t| t.contains("glibc.malloc."));
        if tuned {
            return;
        }
        // SAFETY: mallopt only changes the allocator's parameters; it is called before the
        // command starts any thread.
        unsafe {
            libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
            libc::mallopt(libc::M_TRIM_THRESHOLD, 256 << 20);
            libc::mallopt(libc::M_TOP_PAD, 64 << 20);
        }
    }
}

#[cfg(test)]
mod tests;
