//! Large matrix products on the AMX tile unit (Intel Xeon 4th generation and later), to f32
//! accuracy: the swarm's m = 512 products.
//!
//! The unit multiplies bfloat16 values (8 significant bits) into f32 sums, 16 times the
//! AVX-512 multiply-add rate of a core. Each f32 is split exactly into three bfloat16 parts,
//! x = x₁ + x₂ + x₃, each rounded to nearest from what the ones before left (|x₂| ≤ 2⁻⁸|x|,
//! |x₃| ≤ 2⁻¹⁶|x|), and a product a·b is taken as the six products of parts
//!
//! ```text
//!     a₁b₁ + a₁b₂ + a₂b₂ + a₂b₁ + a₃b₁ + a₁b₃
//! ```
//!
//! each exact in the unit and summed in f32. The three left out (a₂b₃, a₃b₂, a₃b₃) add to at
//! most about 2⁻²³|a||b|, below the rounding of the f32 sums themselves, so a product here
//! agrees with an f32 `gemm` as closely as two f32 `gemm`s with different summation orders do
//! (the kernel's tests hold it to a triple loop in f64 with the same tolerance as the others).
//!
//! Layout: the unit's registers ("tiles") hold 16 rows of 64 bytes. Here every tile is 16 × 32
//! bfloat16 (an operand) or 16 × 16 f32 (a sum); a block of 32 × 32 of C is four sums, and per
//! 32 values of the inner dimension each of its six part products is four tile products (in an
//! order that changes one operand from each to the next: 14 tile loads per step). A is packed
//! per block of 32 rows, B once per call (or once for many, a `Weights`), into tiles of 1 KiB
//! that lie one after the other (the three parts of a tile side by side), so every load is of
//! 16 consecutive lines; B's tiles are in the unit's pairwise layout (row q holds the inner
//! indices 2q and 2q + 1 of each column, interleaved). Every packing reads its operand row by
//! row; an operand given transposed is packed in the other layout (Aᵀ as a B, Bᵀ as an A) and
//! each tile transposed in registers, as 16 × 16 words of 32 bits.
//!
//! Linux x86-64 only: the process asks the kernel for the tile state once ([`usable`]);
//! `NEURAL_OC_AMX=0` keeps these products on `gemm` (for comparisons).

use std::arch::asm;
use std::arch::x86_64::*;
use std::cell::RefCell;
use std::sync::OnceLock;

/// Rows of a tile, and bfloat16 values in one of its rows (64 bytes).
const TILE_ROWS: usize = 16;
const TILE_K: usize = 32;
/// C is done in blocks of `BLOCK` × `BLOCK` (2 × 2 tiles of sums), the inner dimension in steps
/// of `TILE_K`.
const BLOCK: usize = 32;
/// The parts an f32 is split into.
const PARTS: usize = 3;
/// Bytes from one part of a tile to the next, and from a k-step's three parts to the next's.
const TILE_BYTES: usize = TILE_ROWS * 64;
const STEP_BYTES: usize = PARTS * TILE_BYTES;

/// One row of a tile: 32 bfloat16 values, on a cache line of its own.
#[derive(Clone, Copy)]
#[repr(C, align(64))]
struct Line([u16; TILE_K]);

const ZERO: Line = Line([0; TILE_K]);

/// The tile configuration: palette 1, all eight tiles 16 rows of 64 bytes.
#[repr(C, align(64))]
struct Config([u8; 64]);

static CONFIG: Config = {
    let mut c = [0u8; 64];
    c[0] = 1;
    let mut t = 0;
    while t < 8 {
        c[16 + 2 * t] = 64;
        c[48 + t] = TILE_ROWS as u8;
        t += 1;
    }
    Config(c)
};

/// Whether products go to the tile unit: the CPU has AMX-TILE and AMX-BF16 (and AVX-512 with
/// its bfloat16 conversions, for the packing, which `NEURAL_OC_ISA` allows), Linux granted the
/// process the tile state, and `NEURAL_OC_AMX` is not `0`. Asked once per process.
pub(super) fn usable() -> bool {
    static USABLE: OnceLock<bool> = OnceLock::new();
    *USABLE.get_or_init(|| {
        let off = std::env::var("NEURAL_OC_AMX").is_ok_and(|v| v.trim() == "0");
        let vectors =
            crate::simd::Isa::Avx512.available() && std::is_x86_feature_detected!("avx512bf16");
        !off && vectors && cpu_has_amx() && permission()
    })
}

