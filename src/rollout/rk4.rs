//! Classical fourth-order Runge–Kutta with quadrature of running integrands.
//!
//! The augmented state of SPEC §3 is (z, ℓ, c_HJt, ∫Q, ∫W); only z feeds back into the
//! derivative, so the other components are RK4 quadratures of integrands evaluated at the
//! stages: exactly what RK4 on the augmented state computes, without carrying the augmented
//! state through every stage.
//!
//! In evaluation the state and the integrals are carried as compensated sums
//! ([`CompensatedSum`], [`rk4_step_compensated`]): each step adds an increment of size h to a
//! total of size 1, and f32 rounds every such addition, so plain running sums drift with n_t
//! (the corridor's ℓ + G moved by 1.8e-5 relative from n_t = 10³ to 2·10⁴); compensated, they keep what the
//! roundings drop and agree across n_t to the f32 precision of the increments.

use burn::tensor::Tensor;

use super::combination::{axpy, rk4_increment, rk4_update};

/// The derivative at one stage: ż and the integrands to accumulate.
pub struct Derivative {
    /// ż, `[n, d]`.
    pub dz: Tensor<2>,
    /// Integrands, each `[n, k]` (the same shapes at every stage).
    pub integrands: Vec<Tensor<2>>,
}

/// One RK4 step of size `h` from (t, z). Returns z(t + h), `totals` plus the integrals of the
/// integrands over the step (the integrals alone when `totals` is `None`), and the derivative
/// at the first stage (t, z).
///
/// # Shapes
/// - `z`: `[n, d]`; `totals` and the integrals have the shapes of the integrands.
pub fn rk4_step<F>(
    f: &mut F,
    t: f32,
    z: Tensor<2>,
    h: f32,
    totals: Option<Vec<Tensor<2>>>,
) -> (Tensor<2>, Vec<Tensor<2>>, Derivative)
where
    F: FnMut(f32, Tensor<2>) -> Derivative,
{
    let [k1, k2, k3, k4] = stages(f, t, &z, h);
    let z_next = rk4_update(z, [k1.dz.clone(), k2.dz, k3.dz, k4.dz], h);
    let totals = totals.unwrap_or_else(|| {
        k1.integrands
            .iter()
            .map(|a| Tensor::zeros(a.dims(), &a.device()))
            .collect()
    });
    let integrals = totals
        .into_iter()
        .zip(k1.integrands.iter())
        .zip(k2.integrands)
        .zip(k3.integrands)
        .zip(k4.integrands)
        .map(|((((acc, a), b), c), d)| rk4_update(acc, [a.clone(), b, c, d], h))
        .collect();
    (z_next, integrals, k1)
}

/// The derivatives at RK4's four stages from (t, z).
fn stages<F>(f: &mut F, t: f32, z: &Tensor<2>, h: f32) -> [Derivative; 4]
where
    F: FnMut(f32, Tensor<2>) -> Derivative,
{
    let k1 = f(t, z.clone());
    let k2 = f(t + 0.5 * h, axpy(z.clone(), k1.dz.clone(), 0.5 * h));
    let k3 = f(t + 0.5 * h, axpy(z.clone(), k2.dz.clone(), 0.5 * h));
    let k4 = f(t + h, axpy(z.clone(), k3.dz.clone(), h));
    [k1, k2, k3, k4]
}

/// A running sum kept with Kahan's compensation: the f32 sum and the low-order part of the
/// increments that its roundings dropped, added back with the next increment.
#[derive(Clone)]
pub struct CompensatedSum {
    /// The sum, `[n, k]`.
    sum: Tensor<2>,
    /// What the roundings of `sum` dropped, `[n, k]`.
    lost: Tensor<2>,
}

impl CompensatedSum {
    /// A sum starting at `start` (`[n, k]`).
    pub fn new(start: Tensor<2>) -> Self {
        let lost = start.zeros_like();
        CompensatedSum { sum: start, lost }
    }

    /// Adds `increment` (`[n, k]`).
    pub fn plus(self, increment: Tensor<2>) -> Self {
        let y = increment - self.lost;
        let sum = self.sum.clone() + y.clone();
        let lost = (sum.clone() - self.sum) - y;
        CompensatedSum { sum, lost }
    }

    /// The sum, `[n, k]`.
    pub fn value(&self) -> Tensor<2> {
        self.sum.clone()
    }
}

/// [`rk4_step`] with the state and the totals as compensated sums (evaluation, where nothing is
/// differentiated); the stages are evaluated at the state's sum. Returns z(t + h) and the
/// totals plus the step's integrals (the integrals alone when `totals` is `None`).
///
/// # Shapes
/// - `z`: `[n, d]`; the totals have the shapes of the integrands.
pub fn rk4_step_compensated<F>(
    f: &mut F,
    t: f32,
    z: CompensatedSum,
    h: f32,
    totals: Option<Vec<CompensatedSum>>,
) -> (CompensatedSum, Vec<CompensatedSum>)
where
    F: FnMut(f32, Tensor<2>) -> Derivative,
{
    let [k1, k2, k3, k4] = stages(f, t, &z.sum, h);
    let z_next = z.plus(rk4_increment([k1.dz, k2.dz, k3.dz, k4.dz], h));
    let totals = totals.unwrap_or_else(|| {
        k1.integrands
            .iter()
            .map(|a| CompensatedSum::new(a.zeros_like()))
            .collect()
    });
    let integrals = totals
        .into_iter()
        .zip(k1.integrands)
        .zip(k2.integrands)
        .zip(k3.integrands)
        .zip(k4.integrands)
        .map(|((((acc, a), b), c), d)| acc.plus(rk4_increment([a, b, c, d], h)))
        .collect();
    (z_next, integrals)
}

/// Integrates ż = f(t, z) with `nt` equal RK4 steps over [t0, t1]; returns z(t1).
///
/// # Shapes
/// - `z0`: `[n, d]`; returns `[n, d]`
pub fn rk4<F>(mut f: F, z0: Tensor<2>, t0: f32, t1: f32, nt: usize) -> Tensor<2>
where
    F: FnMut(f32, Tensor<2>) -> Tensor<2>,
{
    let h = (t1 - t0) / nt as f32;
    let mut derivative = |t: f32, z: Tensor<2>| Derivative {
        dz: f(t, z),
        integrands: Vec::new(),
    };
    let mut z = z0;
    for k in 0..nt {
        let t = t0 + k as f32 * h;
        z = rk4_step(&mut derivative, t, z, h, None).0;
    }
    z
}

#[cfg(test)]
mod tests;
