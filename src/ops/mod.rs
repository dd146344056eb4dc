//! The burn custom operations that run host kernels on the CPU devices, in one place: one
//! backend extension with one copy of the forward/backward glue ([`glue`]), and the
//! operations, each a [`HostOp`]: plain host code from values to values, with the reverse
//! pass written by hand.
//!
//! A rollout spends most of its time in many small tensor operations and their autodiff
//! bookkeeping; an operation here replaces a whole group of them (∇Φ of a stage, a stage's
//! integrands, a penalty over the agents, a column slice) by one call to host code and one
//! autodiff node. They run on the CPU devices (ndarray, flex), where a tensor's values are host
//! memory anyway; other devices (wgpu, cuda), or `NEURAL_OC_TENSOR_PATH=1`, keep the tensor
//! formulas, which compute the same numbers (tests pin each pair).
//!
//! The operations defined with the code they run: [`columns`] and [`sigma`] here;
//! ∇ₛΦ in `value_fn/fused.rs`, the penalties in `problem/penalty_kernel.rs`, the point agents'
//! stage in `problem/point_stage.rs`.

// burn-ndarray is deprecated upstream, but it is this crate's default device.
#![allow(deprecated)]

pub mod columns;
mod glue;
pub mod sigma;

pub use columns::{columns, scaled_columns};
pub use glue::{HostOp, HostTensor, InputBar, OutputBar, Saved, apply};

use std::cell::Cell;
use std::sync::OnceLock;

use burn::backend::DispatchDevice;
use burn::tensor::Device;
use neural_oc_kernels::Parallelism;

thread_local! {
    /// How the host kernels called on this thread spread their work.
    static PARALLELISM: Cell<Parallelism> = const { Cell::new(Parallelism::Pool) };
}

/// How the host kernels called from this thread spread their work over the cores:
/// [`Parallelism::Pool`], or [`Parallelism::Serial`] inside [`serially`], or as [`cut_for`]
/// says. Read where a
/// computation on tensors hands work to the kernels (`value_fn::GradientAt::new`, the
/// penalty operation), which pass it on explicitly; the kernels crate itself has no such state.
pub fn parallelism() -> Parallelism {
    PARALLELISM.get()
}

/// Runs `f` with the host kernels it calls on this thread serial: for callers that already keep
/// every core busy with threads of their own (the data-parallel shards of a training step,
/// `train/data_parallel.rs`), whose kernel jobs must not wait for a worker another shard uses.
pub fn serially<T>(f: impl FnOnce() -> T) -> T {
    with_parallelism(Parallelism::Serial, f)
}

/// Runs `f` with the host kernels it calls on this thread cutting their work as for `threads`
/// threads (serial for one), whatever the pool's size: a training step whose sums must be the
/// same on any thread count (`train/data_parallel.rs`). Inside [`serially`] they stay serial.
pub fn cut_for<T>(threads: usize, f: impl FnOnce() -> T) -> T {
    let par = if threads <= 1 || PARALLELISM.get() == Parallelism::Serial {
        Parallelism::Serial
    } else {
        Parallelism::PoolCutFor(threads)
    };
    with_parallelism(par, f)
}

fn with_parallelism<T>(par: Parallelism, f: impl FnOnce() -> T) -> T {
    struct Restore(Parallelism);
    impl Drop for Restore {
        fn drop(&mut self) {
            PARALLELISM.set(self.0);
        }
    }
    let _restore = Restore(PARALLELISM.replace(par));
    f()
}

/// Whether `device` (plain or autodiff) runs the host kernels: the CPU devices do, unless
/// `NEURAL_OC_TENSOR_PATH=1` asks for the tensor formulas everywhere (for comparisons).
pub fn supports_host_kernels(device: &Device) -> bool {
    if tensor_path_forced() {
        return false;
    }
    let plain = device.clone().without_autodiff();
    match plain.as_dispatch() {
        #[cfg(feature = "ndarray")]
        DispatchDevice::NdArray(_) => true,
        #[cfg(feature = "flex")]
        DispatchDevice::Flex(_) => true,
        _ => false,
    }
}

/// Whether the environment asks for the tensor formulas (`NEURAL_OC_TENSOR_PATH=1`).
fn tensor_path_forced() -> bool {
    static FORCED: OnceLock<bool> = OnceLock::new();
    *FORCED.get_or_init(|| {
        std::env::var("NEURAL_OC_TENSOR_PATH").is_ok_and(|v| !v.is_empty() && v != "0")
    })
}

/// Checks the environment settings of the host kernels that can be wrong: `NEURAL_OC_ISA`
/// (which caps their instruction sets: `avx512`, `avx2` or `baseline`). The CLI and the Python
/// package call it before anything else, so that a typo is an error naming the variable and
/// the allowed values instead of a setting silently ignored.
pub fn check_environment() -> crate::Result<()> {
    neural_oc_kernels::simd::ceiling()
        .map(|_| ())
        .map_err(|e| crate::Error::Invalid(e.to_string()))
}