/// Whether a product m × k × n is large enough here: every side at least 64, so that the
/// packing (linear in the operands) is small beside the product (cubic).
pub(super) fn worth(m: usize, k: usize, n: usize) -> bool {
    m >= 64 && k >= 64 && n >= 64
}

fn cpu_has_amx() -> bool {
    // CPUID leaf 7, sub-leaf 0: EDX bit 22 AMX-BF16, bit 24 AMX-TILE (zeros on CPUs without
    // the leaf, which reads as "no AMX").
    let leaf = __cpuid_count(7, 0);
    (leaf.edx >> 22) & 1 == 1 && (leaf.edx >> 24) & 1 == 1
}

#[cfg(target_os = "linux")]
fn permission() -> bool {
    const ARCH_REQ_XCOMP_PERM: libc::c_long = 0x1023;
    const XFEATURE_XTILEDATA: libc::c_long = 18;
    // SAFETY: arch_prctl with ARCH_REQ_XCOMP_PERM only changes which state components the
    // process may use; it fails (non-zero) where the kernel does not manage the tile state.
    unsafe {
        libc::syscall(
            libc::SYS_arch_prctl,
            ARCH_REQ_XCOMP_PERM,
            XFEATURE_XTILEDATA,
        ) == 0
    }
}

#[cfg(not(target_os = "linux"))]
fn permission() -> bool {
    false
}

#[cfg(test)]
/// The bfloat16 nearest x (ties to even), as its bits and as an f32; NaN stays NaN.
#[inline(always)]
fn nearest(x: f32) -> (u16, f32) {
    let bits = x.to_bits();
    let rounded = bits.wrapping_add(0x7FFF + ((bits >> 16) & 1)) & 0xFFFF_0000;
    let rounded = if x.is_nan() { 0x7FC0_0000 } else { rounded };
    ((rounded >> 16) as u16, f32::from_bits(rounded))
}

#[cfg(test)]
/// x = x₁ + x₂ + x₃ exactly, each part a bfloat16.
#[inline(always)]
fn split(x: f32) -> [u16; PARTS] {
    let (p1, f1) = nearest(x);
    let r1 = x - f1;
    let (p2, f2) = nearest(r1);
    let (p3, _) = nearest(r1 - f2);
    [p1, p2, p3]
}

thread_local! {
    /// A thread's packing buffers, kept between calls: A's block of rows and a B packed for
    /// one call.
    static PACKS: RefCell<(Vec<Line>, Vec<Line>)> = const { RefCell::new((Vec::new(), Vec::new())) };
}

