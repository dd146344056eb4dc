//! # neural-oc-kernels
//!
//! The CPU kernels of neural-oc, with a safe API and no knowledge of burn or of the value
//! function: every `unsafe` block of the project is in this crate, each with the reason it is
//! sound (`clippy::undocumented_unsafe_blocks` is denied, and so is `unsafe_op_in_unsafe_fn`).
//!
//! - [`matmul`]: matrix products C ← α op(A) op(B) (+ C) on the route quickest for the shape
//!   and CPU (AVX-512 register tiles, AVX2 loops for a short side, the AMX tile unit, the
//!   `gemm` and `matrixmultiply` crates), with epilogues that finish a product's tiles while
//!   they are in L1, and [`matmul::Weights`] for a right operand packed once for many products;
//! - [`pool`]: a fork-join over the cores with workers that spin briefly between jobs, and an
//!   explicit [`pool::Parallelism`];
//! - [`buffers`]: `f32` buffers recycled across calls, and the C allocator's tuning;
//! - [`math`] and [`elementwise`]: exp, tanh and σ(x) = log(eˣ + e⁻ˣ) in `f32`, branch-free so
//!   that loops over them vectorise;
//! - [`simd`]: code compiled once per instruction set and picked at run time, safely;
//! - [`pairs`]: the pairs of points inside a cut-off, 16 partners at a time (the interaction
//!   term's search);
//! - [`columns`]: column slices of a row-major matrix and their reverse.
//!
//! Shapes are stated by the types ([`matmul::MatRef`], [`matmul::MatMut`]) or checked on entry
//! (each function's `# Panics`). Each route is tested against a naive loop over edge shapes
//! wherever the CPU runs it (`cargo test -p neural-oc-kernels`); `cargo bench -p
//! neural-oc-kernels` times them.

#![deny(unsafe_op_in_unsafe_fn)]
#![deny(clippy::undocumented_unsafe_blocks)]

pub mod buffers;
pub mod columns;
pub mod elementwise;
pub mod math;
pub mod matmul;
pub mod pairs;
pub mod pool;
pub mod simd;

pub use matmul::{Accum, MatMut, MatRef, Rhs, Weights, matmul, matmul_then};
pub use pool::Parallelism;
