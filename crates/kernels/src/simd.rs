//! Code compiled once per instruction set and picked at run time, behind a safe call.
//!
//! A loop written once in plain Rust vectorises for whatever instruction set the function it is
//! compiled into allows. [`dispatch`] runs a [`Vectorised`] computation in a copy compiled with
//! AVX-512F and FMA, or with AVX2 and FMA, when the CPU has them (asked at run time), else in a
//! copy for the target's baseline. The computation's [`Vectorised::run`] is `#[inline(always)]`
//! in every implementation, so that its body, and the `#[inline(always)]` functions it calls,
//! are compiled into each copy; generic over [`MulAdd`], it evaluates multiply-adds as one fused
//! instruction in the copies that have FMA and as a multiplication and an addition in the
//! baseline one (where a fused multiply-add would be a library call).
//!
//! This is the crate's one `#[target_feature]` dispatch for code of its callers: they implement
//! [`Vectorised`] for a struct holding their arguments and stay free of `unsafe`. The tests of a
//! caller run every copy the CPU can run with [`dispatch_on`].

#[cfg(target_arch = "x86_64")]
use crate::math::Fused;
use crate::math::{Baseline, MulAdd};

/// A computation to compile once per [`Isa`]; see the module documentation.
pub trait Vectorised {
    /// What the computation returns.
    type Output;

    /// The computation, with its multiply-adds evaluated as `M` says. Implementations mark it
    /// `#[inline(always)]`, or it is compiled once, for the baseline, and called from each copy.
    fn run<M: MulAdd>(self) -> Self::Output;
}

/// The instruction sets [`dispatch`] compiles a computation for, the widest first.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Isa {
    /// AVX-512F with FMA (x86-64).
    Avx512,
    /// AVX2 with FMA (x86-64).
    Avx2,
    /// The target's baseline (SSE2 on x86-64), multiply-adds as [`Baseline`] says.
    Baseline,
}

impl Isa {
    /// Every instruction set, the widest first.
    pub const ALL: [Isa; 3] = [Isa::Avx512, Isa::Avx2, Isa::Baseline];

    /// Whether this CPU runs code compiled for `self`, and [`ceiling`] allows it.
    pub fn available(self) -> bool {
        if self.rank() > ceiling().unwrap_or(Isa::Avx512).rank() {
            return false;
        }
        match self {
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => {
                std::is_x86_feature_detected!("avx512f") && std::is_x86_feature_detected!("fma")
            }
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 => {
                std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
            }
            #[cfg(not(target_arch = "x86_64"))]
            Isa::Avx512 | Isa::Avx2 => false,
            Isa::Baseline => true,
        }
    }

    /// 0 for the baseline, then wider.
    fn rank(self) -> u8 {
        match self {
            Isa::Baseline => 0,
            Isa::Avx2 => 1,
            Isa::Avx512 => 2,
        }
    }

    /// The widest instruction set this CPU runs.
    pub fn best() -> Isa {
        Isa::ALL
            .into_iter()
            .find(|isa| isa.available())
            .unwrap_or(Isa::Baseline)
    }
}

/// The environment variable that caps the instruction sets of this crate's kernels.
pub const ISA_VAR: &str = "NEURAL_OC_ISA";

/// The widest instruction set that `NEURAL_OC_ISA` lets this crate's kernels use: `avx512`
/// (or unset: every set the CPU has), `avx2` or `baseline`. It lets the routes of a narrower
/// CPU (an AVX2-only one: the all-pairs search without AVX-512, the cell grid from 64 points)
/// be timed, profiled and tested on a wider one. The `gemm` crate's micro-kernels pick their
/// own instruction set and are not capped; the tile unit (AMX) needs AVX-512 and goes with it.
/// Read once per process (every [`Isa::available`] asks, so this allocates nothing); `Err`
/// names the variable, its value and the allowed values.
pub fn ceiling() -> Result<Isa, &'static str> {
    static CEILING: std::sync::OnceLock<Result<Isa, String>> = std::sync::OnceLock::new();
    match CEILING.get_or_init(|| parse_ceiling(std::env::var(ISA_VAR).ok().as_deref())) {
        Ok(isa) => Ok(*isa),
        Err(e) => Err(e.as_str()),
    }
}

/// [`ceiling`] of a value of `NEURAL_OC_ISA` (`None`: unset).
pub fn parse_ceiling(value: Option<&str>) -> Result<Isa, String> {
    match value.map(|v| v.trim().to_ascii_lowercase()).as_deref() {
        None | Some("" | "avx512") => Ok(Isa::Avx512),
        Some("avx2") => Ok(Isa::Avx2),
        Some("baseline") => Ok(Isa::Baseline),
        Some(_) => Err(format!(
            "{ISA_VAR}={:?}: allowed values are avx512 (the default), avx2 and baseline",
            value.unwrap_or_default()
        )),
    }
}

/// Runs `v` in the copy compiled for the widest instruction set this CPU has.
pub fn dispatch<V: Vectorised>(v: V) -> V::Output {
    #[cfg(target_arch = "x86_64")]
    {
        if Isa::Avx512.available() {
            // SAFETY: the CPU has AVX-512F and FMA (checked just above).
            return unsafe { avx512(v) };
        }
        if Isa::Avx2.available() {
            // SAFETY: the CPU has AVX2 and FMA (checked just above).
            return unsafe { avx2(v) };
        }
    }
    v.run::<Baseline>()
}

/// Runs `v` in the copy for the widest instruction set this CPU has that is not wider than
/// `widest`: for loops too short to gain from AVX-512's width (one state's ∇Φ in the real-time
/// controller ran slower in the AVX-512 copy than in the AVX2 one).
pub fn dispatch_up_to<V: Vectorised>(widest: Isa, v: V) -> V::Output {
    #[cfg(target_arch = "x86_64")]
    {
        if widest == Isa::Avx512 && Isa::Avx512.available() {
            // SAFETY: the CPU has AVX-512F and FMA (checked just above).
            return unsafe { avx512(v) };
        }
        if widest != Isa::Baseline && Isa::Avx2.available() {
            // SAFETY: the CPU has AVX2 and FMA (checked just above).
            return unsafe { avx2(v) };
        }
    }
    let _ = widest;
    v.run::<Baseline>()
}

/// Runs `v` in the copy compiled for `isa`, or returns `None` (and drops `v`) when this CPU
/// does not run that instruction set: for tests that compare every copy with a reference.
pub fn dispatch_on<V: Vectorised>(isa: Isa, v: V) -> Option<V::Output> {
    if !isa.available() {
        return None;
    }
    match isa {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the CPU has AVX-512F and FMA (`available` checked it above).
        Isa::Avx512 => Some(unsafe { avx512(v) }),
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the CPU has AVX2 and FMA (`available` checked it above).
        Isa::Avx2 => Some(unsafe { avx2(v) }),
        #[cfg(not(target_arch = "x86_64"))]
        Isa::Avx512 | Isa::Avx2 => None,
        Isa::Baseline => Some(v.run::<Baseline>()),
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,fma")]
fn avx512<V: Vectorised>(v: V) -> V::Output {
    v.run::<Fused>()
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn avx2<V: Vectorised>(v: V) -> V::Output {
    v.run::<Fused>()
}

#[cfg(test)]
mod tests;
