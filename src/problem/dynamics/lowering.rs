//! The dynamics as a graph of standard operators, for exporting the feedback law
//! ([`crate::deploy`]): a system restates Bᵀp on whole columns of a batch with the few
//! elementwise operators every inference runtime has, and the exporter turns that into u* =
//! −R⁻¹Bᵀp. Tests pin the lowered form to the host form ([`super::ControlAffine`]'s
//! `input_transpose_host`) through an independent runtime (`tests/onnx_export.rs`).
//!
//! A new control-affine system plugs in by implementing
//! [`super::ControlAffine::lower_input_transpose`] with these operators; a system given by
//! expressions of x (the custom dynamics) lowers each expression tree node by node.

/// A value of the graph being built: a `[n, k]` block, n the batch.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Node(pub usize);

/// The operators a system's products are lowered to. Each acts row-wise on `[n, k]` blocks;
/// the binary ones broadcast a `[1, k]` constant or a `[n, 1]` column as numpy does.
pub trait GraphOps {
    /// The columns `indices` of `v`, in that order: `[n, k]` → `[n, indices.len()]`.
    fn columns(&mut self, v: Node, indices: &[usize]) -> Node;
    /// A constant row `[1, k]`.
    fn constant(&mut self, row: &[f32]) -> Node;
    /// Blocks side by side: `[n, k₁]`, `[n, k₂]`, … → `[n, Σ kᵢ]`.
    fn concat(&mut self, parts: &[Node]) -> Node;
    fn add(&mut self, a: Node, b: Node) -> Node;
    fn sub(&mut self, a: Node, b: Node) -> Node;
    fn mul(&mut self, a: Node, b: Node) -> Node;
    fn div(&mut self, a: Node, b: Node) -> Node;
    fn neg(&mut self, a: Node) -> Node;
    fn sin(&mut self, a: Node) -> Node;
    fn cos(&mut self, a: Node) -> Node;
}
