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

use std::collections::HashMap;
use std::sync::Mutex;

/// At most this many `f32`s are kept on the free lists (1 GiB); beyond it, buffers are freed.
const MAX_KEPT: usize = 1 << 28;

struct FreeLists {
    by_len: HashMap<usize, Vec<Vec<f32>>>,
    kept: usize,
}

static FREE: Mutex<Option<FreeLists>> = Mutex::new(None);

/// A buffer of `len` values, every one of which the caller overwrites.
pub fn take(len: usize) -> Vec<f32> {
    if len == 0 {
        return Vec::new();
    }
    let recycled = {
        let mut free = FREE.lock().unwrap_or_else(|e| e.into_inner());
        free.as_mut().and_then(|f| {
            let v = f.by_len.get_mut(&len)?.pop()?;
            f.kept -= len;
            Some(v)
        })
    };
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
    let mut free = FREE.lock().unwrap_or_else(|e| e.into_inner());
    let f = free.get_or_insert_with(|| FreeLists {
        by_len: HashMap::new(),
        kept: 0,
    });
    if f.kept + len <= MAX_KEPT {
        f.kept += len;
        f.by_len.entry(len).or_default().push(v);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_given_buffer_comes_back_with_its_length_and_zeroed_zeroes_it() {
        let mut v = take(7);
        assert_eq!(v.len(), 7);
        v.fill(3.0);
        give(v);
        let w = zeroed(7);
        assert_eq!(w, vec![0.0; 7]);
        give(w);
        assert_eq!(take(5).len(), 5);
        assert!(take(0).is_empty());
    }
}
