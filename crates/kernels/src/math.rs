//! Elementary functions in `f32` for the host kernels: branch-free, without float-to-int
//! conversions, so that loops over them vectorise (the scalar `expf`, `tanhf` and `log1pf` of
//! the C library do not). About 1 ulp each (the Cephes polynomials).

const LOG2E: f32 = std::f32::consts::LOG2_E;
/// 1.5 · 2²³: adding and subtracting it rounds an f32 of magnitude < 2²² to an integer.
const ROUND: f32 = 12_582_912.0;
/// ln 2 split in a part exact in few bits and the rest (Cephes).
const LN2_HI: f32 = 0.693_359_4;
const LN2_LO: f32 = -2.121_944_4e-4;

/// How the polynomials below evaluate a·x + b: [`Fused`] as one fused multiply-add (for code
/// compiled where the CPU has FMA: one rounding, and half the instructions of the Horner
/// chains), [`Plain`] as a multiplication and an addition (where FMA would be a slow library
/// call). The public functions without a suffix are the [`Plain`] ones.
pub trait MulAdd {
    fn mul_add(a: f32, x: f32, b: f32) -> f32;
}

/// a·x + b with one rounding ([`f32::mul_add`]).
pub enum Fused {}

/// a·x + b as a multiplication, then an addition.
pub enum Plain {}

impl MulAdd for Fused {
    #[inline(always)]
    fn mul_add(a: f32, x: f32, b: f32) -> f32 {
        a.mul_add(x, b)
    }
}

impl MulAdd for Plain {
    #[inline(always)]
    fn mul_add(a: f32, x: f32, b: f32) -> f32 {
        a * x + b
    }
}

/// What code compiled for the target's baseline uses: AArch64 always has FMA, x86-64 does not.
#[cfg(target_arch = "aarch64")]
pub type Baseline = Fused;
/// What code compiled for the target's baseline uses: AArch64 always has FMA, x86-64 does not.
#[cfg(not(target_arch = "aarch64"))]
pub type Baseline = Plain;

/// e^y for y ≤ 0 (clamped at −87, where e^y ≈ 1.6e-38 is still normal); about 1 ulp, the
/// Cephes `expf` polynomial. Branch-free and without float-to-int conversions, so that loops
/// over it vectorise: adding 1.5·2²³ rounds y·log₂e to the integer n and leaves n in the low
/// bits, from which 2ⁿ is assembled directly.
#[inline(always)]
pub fn exp_nonpositive(y: f32) -> f32 {
    exp_nonpositive_with::<Plain>(y)
}

/// [`exp_nonpositive`] with its multiply-adds evaluated as `M` says.
#[inline(always)]
pub fn exp_nonpositive_with<M: MulAdd>(y: f32) -> f32 {
    let y = if y < -87.0 { -87.0 } else { y };
    let shifted = M::mul_add(y, LOG2E, ROUND);
    let n = shifted - ROUND;
    let r = M::mul_add(n, -LN2_LO, M::mul_add(n, -LN2_HI, y));
    let mut p = 1.987_569_2e-4;
    for c in [
        1.398_199_9e-3,
        8.333_452e-3,
        4.166_579_6e-2,
        1.666_666_5e-1,
        5e-1,
    ] {
        p = M::mul_add(p, r, c);
    }
    let p = M::mul_add(p, r * r, r) + 1.0;
    let n_bits = shifted.to_bits().wrapping_sub(ROUND.to_bits()); // n, two's complement
    p * f32::from_bits(n_bits.wrapping_add(127) << 23)
}

/// ln(1 + e) for e ∈ [0, 1]; about 1 ulp, the Cephes `logf` polynomial on the reduced argument
/// f = e (exact, so tiny e keep their precision) or, above √2 − 1, 1 + e = 2(1 + f) with
/// f = (e − 1)/2.
#[inline(always)]
fn ln_1p_unit<M: MulAdd>(e: f32) -> f32 {
    let hi = e > std::f32::consts::SQRT_2 - 1.0;
    let f = if hi { (e - 1.0) * 0.5 } else { e };
    let k = if hi { 1.0 } else { 0.0 };
    let z = f * f;
    let mut p = 7.037_683_6e-2;
    for c in [
        -1.151_461e-1,
        1.167_699_9e-1,
        -1.242_014_1e-1,
        1.424_932_3e-1,
        -1.666_805_8e-1,
        2.000_071_4e-1,
        -2.499_999_4e-1,
        3.333_333e-1,
    ] {
        p = M::mul_add(p, f, c);
    }
    let p = p * f * z;
    f + (M::mul_add(k, LN2_LO, p) - 0.5 * z) + k * LN2_HI
}

/// (tanh u, σ(u)) with σ(u) = log(eᵘ + e⁻ᵘ) = |u| + ln(1 + e^{−2|u|}), sharing e^{−2|u|}.
#[inline(always)]
pub fn tanh_sigma(u: f32) -> (f32, f32) {
    tanh_sigma_with::<Plain>(u)
}

/// [`tanh_sigma`] with its multiply-adds evaluated as `M` says.
#[inline(always)]
pub fn tanh_sigma_with<M: MulAdd>(u: f32) -> (f32, f32) {
    let x = u.abs();
    let e = exp_nonpositive_with::<M>(-2.0 * x);
    (tanh_from::<M>(u, x, e), x + ln_1p_unit::<M>(e))
}

/// tanh u alone (one exponential, no logarithm).
#[inline(always)]
pub fn tanh(u: f32) -> f32 {
    tanh_with::<Plain>(u)
}

/// [`tanh`] with its multiply-adds evaluated as `M` says.
#[inline(always)]
pub fn tanh_with<M: MulAdd>(u: f32) -> f32 {
    let x = u.abs();
    tanh_from::<M>(u, x, exp_nonpositive_with::<M>(-2.0 * x))
}

/// tanh u from x = |u| and e = e^{−2x}: (1 − e)/(1 + e), and below x = 0.625, where 1 − e
/// would cancel, the Cephes odd polynomial.
#[inline(always)]
fn tanh_from<M: MulAdd>(u: f32, x: f32, e: f32) -> f32 {
    let z = x * x;
    let mut p = -5.704_988_7e-3;
    for c in [2.063_909e-2, -5.373_971_6e-2, 1.333_144_2e-1, -3.333_328e-1] {
        p = M::mul_add(p, z, c);
    }
    let small = M::mul_add(p * z, x, x);
    let large = (1.0 - e) / (1.0 + e);
    let th = if x < 0.625 { small } else { large };
    th.copysign(u)
}

#[cfg(test)]
mod tests;
