//! The pairs of points closer than a cut-off: the search of the interaction term W, whose
//! pairs inside the cut-off are few, so that testing each pair one by one was most of the
//! term's time.
//!
//! Below [`grid_from`] points every pair is tested, with AVX-512 a point's squared distances
//! to 16 partners in one register; from there on a cell grid of side a little above the
//! cut-off ([`CellGrid`]) lists the candidates in O(N) at bounded density, and only those are
//! tested. Every route hands the pairs found to the caller in the order of a loop over i < j
//! (the grid's are sorted), and computes the squared distance as
//! (x_i − x_j)² + (y_i − y_j)² + (z_i − z_j)² summed in that order from 0 (points in the plane
//! have z = 0, which adds +0), so a caller that recomputes it the same way gets the same
//! number bit for bit, and the same sums whatever the route.

mod grid;

pub use grid::CellGrid;

#[cfg(target_arch = "x86_64")]
use crate::simd::Isa;

/// Points below which a caller may as well test its pairs one by one (fewer than one register
/// of partners).
pub const MIN_POINTS: usize = 16;

/// Points from which [`Points::pairs_within`] searches the cell grid rather than all pairs:
/// where the two cost the same on a swarm's cloud, which is later with AVX-512's 16 partners
/// a test (docs/performance.md, "A thousand agents"; `cargo bench --bench pairs`).
pub fn grid_from() -> usize {
    #[cfg(target_arch = "x86_64")]
    if Isa::Avx512.available() {
        return GRID_FROM_AVX512;
    }
    GRID_FROM_SCALAR
}

const GRID_FROM_AVX512: usize = 400;
const GRID_FROM_SCALAR: usize = 64;

/// The cell side over the cut-off: a margin over f32's rounding of the squared distance, so
/// that a pair found inside is never in cells two apart.
const SIDE_MARGIN: f64 = 1.001;

/// How [`Points::pairs_within_on`] searches.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Route {
    /// Every pair, one at a time.
    Scalar,
    /// Every pair, 16 partners per AVX-512 register.
    Avx512,
    /// The candidates of a cell grid.
    Grid,
}

/// Points in the plane or in space, one array per coordinate, with the search's storage
/// (reused from one search to the next).
#[derive(Debug, Clone)]
pub struct Points {
    /// Each coordinate padded with zeros to a multiple of [`LANES`].
    coords: [Vec<f32>; 3],
    count: usize,
    grid: CellGrid,
    /// The grid's pairs found, i · 2³² + j, sorted before they are handed out.
    found: Vec<u64>,
}

impl Points {
    /// `count` points at the origin.
    pub fn new(count: usize) -> Self {
        let padded = count.div_ceil(LANES) * LANES;
        Points {
            coords: [0, 1, 2].map(|_| vec![0.0; padded]),
            count,
            grid: CellGrid::new(),
            found: Vec::new(),
        }
    }

    /// The number of points.
    pub fn len(&self) -> usize {
        self.count
    }

    /// Whether there are no points.
    pub fn is_empty(&self) -> bool {
        self.count == 0
    }

    /// Sets point `i` to `p` (1 to 3 coordinates; the others stay 0).
    ///
    /// # Panics
    /// If `i ≥ len()` or `p` has more than 3 coordinates.
    pub fn set(&mut self, i: usize, p: &[f32]) {
        assert!(i < self.count, "point {i} of {}", self.count);
        assert!(p.len() <= 3, "{} coordinates", p.len());
        for (k, &v) in p.iter().enumerate() {
            self.coords[k][i] = v;
        }
    }

    fn square_distance(&self, i: usize, j: usize) -> f32 {
        let mut d2 = 0.0f32;
        for c in &self.coords {
            let d = c[i] - c[j];
            d2 += d * d;
        }
        d2
    }

    /// Calls `found(i, j)` for every pair i < j whose squared distance is not ≥ `c2` (inside
    /// the cut-off, or NaN), in the order of a loop over i, then j.
    pub fn pairs_within(&mut self, c2: f32, found: impl FnMut(usize, usize)) {
        if self.count >= grid_from() {
            return self.pairs_grid(c2, found);
        }
        #[cfg(target_arch = "x86_64")]
        if Isa::Avx512.available() {
            // SAFETY: the CPU has AVX-512F (checked just above).
            return unsafe { pairs_avx512(self, c2, found) };
        }
        pairs_scalar(self, c2, found)
    }

