//! The cost columns of a rollout and the training loss J (SPEC §3).

use burn::tensor::Tensor;
use serde::{Deserialize, Serialize};

use crate::problem::Multipliers;
use crate::tensor_io::values;

/// Per-sample cost columns, each `[n, 1]`.
pub struct CostColumns {
    /// ℓ(T) = ∫L.
    pub l: Tensor<2>,
    /// G = (α₁/2)|z(T) − y|².
    pub g: Tensor<2>,
    /// c_HJt = ∫|∂ₜΦ − H|.
    pub hjt: Tensor<2>,
    /// c_HJfin = |Φ(T, z(T)) − G|.
    pub hjfin: Tensor<2>,
    /// c_HJgrad = Σ_j |∂_{x_j}Φ(T, z(T)) − α₁ r_j|.
    pub hjgrad: Tensor<2>,
    /// ∫Q.
    pub q: Tensor<2>,
    /// ∫W.
    pub w: Tensor<2>,
}

/// The batch means of the cost columns, plus ℓ + G and the loss.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CostSummary {
    pub loss: f64,
    pub l_plus_g: f64,
    pub l: f64,
    pub g: f64,
    pub hjt: f64,
    pub hjfin: f64,
    pub hjgrad: f64,
    pub q: f64,
    pub w: f64,
}

impl CostColumns {
    /// J = mean(ℓ + G + β₁c_HJt + β₂c_HJfin + β₃c_HJgrad), a `[1]` tensor.
    pub fn loss(&self, multipliers: &Multipliers) -> Tensor<1> {
        let [b1, b2, b3] = multipliers.beta;
        let per_sample = self.l.clone()
            + self.g.clone()
            + self.hjt.clone().mul_scalar(b1)
            + self.hjfin.clone().mul_scalar(b2)
            + self.hjgrad.clone().mul_scalar(b3);
        per_sample.mean()
    }

    /// The batch means of every column, with the loss under `multipliers`.
    pub fn summary(&self, multipliers: &Multipliers) -> CostSummary {
        let columns = Tensor::cat(
            vec![
                self.l.clone(),
                self.g.clone(),
                self.hjt.clone(),
                self.hjfin.clone(),
                self.hjgrad.clone(),
                self.q.clone(),
                self.w.clone(),
            ],
            1,
        )
        .detach()
        .mean_dim(0); // [1, 7]
        let m = values(columns);
        let v = |i: usize| m[i] as f64;
        let [b1, b2, b3] = multipliers.beta.map(|b| b as f64);
        CostSummary {
            loss: v(0) + v(1) + b1 * v(2) + b2 * v(3) + b3 * v(4),
            l_plus_g: v(0) + v(1),
            l: v(0),
            g: v(1),
            hjt: v(2),
            hjfin: v(3),
            hjgrad: v(4),
            q: v(5),
            w: v(6),
        }
    }
}

impl CostSummary {
    /// Every column times `w` (a shard's share n_s/n of a batch).
    pub fn scaled(&self, w: f64) -> CostSummary {
        self.zip(self, |a, _| a * w)
    }

    /// The column-wise sum (of shards' weighted summaries).
    pub fn plus(&self, other: &CostSummary) -> CostSummary {
        self.zip(other, |a, b| a + b)
    }

    fn zip(&self, o: &CostSummary, f: impl Fn(f64, f64) -> f64) -> CostSummary {
        CostSummary {
            loss: f(self.loss, o.loss),
            l_plus_g: f(self.l_plus_g, o.l_plus_g),
            l: f(self.l, o.l),
            g: f(self.g, o.g),
            hjt: f(self.hjt, o.hjt),
            hjfin: f(self.hjfin, o.hjfin),
            hjgrad: f(self.hjgrad, o.hjgrad),
            q: f(self.q, o.q),
            w: f(self.w, o.w),
        }
    }
}
