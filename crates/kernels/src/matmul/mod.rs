//! Matrix products C ← α op(A) op(B) + C or α op(A) op(B), routed by shape and CPU to the
//! loops that run them quickest, behind one safe call.
//!
//! The routes ([`Route`], picked by [`matmul`] in this order where they apply):
//!
//! - [`Route::Square`]: output rows 16, 32, 48 or 64 wide in AVX-512 register tiles
//!   (`square.rs`): the ∇Φ kernel's m × m products below the swarm;
//! - [`Route::Amx`]: every side at least 64, on the AMX tile unit to f32 accuracy (`amx.rs`):
//!   the swarm's m = 512 products;
//! - [`Route::Narrow`]: a side of at most 8 in AVX2 registers (`narrow.rs`): the corridor's
//!   d + 1 and rank r;
//! - [`Route::Matrixmultiply`]: a short inner dimension with B untransposed;
//! - [`Route::Gemm`]: everything else, by the `gemm` crate (its AVX-512 kernels where the CPU
//!   has them).
//!
//! Why each route exists, with the measurements, is in `docs/performance.md` ("Speed, round
//! five" and "round six"). [`matmul_on`] runs one route by name, for the tests (each route
//! against a triple loop in f64) and the microbenchmarks (`benches/matmul.rs`).
//!
//! Matrices are row-major `f32` slices with their shape ([`MatRef`], [`MatMut`]); a transposed
//! operand is a view ([`MatRef::t`]), never a copy. A right operand used in many products (a
//! layer's weights at every RK4 stage of an iteration) can be a [`Weights`]: what the tile unit
//! needs of it is packed once, on first use, and shared by the threads.

#[cfg(target_arch = "x86_64")]
mod amx;
mod epilogue;
#[cfg(target_arch = "x86_64")]
mod narrow;
#[cfg(target_arch = "x86_64")]
mod square;

#[cfg(target_arch = "x86_64")]
use std::sync::OnceLock;

pub use epilogue::Epilogue;

use crate::buffers;

/// A `[rows, cols]` matrix read from a row-major slice: the slice's matrix itself or, after
/// [`MatRef::t`], its transpose.
#[derive(Debug, Clone, Copy)]
pub struct MatRef<'a> {
    data: &'a [f32],
    /// The stored matrix's shape, `[rows, cols]` of `data`.
    stored: (usize, usize),
    transposed: bool,
}

impl<'a> MatRef<'a> {
    /// `data` as a row-major `[rows, cols]` matrix.
    ///
    /// # Panics
    /// If `data.len() != rows * cols`.
    pub fn new(data: &'a [f32], rows: usize, cols: usize) -> Self {
        assert_eq!(
            data.len(),
            rows * cols,
            "MatRef: {} values for a [{rows}, {cols}] matrix",
            data.len()
        );
        MatRef {
            data,
            stored: (rows, cols),
            transposed: false,
        }
    }

    /// The transpose, `[cols, rows]`; nothing is copied.
    pub fn t(self) -> Self {
        MatRef {
            transposed: !self.transposed,
            ..self
        }
    }

    /// The number of rows of the matrix this view reads (of the transpose after [`Self::t`]).
    pub fn nrows(&self) -> usize {
        if self.transposed {
            self.stored.1
        } else {
            self.stored.0
        }
    }

    /// The number of columns of the matrix this view reads.
    pub fn ncols(&self) -> usize {
        if self.transposed {
            self.stored.0
        } else {
            self.stored.1
        }
    }

    /// Whether this view reads its slice transposed.
    pub fn is_transposed(&self) -> bool {
        self.transposed
    }

    /// The stored values, row-major `[rows, cols]` of the stored (untransposed) matrix.
    pub fn data(&self) -> &'a [f32] {
        self.data
    }

    /// (row stride, column stride) of this view in its slice.
    fn strides(&self) -> (isize, isize) {
        let cols = self.stored.1 as isize;
        if self.transposed {
            (1, cols)
        } else {
            (cols, 1)
        }
    }
}

/// A row-major `[rows, cols]` matrix written in place.
#[derive(Debug)]
pub struct MatMut<'a> {
    data: &'a mut [f32],
    rows: usize,
    cols: usize,
}

impl<'a> MatMut<'a> {
    /// `data` as a row-major `[rows, cols]` matrix.
    ///
    /// # Panics
    /// If `data.len() != rows * cols`.
    pub fn new(data: &'a mut [f32], rows: usize, cols: usize) -> Self {
        assert_eq!(
            data.len(),
            rows * cols,
            "MatMut: {} values for a [{rows}, {cols}] matrix",
            data.len()
        );
        MatMut { data, rows, cols }
    }

