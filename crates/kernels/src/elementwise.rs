//! Element-wise kernels over slices, vectorised for the CPU's widest instruction set
//! ([`crate::simd`]).

use crate::math::{MulAdd, tanh_sigma_with};
use crate::simd::{Isa, Vectorised, dispatch, dispatch_on};

/// (σ(x), tanh x) of every value, σ(x) = log(eˣ + e⁻ˣ) (tanh is σ′, kept for a reverse pass).
pub fn sigma_tanh(x: &[f32]) -> (Vec<f32>, Vec<f32>) {
    dispatch(SigmaTanh(x))
}

/// [`sigma_tanh`] compiled for `isa`, or `None` where this CPU does not run it.
pub fn sigma_tanh_on(isa: Isa, x: &[f32]) -> Option<(Vec<f32>, Vec<f32>)> {
    dispatch_on(isa, SigmaTanh(x))
}

/// a ⊙ b.
///
/// # Panics
/// If the lengths differ.
pub fn product(a: &[f32], b: &[f32]) -> Vec<f32> {
    assert_eq!(a.len(), b.len(), "product: lengths differ");
    dispatch(Product(a, b))
}

struct SigmaTanh<'a>(&'a [f32]);

impl Vectorised for SigmaTanh<'_> {
    type Output = (Vec<f32>, Vec<f32>);

    #[inline(always)]
    fn run<M: MulAdd>(self) -> Self::Output {
        let x = self.0;
        let (mut s, mut t) = (vec![0.0f32; x.len()], vec![0.0f32; x.len()]);
        for ((sv, tv), &xv) in s.iter_mut().zip(t.iter_mut()).zip(x) {
            let (th, sg) = tanh_sigma_with::<M>(xv);
            *sv = sg;
            *tv = th;
        }
        (s, t)
    }
}

struct Product<'a>(&'a [f32], &'a [f32]);

impl Vectorised for Product<'_> {
    type Output = Vec<f32>;

    #[inline(always)]
    fn run<M: MulAdd>(self) -> Vec<f32> {
        self.0.iter().zip(self.1).map(|(a, b)| a * b).collect()
    }
}

#[cfg(test)]
mod tests;
