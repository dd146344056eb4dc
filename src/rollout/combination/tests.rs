use super::*;
use crate::tensor_io::{matrix, values};

/// Both combinations and their gradients against the tensor formulas and burn's autodiff.
#[test]
fn combinations_match_the_formulas_in_values_and_gradients() {
    let device = crate::device::device_by_name("ndarray")
        .expect("ndarray is compiled in")
        .autodiff();
    let data = |s: f32| -> Vec<f32> { (0..21).map(|i| (i as f32 * s).sin()).collect() };
    let weights = matrix(data(0.11), 7, 3, &device);
    let inputs = |device: &burn::tensor::Device| -> Vec<Tensor<2>> {
        (0..5)
            .map(|j| matrix(data(0.3 + j as f32), 7, 3, device).require_grad())
            .collect()
    };
    let (h, c) = (0.05f32, 0.025f32);
    let (a, b) = (inputs(&device), inputs(&device));
    let host = [
        axpy(a[0].clone(), a[1].clone(), c),
        rk4_update(
            a[0].clone(),
            [a[1].clone(), a[2].clone(), a[3].clone(), a[4].clone()],
            h,
        ),
    ];
    let formula = [
        b[0].clone() + b[1].clone().mul_scalar(c),
        b[0].clone()
            + (b[1].clone() + (b[2].clone() + b[3].clone()).mul_scalar(2.0) + b[4].clone())
                .mul_scalar(h / 6.0),
    ];
    for (x, y) in host.iter().zip(&formula) {
        for (u, v) in values(x.clone()).iter().zip(values(y.clone())) {
            assert!((u - v).abs() <= 1e-6, "value {u} vs formula {v}");
        }
    }
    let loss = |[x, y]: [Tensor<2>; 2]| (x * weights.clone()).sum() + (y * weights.clone()).sum();
    let (ga, gb) = (loss(host).backward(), loss(formula).backward());
    for (x, y) in a.iter().zip(&b) {
        let gx = values(Tensor::from_inner(x.grad(&ga).expect("host gradient")));
        let gy = values(Tensor::from_inner(y.grad(&gb).expect("formula gradient")));
        for (u, v) in gx.iter().zip(&gy) {
            assert!((u - v).abs() <= 1e-6, "gradient {u} vs formula {v}");
        }
    }
}
