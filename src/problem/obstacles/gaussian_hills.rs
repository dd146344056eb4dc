//! Soft Gaussian hills: Q_o(p) = Σ_c N(p; μ_c, Σ), the same in both modes (the corridor's
//! obstacle, SPEC §5.1). A cost, not a region: no hard region to certify.

use burn::tensor::Tensor;

use super::gaussian::{Gaussian, sum_formula};
use super::{HardRegion, Mode, Obstacle};
use neural_oc_kernels::math::{MulAdd, exp_nonpositive};
use neural_oc_kernels::simd::{Vectorised, dispatch};

/// Hills of one shared diagonal covariance.
#[derive(Debug, Clone)]
pub struct GaussianHills {
    hills: Vec<Gaussian>,
    norm: f32,
    /// The hills' means one after the other, `[hills, q]`, and 1/Σ_k `[q]`: the host form,
    /// read at every RK4 stage for every agent.
    means: Vec<f32>,
    inverse_variance: Vec<f32>,
}

impl GaussianHills {
    pub fn new(centres: &[Vec<f32>], variance: &[f32]) -> Self {
        let hills: Vec<Gaussian> = centres
            .iter()
            .map(|c| Gaussian {
                mean: c.clone(),
                variance: variance.to_vec(),
            })
            .collect();
        let norm = hills.first().map_or(1.0, Gaussian::normalisation);
        GaussianHills {
            hills,
            norm,
            means: centres.concat(),
            inverse_variance: variance.iter().map(|v| 1.0 / v).collect(),
        }
    }
}

impl Obstacle for GaussianHills {
    /// Σ_c N(p; μ_c, Σ), each density as in [`Gaussian::density`] but with the shared 1/Σ
    /// (as the tensor formula has it) and the means read from one array.
    fn agent_value(&self, p: &[f32], mut grad: Option<&mut [f32]>, _mode: Mode) -> f32 {
        let q = p.len();
        let inv = &self.inverse_variance[..q];
        let mut total = 0.0f32;
        for mu in self.means.chunks_exact(q) {
            let mut e = 0.0f32;
            for ((&pk, &mk), &ik) in p.iter().zip(mu).zip(inv) {
                let dk = pk - mk;
                e += dk * dk * ik;
            }
            let density = exp_nonpositive(e * -0.5) * self.norm;
            total += density;
            if let Some(g) = grad.as_deref_mut() {
                for (((gk, &pk), &mk), &ik) in g.iter_mut().zip(p).zip(mu).zip(inv) {
                    *gk -= density * (pk - mk) * ik;
                }
            }
        }
        total
    }

    /// Across states in vector lanes for positions in the plane or in space (the corridor's
    /// hills are a tenth of its training iteration agent by agent), the arithmetic of
    /// [`Self::agent_value`] in the same order, so the same numbers bit for bit.
    fn agent_values(
        &self,
        z: &[f32],
        d: usize,
        offset: usize,
        dim: usize,
        values: &mut [f32],
        grad: Option<&mut [f32]>,
        mode: Mode,
    ) {
        let rows = values.len();
        assert!(
            z.len() >= rows * d && offset + dim <= d,
            "agent_values: block shape"
        );
        assert!(grad.as_ref().is_none_or(|g| g.len() >= rows * d));
        match dim {
            2 => dispatch(HillsAcross::<2> {
                hills: self,
                z,
                d,
                offset,
                values,
                grad,
            }),
            3 => dispatch(HillsAcross::<3> {
                hills: self,
                z,
                d,
                offset,
                values,
                grad,
            }),
            _ => super::agent_values_one_by_one(self, z, d, offset, dim, values, grad, mode),
        }
    }

    fn agent_formula(&self, p: Tensor<3>, _mode: Mode) -> Tensor<3> {
        sum_formula(&self.hills, p)
    }

    fn hard_regions(&self) -> Vec<HardRegion> {
        Vec::new()
    }
}

/// States per block of [`hills_across`]: its lanes' working set (positions, derivatives and
/// sums of 64 states) stays in the first-level cache.
const BLOCK: usize = 64;

/// [`hills_across`] for positions of `Q` coordinates, compiled for the CPU's widest
/// instruction set.
struct HillsAcross<'a, const Q: usize> {
    hills: &'a GaussianHills,
    z: &'a [f32],
    d: usize,
    offset: usize,
    values: &'a mut [f32],
    grad: Option<&'a mut [f32]>,
}

impl<const Q: usize> Vectorised for HillsAcross<'_, Q> {
    type Output = ();

    #[inline(always)]
    fn run<M: MulAdd>(self) {
        hills_across::<Q>(
            self.hills,
            self.z,
            self.d,
            self.offset,
            self.values,
            self.grad,
        )
    }
}

/// Σ_c N(p_s; μ_c, Σ) for the position p_s = `z[s·d + offset ..][..Q]` of each state s, added
/// to `values[s]`, and its derivative added to `grad` at the same entries: the positions of
/// [`BLOCK`] states are copied into one array per coordinate, so that each hill is one loop over
/// states in vector lanes. Per state the operations are those of
/// [`GaussianHills::agent_value`], in its order.
#[inline(always)]
fn hills_across<const Q: usize>(
    hills: &GaussianHills,
    z: &[f32],
    d: usize,
    offset: usize,
    values: &mut [f32],
    mut grad: Option<&mut [f32]>,
) {
    let mut inv = [0.0f32; Q];
    inv.copy_from_slice(&hills.inverse_variance[..Q]);
    let norm = hills.norm;
    for first in (0..values.len()).step_by(BLOCK) {
        let n = (values.len() - first).min(BLOCK);
        let mut p = [[0.0f32; BLOCK]; Q];
        let mut g = [[0.0f32; BLOCK]; Q];
        let mut total = [0.0f32; BLOCK];
        for s in 0..n {
            let at = (first + s) * d + offset;
            for k in 0..Q {
                p[k][s] = z[at + k];
            }
            if let Some(gr) = grad.as_deref() {
                for k in 0..Q {
                    g[k][s] = gr[at + k];
                }
            }
        }
        for mu in hills.means.chunks_exact(Q) {
            let mut density = [0.0f32; BLOCK];
            for s in 0..BLOCK {
                let mut e = 0.0f32;
                for k in 0..Q {
                    let dk = p[k][s] - mu[k];
                    e += dk * dk * inv[k];
                }
                density[s] = exp_nonpositive(e * -0.5) * norm;
                total[s] += density[s];
            }
            if grad.is_some() {
                for k in 0..Q {
                    for s in 0..BLOCK {
                        g[k][s] -= density[s] * (p[k][s] - mu[k]) * inv[k];
                    }
                }
            }
        }
        for s in 0..n {
            values[first + s] += total[s];
            if let Some(gr) = grad.as_deref_mut() {
                let at = (first + s) * d + offset;
                for k in 0..Q {
                    gr[at + k] = g[k][s];
                }
            }
        }
    }
}
