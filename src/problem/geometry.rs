//! The physical layout of a multi-agent problem: how the state splits into agents and where each
//! agent's position sits in it, the agents' radius and the hard obstacle regions. The collision
//! certificate ([`crate::experiments::certificate`]), the figures and the scenario checks read
//! it; the obstacle terms use the same regions.

use burn::tensor::Tensor;

/// How the state x = (x_1, …, x_n) splits into agents: agent i owns `stride` consecutive entries,
/// of which the first `dim` are its position p_i (all of them for point agents; the first three
/// of a quadcopter's twelve).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AgentLayout {
    /// The number of agents n.
    pub count: usize,
    /// The dimension of one agent's position (2 or 3).
    pub dim: usize,
    /// The number of state entries per agent (≥ `dim`).
    pub stride: usize,
}

impl AgentLayout {
    /// `count` point agents in R^dim: the state is the positions stacked.
    pub fn points(count: usize, dim: usize) -> Self {
        AgentLayout {
            count,
            dim,
            stride: dim,
        }
    }

    /// The state dimension d = count · stride.
    pub fn state_dim(&self) -> usize {
        self.count * self.stride
    }

    /// The offset of agent `i`'s position in the state.
    pub fn offset(&self, i: usize) -> usize {
        i * self.stride
    }

    /// The position of agent `i` in the state `x` (any element type).
    pub fn position<'a, T>(&self, x: &'a [T], i: usize) -> &'a [T] {
        &x[i * self.stride..i * self.stride + self.dim]
    }

    /// The agents' positions of a batch of states.
    ///
    /// # Shapes
    /// - `z`: `[n, d]`; returns `[n, count, dim]`
    pub fn positions(&self, z: Tensor<2>) -> Tensor<3> {
        let n = z.dims()[0];
        let p = z.reshape([n, self.count, self.stride]);
        if self.stride == self.dim {
            p
        } else {
            p.narrow(2, 0, self.dim)
        }
    }
}

/// An open axis-aligned box {p : lo_k < p_k < hi_k}; a bound may be infinite (the swarm's boxes
/// have no floor). Boxes of 2-D agents use the first two coordinates (the third is unbounded).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisBox {
    pub lo: [f32; 3],
    pub hi: [f32; 3],
}

impl AxisBox {
    /// The box with every face pushed out by `margin` (infinite bounds stay infinite).
    pub fn inflated(&self, margin: f32) -> Self {
        AxisBox {
            lo: self.lo.map(|v| v - margin),
            hi: self.hi.map(|v| v + margin),
        }
    }

    /// Whether `p` (length 2 or 3) lies strictly inside. A NaN coordinate is inside nothing.
    pub fn contains_f32(&self, p: &[f32]) -> bool {
        p.iter().enumerate().all(|(k, &v)| {
            (!self.lo[k].is_finite() || v > self.lo[k])
                && (!self.hi[k].is_finite() || v < self.hi[k])
        })
    }

    /// Whether `p` (length 2 or 3) lies strictly inside.
    pub fn contains(&self, p: &[f64]) -> bool {
        self.penetration(p) > 0.0
    }

    /// How deep `p` (length 2 or 3) lies inside: the distance from `p` to the nearest face when
    /// inside (min over k of p_k − lo_k and hi_k − p_k), 0 outside or on the boundary.
    pub fn penetration(&self, p: &[f64]) -> f64 {
        let mut depth = f64::INFINITY;
        for ((&pk, &lo), &hi) in p.iter().zip(&self.lo).zip(&self.hi) {
            depth = depth.min(pk - lo as f64).min(hi as f64 - pk);
        }
        depth.max(0.0)
    }
}

/// An open ball {p : |p − centre| < radius} (a disc for 2-D agents).
#[derive(Debug, Clone, PartialEq)]
pub struct Ball {
    pub centre: Vec<f32>,
    pub radius: f32,
}

impl Ball {
    /// How deep `p` lies inside: radius − |p − centre| when inside, else 0.
    pub fn penetration(&self, p: &[f64]) -> f64 {
        let d2: f64 = p
            .iter()
            .zip(&self.centre)
            .map(|(a, &c)| (a - c as f64).powi(2))
            .sum();
        (self.radius as f64 - d2.sqrt()).max(0.0)
    }
}

/// A region no agent's centre may enter (what ∫Q = 0 certifies in evaluation mode).
#[derive(Debug, Clone, PartialEq)]
pub enum HardRegion {
    Box(AxisBox),
    Ball(Ball),
}

impl HardRegion {
    /// How deep the point `p` lies inside the region, 0 outside.
    pub fn penetration(&self, p: &[f64]) -> f64 {
        match self {
            HardRegion::Box(b) => b.penetration(p),
            HardRegion::Ball(b) => b.penetration(p),
        }
    }
}

/// The agents and hard obstacles of a multi-agent problem.
#[derive(Debug, Clone, PartialEq)]
pub struct Geometry {
    pub layout: AgentLayout,
    /// The agents' radius r: two agents collide when their distance is below 2r.
    pub radius: f32,
    /// The hard obstacle regions; empty when the problem has none (soft obstacles, such as the
    /// corridor's Gaussian hills, are costs, not regions).
    pub hard: Vec<HardRegion>,
}

impl Geometry {
    /// The dimension of one agent's position.
    pub fn agent_dim(&self) -> usize {
        self.layout.dim
    }

    /// The number of agents.
    pub fn agents(&self) -> usize {
        self.layout.count
    }

    /// The deepest penetration of the point `p` into any hard region (0 when outside all).
    pub fn penetration(&self, p: &[f64]) -> f64 {
        self.hard
            .iter()
            .map(|r| r.penetration(p))
            .fold(0.0, f64::max)
    }
}
