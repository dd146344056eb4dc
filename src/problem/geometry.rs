//! The physical layout of a multi-agent problem: how the state splits into agent positions, the
//! agents' radius and the hard obstacles. The collision certificate
//! ([`crate::experiments::certificate`]) reads it; the problems' Q use the same boxes.

/// An open axis-aligned box in R³, {p : lo_k < p_k < hi_k for k = 1, 2, 3}; a bound may be
/// infinite (the swarm's boxes have no floor).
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

    /// Whether `p` (length 3) lies strictly inside.
    pub fn contains(&self, p: &[f64]) -> bool {
        self.penetration(p) > 0.0
    }

    /// How deep `p` (length 3) lies inside: the distance from `p` to the nearest face when inside
    /// (min over k of p_k − lo_k and hi_k − p_k), 0 outside or on the boundary.
    pub fn penetration(&self, p: &[f64]) -> f64 {
        let mut depth = f64::INFINITY;
        for ((&pk, &lo), &hi) in p[..3].iter().zip(&self.lo).zip(&self.hi) {
            depth = depth.min(pk - lo as f64).min(hi as f64 - pk);
        }
        depth.max(0.0)
    }
}

/// The agents and hard obstacles of a problem whose state is the agents' positions stacked:
/// x = (p_1, …, p_n), p_i ∈ R^agent_dim.
#[derive(Debug, Clone, PartialEq)]
pub struct Geometry {
    /// The dimension of one agent's position (2 for the corridor, 3 for the swarm).
    pub agent_dim: usize,
    /// The agents' radius r: two agents collide when their distance is below 2r.
    pub radius: f32,
    /// The hard obstacles, boxes in R³ (so only for `agent_dim` = 3); empty when the problem
    /// has none (the corridor's obstacle is a soft Gaussian cost, not a hard region).
    pub boxes: Vec<AxisBox>,
}

impl Geometry {
    /// The number of agents in a state of dimension `d`.
    pub fn agents(&self, d: usize) -> usize {
        d / self.agent_dim
    }
}
