//! # neural-oc
//!
//! A neural-network solver for high-dimensional optimal control, after Onken, Nurbekyan, Li,
//! Fung, Osher and Ruthotto, "A Neural Network Approach Applied to Multi-Agent Optimal Control"
//! (ECC 2021). The value function Φ(x, t) is a small ResNet plus a low-rank quadratic
//! ([`value_fn`]); the feedback control comes from ∇Φ ([`problem`]); Φ is trained on a cloud of
//! initial states by unrolling an RK4 rollout of the closed-loop dynamics ([`rollout`]) and
//! minimising the control cost plus the HJB penalties ([`train`]).
//!
//! Tensors are burn's `Tensor<D>` on a runtime [`burn::tensor::Device`]; nothing here carries a
//! backend type parameter, so the same code runs on ndarray, flex, wgpu or CUDA ([`device`]).

pub mod baseline;
pub mod cli;
pub mod config;
pub mod controller;
pub mod deploy;
pub mod device;
#[cfg(feature = "mpi")]
pub mod distributed;
pub mod error;
pub mod eval;
pub mod experiments;
pub mod input;
pub mod interop;
pub mod ops;
pub mod plot;
pub mod problem;
pub mod rollout;
pub mod safety;
pub mod stage;
pub mod stdout;
pub mod tensor_io;
pub mod train;
pub mod value_fn;

pub use error::{Error, Result};
