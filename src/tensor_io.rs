//! Moving numbers between plain `Vec<f32>` and tensors.

use burn::tensor::{Device, Tensor, TensorData};

/// A `[rows, cols]` tensor from row-major `values`.
///
/// # Panics
/// If `values.len() != rows * cols` (a programming error, never user input).
pub fn matrix(values: Vec<f32>, rows: usize, cols: usize, device: &Device) -> Tensor<2> {
    assert_eq!(values.len(), rows * cols, "matrix: wrong number of values");
    Tensor::from_data(TensorData::new(values, [rows, cols]), device)
}

/// A `[1, cols]` row tensor.
pub fn row(values: &[f32], device: &Device) -> Tensor<2> {
    matrix(values.to_vec(), 1, values.len(), device)
}

/// A `[len]` tensor.
pub fn vector(values: Vec<f32>, device: &Device) -> Tensor<1> {
    let len = values.len();
    Tensor::from_data(TensorData::new(values, [len]), device)
}

/// The values of a tensor of any rank, row-major, as `f32`.
pub fn values<const D: usize>(tensor: Tensor<D>) -> Vec<f32> {
    tensor
        .into_data()
        .try_into_vec_as::<f32>()
        .expect("float tensor converts to f32")
}

/// The single value of a one-element tensor.
pub fn scalar<const D: usize>(tensor: Tensor<D>) -> f32 {
    values(tensor)[0]
}
