//! A cell grid over points in the plane or in space: the pairs in the same or adjacent cells,
//! a superset of the pairs closer than the cell's side, in O(N) at bounded density (the points
//! sorted by cell, then each cell against its own points and a half shell of 13 neighbours).
//!
//! Cell (k_x, k_y, k_z) = ⌊p / side⌋ per axis, computed in f64 from each coordinate and clamped
//! to what 31 key bits hold (2¹⁰ − 2 cells per axis at least): both maps are monotone and move
//! two values less than one side apart at most one cell apart, so no pair closer than `side` is
//! missed whatever the coordinates (huge ones share a clamped cell and are all compared). A
//! point with a NaN or infinite coordinate has no cell: it is paired with every other point.
//! ⌊·⌋ has two routes that give the same cells: AVX2's rounding where the CPU has AVX2, else
//! truncation corrected by one (`floor` is a library call on x86-64's baseline, without
//! SSE4.1's rounding).

use crate::simd::Isa;

/// The bits of a packed cell key: 31, so that a key plus a neighbour row's offset stays below
/// the end sentinel `u32::MAX` (the spare cells at each axis's ends keep it below 2³¹).
const KEY_BITS: u32 = 31;

/// The end of the sorted keys: above every key and every neighbour bound, so that the scans
/// stop on it without a length check.
const SENTINEL: u32 = u32::MAX;

/// Sentinels after the keys: the branch-free search in `candidates` reads up to 3 keys past a
/// position that is at most the first sentinel's.
const PADDING: usize = 4;

/// Reusable storage of a cell grid.
#[derive(Debug, Clone, Default)]
pub struct CellGrid {
    /// cell key · 2³² + point, sorted: the points of a cell are one run.
    sorted: Vec<u64>,
    /// The radix sort's other buffer.
    spare: Vec<u64>,
    /// The cell keys of `sorted`, in its order, then [`PADDING`] times [`SENTINEL`].
    keys: Vec<u32>,
    /// The points of `sorted`, in its order.
    points: Vec<u32>,
    /// Points with a non-finite coordinate.
    wild: Vec<u32>,
    /// Each point's cell before packing.
    cells: Vec<[i64; 3]>,
    /// Bits of the y and z cells in the key.
    shift: [u32; 2],
}

/// ⌊v⌋ without the library call: `v as i64` truncates (and saturates), one less below it.
#[inline(always)]
fn floor_by_truncation(v: f64) -> i64 {
    let t = v as i64;
    t.saturating_sub(((t as f64) > v) as i64)
}

impl CellGrid {
    /// An empty grid; [`CellGrid::build`] fills it.
    pub fn new() -> Self {
        Self::default()
    }

    /// Sorts `count` points, point i at `position(i)` (unused coordinates 0), into cells of
    /// `side`. Cells per axis beyond what 31 key bits hold are merged at the far end (still
    /// correct: more candidates, not fewer).
    ///
    /// # Panics
    /// If `side` is not finite and > 0, or `count` passes `u32::MAX`.
    pub fn build(&mut self, count: usize, side: f64, position: impl Fn(usize) -> [f64; 3]) {
        if !self.build_on(Isa::Avx2, count, side, &position) {
            self.build_with(count, side, position, floor_by_truncation);
        }
    }

    /// [`CellGrid::build`] with ⌊·⌋ compiled for `isa`: AVX2's rounding for [`Isa::Avx2`] and
    /// [`Isa::Avx512`] (the same route), truncation for [`Isa::Baseline`]; for tests that
    /// compare the routes. `false`, and the grid untouched, when the CPU lacks `isa`.
    pub fn build_on(
        &mut self,
        isa: Isa,
        count: usize,
        side: f64,
        position: impl Fn(usize) -> [f64; 3],
    ) -> bool {
        if !isa.available() {
            return false;
        }
        match isa {
            Isa::Baseline => self.build_with(count, side, position, floor_by_truncation),
            #[cfg(target_arch = "x86_64")]
            // SAFETY: the CPU has AVX2 (`isa` is available, and AVX-512 CPUs have AVX2).
            Isa::Avx2 | Isa::Avx512 => unsafe { self.build_avx2(count, side, position) },
            #[cfg(not(target_arch = "x86_64"))]
            Isa::Avx2 | Isa::Avx512 => unreachable!("no x86-64 instruction set elsewhere"),
        }
        true
    }

