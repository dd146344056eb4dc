use super::*;

/// a·x + b over slices, as a computation that each copy compiles.
struct Axpb<'a>(&'a [f32], f32, f32);

impl Vectorised for Axpb<'_> {
    type Output = Vec<f32>;

    #[inline(always)]
    fn run<M: MulAdd>(self) -> Vec<f32> {
        self.0
            .iter()
            .map(|&x| M::mul_add(self.1, x, self.2))
            .collect()
    }
}

/// The baseline copy rounds twice (a multiplication, then an addition) where the target has no
/// FMA, the AVX copies once: a value where the two differ tells which ran.
#[test]
fn each_copy_evaluates_multiply_adds_as_its_instruction_set_says() {
    // (1 + 2⁻¹²)² = 1 + 2⁻¹¹ + 2⁻²⁴: the last term is lost by a rounded product alone.
    let x = 1.0 + f32::powi(2.0, -12);
    let fused = x.mul_add(x, -1.0);
    let plain = x * x - 1.0;
    assert_ne!(fused, plain, "the test value tells the two apart");
    let want_baseline = if cfg!(target_arch = "aarch64") {
        fused
    } else {
        plain
    };
    let mut ran = Vec::new();
    for isa in Isa::ALL {
        match dispatch_on(isa, Axpb(&[x], x, -1.0)) {
            Some(v) => {
                let want = if isa == Isa::Baseline {
                    want_baseline
                } else {
                    fused
                };
                assert_eq!(v, vec![want], "{isa:?}");
                ran.push(isa);
            }
            None => eprintln!("skipped: this CPU does not run {isa:?}"),
        }
    }
    assert!(ran.contains(&Isa::Baseline));
    assert_eq!(ran[0], Isa::best());
    assert_eq!(
        dispatch(Axpb(&[x], x, -1.0)),
        dispatch_on(Isa::best(), Axpb(&[x], x, -1.0)).expect("the best runs")
    );
}

/// `dispatch_up_to` never takes a copy wider than asked: up to the baseline it is the
/// baseline's numbers, up to AVX2 the widest of AVX2 and the baseline the CPU has.
#[test]
fn dispatch_up_to_stays_at_or_below_the_limit() {
    let x = 1.0 + f32::powi(2.0, -12);
    let (fused, plain) = (x.mul_add(x, -1.0), x * x - 1.0);
    let baseline = if cfg!(target_arch = "aarch64") {
        fused
    } else {
        plain
    };
    assert_eq!(
        dispatch_up_to(Isa::Baseline, Axpb(&[x], x, -1.0)),
        vec![baseline]
    );
    let avx2 = if Isa::Avx2.available() {
        fused
    } else {
        baseline
    };
    assert_eq!(dispatch_up_to(Isa::Avx2, Axpb(&[x], x, -1.0)), vec![avx2]);
    assert_eq!(
        dispatch_up_to(Isa::Avx512, Axpb(&[x], x, -1.0)),
        dispatch(Axpb(&[x], x, -1.0))
    );
}

/// `NEURAL_OC_ISA`'s values: unset, empty and `avx512` allow every set; `avx2` and `baseline`
/// cap it (case and spaces aside); anything else is an error naming the variable, the value
/// and the allowed values.
#[test]
fn the_isa_ceiling_parses_its_values_and_names_the_allowed_ones() {
    assert_eq!(parse_ceiling(None), Ok(Isa::Avx512));
    assert_eq!(parse_ceiling(Some("")), Ok(Isa::Avx512));
    assert_eq!(parse_ceiling(Some("avx512")), Ok(Isa::Avx512));
    assert_eq!(parse_ceiling(Some(" AVX2 ")), Ok(Isa::Avx2));
    assert_eq!(parse_ceiling(Some("baseline")), Ok(Isa::Baseline));
    let e = parse_ceiling(Some("sse4")).unwrap_err();
    for part in ["NEURAL_OC_ISA", "\"sse4\"", "avx512", "avx2", "baseline"] {
        assert!(e.contains(part), "{e}");
    }
}
