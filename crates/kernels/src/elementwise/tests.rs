use super::*;
use crate::math::{Baseline, Fused, tanh_sigma_with};

/// Every copy the CPU runs gives the scalar functions' numbers, bit for bit: the baseline copy
/// those of [`Baseline`], the FMA copies those of [`Fused`].
#[test]
fn sigma_tanh_is_the_scalar_function_in_every_copy() {
    let x: Vec<f32> = (0..1001)
        .map(|i| -30.0 + 0.06 * i as f32)
        .chain([0.0, -0.0, 1e-30])
        .collect();
    let mut ran = 0;
    for isa in Isa::ALL {
        let Some((s, t)) = sigma_tanh_on(isa, &x) else {
            eprintln!("skipped: this CPU does not run {isa:?}");
            continue;
        };
        ran += 1;
        for (i, &xv) in x.iter().enumerate() {
            let (th, sg) = match isa {
                Isa::Baseline => tanh_sigma_with::<Baseline>(xv),
                _ => tanh_sigma_with::<Fused>(xv),
            };
            assert_eq!(s[i].to_bits(), sg.to_bits(), "{isa:?}: σ({xv})");
            assert_eq!(t[i].to_bits(), th.to_bits(), "{isa:?}: tanh({xv})");
        }
    }
    assert!(ran >= 1);
    let (s, t) = sigma_tanh(&x);
    let (sb, tb) = sigma_tanh_on(Isa::best(), &x).expect("the best runs");
    assert_eq!((s, t), (sb, tb), "dispatch takes the widest copy");
}

#[test]
fn product_multiplies_elementwise() {
    let a = [1.0f32, -2.0, 3.5, f32::INFINITY];
    let b = [2.0f32, 0.5, -1.0, 0.0];
    let p = product(&a, &b);
    assert_eq!(&p[..3], &[2.0, -1.0, -3.5]);
    assert!(p[3].is_nan());
}
