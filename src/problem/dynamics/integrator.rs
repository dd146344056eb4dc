//! ẋ = u: the point agents of the multi-agent problems and the LQ oracle.

use burn::tensor::Tensor;

use super::{ControlAffine, GraphOps, Node};

/// ẋ = u: the multi-agent problems' agents and the LQ oracle (a = 0, B = I, R = I).
#[derive(Debug, Clone)]
pub struct Integrator {
    weights: Vec<f32>,
}

impl Integrator {
    /// The integrator of dimension `d`.
    pub fn new(d: usize) -> Self {
        Integrator {
            weights: vec![1.0; d],
        }
    }
}

impl ControlAffine for Integrator {
    fn clone_box(&self) -> Box<dyn ControlAffine> {
        Box::new(self.clone())
    }
    fn state_dim(&self) -> usize {
        self.weights.len()
    }
    fn control_dim(&self) -> usize {
        self.weights.len()
    }
    fn control_weights(&self) -> &[f32] {
        &self.weights
    }
    fn drift(&self, _t: f32, _x: Tensor<2>) -> Option<Tensor<2>> {
        None
    }
    fn input(&self, _t: f32, _x: Tensor<2>, u: Tensor<2>) -> Tensor<2> {
        u
    }
    fn input_transpose(&self, _t: f32, _x: Tensor<2>, p: Tensor<2>) -> Tensor<2> {
        p
    }
    fn drift_host(&self, _t: f32, _x: &[f32], out: &mut [f32]) {
        out.fill(0.0);
    }
    fn add_input_host(&self, _t: f32, _x: &[f32], u: &[f32], out: &mut [f32]) {
        out.iter_mut().zip(u).for_each(|(o, &v)| *o += v);
    }
    fn input_transpose_host(&self, _t: f32, _x: &[f32], p: &[f32], out: &mut [f32]) {
        out.copy_from_slice(p);
    }
    fn input_transpose_host_sparse(
        &self,
        _t: f32,
        _x: &[f32],
        p: &[f32],
        support: &[usize],
        out: &mut [f32],
        written: &mut Vec<usize>,
    ) {
        written.clear();
        for &k in support {
            out[k] = p[k];
            written.push(k);
        }
    }
    fn lower_input_transpose(
        &self,
        _g: &mut dyn GraphOps,
        _t: Node,
        _x: Node,
        p: Node,
    ) -> Option<Node> {
        Some(p)
    }
}