    /// [`Points::pairs_within`] on `route`, whatever the count: for tests that compare the
    /// routes. `false`, and nothing called, when the CPU lacks the route.
    pub fn pairs_within_on(
        &mut self,
        route: Route,
        c2: f32,
        found: impl FnMut(usize, usize),
    ) -> bool {
        match route {
            Route::Scalar => pairs_scalar(self, c2, found),
            Route::Grid => self.pairs_grid(c2, found),
            Route::Avx512 => {
                #[cfg(target_arch = "x86_64")]
                if Isa::Avx512.available() {
                    // SAFETY: the CPU has AVX-512F (checked just above).
                    unsafe { pairs_avx512(self, c2, found) };
                    return true;
                }
                return false;
            }
        }
        true
    }

    /// The grid's candidates tested like [`pairs_scalar`]'s pairs, then handed out in its
    /// order. A cut-off that is not finite and > 0 has no cells: every pair is tested.
    fn pairs_grid(&mut self, c2: f32, mut found: impl FnMut(usize, usize)) {
        let side = (c2 as f64).sqrt() * SIDE_MARGIN;
        if !(side.is_finite() && side > 0.0) {
            return pairs_scalar(self, c2, found);
        }
        let mut grid = std::mem::take(&mut self.grid);
        let mut kept = std::mem::take(&mut self.found);
        let c = &self.coords;
        grid.build(self.count, side, |i| [0, 1, 2].map(|k| c[k][i] as f64));
        kept.clear();
        grid.candidates(|i, j| {
            if inside(self.square_distance(i, j), c2) {
                kept.push(((i as u64) << 32) | j as u64);
            }
        });
        kept.sort_unstable();
        for &ij in &kept {
            found((ij >> 32) as usize, (ij & 0xffff_ffff) as usize);
        }
        self.grid = grid;
        self.found = kept;
    }
}

/// Not d² ≥ c² rather than d² < c²: a NaN distance (no order) counts.
#[inline(always)]
fn inside(d2: f32, c2: f32) -> bool {
    d2.partial_cmp(&c2).is_none_or(|o| o.is_lt())
}

fn pairs_scalar(points: &Points, c2: f32, mut found: impl FnMut(usize, usize)) {
    for i in 0..points.count {
        for j in i + 1..points.count {
            if inside(points.square_distance(i, j), c2) {
                found(i, j);
            }
        }
    }
}

/// Partners tested together: one AVX-512 register of f32.
const LANES: usize = 16;

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn pairs_avx512(points: &Points, c2: f32, mut found: impl FnMut(usize, usize)) {
    use std::arch::x86_64::*;
    let count = points.count;
    let padded = count.div_ceil(LANES) * LANES;
    let p = &points.coords;
    let c2 = _mm512_set1_ps(c2);
    for i in 0..count {
        let pi = [0, 1, 2].map(|k| _mm512_set1_ps(p[k][i]));
        for j0 in ((i + 1) / LANES * LANES..padded).step_by(LANES) {
            let mut d2 = _mm512_setzero_ps();
            for k in 0..3 {
                // SAFETY: j0 + 16 ≤ padded, the length of each coordinate array (`Points::new`
                // pads them to a multiple of 16).
                let pj = unsafe { _mm512_loadu_ps(p[k].as_ptr().add(j0)) };
                let d = _mm512_sub_ps(pi[k], pj);
                d2 = _mm512_add_ps(d2, _mm512_mul_ps(d, d));
            }
            // Not d² ≥ c² (true for NaN), for the partners j0 + l with i < j < count.
            let not_outside = _mm512_cmp_ps_mask::<_CMP_NGE_UQ>(d2, c2) as u32;
            let (first, end) = ((i + 1).saturating_sub(j0), (count - j0).min(LANES));
            let partners = ((1u32 << end) - 1) & !((1u32 << first) - 1);
            let mut inside = not_outside & partners;
            while inside != 0 {
                let j = j0 + inside.trailing_zeros() as usize;
                inside &= inside - 1;
                found(i, j);
            }
        }
    }
}

#[cfg(test)]
mod tests;
