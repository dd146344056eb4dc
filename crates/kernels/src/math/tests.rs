use super::*;

fn sigma64(x: f64) -> f64 {
    x.abs() + (-2.0 * x.abs()).exp().ln_1p()
}

#[test]
fn tanh_and_sigma_match_f64_to_a_few_ulp() {
    let mut xs: Vec<f32> = vec![0.0, 1e-30, 1e-8, 1e-4, 0.1, 0.5, 0.624, 0.625, 0.626, 1.0];
    xs.extend([
        2.0, 5.0, 9.0, 10.0, 20.0, 43.0, 44.0, 50.0, 88.0, 100.0, 1e6, 1e30,
    ]);
    xs.extend((0..20_000).map(|i| -12.0 + 24.0 * i as f32 / 20_000.0 + 1.3e-4));
    let neg: Vec<f32> = xs.iter().map(|x| -x).collect();
    xs.extend(neg);
    let eps = f32::EPSILON as f64;
    // Both ways of evaluating the polynomials (`Fused` here through the library's fmaf), and
    // tanh alone as the forward pass's last layer computes it.
    type Way = (&'static str, fn(f32) -> (f32, f32));
    let ways: [Way; 4] = [
        ("plain", tanh_sigma_with::<Plain>),
        ("fused", tanh_sigma_with::<Fused>),
        ("plain tanh", |x| (tanh_with::<Plain>(x), tanh_sigma(x).1)),
        ("fused tanh", |x| (tanh_with::<Fused>(x), tanh_sigma(x).1)),
    ];
    for (&x, (way, f)) in xs.iter().flat_map(|x| ways.iter().map(move |w| (x, *w))) {
        let (th, sg) = f(x);
        let (th64, sg64) = ((x as f64).tanh(), sigma64(x as f64));
        let rel_s = ((sg as f64) - sg64).abs() / sg64;
        assert!(
            rel_s <= 3.0 * eps,
            "{way}: σ({x}) = {sg}, f64 {sg64}, rel {rel_s:e}"
        );
        let err_t = ((th as f64) - th64).abs();
        assert!(
            err_t <= 3.0 * eps * th64.abs().max(1e-38),
            "{way}: tanh({x}) = {th}, f64 {th64}, err {err_t:e}"
        );
        assert_eq!(
            th.is_sign_negative(),
            x.is_sign_negative(),
            "{way}: tanh({x}) sign"
        );
    }
}

/// e^y for y ≤ 0 to about 1 ulp, down to the clamp at −87 (and exactly 1 at 0).
#[test]
fn exp_nonpositive_matches_f64() {
    assert_eq!(exp_nonpositive(0.0), 1.0);
    for i in 0..=20_000 {
        let y = -87.0 * i as f32 / 20_000.0;
        let (got, want) = (exp_nonpositive(y) as f64, (y as f64).exp());
        let rel = (got - want).abs() / want;
        assert!(
            rel <= 2.0 * f32::EPSILON as f64,
            "e^{y}: {got} vs {want}, rel {rel:e}"
        );
    }
    assert!(exp_nonpositive(-1e4) > 0.0, "clamped, not flushed to zero");
}