    /// The sorted keys (cell key · 2³² + point) and the points without a cell: what a route
    /// of [`CellGrid::build`] computed (tests compare them).
    #[cfg(test)]
    pub(super) fn sorted(&self) -> (&[u64], &[u32]) {
        (&self.sorted, &self.wild)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn build_avx2(&mut self, count: usize, side: f64, position: impl Fn(usize) -> [f64; 3]) {
        // A saturating cast: beyond ±2⁶³ cells pins to the ends, as the truncation does.
        self.build_with(count, side, position, |v| v.floor() as i64)
    }

    /// The body of [`CellGrid::build`], inlined into each route with its own ⌊·⌋.
    #[inline(always)]
    fn build_with(
        &mut self,
        count: usize,
        side: f64,
        position: impl Fn(usize) -> [f64; 3],
        floor: impl Fn(f64) -> i64,
    ) {
        assert!(side.is_finite() && side > 0.0, "cell side {side}");
        assert!(u32::try_from(count).is_ok(), "{count} points");
        self.sorted.clear();
        self.wild.clear();
        self.cells.clear();
        let inverse = 1.0 / side;
        let (mut low, mut high) = ([i64::MAX; 3], [i64::MIN; 3]);
        for i in 0..count {
            let p = position(i);
            if p.iter().any(|v| !v.is_finite()) {
                self.wild.push(i as u32);
                self.cells.push([0; 3]);
                continue;
            }
            // Saturating: beyond ±2⁶³ cells pins to the ends, monotone still.
            let cell = p.map(|v| floor(v * inverse));
            for k in 0..3 {
                (low[k], high[k]) = (low[k].min(cell[k]), high[k].max(cell[k]));
            }
            self.cells.push(cell);
        }
        // Bits per axis for its cells offset by 1 and one spare cell at each end (a
        // neighbour's ±1 stays in range); the widest axis gives bits up until 31 remain.
        let mut bits = [0, 1, 2].map(|k| {
            let range = high[k].saturating_sub(low[k]).saturating_add(3).max(3) as u64;
            64 - (range - 1).leading_zeros()
        });
        while bits.iter().sum::<u32>() > KEY_BITS {
            let widest = (0..3).max_by_key(|&k| bits[k]).expect("three axes");
            bits[widest] -= 1;
        }
        self.shift = [bits[1] + bits[2], bits[2]];
        let top = bits.map(|b| (1i64 << b) - 3);
        let mut wild = self.wild.iter().peekable();
        for (i, cell) in self.cells.iter().enumerate() {
            if wild.peek() == Some(&&(i as u32)) {
                wild.next();
                continue;
            }
            let axis = |k: usize| (cell[k].saturating_sub(low[k]).min(top[k]) + 1) as u64;
            let key = (axis(0) << self.shift[0]) | (axis(1) << self.shift[1]) | axis(2);
            self.sorted.push((key << 32) | i as u64);
        }
        radix_sort(&mut self.sorted, &mut self.spare, bits.iter().sum());
        self.keys.clear();
        self.points.clear();
        self.keys
            .extend(self.sorted.iter().map(|&v| (v >> 32) as u32));
        self.keys.extend([SENTINEL; PADDING]);
        self.points.extend(self.sorted.iter().map(|&v| v as u32));
    }

    /// Calls `visit(i, j)`, i < j, once for every pair of points in the same or adjacent cells
    /// and every pair with a point without a cell, in no particular order.
    pub fn candidates(&self, mut visit: impl FnMut(usize, usize)) {
        let (keys, points) = (&self.keys[..], &self.points[..]);
        let mut pair = |i: u32, j: u32| visit(i.min(j) as usize, i.max(j) as usize);
        let [sx, sy] = self.shift;
        // The half shell beyond the cell's own z + 1: the rows (x, y + 1), (x + 1, y − 1),
        // (x + 1, y), (x + 1, y + 1), three cells z − 1 … z + 1 each, contiguous in key order:
        // each row's cells start at key + offset − 1.
        let below_row = [
            (1u32 << sy) - 1,
            (1 << sx) - (1 << sy) - 1,
            (1 << sx) - 1,
            (1 << sx) + (1 << sy) - 1,
        ];
        // Where each row's scan starts: the first key ≥ its lowest cell. The starts move
        // forward only, as the cells are visited in key order.
        let mut starts = [0usize; 4];
        let mut a = 0;
        while a < points.len() {
            let k = keys[a];
            let mut b = a + 1;
            while keys[b] == k {
                b += 1;
            }
            let own = &points[a..b];
            for (p, &i) in own.iter().enumerate() {
                for &j in &own[p + 1..] {
                    pair(i, j);
                }
            }
            // Cell z + 1 of the same row follows this one directly when it is not empty.
            let mut e = b;
            while keys[e] == k + 1 {
                own.iter().for_each(|&i| pair(i, points[e]));
                e += 1;
            }
            for (start, &offset) in starts.iter_mut().zip(&below_row) {
                let (lo, hi) = (k + offset, k + offset + 2);
                // Most advances are 0 to 7 keys: a search of the 7 keys from the start in three
                // steps without a branch (the keys are sorted; the sentinels bound it), where a
                // loop's exit after a varying count was mispredicted at most cells of a sparse
                // cloud; then a loop for longer ones.
                let mut q = *start;
                q += ((keys[q + 3] < lo) as usize) << 2;
                q += ((keys[q + 1] < lo) as usize) << 1;
                q += (keys[q] < lo) as usize;
                while keys[q] < lo {
                    q += 1;
                }
                *start = q;
                while keys[q] <= hi {
                    own.iter().for_each(|&i| pair(i, points[q]));
                    q += 1;
                }
            }
            a = b;
        }
        for (k, &w) in self.wild.iter().enumerate() {
            for other in 0..self.cells.len() as u32 {
                // Pairs of two wild points once, from the first of them.
                if other != w && self.wild[..k].binary_search(&other).is_err() {
                    pair(w, other);
                }
            }
        }
    }
}

/// Sorts `v` by its bits 32 … 32 + `key_bits` (the cell key; the point indices below are
/// already in increasing order, and the sort is stable), 8 bits a pass.
fn radix_sort(v: &mut Vec<u64>, spare: &mut Vec<u64>, key_bits: u32) {
    let mut shift = 32;
    while shift < 32 + key_bits {
        let mut counts = [0usize; 257];
        for &x in v.iter() {
            counts[((x >> shift) & 0xff) as usize + 1] += 1;
        }
        for b in 1..257 {
            counts[b] += counts[b - 1];
        }
        spare.clear();
        spare.resize(v.len(), 0);
        for &x in v.iter() {
            let slot = &mut counts[((x >> shift) & 0xff) as usize];
            spare[*slot] = x;
            *slot += 1;
        }
        std::mem::swap(v, spare);
        shift += 8;
    }
}
