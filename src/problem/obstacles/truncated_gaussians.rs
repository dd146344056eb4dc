//! Truncated Gaussians (the reference's "hardcorridor" of `swap2`, SPEC §5.3): in training
//! Q_o(p) = Σ_c N(p; μ_c, Σ) where p lies within `radius` + margin of some centre, else 0; in
//! evaluation the indicator of the discs of radius `radius` around the centres.

use burn::tensor::Tensor;

use super::gaussian::{Gaussian, sum_formula};
use super::{HardRegion, Mode, Obstacle};
use crate::problem::geometry::Ball;

/// Gaussians cut off outside discs around their centres.
#[derive(Debug, Clone)]
pub struct TruncatedGaussians {
    hills: Vec<Gaussian>,
    norm: f32,
    radius: f32,
    margin: f32,
}

impl TruncatedGaussians {
    pub fn new(centres: &[Vec<f32>], variance: &[f32], radius: f32, margin: f32) -> Self {
        let hills: Vec<Gaussian> = centres
            .iter()
            .map(|c| Gaussian {
                mean: c.clone(),
                variance: variance.to_vec(),
            })
            .collect();
        let norm = hills.first().map_or(1.0, Gaussian::normalisation);
        TruncatedGaussians {
            hills,
            norm,
            radius,
            margin,
        }
    }

    fn cutoff(&self, mode: Mode) -> f32 {
        match mode {
            Mode::Train => self.radius + self.margin,
            Mode::Eval => self.radius,
        }
    }

    fn inside(&self, p: &[f32], mode: Mode) -> bool {
        let c = self.cutoff(mode);
        self.hills.iter().any(|g| {
            let d2: f32 = p.iter().zip(&g.mean).map(|(a, b)| (a - b) * (a - b)).sum();
            d2.sqrt() < c
        })
    }
}

impl Obstacle for TruncatedGaussians {
    fn agent_value(&self, p: &[f32], mut grad: Option<&mut [f32]>, mode: Mode) -> f32 {
        if !self.inside(p, mode) {
            return 0.0;
        }
        match mode {
            Mode::Eval => 1.0,
            Mode::Train => self
                .hills
                .iter()
                .map(|g| g.density(self.norm, p, grad.as_deref_mut()))
                .sum(),
        }
    }

    fn agent_formula(&self, p: Tensor<3>, mode: Mode) -> Tensor<3> {
        let q = p.dims()[2];
        let c = self.cutoff(mode);
        let mut inside = None;
        for g in &self.hills {
            let mu = Tensor::<1>::from_floats(g.mean.as_slice(), &p.device()).reshape([1, 1, q]);
            let diff = p.clone() - mu;
            let near = (diff.clone() * diff).sum_dim(2).sqrt().lower_elem(c); // [n, agents, 1]
            inside = Some(match inside {
                None => near,
                Some(m) => near.bool_or(m),
            });
        }
        let inside = inside.expect("at least one centre (checked)");
        match mode {
            Mode::Train => sum_formula(&self.hills, p).mask_fill(inside.bool_not(), 0.0),
            Mode::Eval => inside.float(),
        }
    }

    fn hard_regions(&self) -> Vec<HardRegion> {
        self.hills
            .iter()
            .map(|g| {
                HardRegion::Ball(Ball {
                    centre: g.mean.clone(),
                    radius: self.radius,
                })
            })
            .collect()
    }
}
