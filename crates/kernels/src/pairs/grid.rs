//! A cell grid over points in the plane or in space: the pairs in the same or adjacent cells,
//! a superset of the pairs closer than the cell's side, in O(N) at bounded density (the points
//! sorted by cell, then each cell against its own points and a half shell of 13 neighbours).
//!
//! Cell (k_x, k_y, k_z) = ⌊p / side⌋ per axis, computed in f64 from each coordinate and clamped
//! to a range of 2²¹ cells per axis: both maps are monotone and move two values less than one
//! side apart at most one cell apart, so no pair closer than `side` is missed whatever the
//! coordinates (huge ones share a clamped cell and are all compared). A point with a NaN or
//! infinite coordinate has no cell: it is paired with every other point.

/// The bits of a packed cell key: the three axes' cells, then the point in the low 32 bits.
const KEY_BITS: u32 = 32;

/// Reusable storage of a cell grid.
#[derive(Debug, Clone, Default)]
pub struct CellGrid {
    /// cell key · 2³² + point, sorted: the points of a cell are one run.
    sorted: Vec<u64>,
    /// The radix sort's other buffer.
    spare: Vec<u64>,
    /// Points with a non-finite coordinate.
    wild: Vec<u32>,
    /// Each point's cell before packing.
    cells: Vec<[i64; 3]>,
    /// Bits of the y and z cells in the key.
    shift: [u32; 2],
}

impl CellGrid {
    /// An empty grid; [`CellGrid::build`] fills it.
    pub fn new() -> Self {
        Self::default()
    }

    /// Sorts `count` points, point i at `position(i)` (unused coordinates 0), into cells of
    /// `side`. Cells per axis beyond what 32 key bits hold are merged at the far end (still
    /// correct: more candidates, not fewer).
    ///
    /// # Panics
    /// If `side` is not finite and > 0, or `count` passes `u32::MAX`.
    pub fn build(&mut self, count: usize, side: f64, position: impl Fn(usize) -> [f64; 3]) {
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
            // A saturating cast: beyond ±2⁶³ cells pins to the ends, monotone still.
            let cell = p.map(|v| (v * inverse).floor() as i64);
            for k in 0..3 {
                (low[k], high[k]) = (low[k].min(cell[k]), high[k].max(cell[k]));
            }
            self.cells.push(cell);
        }
        // Bits per axis for its cells offset by 1 and one spare cell at each end (a
        // neighbour's ±1 stays in range); the widest axis gives bits up until 32 remain.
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
    }

    /// Calls `visit(i, j)`, i < j, once for every pair of points in the same or adjacent cells
    /// and every pair with a point without a cell, in no particular order.
    pub fn candidates(&self, mut visit: impl FnMut(usize, usize)) {
        let s = &self.sorted;
        let key = |q: usize| s[q] >> 32;
        let point = |q: usize| (s[q] & 0xffff_ffff) as u32;
        let pair = |a: u32, b: u32| (a.min(b) as usize, a.max(b) as usize);
        let [sx, sy] = self.shift;
        // The half shell beyond the cell's own z + 1: the rows (x, y + 1), (x + 1, y − 1),
        // (x + 1, y), (x + 1, y + 1), three cells z − 1 … z + 1 each, contiguous in key order.
        let rows: [u64; 4] = [
            1 << sy,
            (1 << sx) - (1 << sy),
            1 << sx,
            (1 << sx) + (1 << sy),
        ];
        let mut row_start = [0usize; 4];
        let mut a = 0;
        while a < s.len() {
            let k = key(a);
            let mut b = a + 1;
            while b < s.len() && key(b) == k {
                b += 1;
            }
            for p in a..b {
                for q in p + 1..b {
                    let (i, j) = pair(point(p), point(q));
                    visit(i, j);
                }
            }
            // Cell z + 1 of the same row follows this one directly when it is not empty.
            let mut e = b;
            while e < s.len() && key(e) == k + 1 {
                for p in a..b {
                    let (i, j) = pair(point(p), point(e));
                    visit(i, j);
                }
                e += 1;
            }
            for (start, &offset) in row_start.iter_mut().zip(&rows) {
                let (lo, hi) = (k + offset - 1, k + offset + 1);
                // The starts move forward only: the cells are visited in key order.
                while *start < s.len() && key(*start) < lo {
                    *start += 1;
                }
                let mut q = *start;
                while q < s.len() && key(q) <= hi {
                    for p in a..b {
                        let (i, j) = pair(point(p), point(q));
                        visit(i, j);
                    }
                    q += 1;
                }
            }
            a = b;
        }
        for (k, &w) in self.wild.iter().enumerate() {
            for other in 0..self.cells.len() as u32 {
                // Pairs of two wild points once, from the first of them.
                if other != w && self.wild[..k].binary_search(&other).is_err() {
                    let (i, j) = pair(w, other);
                    visit(i, j);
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
