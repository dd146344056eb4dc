//! What the host kernels (the fused ∇Φ, the swarm's penalties) share: which devices run them,
//! the switch back to the tensor formulas, and reading a CPU tensor's values.
//!
//! The kernels are burn custom operations with their own backward pass (backend extensions).
//! They run on the CPU devices, where a tensor's values are host memory anyway; other devices
//! (wgpu, cuda) keep the tensor formulas, which compute the same numbers.

// burn-ndarray is deprecated upstream, but it is this crate's default device.
#![allow(deprecated)]

use std::future::Future;
use std::pin::pin;
use std::sync::OnceLock;
use std::task::{Context, Poll, Waker};

use burn::backend::tensor::FloatTensor;
use burn::backend::{Backend, DispatchDevice};
use burn::tensor::Device;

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

/// Waits for a future that a CPU backend has already resolved.
fn ready<F: Future>(future: F) -> F::Output {
    let mut future = pin!(future);
    let mut cx = Context::from_waker(Waker::noop());
    loop {
        if let Poll::Ready(v) = future.as_mut().poll(&mut cx) {
            return v;
        }
        std::thread::yield_now();
    }
}

/// The values of a float tensor of a CPU backend, row-major.
pub(crate) fn host_values<B: Backend>(tensor: FloatTensor<B>) -> Vec<f32> {
    // x·1 (exact) is a fresh buffer that nothing else shares, which the ndarray backend hands
    // over as it is; a shared one it would copy element by element through a generic iterator,
    // several times slower than the whole kernel for small states.
    let tensor = B::float_mul_scalar(tensor, 1.0.into());
    ready(B::float_into_data(tensor))
        .expect("a CPU backend reads its float tensors back")
        .try_into_vec_as::<f32>()
        .expect("a float tensor converts to f32")
}
