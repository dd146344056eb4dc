//! What [`super::matmul_then`] hands a product's tiles to: its own module, so that the
//! register-tile loops (`square.rs`) that call it and the routing (`mod.rs`) that passes it on
//! both use it from below.

/// What becomes of a product's rows in [`super::matmul_then`]: element-wise work on the product
/// (σ and tanh of a layer, a row added) done while a tile of it is in L1, so that the product is
/// neither written to memory nor read back.
pub trait Epilogue {
    /// Rows `row0 …` of the product, `tile` `[rows, n]` row-major.
    fn finish(&mut self, row0: usize, tile: &[f32]);
}