/// op(B) for [`times`]: as stored, or packed once by [`pack_operand`] (a [`super::Weights`]).
#[derive(Clone, Copy)]
pub(super) enum Right<'a> {
    /// B `[k, n]` row-major, or Bᵀ for B `[n, k]` when the flag is set.
    Plain(&'a [f32], bool),
    /// op(B) packed by [`pack_operand`] for the same (k, n).
    Packed(&'a PackedRight),
}

/// op(B) `[k, n]` in the tile unit's layout, made once for many products.
pub(super) struct PackedRight {
    lines: Vec<Line>,
    k: usize,
    n: usize,
}

/// op(B) `[k, n]` packed for [`times`] (B `[k, n]` row-major, or Bᵀ for B `[n, k]` when
/// `transposed`). Needs [`usable`].
pub(super) fn pack_operand(b: &[f32], (k, n): (usize, usize), transposed: bool) -> PackedRight {
    assert!(usable(), "amx::pack_operand needs the tile unit");
    assert!(b.len() >= k * n);
    let mut lines = Vec::new();
    pack_b(
        &Operand::new(b, k, n, transposed),
        k.div_ceil(TILE_K),
        &mut lines,
    );
    PackedRight { lines, k, n }
}

/// C `[m, n]` ← α op(A) op(B) + β C: op(A) `[m, k]` is A `[m, k]` row-major or, when
/// `a_transposed`, Aᵀ for A `[k, m]`; op(B) `[k, n]` is B `[k, n]` or, when `b_transposed`,
/// Bᵀ for B `[n, k]`, or packed once before ([`Right::Packed`]). C is not read when β = 0.
/// Needs [`usable`].
pub(super) fn times(
    alpha: f32,
    a: &[f32],
    a_transposed: bool,
    b: Right,
    (m, k, n): (usize, usize, usize),
    beta: f32,
    c: &mut [f32],
) {
    assert!(usable(), "amx::times needs the tile unit");
    assert!(a.len() >= m * k && c.len() == m * n);
    match b {
        Right::Plain(b, _) => assert!(b.len() >= k * n),
        Right::Packed(p) => assert!(p.k == k && p.n == n, "packed for another shape"),
    }
    if m == 0 || n == 0 || k == 0 {
        if k == 0 {
            scale(c, beta);
        }
        return;
    }
    let steps = k.div_ceil(TILE_K);
    PACKS.with(|packs| {
        let (a_block, b_once) = &mut *packs.borrow_mut();
        let b_all: &[Line] = match b {
            Right::Packed(p) => &p.lines,
            Right::Plain(b, b_transposed) => {
                pack_b(&Operand::new(b, k, n, b_transposed), steps, b_once);
                b_once
            }
        };
        let a_op = Operand::new(a, m, k, a_transposed);
        let tile_bytes = steps * STEP_BYTES;
        // Full blocks go straight to C (the tiles start from C when β = 1) where α = 1 and
        // β is 0 or 1; the others through a block of sums.
        let straight = alpha == 1.0 && (beta == 0.0 || beta == 1.0);
        let mut sums = Sums([0.0; BLOCK * BLOCK]);
        // SAFETY: the configuration is valid for palette 1 (`usable` checked the unit); every
        // tile access below is inside the packed buffers, C or the sums (see `block`), and the
        // tiles are released before returning.
        unsafe { asm!("ldtilecfg [{}]", in(reg) CONFIG.0.as_ptr(), options(nostack)) };
        // op(A) = Aᵀ is packed whole (its rows are spread over all of A), A block by block.
        if a_transposed {
            pack_a_transposed(&a_op, steps, a_block);
        }
        for (ib, i0) in (0..m).step_by(BLOCK).enumerate() {
            let a_lines = if a_transposed {
                &a_block[ib * 2 * steps * PARTS * TILE_ROWS..]
            } else {
                pack_a_block(&a_op, i0, steps, a_block);
                &a_block[..]
            };
            for (jb, j0) in (0..n).step_by(BLOCK).enumerate() {
                let full = i0 + BLOCK <= m && j0 + BLOCK <= n;
                // SAFETY: A's block and B's column block `jb` each hold 2 tiles of `steps`
                // k-steps, `tile_bytes` apart. C's block at (i0, j0) is 32 rows of 32 values
                // inside C when `full`; the sums are 32 rows of 32.
                unsafe {
                    let a0 = a_lines.as_ptr() as *const u8;
                    let b0 = (b_all.as_ptr() as *const u8).add(jb * 2 * tile_bytes);
                    let (c0, row_bytes, first) = if straight && full {
                        let c0 = c.as_mut_ptr().add(i0 * n + j0) as *mut u8;
                        (c0, n * 4, beta == 0.0)
                    } else {
                        (sums.0.as_mut_ptr() as *mut u8, BLOCK * 4, true)
                    };
                    let tiles = Tiles {
                        a: [a0, a0.add(tile_bytes)],
                        b: [b0, b0.add(tile_bytes)],
                        sums: [c0, c0.add(TILE_ROWS * row_bytes)],
                        row_bytes,
                    };
                    block(&tiles, steps, first);
                }
                if !(straight && full) {
                    write_block(&sums, i0, j0, (m, n), alpha, beta, c);
                }
            }
        }
        // SAFETY: releases the tile state configured above.
        unsafe { asm!("tilerelease", options(nostack)) };
    });
}

fn scale(c: &mut [f32], beta: f32) {
    if beta == 0.0 {
        c.fill(0.0);
    } else {
        c.iter_mut().for_each(|v| *v *= beta);
    }
}

/// A `[rows, cols]` matrix given as itself (row-major `data`) or as the transpose of a
/// row-major `[cols, rows]` one.
struct Operand<'a> {
    data: &'a [f32],
    rows: usize,
    cols: usize,
    transposed: bool,
}