    /// The number of rows.
    pub fn nrows(&self) -> usize {
        self.rows
    }

    /// The number of columns.
    pub fn ncols(&self) -> usize {
        self.cols
    }
}

/// What a product does with the destination's values.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Accum {
    /// C ← α op(A) op(B): C's old values are not read (they may be anything, NaN included).
    Replace,
    /// C ← α op(A) op(B) + C.
    Add,
}

impl Accum {
    /// β of C ← α op(A) op(B) + β C.
    fn beta(self) -> f32 {
        match self {
            Accum::Replace => 0.0,
            Accum::Add => 1.0,
        }
    }
}

/// A right operand used in many products: its values (a copy) and, where products with it go
/// to the tile unit, its packing for it, made on first use and shared by every thread.
pub struct Weights {
    data: Vec<f32>,
    stored: (usize, usize),
    transposed: bool,
    #[cfg(target_arch = "x86_64")]
    packed: OnceLock<amx::PackedRight>,
}

impl std::fmt::Debug for Weights {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Weights")
            .field("rows", &self.as_ref().nrows())
            .field("cols", &self.as_ref().ncols())
            .field("transposed", &self.transposed)
            .finish_non_exhaustive()
    }
}

impl Weights {
    /// The operand `b` (its values are copied).
    pub fn new(b: MatRef) -> Self {
        Weights {
            data: b.data.to_vec(),
            stored: b.stored,
            transposed: b.transposed,
            #[cfg(target_arch = "x86_64")]
            packed: OnceLock::new(),
        }
    }

    /// The operand as a view.
    pub fn as_ref(&self) -> MatRef<'_> {
        MatRef {
            data: &self.data,
            stored: self.stored,
            transposed: self.transposed,
        }
    }

    /// The tile unit's packing of the operand, made on the first call.
    #[cfg(target_arch = "x86_64")]
    fn packed(&self) -> &amx::PackedRight {
        let b = self.as_ref();
        let shape = (b.nrows(), b.ncols());
        self.packed
            .get_or_init(|| amx::pack_operand(&self.data, shape, self.transposed))
    }
}

/// The right operand of a product: a view, or [`Weights`].
#[derive(Debug, Clone, Copy)]
pub enum Rhs<'a> {
    /// A matrix used once.
    Mat(MatRef<'a>),
    /// A matrix packed once for many products.
    Weights(&'a Weights),
}

impl<'a> From<MatRef<'a>> for Rhs<'a> {
    fn from(m: MatRef<'a>) -> Self {
        Rhs::Mat(m)
    }
}

impl<'a> From<&'a Weights> for Rhs<'a> {
    fn from(w: &'a Weights) -> Self {
        Rhs::Weights(w)
    }
}

impl<'a> Rhs<'a> {
    /// The operand as a view.
    pub fn mat(&self) -> MatRef<'a> {
        match *self {
            Rhs::Mat(m) => m,
            Rhs::Weights(w) => w.as_ref(),
        }
    }
}

/// The loops a product can run on; see the module documentation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Route {
    /// AVX-512 register tiles for output rows 16–64 wide (not both operands transposed).
    Square,
    /// The AMX tile unit (bfloat16 parts, f32 accuracy).
    Amx,
    /// AVX2 loops for a short side: inner dimension ≤ 8 or n ≤ 8 with A untransposed, or
    /// m, n ≤ 8 with only A transposed.
    Narrow,
    /// The `matrixmultiply` crate.
    Matrixmultiply,
    /// The `gemm` crate.
    Gemm,
}

impl Route {
    /// Every route.
    pub const ALL: [Route; 5] = [
        Route::Square,
        Route::Amx,
        Route::Narrow,
        Route::Matrixmultiply,
        Route::Gemm,
    ];

    /// Whether this CPU (and process) runs the route at all.
    pub fn available(self) -> bool {
        match self {
            #[cfg(target_arch = "x86_64")]
            Route::Square => square::usable(),
            #[cfg(target_arch = "x86_64")]
            Route::Amx => amx::usable(),
            #[cfg(target_arch = "x86_64")]
            Route::Narrow => narrow::usable(),
            #[cfg(not(target_arch = "x86_64"))]
            Route::Square | Route::Amx | Route::Narrow => false,
            Route::Matrixmultiply | Route::Gemm => true,
        }
    }

