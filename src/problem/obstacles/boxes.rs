//! Hard axis-aligned boxes (the swarm's obstacle, SPEC §5.2). In training, inside the union of
//! the boxes pushed out by a margin (the agents' radius by default), Q_o(p) = Σ bumps + plateau,
//! whose derivative is the bumps'; outside 0. In evaluation Q_o is the indicator of the union
//! of the boxes themselves, so ∫Q = 0 certifies that no agent's centre entered one.

use burn::tensor::{Bool, Tensor};

use super::gaussian::{Gaussian, sum_formula};
use super::{BoxSpec, HardRegion, Mode, Obstacle};
use crate::problem::geometry::AxisBox;

/// A union of boxes with its training bumps and plateau.
#[derive(Debug, Clone)]
pub struct Boxes {
    eval: Vec<AxisBox>,
    train: Vec<AxisBox>,
    plateau: f32,
    bumps: Vec<(Gaussian, f32)>,
}

impl Boxes {
    /// Boxes for agents of dimension `dim` (2-D boxes leave the third coordinate unbounded),
    /// inflated by `margin` in training.
    pub fn new(
        dim: usize,
        boxes: &[BoxSpec],
        plateau: f32,
        bumps: Vec<Gaussian>,
        margin: f32,
    ) -> Self {
        let eval: Vec<AxisBox> = boxes
            .iter()
            .map(|b| {
                let mut lo = [f32::NEG_INFINITY; 3];
                let mut hi = [f32::INFINITY; 3];
                lo[..dim].copy_from_slice(&b.lo[..dim]);
                hi[..dim].copy_from_slice(&b.hi[..dim]);
                AxisBox { lo, hi }
            })
            .collect();
        let train = eval.iter().map(|b| b.inflated(margin)).collect();
        let bumps = bumps
            .into_iter()
            .map(|g| {
                let norm = g.normalisation();
                (g, norm)
            })
            .collect();
        Boxes {
            eval,
            train,
            plateau,
            bumps,
        }
    }

    fn boxes(&self, mode: Mode) -> &[AxisBox] {
        match mode {
            Mode::Train => &self.train,
            Mode::Eval => &self.eval,
        }
    }
}

/// Which agent positions lie strictly inside one of `boxes`.
///
/// # Shapes
/// - `p`: `[n, agents, q]`; returns `[n, agents, 1]`
fn inside_any(p: Tensor<3>, boxes: &[AxisBox]) -> Tensor<3, Bool> {
    let q = p.dims()[2];
    let coord = |k: usize| p.clone().narrow(2, k, 1); // [n, agents, 1]
    let mut any: Option<Tensor<3, Bool>> = None;
    for b in boxes {
        let mut inside: Option<Tensor<3, Bool>> = None;
        for k in 0..q {
            let mut faces = Vec::new();
            if b.lo[k].is_finite() {
                faces.push(coord(k).greater_elem(b.lo[k]));
            }
            if b.hi[k].is_finite() {
                faces.push(coord(k).lower_elem(b.hi[k]));
            }
            for face in faces {
                inside = Some(match inside {
                    None => face,
                    Some(m) => m.bool_and(face),
                });
            }
        }
        if let Some(inside) = inside {
            any = Some(match any {
                None => inside,
                Some(m) => m.bool_or(inside),
            });
        }
    }
    any.unwrap_or_else(|| coord(0).greater_elem(f32::INFINITY))
}

impl Obstacle for Boxes {
    fn agent_value(&self, p: &[f32], mut grad: Option<&mut [f32]>, mode: Mode) -> f32 {
        if !self.boxes(mode).iter().any(|b| b.contains_f32(p)) {
            return 0.0;
        }
        match mode {
            Mode::Eval => 1.0,
            Mode::Train => {
                let mut q = 0.0f32;
                for (g, norm) in &self.bumps {
                    q += g.density(*norm, p, grad.as_deref_mut());
                }
                q + self.plateau
            }
        }
    }

    fn agent_formula(&self, p: Tensor<3>, mode: Mode) -> Tensor<3> {
        let inside = inside_any(p.clone(), self.boxes(mode)); // [n, agents, 1]
        match mode {
            Mode::Train => {
                let bumps: Vec<Gaussian> = self.bumps.iter().map(|(g, _)| g.clone()).collect();
                sum_formula(&bumps, p)
                    .add_scalar(self.plateau)
                    .mask_fill(inside.bool_not(), 0.0)
            }
            Mode::Eval => inside.float(),
        }
    }

    fn hard_regions(&self) -> Vec<HardRegion> {
        self.eval.iter().copied().map(HardRegion::Box).collect()
    }
}
