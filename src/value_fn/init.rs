//! Building Φ: its shape and the reference's initialisation (SPEC §1).

use burn::module::Param;
use burn::tensor::Device;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::ValueFn;
use crate::tensor_io::matrix;

/// The shape of Φ: state dimension d, width m, ResNet depth n_th (≥ 2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ValueFnConfig {
    pub d: usize,
    pub m: usize,
    pub n_th: usize,
}

impl ValueFnConfig {
    /// The rank r = min(10, d+1) of the quadratic term.
    pub fn rank(&self) -> usize {
        (self.d + 1).min(10)
    }

    /// A Φ with the reference's initialisation, drawn from `seed`: K_i, b_i uniform in
    /// ±1/√fan_in (PyTorch `Linear`), A Xavier-uniform, w = 1, b = 0, c = 0.
    pub fn init(&self, seed: u64, device: &Device) -> ValueFn {
        assert!(self.n_th >= 2, "n_th must be at least 2");
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (d1, m, r) = (self.d + 1, self.m, self.rank());
        let mut uniform = |len: usize, bound: f32| -> Vec<f32> {
            (0..len).map(|_| rng.random_range(-bound..bound)).collect()
        };
        let mut k = Vec::with_capacity(self.n_th);
        let mut k_bias = Vec::with_capacity(self.n_th);
        for i in 0..self.n_th {
            let fan_in = if i == 0 { d1 } else { m };
            let bound = 1.0 / (fan_in as f32).sqrt();
            k.push(Param::from_tensor(matrix(
                uniform(fan_in * m, bound),
                fan_in,
                m,
                device,
            )));
            k_bias.push(Param::from_tensor(matrix(uniform(m, bound), 1, m, device)));
        }
        let xavier = (6.0 / (r + d1) as f32).sqrt();
        let a = matrix(uniform(d1 * r, xavier), d1, r, device);
        ValueFn {
            k,
            k_bias,
            w: Param::from_tensor(matrix(vec![1.0; m], 1, m, device)),
            a: Param::from_tensor(a),
            b: Param::from_tensor(matrix(vec![0.0; d1], 1, d1, device)),
            c: Param::from_tensor(matrix(vec![0.0], 1, 1, device)),
            d: self.d,
            m,
            n_th: self.n_th,
        }
    }
}

/// For tests: the reference initialisation drawn from `seed`, then w, b, c moved away from
/// (1, 0, 0), so that a gradient which dropped b, treated w as all ones or c as zero would be
/// caught, and every parameter matters.
#[cfg(test)]
pub(crate) fn perturbed(cfg: ValueFnConfig, seed: u64, device: &Device) -> ValueFn {
    let mut f = cfg.init(seed, device);
    let mut rng = ChaCha8Rng::seed_from_u64(seed.wrapping_mul(7919).wrapping_add(17));
    let mut uniform = |len: usize, lo: f32, hi: f32| -> Vec<f32> {
        (0..len).map(|_| rng.random_range(lo..hi)).collect()
    };
    let d1 = cfg.d + 1;
    f.w = Param::from_tensor(matrix(uniform(cfg.m, -1.5, 1.5), 1, cfg.m, device));
    f.b = Param::from_tensor(matrix(uniform(d1, -1.0, 1.0), 1, d1, device));
    f.c = Param::from_tensor(matrix(uniform(1, -1.0, 1.0), 1, 1, device));
    f
}
