//! The obstacle term Q(z) = Σ_agents Σ_obstacles Q_o(p_i) of a multi-agent scenario, made of
//! typed obstacle kinds, one file each:
//!
//! - [`gaussian_hills`]: soft hills, a sum of Gaussian densities (the corridor's), the same in
//!   both modes;
//! - [`boxes`]: hard axis-aligned boxes; in training a plateau plus Gaussian bumps inside the
//!   boxes pushed out by a margin, in evaluation the indicator of the boxes (the swarm's);
//! - [`truncated_gaussians`]: Gaussians kept only within a distance of their centres (plus a
//!   margin in training), whose evaluation form is the indicator of those discs (the reference's
//!   "hardcorridor" of `swap2`).
//!
//! Each kind gives Q_o of one agent position on the host with its gradient (the host kernel,
//! [`super::penalty_kernel`]) and as a tensor formula (the definition, and the path of the GPU
//! devices); tests pin the two. A new kind is one file here and one variant of [`ObstacleSpec`].

pub mod boxes;
pub mod gaussian;
pub mod gaussian_hills;
pub mod truncated_gaussians;

use std::sync::Arc;

use burn::tensor::Tensor;
use serde::{Deserialize, Serialize};

pub use gaussian::Gaussian;

use super::Mode;
use super::geometry::HardRegion;

/// The obstacle kinds a scenario may name, as in messages.
pub const OBSTACLE_KINDS: [&str; 3] = ["gaussian_hills", "boxes", "truncated_gaussians"];

/// One obstacle of a scenario, as written in `[[problem.obstacles]]` (`kind = "…"`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum ObstacleSpec {
    /// Σ_c N(p; μ_c, diag(variance)): soft, the same in both modes.
    GaussianHills {
        centres: Vec<Vec<f32>>,
        /// The diagonal covariance shared by the hills, one variance per coordinate.
        variance: Vec<f32>,
    },
    /// Hard boxes: in training [Σ bumps + plateau] inside the union of the boxes pushed out by
    /// `train_margin` · r, in evaluation the indicator of the union.
    Boxes {
        boxes: Vec<BoxSpec>,
        #[serde(default)]
        plateau: f32,
        #[serde(default)]
        bumps: Vec<Gaussian>,
        /// The training inflation of every face, in units of the agents' radius r.
        #[serde(default = "one")]
        train_margin: f32,
    },
    /// Hard discs: in training Σ_c N(p; μ_c, diag(variance)) inside the union of the discs of
    /// radius `radius` + `train_margin` · r around the centres, in evaluation the indicator of
    /// the discs of radius `radius`.
    TruncatedGaussians {
        centres: Vec<Vec<f32>>,
        variance: Vec<f32>,
        radius: f32,
        #[serde(default = "one")]
        train_margin: f32,
    },
}

fn one() -> f32 {
    1.0
}

/// An axis-aligned box, `lo < p < hi` coordinate-wise; a bound may be `inf` or `-inf`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoxSpec {
    pub lo: Vec<f32>,
    pub hi: Vec<f32>,
}

/// One obstacle kind's Q_o on one agent position.
pub trait Obstacle: std::fmt::Debug + Send + Sync {
    /// Q_o(p) of the position `p` `[q]` in `mode`; adds ∂Q_o/∂p to `grad` `[q]` when given.
    fn agent_value(&self, p: &[f32], grad: Option<&mut [f32]>, mode: Mode) -> f32;

    /// Q_o of one agent in each of a block of states, added to `values` `[rows]`: the agent's
    /// position is `z[s·d + offset ..][..dim]` of state s (`z` `[rows, d]`), and its derivative
    /// is added to the same entries of `grad` `[rows, d]` when given. The default calls
    /// [`Self::agent_value`] state by state; a kind may work across states instead (vector
    /// lanes over samples) if it gives the same numbers bit for bit.
    #[allow(clippy::too_many_arguments)]
    fn agent_values(
        &self,
        z: &[f32],
        d: usize,
        offset: usize,
        dim: usize,
        values: &mut [f32],
        grad: Option<&mut [f32]>,
        mode: Mode,
    ) {
        agent_values_one_by_one(self, z, d, offset, dim, values, grad, mode)
    }