impl<'a> Operand<'a> {
    fn new(data: &'a [f32], rows: usize, cols: usize, transposed: bool) -> Self {
        Operand {
            data,
            rows,
            cols,
            transposed,
        }
    }
}

/// Resizes `buf` to `lines` lines, all zero when `padded` (the packing then leaves lines or
/// parts of lines unwritten: op(A) or op(B) ends inside a tile); else every line is written
/// over and what the last call left is kept.
fn sized(buf: &mut Vec<Line>, lines: usize, padded: bool) {
    if padded {
        buf.clear();
    }
    buf.resize(lines, ZERO);
}

/// [`split`] of 16 values, by the CPU's conversion to bfloat16 (ties to even; it reads
/// subnormal values as zero, which moves a product by less than 2⁻¹²⁶).
#[target_feature(enable = "avx512f,avx512bf16")]
#[inline]
fn split16(x: __m512) -> [__m256i; PARTS] {
    let p1 = _mm512_cvtneps_pbh(x);
    let r1 = _mm512_sub_ps(x, _mm512_cvtpbh_ps(p1));
    let p2 = _mm512_cvtneps_pbh(r1);
    let p3 = _mm512_cvtneps_pbh(_mm512_sub_ps(r1, _mm512_cvtpbh_ps(p2)));
    // SAFETY: both are 16 × 16 bits.
    unsafe { [p1, p2, p3].map(|p| std::mem::transmute::<__m256bh, __m256i>(p)) }
}

/// Up to 16 values from `src` (zeros past its end).
///
/// # Safety
/// AVX-512F.
#[inline(always)]
unsafe fn load16(src: &[f32]) -> __m512 {
    let len = src.len().min(16);
    let mask = ((1u32 << len) - 1) as u16;
    // SAFETY: the mask covers only the first `len` values, all inside `src`.
    unsafe { _mm512_maskz_loadu_ps(mask, src.as_ptr()) }
}

/// 16 bfloat16 parts into `dst[..16]`.
///
/// # Safety
/// AVX.
#[inline(always)]
unsafe fn store16(dst: &mut [u16], parts: __m256i) {
    assert!(dst.len() >= 16);
    // SAFETY: 16 u16 values fit `dst`.
    unsafe { _mm256_storeu_si256(dst.as_mut_ptr() as *mut __m256i, parts) }
}

/// Rows `first … first + rows − 1` of a row-major `[·, k]` matrix (`a` is its `[rows, k]`
/// part from row `first`) into `out`, laid out as an A operand: for each tile of 16 rows, for
/// each k-step, the three parts' tiles (16 lines of 32 values, line r holding row r's values).
/// Lines past the rows' or k's end are not written. Each row is read from start to end, so the
/// reads stream from memory.
#[target_feature(enable = "avx512f,avx512bf16")]
fn pack_rows_avx512(a: &[f32], (rows, k): (usize, usize), steps: usize, out: &mut [Line]) {
    let tile_lines = steps * PARTS * TILE_ROWS;
    for (row, values) in a.chunks_exact(k).take(rows).enumerate() {
        let first_line = (row / TILE_ROWS) * tile_lines + row % TILE_ROWS;
        for (step, chunk) in values.chunks(TILE_K).enumerate() {
            for (half, piece) in chunk.chunks(16).enumerate() {
                // SAFETY: AVX-512F is enabled here.
                let parts = split16(unsafe { load16(piece) });
                for (p, lanes) in parts.into_iter().enumerate() {
                    let line = &mut out[first_line + (step * PARTS + p) * TILE_ROWS].0;
                    // SAFETY: AVX is enabled here; `store16` checks that 16 words fit.
                    unsafe { store16(&mut line[16 * half..], lanes) };
                }
            }
        }
    }
}