    /// Whether the route runs the shape of op(A) `a` times op(B) `b` (and the CPU runs it).
    pub fn runs(self, a: &MatRef, b: &MatRef) -> bool {
        let (m, k, n) = (a.nrows(), a.ncols(), b.ncols());
        let (ta, tb) = (a.transposed, b.transposed);
        self.available()
            && match self {
                #[cfg(target_arch = "x86_64")]
                Route::Square => square::fits(n) && !(ta && tb),
                #[cfg(target_arch = "x86_64")]
                Route::Narrow => {
                    let short = narrow::SHORT;
                    (!ta && (k <= short || n <= short)) || (ta && !tb && m <= short && n <= short)
                }
                _ => true,
            }
    }
}

/// Inner dimensions up to which a product with an untransposed right operand goes to
/// matrixmultiply rather than `gemm` (where the narrow loops cannot run).
const SHORT_INNER: usize = 8;

/// Rows of the strips in which [`matmul_then`] runs products on the tile unit, so that the
/// epilogue reads each strip from the second-level cache (docs/performance.md, round six).
#[cfg(target_arch = "x86_64")]
const STRIP_ROWS: usize = 128;

/// The route [`matmul`] takes for op(A) `a` times op(B) `b` on this CPU.
pub fn route(a: &MatRef, b: &MatRef) -> Route {
    let (m, k, n) = (a.nrows(), a.ncols(), b.ncols());
    #[cfg(target_arch = "x86_64")]
    {
        if Route::Square.runs(a, b) {
            return Route::Square;
        }
        if amx::worth(m, k, n) && Route::Amx.available() {
            return Route::Amx;
        }
        if Route::Narrow.runs(a, b) {
            return Route::Narrow;
        }
    }
    let _ = (m, n);
    if k <= SHORT_INNER && !b.transposed {
        Route::Matrixmultiply
    } else {
        Route::Gemm
    }
}

/// The shapes of a product, checked: (m, k, n) of op(A) `[m, k]`, op(B) `[k, n]`.
fn shape(dst: &MatMut, a: &MatRef, b: &MatRef) -> (usize, usize, usize) {
    let (m, k, n) = (a.nrows(), a.ncols(), b.ncols());
    assert_eq!(
        k,
        b.nrows(),
        "matmul: op(A) is [{m}, {k}], op(B) [{}, {n}]",
        b.nrows()
    );
    assert_eq!(
        (dst.rows, dst.cols),
        (m, n),
        "matmul: the destination is [{}, {}], the product [{m}, {n}]",
        dst.rows,
        dst.cols
    );
    (m, k, n)
}

/// dst ← α op(A) op(B) (+ dst with [`Accum::Add`]), on the quickest route for the shape.
///
/// # Panics
/// If op(A) is `[m, k]`, op(B) `[k', n]` with k ≠ k', or `dst` is not `[m, n]`.
pub fn matmul<'b>(dst: MatMut, accum: Accum, alpha: f32, a: MatRef, b: impl Into<Rhs<'b>>) {
    let b = b.into();
    let r = route(&a, &b.mat());
    run_route(r, dst, accum, alpha, a, b);
}

/// [`matmul`] on the route `route`, or `false` (nothing done) when that route does not run
/// this shape on this CPU ([`Route::runs`]).
///
/// # Panics
/// As [`matmul`].
pub fn matmul_on<'b>(
    route: Route,
    dst: MatMut,
    accum: Accum,
    alpha: f32,
    a: MatRef,
    b: impl Into<Rhs<'b>>,
) -> bool {
    let b = b.into();
    shape(&dst, &a, &b.mat());
    if !route.runs(&a, &b.mat()) {
        return false;
    }
    run_route(route, dst, accum, alpha, a, b);
    true
}