    /// Q_o of every agent position, as tensor operations.
    ///
    /// # Shapes
    /// - `p`: `[n, agents, q]`; returns `[n, agents, 1]`
    fn agent_formula(&self, p: Tensor<3>, mode: Mode) -> Tensor<3>;

    /// The regions no agent may enter (evaluation mode); empty for a soft obstacle.
    fn hard_regions(&self) -> Vec<HardRegion>;
}

impl ObstacleSpec {
    /// The kind's name, as written in configs.
    pub fn kind(&self) -> &'static str {
        match self {
            ObstacleSpec::GaussianHills { .. } => "gaussian_hills",
            ObstacleSpec::Boxes { .. } => "boxes",
            ObstacleSpec::TruncatedGaussians { .. } => "truncated_gaussians",
        }
    }

    /// The obstacle for agents of dimension `dim` and radius `radius` (after [`Self::check`]).
    pub fn build(&self, dim: usize, radius: f32) -> Arc<dyn Obstacle> {
        match self {
            ObstacleSpec::GaussianHills { centres, variance } => {
                Arc::new(gaussian_hills::GaussianHills::new(centres, variance))
            }
            ObstacleSpec::Boxes {
                boxes,
                plateau,
                bumps,
                train_margin,
            } => Arc::new(boxes::Boxes::new(
                dim,
                boxes,
                *plateau,
                bumps.clone(),
                train_margin * radius,
            )),
            ObstacleSpec::TruncatedGaussians {
                centres,
                variance,
                radius: disc,
                train_margin,
            } => Arc::new(truncated_gaussians::TruncatedGaussians::new(
                centres,
                variance,
                *disc,
                train_margin * radius,
            )),
        }
    }

    /// Checks the obstacle for agents of dimension `dim`; the message names the offending key
    /// relative to the obstacle (`centres[2]`, `variance`, …).
    pub fn check(&self, dim: usize) -> std::result::Result<(), (String, String)> {
        let err = |key: &str, message: String| Err((key.to_string(), message));
        let points = |key: &str, pts: &[Vec<f32>]| -> std::result::Result<(), (String, String)> {
            if pts.is_empty() {
                return err(key, "needs at least one point".into());
            }
            for (i, p) in pts.iter().enumerate() {
                if p.len() != dim {
                    return err(
                        &format!("{key}[{i}]"),
                        format!(
                            "has {} coordinates; the agents are {dim}-dimensional",
                            p.len()
                        ),
                    );
                }
                if p.iter().any(|v| !v.is_finite()) {
                    return err(&format!("{key}[{i}]"), format!("must be finite, got {p:?}"));
                }
            }
            Ok(())
        };
        let variances = |key: &str, v: &[f32]| -> std::result::Result<(), (String, String)> {
            if v.len() != dim {
                return err(
                    key,
                    format!("has {} entries; the agents are {dim}-dimensional", v.len()),
                );
            }
            if !v.iter().all(|x| x.is_finite() && *x > 0.0) {
                return err(
                    key,
                    format!("every variance must be finite and > 0, got {v:?}"),
                );
            }
            Ok(())
        };
        let margin = |m: f32| {
            if m.is_finite() && m >= 0.0 {
                Ok(())
            } else {
                err("train_margin", format!("must be finite and ≥ 0, got {m}"))
            }
        };
        match self {
            ObstacleSpec::GaussianHills { centres, variance } => {
                points("centres", centres)?;
                variances("variance", variance)
            }
            ObstacleSpec::Boxes {
                boxes,
                plateau,
                bumps,
                train_margin,
            } => {
                if boxes.is_empty() {
                    return err("boxes", "needs at least one box".into());
                }
                for (i, b) in boxes.iter().enumerate() {
                    for (side, v) in [("lo", &b.lo), ("hi", &b.hi)] {
                        if v.len() != dim {
                            return err(
                                &format!("boxes[{i}].{side}"),
                                format!(
                                    "has {} coordinates; the agents are {dim}-dimensional",
                                    v.len()
                                ),
                            );
                        }
                        if v.iter().any(|x| x.is_nan()) {
                            return err(&format!("boxes[{i}].{side}"), "contains NaN".into());
                        }
                    }
                    if b.lo.iter().zip(&b.hi).any(|(l, h)| l >= h) {
                        return err(
                            &format!("boxes[{i}]"),
                            format!(
                                "needs lo < hi in every coordinate, got {:?} and {:?}",
                                b.lo, b.hi
                            ),
                        );
                    }
                }
                if !(plateau.is_finite() && *plateau >= 0.0) {
                    return err("plateau", format!("must be finite and ≥ 0, got {plateau}"));
                }
                for (i, g) in bumps.iter().enumerate() {
                    points(&format!("bumps[{i}].mean"), std::slice::from_ref(&g.mean))?;
                    variances(&format!("bumps[{i}].variance"), &g.variance)?;
                }
                if *plateau == 0.0 && bumps.is_empty() {
                    return err(
                        "plateau",
                        "a box obstacle needs a plateau > 0 or at least one bump, or it costs \
                         nothing in training"
                            .into(),
                    );
                }
                margin(*train_margin)
            }
            ObstacleSpec::TruncatedGaussians {
                centres,
                variance,
                radius,
                train_margin,
            } => {
                points("centres", centres)?;
                variances("variance", variance)?;
                if !(radius.is_finite() && *radius > 0.0) {
                    return err("radius", format!("must be finite and > 0, got {radius}"));
                }
                margin(*train_margin)
            }
        }
    }
}