/// A row-major `[k, n]` matrix into `out`, laid out as a B operand: for each tile of 16
/// columns, for each k-step, the three parts' tiles, line q holding for each of the 16 columns
/// the values of rows 2q and 2q + 1 of the step side by side (as one 32-bit word). A k-step's
/// 32 rows are read tile by tile (they lie together, 64 KiB for n = 512, and stay in L2), and
/// each tile's 48 lines are written one after the other. (Down all rows a column tile at a time,
/// every row or two started a new page, a miss the prefetcher does not see coming; two rows at
/// a time across all tiles wrote 96 lines 48 KiB apart, all in the same few L1 sets.)
#[target_feature(enable = "avx512f,avx512bf16")]
fn pack_pairs_avx512(b: &[f32], (k, n): (usize, usize), steps: usize, out: &mut [Line]) {
    let tile_lines = steps * PARTS * TILE_ROWS;
    let tiles = n.div_ceil(TILE_ROWS);
    for step in 0..steps {
        for tile in 0..tiles {
            let cols = tile * TILE_ROWS..((tile + 1) * TILE_ROWS).min(n);
            let first = tile * tile_lines + step * PARTS * TILE_ROWS;
            for q in 0..TILE_ROWS {
                let kk = step * TILE_K + 2 * q;
                if kk >= k {
                    break;
                }
                // SAFETY: AVX-512F is enabled here.
                let even = split16(unsafe { load16(&b[kk * n..][cols.clone()]) });
                let odd = if kk + 1 < k {
                    // SAFETY: AVX-512F is enabled here.
                    split16(unsafe { load16(&b[(kk + 1) * n..][cols.clone()]) })
                } else {
                    [_mm256_setzero_si256(); PARTS]
                };
                for p in 0..PARTS {
                    let (e, o) = (
                        _mm512_cvtepu16_epi32(even[p]),
                        _mm512_cvtepu16_epi32(odd[p]),
                    );
                    let pair = _mm512_or_si512(e, _mm512_slli_epi32::<16>(o));
                    let line = &mut out[first + p * TILE_ROWS + q].0;
                    // SAFETY: a line is 64 bytes, 16 words, 64-byte aligned.
                    unsafe { _mm512_store_si512(line.as_mut_ptr() as *mut __m512i, pair) };
                }
            }
        }
    }
}

/// Transposes every tile of `lines` (each 16 consecutive lines, as 16 × 16 words of 32 bits):
/// turns the pairwise B layout of a matrix into the A layout of its transpose, and back.
#[target_feature(enable = "avx512f")]
fn transpose_tiles_avx512(lines: &mut [Line]) {
    for tile in lines.chunks_exact_mut(TILE_ROWS) {
        let ptr = tile.as_mut_ptr() as *mut __m512i;
        // SAFETY: 16 lines of 64 bytes, 64-byte aligned.
        let r: [__m512i; 16] = std::array::from_fn(|i| unsafe { _mm512_load_si512(ptr.add(i)) });
        // Within each 128-bit lane: words of rows 2i, 2i + 1, then of rows 4i … 4i + 3.
        let t: [__m512i; 16] = std::array::from_fn(|i| {
            let (a, b) = (r[i & !1], r[i | 1]);
            if i % 2 == 0 {
                _mm512_unpacklo_epi32(a, b)
            } else {
                _mm512_unpackhi_epi32(a, b)
            }
        });
        // u[4g + e], lane l: rows 4g … 4g + 3 of column 4l + e.
        let u: [__m512i; 16] = std::array::from_fn(|i| {
            let (g, e) = (i / 4, i % 4);
            let (a, b) = (t[4 * g + (e / 2)], t[4 * g + 2 + (e / 2)]);
            if e % 2 == 0 {
                _mm512_unpacklo_epi64(a, b)
            } else {
                _mm512_unpackhi_epi64(a, b)
            }
        });
        // Column 4l + e gathers lane l of u[e], u[4 + e], u[8 + e], u[12 + e].
        for e in 0..4 {
            let x0 = _mm512_shuffle_i32x4::<0x44>(u[e], u[4 + e]);
            let x1 = _mm512_shuffle_i32x4::<0xEE>(u[e], u[4 + e]);
            let x2 = _mm512_shuffle_i32x4::<0x44>(u[8 + e], u[12 + e]);
            let x3 = _mm512_shuffle_i32x4::<0xEE>(u[8 + e], u[12 + e]);
            let columns = [
                _mm512_shuffle_i32x4::<0x88>(x0, x2),
                _mm512_shuffle_i32x4::<0xDD>(x0, x2),
                _mm512_shuffle_i32x4::<0x88>(x1, x3),
                _mm512_shuffle_i32x4::<0xDD>(x1, x3),
            ];
            for (l, column) in columns.into_iter().enumerate() {
                // SAFETY: as above.
                unsafe { _mm512_store_si512(ptr.add(4 * l + e), column) };
            }
        }
    }
}