/// The product on `route`, which [`Route::runs`] the shape.
fn run_route(route: Route, dst: MatMut, accum: Accum, alpha: f32, a: MatRef, rhs: Rhs) {
    let b = rhs.mat();
    let (m, k, n) = shape(&dst, &a, &b);
    let beta = accum.beta();
    let c = dst.data;
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        if accum == Accum::Replace {
            c.fill(0.0);
        }
        return;
    }
    match route {
        #[cfg(target_arch = "x86_64")]
        Route::Square => {
            if a.transposed {
                square::transposed_times(alpha, a.data, m, b.data, n, beta, c)
            } else {
                square::rows_times(alpha, a.data, k, b.data, n, b.transposed, beta, c)
            }
        }
        #[cfg(target_arch = "x86_64")]
        Route::Amx => {
            let right = match rhs {
                Rhs::Weights(w) => amx::Right::Packed(w.packed()),
                Rhs::Mat(b) => amx::Right::Plain(b.data, b.transposed),
            };
            amx::times(alpha, a.data, a.transposed, right, (m, k, n), beta, c)
        }
        #[cfg(target_arch = "x86_64")]
        Route::Narrow => {
            let short = narrow::SHORT;
            if !a.transposed && k <= short {
                narrow::short_inner(alpha, a.data, k, b.data, n, b.transposed, beta, c)
            } else if !a.transposed && n <= short {
                narrow::short_outer(alpha, a.data, k, b.data, n, b.transposed, beta, c)
            } else {
                narrow::short_sides(alpha, a.data, m, b.data, n, beta, c)
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        Route::Square | Route::Amx | Route::Narrow => unreachable!("not compiled here"),
        Route::Matrixmultiply => {
            let (rsa, csa) = a.strides();
            let (rsb, csb) = b.strides();
            // SAFETY: `shape` checked that op(A) is [m, k] and op(B) [k, n] over slices of
            // exactly their stored sizes, so with these strides every index read is inside
            // them, and that C is [m, n]; C is a unique borrow, so it aliases neither input.
            unsafe {
                matrixmultiply::sgemm(
                    m,
                    k,
                    n,
                    alpha,
                    a.data.as_ptr(),
                    rsa,
                    csa,
                    b.data.as_ptr(),
                    rsb,
                    csb,
                    beta,
                    c.as_mut_ptr(),
                    n as isize,
                    1,
                );
            }
        }
        Route::Gemm => {
            let (rsa, csa) = a.strides();
            let (rsb, csb) = b.strides();
            // SAFETY: as for matrixmultiply. `gemm::gemm` computes dst ← α·dst + β·lhs·rhs
            // (its α and β are the other way round from BLAS), reading dst only when asked to.
            unsafe {
                gemm::gemm(
                    m,
                    n,
                    k,
                    c.as_mut_ptr(),
                    1,
                    n as isize,
                    beta != 0.0,
                    a.data.as_ptr(),
                    csa,
                    rsa,
                    b.data.as_ptr(),
                    csb,
                    rsb,
                    beta,
                    alpha,
                    false,
                    false,
                    false,
                    gemm::Parallelism::None,
                );
            }
        }
    }
}

/// α op(A) op(B), `[m, n]`, handed to `epilogue` in tiles of whole rows, in order: tile by tile
/// from registers on [`Route::Square`], in strips of rows on the tile unit when B is
/// [`Weights`], else whole from a buffer.
///
/// Inlined, so that the epilogue is compiled with the target features of the function that
/// calls it (a [`crate::simd::Vectorised`] computation): else its loops would run unvectorised
/// and `f32::mul_add` would be a library call.
///
/// # Panics
/// If the inner dimensions differ.
#[inline(always)]
pub fn matmul_then<'b, E: Epilogue>(
    alpha: f32,
    a: MatRef,
    b: impl Into<Rhs<'b>>,
    epilogue: &mut E,
) {
    let rhs = b.into();
    let b = rhs.mat();
    let (rows, k, n) = (a.nrows(), a.ncols(), b.ncols());
    assert_eq!(k, b.nrows(), "matmul_then: inner dimensions differ");
    #[cfg(target_arch = "x86_64")]
    if Route::Square.runs(&a, &b) && !a.transposed && k > 0 {
        square::rows_times_then(alpha, a.data, k, b.data, n, b.transposed, rows, epilogue);
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if !a.transposed
        && matches!(rhs, Rhs::Weights(_))
        && rows > STRIP_ROWS
        && amx::worth(STRIP_ROWS, k, n)
        && Route::Amx.available()
    {
        let mut c = buffers::take(STRIP_ROWS * n);
        for row0 in (0..rows).step_by(STRIP_ROWS) {
            let r = STRIP_ROWS.min(rows - row0);
            let strip = MatRef::new(&a.data[row0 * k..(row0 + r) * k], r, k);
            let dst = MatMut::new(&mut c[..r * n], r, n);
            matmul(dst, Accum::Replace, alpha, strip, rhs);
            epilogue.finish(row0, &c[..r * n]);
        }
        buffers::give(c);
        return;
    }
    let mut c = buffers::take(rows * n);
    matmul(MatMut::new(&mut c, rows, n), Accum::Replace, alpha, a, rhs);
    epilogue.finish(0, &c);
    buffers::give(c);
}

#[cfg(test)]
mod tests;