/// [`Obstacle::agent_values`] state by state through [`Obstacle::agent_value`].
#[allow(clippy::too_many_arguments)]
pub fn agent_values_one_by_one<O: Obstacle + ?Sized>(
    obstacle: &O,
    z: &[f32],
    d: usize,
    offset: usize,
    dim: usize,
    values: &mut [f32],
    mut grad: Option<&mut [f32]>,
    mode: Mode,
) {
    for (s, v) in values.iter_mut().enumerate() {
        let at = s * d + offset;
        let g = grad.as_deref_mut().map(|g| &mut g[at..at + dim]);
        *v += obstacle.agent_value(&z[at..at + dim], g, mode);
    }
}

/// Q(z) = Σ_agents Σ_obstacles Q_o(p_i) in one mode, one sample at a time (for the host kernel)
/// or as a tensor formula.
#[derive(Debug, Clone)]
pub struct ObstacleTerm {
    pub layout: super::geometry::AgentLayout,
    pub obstacles: Vec<Arc<dyn Obstacle>>,
    pub mode: Mode,
}

impl super::penalty_kernel::SamplePenalty for ObstacleTerm {
    fn state_dim(&self) -> usize {
        self.layout.state_dim()
    }

    fn sample(&self, x: &[f32], mut grad: Option<&mut [f32]>) -> f32 {
        let lay = self.layout;
        let mut q = 0.0f32;
        for a in 0..lay.count {
            let p = lay.position(x, a);
            let off = lay.offset(a);
            for o in &self.obstacles {
                let g = grad.as_deref_mut().map(|g| &mut g[off..off + lay.dim]);
                q += o.agent_value(p, g, self.mode);
            }
        }
        q
    }

    /// Agent by agent and obstacle by obstacle across the block, in the order of
    /// [`Self::sample`], so that each state's sum is the same.
    fn samples(&self, z: &[f32], values: &mut [f32], mut grad: Option<&mut [f32]>) {
        let lay = self.layout;
        let d = lay.state_dim();
        values.iter_mut().for_each(|v| *v = 0.0);
        for a in 0..lay.count {
            for o in &self.obstacles {
                let g = grad.as_deref_mut();
                o.agent_values(z, d, lay.offset(a), lay.dim, values, g, self.mode);
            }
        }
    }
}

impl ObstacleTerm {
    /// Q(z) as tensor operations.
    ///
    /// # Shapes
    /// - `z`: `[n, d]`; returns `[n, 1]`
    pub fn formula(&self, z: Tensor<2>) -> Tensor<2> {
        let n = z.dims()[0];
        let p = self.layout.positions(z); // [n, agents, q]
        let per_agent = self
            .obstacles
            .iter()
            .map(|o| o.agent_formula(p.clone(), self.mode))
            .reduce(|a, b| a + b)
            .unwrap_or_else(|| Tensor::zeros([n, self.layout.count, 1], &p.device()));
        per_agent.reshape([n, self.layout.count]).sum_dim(1)
    }
}