/// Rows i0 … i0 + 31 of op(A) into `out` (two row tiles of `steps` k-steps each) when op(A)
/// is A itself.
fn pack_a_block(a: &Operand, i0: usize, steps: usize, out: &mut Vec<Line>) {
    debug_assert!(!a.transposed);
    let tile_lines = steps * PARTS * TILE_ROWS;
    let rows = BLOCK.min(a.rows - i0);
    let padded = rows < BLOCK || !a.cols.is_multiple_of(TILE_K);
    sized(out, 2 * tile_lines, padded);
    // SAFETY: the tile unit comes with AVX-512F (checked by `usable`'s callers' CPU).
    unsafe { pack_rows_avx512(&a.data[i0 * a.cols..], (rows, a.cols), steps, out) }
}

/// All of op(A) `[m, k]` into `out`, block after block of 32 rows, when op(A) is Aᵀ: A `[k, m]`
/// packed as a B (pairs of its rows, which stream from memory), then each tile transposed.
fn pack_a_transposed(a: &Operand, steps: usize, out: &mut Vec<Line>) {
    debug_assert!(a.transposed);
    let (m, k) = (a.rows, a.cols);
    let tile_lines = steps * PARTS * TILE_ROWS;
    let padded = !k.is_multiple_of(TILE_K) || !m.is_multiple_of(BLOCK);
    sized(out, m.div_ceil(BLOCK) * 2 * tile_lines, padded);
    // SAFETY: as in `pack_a_block`.
    unsafe {
        pack_pairs_avx512(a.data, (k, m), steps, out);
        transpose_tiles_avx512(out);
    }
}

/// All of op(B) `[k, n]` into `out`: for each block of 32 columns, its two column tiles in
/// the pairwise layout (see [`pack_pairs_avx512`]). When op(B) is Bᵀ, B `[n, k]` is packed as
/// an A (its rows stream from memory) and each tile transposed.
fn pack_b(b: &Operand, steps: usize, out: &mut Vec<Line>) {
    let (k, n) = (b.rows, b.cols);
    let tile_lines = steps * PARTS * TILE_ROWS;
    let padded = !k.is_multiple_of(TILE_K) || !n.is_multiple_of(BLOCK);
    sized(out, n.div_ceil(BLOCK) * 2 * tile_lines, padded);
    // SAFETY: as in `pack_a_block`.
    unsafe {
        if b.transposed {
            pack_rows_avx512(b.data, (n, k), steps, out);
            transpose_tiles_avx512(out);
        } else {
            pack_pairs_avx512(b.data, (k, n), steps, out);
        }
    }
}

/// A 32 × 32 block of sums, row-major (4 KiB).
#[repr(C, align(64))]
struct Sums([f32; BLOCK * BLOCK]);

/// Where [`block`] reads and adds: A's two row tiles and B's two column tiles at a k-step,
/// and the sums' two tile rows of 16 × 32 (rows `row_bytes` apart).
struct Tiles {
    a: [*const u8; 2],
    b: [*const u8; 2],
    sums: [*mut u8; 2],
    row_bytes: usize,
}

