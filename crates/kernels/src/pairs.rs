//! The pairs of points closer than a cut-off: the search of the interaction term W, whose
//! pairs inside the cut-off are few (in the swarm's training, few of the 1225), so that testing
//! each pair one by one was most of the term's time.
//!
//! With AVX-512 a point's squared distances to 16 partners are computed in one register; the
//! partners found are handed to the caller in the order of a loop over i < j. The squared
//! distance is (x_i − x_j)² + (y_i − y_j)² + (z_i − z_j)² summed in that order from 0 (points in
//! the plane have z = 0, which adds +0), so a caller that recomputes it the same way gets the
//! same number bit for bit.

#[cfg(target_arch = "x86_64")]
use crate::simd::Isa;

/// The most points a [`Points`] holds.
pub const MAX_POINTS: usize = 256;
/// Points below which a caller may as well test its pairs one by one (fewer than one register
/// of partners).
pub const MIN_POINTS: usize = 16;

/// Up to [`MAX_POINTS`] points in the plane or in space, one array per coordinate.
#[derive(Debug, Clone)]
pub struct Points {
    coords: [[f32; MAX_POINTS]; 3],
    count: usize,
}

impl Points {
    /// `count` points at the origin, or `None` when `count` passes [`MAX_POINTS`].
    pub fn new(count: usize) -> Option<Self> {
        (count <= MAX_POINTS).then_some(Points {
            coords: [[0.0; MAX_POINTS]; 3],
            count,
        })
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
}

/// Calls `found(i, j)` for every pair i < j whose squared distance is not ≥ `c2` (inside the
/// cut-off, or NaN), in the order of a loop over i, then j.
pub fn pairs_within(points: &Points, c2: f32, found: impl FnMut(usize, usize)) {
    #[cfg(target_arch = "x86_64")]
    if Isa::Avx512.available() {
        // SAFETY: the CPU has AVX-512F (checked just above).
        return unsafe { pairs_avx512(points, c2, found) };
    }
    pairs_scalar(points, c2, found)
}

/// [`pairs_within`] on the vector search (`vector`, where the CPU has AVX-512F; else `false`
/// and nothing is called) or on the scalar one: for tests that compare the two.
pub fn pairs_within_on(
    vector: bool,
    points: &Points,
    c2: f32,
    found: impl FnMut(usize, usize),
) -> bool {
    if !vector {
        pairs_scalar(points, c2, found);
        return true;
    }
    #[cfg(target_arch = "x86_64")]
    if Isa::Avx512.available() {
        // SAFETY: the CPU has AVX-512F (checked just above).
        unsafe { pairs_avx512(points, c2, found) };
        return true;
    }
    false
}

fn pairs_scalar(points: &Points, c2: f32, mut found: impl FnMut(usize, usize)) {
    for i in 0..points.count {
        for j in i + 1..points.count {
            // Not d² ≥ c² rather than d² < c²: a NaN distance (no order) counts.
            let order = points.square_distance(i, j).partial_cmp(&c2);
            if order.is_none_or(|o| o.is_lt()) {
                found(i, j);
            }
        }
    }
}

/// Partners tested together: one AVX-512 register of f32.
#[cfg(target_arch = "x86_64")]
const LANES: usize = 16;

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn pairs_avx512(points: &Points, c2: f32, mut found: impl FnMut(usize, usize)) {
    use std::arch::x86_64::*;
    let count = points.count;
    let padded = count.div_ceil(LANES) * LANES;
    debug_assert!(padded <= MAX_POINTS);
    let p = &points.coords;
    let c2 = _mm512_set1_ps(c2);
    for i in 0..count {
        let pi = [0, 1, 2].map(|k| _mm512_set1_ps(p[k][i]));
        for j0 in ((i + 1) / LANES * LANES..padded).step_by(LANES) {
            let mut d2 = _mm512_setzero_ps();
            for k in 0..3 {
                // SAFETY: j0 + 16 ≤ padded ≤ MAX_POINTS (MAX_POINTS is a multiple of 16), the
                // length of each coordinate array.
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
