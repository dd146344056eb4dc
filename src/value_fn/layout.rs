//! Where each of Φ's parameters sits in the packed vector θ, and θ packed once for the host
//! kernel of an iteration ([`PackedTheta`]).

use std::ops::Range;

use neural_oc_kernels::{MatRef, Weights};

/// Where each parameter of Φ sits in the packed vector θ: for each layer i = 0 … n_th−1, K_i
/// `[fan_in, m]` then b_i `[m]`; then w `[m]`, Aᵀ `[d+1, r]` and b `[d+1]`, all row-major
/// (c does not enter ∇Φ).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Layout {
    pub d: usize,
    pub m: usize,
    pub n_th: usize,
    pub r: usize,
}

impl Layout {
    /// d + 1, the width of a space-time point.
    pub fn d1(&self) -> usize {
        self.d + 1
    }

    /// The ResNet step h = 1/(n_th − 1).
    pub fn h(&self) -> f32 {
        1.0 / (self.n_th as f32 - 1.0)
    }

    fn fan_in(&self, i: usize) -> usize {
        if i == 0 { self.d + 1 } else { self.m }
    }

    fn layer_start(&self, i: usize) -> usize {
        if i == 0 {
            0
        } else {
            (self.d1() + 1) * self.m + (i - 1) * (self.m + 1) * self.m
        }
    }

    /// K_i, `[fan_in, m]`.
    pub fn k(&self, i: usize) -> Range<usize> {
        let s = self.layer_start(i);
        s..s + self.fan_in(i) * self.m
    }

    /// b_i, `[m]`.
    pub fn bias(&self, i: usize) -> Range<usize> {
        let s = self.k(i).end;
        s..s + self.m
    }

    /// w, `[m]`.
    pub fn w(&self) -> Range<usize> {
        let s = self.layer_start(self.n_th);
        s..s + self.m
    }

    /// Aᵀ, `[d+1, r]`.
    pub fn a(&self) -> Range<usize> {
        let s = self.w().end;
        s..s + self.d1() * self.r
    }

    /// b, `[d+1]`.
    pub fn b(&self) -> Range<usize> {
        let s = self.a().end;
        s..s + self.d1()
    }

    /// The length of θ.
    pub fn len(&self) -> usize {
        self.b().end
    }

    /// Whether θ is empty (never, for a valid Φ).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// θ's values on the host, with the weight matrices the host kernel multiplies by at every RK4
/// stage as [`Weights`] (packed once for the tile unit where the products go there, and shared
/// by the threads): made once per rollout ([`super::GradientAt`]), kept by the tapes of its
/// stages for their reverse passes.
#[derive(Debug)]
pub struct PackedTheta {
    layout: Layout,
    values: Vec<f32>,
    /// K₀ₓ `[d, m]` (K₀'s rows without the time row), K₀ₓᵀ, K₀ `[d+1, m]` and K₀ᵀ.
    pub(super) k0x: Weights,
    pub(super) k0x_t: Weights,
    pub(super) k0: Weights,
    pub(super) k0_t: Weights,
    /// K_i and K_iᵀ for i = 1 … n_th−1 (at index i − 1).
    pub(super) k: Vec<Weights>,
    pub(super) k_t: Vec<Weights>,
    /// diag(w) K_Lᵀ (L = n_th − 1): (T_L ⊙ w) K_Lᵀ = T_L (diag(w) K_Lᵀ).
    pub(super) kw_t: Weights,
}

impl PackedTheta {
    /// θ's values `[layout.len()]`, packed as [`Layout`] says.
    ///
    /// # Panics
    /// If `values` has the wrong length, or the layout has d = 0 or n_th < 2.
    pub fn new(layout: Layout, values: Vec<f32>) -> Self {
        assert_eq!(values.len(), layout.len(), "θ has the wrong length");
        assert!(
            layout.d > 0 && layout.n_th >= 2,
            "Φ needs d ≥ 1 and n_th ≥ 2"
        );
        let (d, d1, m, l) = (layout.d, layout.d1(), layout.m, layout.n_th - 1);
        let k0 = &values[layout.k(0)];
        let k0x = MatRef::new(&k0[..d * m], d, m);
        let k0m = MatRef::new(k0, d1, m);
        let ks: Vec<MatRef> = (1..=l)
            .map(|i| MatRef::new(&values[layout.k(i)], m, m))
            .collect();
        let w = &values[layout.w()];
        let mut kw = values[layout.k(l)].to_vec();
        for row in kw.chunks_exact_mut(m) {
            for (kv, wv) in row.iter_mut().zip(w) {
                *kv *= wv;
            }
        }
        PackedTheta {
            k0x: Weights::new(k0x),
            k0x_t: Weights::new(k0x.t()),
            k0: Weights::new(k0m),
            k0_t: Weights::new(k0m.t()),
            k: ks.iter().map(|&k| Weights::new(k)).collect(),
            k_t: ks.iter().map(|&k| Weights::new(k.t())).collect(),
            kw_t: Weights::new(MatRef::new(&kw, m, m).t()),
            layout,
            values,
        }
    }

    /// The layout θ is packed in.
    pub fn layout(&self) -> &Layout {
        &self.layout
    }

    /// θ's values.
    pub fn values(&self) -> &[f32] {
        &self.values
    }
}