/// Adds A's two row tiles times B's two column tiles over `steps` k-steps (six part products
/// per step) into the sums' 32 × 32 block, or writes them there when `first`.
///
/// # Safety
/// The tiles are configured (`ldtilecfg` with [`CONFIG`]); each of `tiles.a` and `tiles.b`
/// points at `steps` k-steps of three 1 KiB tiles, 64-byte aligned; each of `tiles.sums` at 16
/// rows of 64 bytes, `row_bytes` apart.
unsafe fn block(tiles: &Tiles, steps: usize, first: bool) {
    // One part product: the four sums += A's row tiles (tmm4, tmm5) times B's column tiles
    // (tmm6, tmm7).
    macro_rules! sums_plus_a_times_b {
        () => {
            concat!(
                "tdpbf16ps tmm0, tmm4, tmm6\n",
                "tdpbf16ps tmm1, tmm4, tmm7\n",
                "tdpbf16ps tmm2, tmm5, tmm6\n",
                "tdpbf16ps tmm3, tmm5, tmm7",
            )
        };
    }
    macro_rules! run {
        ($start:literal) => {
            asm!(
                $start,
                "2:",
                // a₃b₁, a₂b₁, a₂b₂, a₁b₂, a₁b₃, a₁b₁: one operand changes from each to the next
                // a₃b₁
                "tileloadd tmm4, [{a0} + {s}*1 + 2048]",
                "tileloadd tmm5, [{a1} + {s}*1 + 2048]",
                "tileloadd tmm6, [{b0} + {s}*1]",
                "tileloadd tmm7, [{b1} + {s}*1]",
                sums_plus_a_times_b!(),
                // a₂b₁
                "tileloadd tmm4, [{a0} + {s}*1 + 1024]",
                "tileloadd tmm5, [{a1} + {s}*1 + 1024]",
                sums_plus_a_times_b!(),
                // a₂b₂
                "tileloadd tmm6, [{b0} + {s}*1 + 1024]",
                "tileloadd tmm7, [{b1} + {s}*1 + 1024]",
                sums_plus_a_times_b!(),
                // a₁b₂
                "tileloadd tmm4, [{a0} + {s}*1]",
                "tileloadd tmm5, [{a1} + {s}*1]",
                sums_plus_a_times_b!(),
                // a₁b₃
                "tileloadd tmm6, [{b0} + {s}*1 + 2048]",
                "tileloadd tmm7, [{b1} + {s}*1 + 2048]",
                sums_plus_a_times_b!(),
                // a₁b₁
                "tileloadd tmm6, [{b0} + {s}*1]",
                "tileloadd tmm7, [{b1} + {s}*1]",
                sums_plus_a_times_b!(),
                "add {a0}, {step}",
                "add {a1}, {step}",
                "add {b0}, {step}",
                "add {b1}, {step}",
                "dec {n}",
                "jnz 2b",
                "tilestored [{c0} + {cs}*1], tmm0",
                "tilestored [{c0} + {cs}*1 + 64], tmm1",
                "tilestored [{c1} + {cs}*1], tmm2",
                "tilestored [{c1} + {cs}*1 + 64], tmm3",
                a0 = inout(reg) tiles.a[0] => _,
                a1 = inout(reg) tiles.a[1] => _,
                b0 = inout(reg) tiles.b[0] => _,
                b1 = inout(reg) tiles.b[1] => _,
                n = inout(reg) steps => _,
                s = in(reg) 64usize,
                cs = in(reg) tiles.row_bytes,
                c0 = in(reg) tiles.sums[0],
                c1 = in(reg) tiles.sums[1],
                step = const STEP_BYTES,
                options(nostack),
            )
        };
    }
    debug_assert!(steps > 0);
    // SAFETY: as the caller promises; each step reads 3 KiB at each of the four operand
    // pointers and advances them by that.
    unsafe {
        if first {
            run!("tilezero tmm0\ntilezero tmm1\ntilezero tmm2\ntilezero tmm3");
        } else {
            run!(
                "tileloadd tmm0, [{c0} + {cs}*1]\ntileloadd tmm1, [{c0} + {cs}*1 + 64]\ntileloadd tmm2, [{c1} + {cs}*1]\ntileloadd tmm3, [{c1} + {cs}*1 + 64]"
            );
        }
    }
}

/// C's block at (i0, j0) ← α sums + β C, inside C's `[m, n]`.
fn write_block(
    sums: &Sums,
    i0: usize,
    j0: usize,
    (m, n): (usize, usize),
    alpha: f32,
    beta: f32,
    c: &mut [f32],
) {
    let cols = BLOCK.min(n - j0);
    for (row, src) in sums
        .0
        .chunks_exact(BLOCK)
        .take(BLOCK.min(m - i0))
        .enumerate()
    {
        let dst = &mut c[(i0 + row) * n + j0..(i0 + row) * n + j0 + cols];
        if beta == 0.0 {
            for (d, s) in dst.iter_mut().zip(src) {
                *d = alpha * s;
            }
        } else {
            for (d, s) in dst.iter_mut().zip(src) {
                *d = alpha * s + beta * *d;
            }
        }
    }
}

#[cfg(test)]
mod tests;
