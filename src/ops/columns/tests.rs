use super::*;
use crate::tensor_io::{matrix, values};

/// The (scaled) slice and its gradient against `narrow` and burn's autodiff of it.
#[test]
fn columns_match_narrow_in_values_and_gradients() {
    let device = crate::device::device_by_name("ndarray")
        .expect("ndarray is compiled in")
        .autodiff();
    let data: Vec<f32> = (0..35).map(|i| (i as f32 * 0.37).sin()).collect();
    let weights: Vec<f32> = (0..35).map(|i| 1.0 + i as f32).collect();
    for (start, len, scale) in [(0, 4, 1.0), (4, 1, 1.0), (1, 3, -1.0), (0, 5, 0.5)] {
        let x1 = matrix(data.clone(), 7, 5, &device).require_grad();
        let x2 = matrix(data.clone(), 7, 5, &device).require_grad();
        let w = matrix(weights.clone(), 7, 5, &device).narrow(1, 0, len);
        let a = scaled_columns(x1.clone(), start, len, scale);
        let b = x2.clone().narrow(1, start, len).mul_scalar(scale);
        assert_eq!(values(a.clone()), values(b.clone()));
        let ga = (a * w.clone()).sum().backward();
        let gb = (b * w).sum().backward();
        let (ga, gb) = (x1.grad(&ga).expect("grad"), x2.grad(&gb).expect("grad"));
        assert_eq!(
            values(Tensor::from_inner(ga)),
            values(Tensor::from_inner(gb))
        );
    }
}
