//! A collision certificate for the feedback rollout (paper Sec. V-D: "∫Q and ∫W are exactly 0").
//!
//! ∫Q = ∫W = 0 on the RK4 grid only says that no RK4 stage saw a collision; an agent could still
//! cross a thin obstacle corner, or two agents brush past each other, between grid points. The
//! certificate looks between them: over a fine time grid it reports the smallest distance
//! between any two agents divided by 2r (below 1 means two agents of radius r overlapped) and
//! the deepest penetration of an agent's centre into a hard obstacle (0 when none).
//!
//! The fine grid is dense output of the rollout: on each RK4 step [t_k, t_k + h] the path is the
//! cubic Hermite interpolant of the grid states z_k, z_{k+1} and the closed-loop velocities
//! ż_k = f(t_k, z_k, u*(t_k, z_k, ∇ₓΦ)) at both ends, sampled at t_k + (j/10) h, j = 0 … 9, plus
//! the final state: 10 points per step. It passes through the states the rollout computed
//! (and that ∫Q, ∫W were accumulated along), is exact for straight-line motion and has an
//! O(h⁴) error like RK4 itself; it costs one extra evaluation of ∇Φ per grid point.
//!
//! Only the agents' positions count (the first `dim` entries of each agent's block of the
//! state: all of a point agent's, the first three of a quadcopter's twelve). Penetration is
//! measured for the agent's centre, as the evaluation-mode Q is (an agent is inside an obstacle
//! when its centre is inside the region), as the distance to the region's boundary: the nearest
//! face of a box, radius − distance for a disc. A scenario with only soft obstacles (the
//! corridor's Gaussian hills) has no hard region, so its penetration is 0 by definition.

use burn::tensor::Tensor;
use serde::{Deserialize, Serialize};

use neural_oc_kernels::pairs::CellGrid;

use crate::problem::{AgentLayout, Geometry, Mode, Problem};
use crate::rollout::{RolloutOptions, Trajectory, rollout};
use crate::tensor_io::values;
use crate::value_fn::ValueFn;

/// Fine-grid points per RK4 step.
pub const POINTS_PER_STEP: usize = 10;

/// The certificate's two numbers, worst case over the initial states and the fine grid.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Certificate {
    /// min over fine times, samples and pairs i < j of |p_i − p_j| / (2r); `None` with fewer
    /// than two agents.
    pub min_pair_distance_over_2r: Option<f64>,
    /// max over fine times, samples and agents of the depth of the agent's centre inside an
    /// obstacle box (distance to the nearest face), 0 when no agent is inside any.
    pub max_obstacle_penetration: f64,
    /// max over samples and agents of |p_i(T) − y_i| / (2r), the distance of each agent's end
    /// from its target (G = (α₁/2) Σ_i |p_i(T) − y_i|² only bounds it, by √(2G/α₁));
    /// `None` where the path's end was not looked at ([`certify_path`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_target_distance_over_2r: Option<f64>,
}

/// The grid states and velocities of a rollout, on the host.
#[derive(Debug, Clone)]
pub struct GridPath {
    /// Samples n and state dimension d.
    pub n: usize,
    pub d: usize,
    /// t_0 … t_nt.
    pub times: Vec<f32>,
    /// z(t_k), each row-major `[n, d]`.
    pub states: Vec<Vec<f32>>,
    /// ż(t_k), each row-major `[n, d]`.
    pub velocities: Vec<Vec<f32>>,
}

impl GridPath {
    /// The grid states and closed-loop velocities ż = f(t, z, u*) of a recorded trajectory.
    pub fn from_trajectory(problem: &dyn Problem, trajectory: &Trajectory) -> Self {
        let [n, d] = trajectory
            .states
            .first()
            .map(|z| z.dims())
            .unwrap_or([0, problem.state_dim()]);
        let states = trajectory.states.iter().cloned().map(values).collect();
        let velocities = trajectory
            .times
            .iter()
            .zip(trajectory.states.iter().zip(&trajectory.controls))
            .map(|(&t, (z, u))| values(problem.dynamics(t, z.clone(), u.clone())))
            .collect();
        GridPath {
            n,
            d,
            times: trajectory.times.clone(),
            states,
            velocities,
        }
    }

    /// The cubic Hermite interpolant on step k at fraction s ∈ [0, 1], sample `row`, written
    /// into `out` (length d).
    fn interpolate(&self, k: usize, s: f64, row: usize, out: &mut [f64]) {
        let h = (self.times[k + 1] - self.times[k]) as f64;
        let (s2, s3) = (s * s, s * s * s);
        let h00 = 2.0 * s3 - 3.0 * s2 + 1.0;
        let h10 = s3 - 2.0 * s2 + s;
        let h01 = -2.0 * s3 + 3.0 * s2;
        let h11 = s3 - s2;
        let range = row * self.d..(row + 1) * self.d;
        let (z0, z1) = (
            &self.states[k][range.clone()],
            &self.states[k + 1][range.clone()],
        );
        let (v0, v1) = (
            &self.velocities[k][range.clone()],
            &self.velocities[k + 1][range],
        );
        for j in 0..self.d {
            out[j] = h00 * z0[j] as f64
                + h10 * h * v0[j] as f64
                + h01 * z1[j] as f64
                + h11 * h * v1[j] as f64;
        }
    }
}

/// Checks one state vector (length d) against the geometry: the smallest pair distance and
/// the deepest penetration of an agent's position into a hard region.
fn check_state(geometry: &Geometry, z: &[f64], grid: &mut CellGrid) -> (f64, f64) {
    let lay = geometry.layout;
    let min_d = min_pair_distance(lay, z, 4.0 * geometry.radius as f64, grid);
    let mut depth = 0.0f64;
    if !geometry.hard.is_empty() {
        for i in 0..lay.count {
            depth = depth.max(geometry.penetration(lay.position(z, i)));
        }
    }
    (min_d, depth)
}

/// min over pairs i < j of |p_i − p_j| (∞ without a pair at a finite distance), the same
/// number as the double loop over all pairs, in O(N) at bounded density: the pairs of a cell
/// grid closer than a search radius (`start`, then doubled), which hold the closest pair once
/// one of them is closer than the radius. The radius stops growing once it spans all finite
/// positions (or they lie too far out for cells of that side), when every pair is a
/// candidate.
fn min_pair_distance(lay: AgentLayout, z: &[f64], start: f64, grid: &mut CellGrid) -> f64 {
    let position = |i: usize| {
        let mut p = [0.0f64; 3];
        p[..lay.dim].copy_from_slice(lay.position(z, i));
        p
    };
    let (mut low, mut high) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for p in (0..lay.count)
        .map(position)
        .filter(|p| p.iter().all(|v| v.is_finite()))
    {
        for k in 0..3 {
            (low[k], high[k]) = (low[k].min(p[k]), high[k].max(p[k]));
        }
    }
    let span = (0..3).map(|k| high[k] - low[k]).fold(0.0f64, f64::max);
    let far = (0..3)
        .map(|k| low[k].abs().max(high[k].abs()))
        .fold(0.0f64, f64::max);
    let mut radius = if start.is_finite() && start > 0.0 {
        start
    } else {
        1.0
    };
    loop {
        // Candidates hold every pair closer than the side in each coordinate; the margin keeps
        // f64's rounding of p / side from splitting a pair within `radius` over two cells.
        // Beyond 2⁴⁰ cells from the origin p / side loses the cell's digits: all pairs then.
        let everything = radius >= span || !span.is_finite() || far / radius > 1e12;
        let side = if everything { f64::MAX } else { radius * 1.001 };
        grid.build(lay.count, side, position);
        let mut min_d2 = f64::INFINITY;
        grid.candidates(|i, j| {
            let (pi, pj) = (lay.position(z, i), lay.position(z, j));
            let d2: f64 = pi.iter().zip(pj).map(|(a, b)| (a - b) * (a - b)).sum();
            min_d2 = min_d2.min(d2);
        });
        if everything || min_d2 < radius * radius {
            return min_d2.sqrt();
        }
        radius *= 2.0;
    }
}

/// The certificate of a grid path, sampled with `points_per_step` points per RK4 step: the
/// worst of [`certify_path_rows`].
pub fn certify_path(geometry: &Geometry, path: &GridPath, points_per_step: usize) -> Certificate {
    worst_of(&certify_path_rows(geometry, path, points_per_step))
}

/// The worst of per-sample certificates (without the target distance).
fn worst_of(rows: &[Certificate]) -> Certificate {
    Certificate {
        min_pair_distance_over_2r: rows
            .iter()
            .filter_map(|c| c.min_pair_distance_over_2r)
            .reduce(f64::min),
        max_obstacle_penetration: rows
            .iter()
            .map(|c| c.max_obstacle_penetration)
            .fold(0.0, f64::max),
        max_target_distance_over_2r: None,
    }
}

/// The certificate of each sample (row) of a grid path, sampled with `points_per_step` points
/// per RK4 step: `[n]`.
pub fn certify_path_rows(
    geometry: &Geometry,
    path: &GridPath,
    points_per_step: usize,
) -> Vec<Certificate> {
    let points = points_per_step.max(1);
    let mut z = vec![0.0f64; path.d];
    let mut grid = CellGrid::new();
    let steps = path.times.len().saturating_sub(1);
    (0..path.n)
        .map(|row| {
            certify_points(geometry, &mut grid, |visit| {
                for k in 0..steps {
                    for j in 0..points {
                        path.interpolate(k, j as f64 / points as f64, row, &mut z);
                        visit(&z);
                    }
                }
                if let Some(last) = path.states.last() {
                    let end: Vec<f64> = last[row * path.d..(row + 1) * path.d]
                        .iter()
                        .map(|&v| v as f64)
                        .collect();
                    visit(&end);
                }
            })
        })
        .collect()
}

/// [`certify_path`] at [`POINTS_PER_STEP`] with the path's end measured against the joint
/// target `y` (`[d]`).
pub fn certify_path_to(geometry: &Geometry, path: &GridPath, target: &[f32]) -> Certificate {
    let mut cert = certify_path(geometry, path, POINTS_PER_STEP);
    cert.max_target_distance_over_2r = path
        .states
        .last()
        .map(|end| max_target_distance_over_2r(geometry, end, target));
    cert
}

/// The certificate of one sample's path given point by point: `points` calls its argument
/// with each point (`[d]`). The grid's Hermite interpolant ([`certify_path_rows`]) gives them,
/// or the safety filter's closed loop its dense output ([`crate::experiments::filtered`]).
pub fn certify_points(
    geometry: &Geometry,
    grid: &mut CellGrid,
    points: impl FnOnce(&mut dyn FnMut(&[f64])),
) -> Certificate {
    let (mut min_dist, mut max_depth) = (f64::INFINITY, 0.0f64);
    points(&mut |z: &[f64]| {
        let (dist, depth) = check_state(geometry, z, grid);
        min_dist = min_dist.min(dist);
        max_depth = max_depth.max(depth);
    });
    Certificate {
        min_pair_distance_over_2r: min_dist
            .is_finite()
            .then(|| min_dist / (2.0 * geometry.radius as f64)),
        max_obstacle_penetration: max_depth,
        max_target_distance_over_2r: None,
    }
}

/// The worst of per-sample certificates, with the ends (`end`, `[n, d]` row-major) measured
/// against the joint target `y` (`[d]`).
pub fn worst_to(
    geometry: &Geometry,
    rows: &[Certificate],
    end: &[f32],
    target: &[f32],
) -> Certificate {
    let mut cert = worst_of(rows);
    cert.max_target_distance_over_2r = Some(max_target_distance_over_2r(geometry, end, target));
    cert
}

/// max over the rows of `end` (`[n, d]` row-major) and the agents of |p_i − y_i| / (2r), `y`
/// the joint target (`[d]`).
pub fn max_target_distance_over_2r(geometry: &Geometry, end: &[f32], target: &[f32]) -> f64 {
    let lay = geometry.layout;
    let d = target.len();
    let mut worst = 0.0f64;
    for z in end.chunks_exact(d) {
        for i in 0..lay.count {
            let (p, y) = (lay.position(z, i), lay.position(target, i));
            let d2: f64 = p
                .iter()
                .zip(y)
                .map(|(&a, &b)| (a as f64 - b as f64).powi(2))
                .sum();
            worst = worst.max(d2.sqrt());
        }
    }
    worst / (2.0 * geometry.radius as f64)
}

/// Rolls the feedback law out from `states` over [t0, 1] with `nt` RK4 steps in evaluation mode
/// and certifies the path on the fine grid; `None` when the problem has no agent geometry.
///
/// # Shapes
/// - `states`: `[n, d]`
pub fn certify(
    value_fn: &ValueFn,
    problem: &dyn Problem,
    states: Tensor<2>,
    nt: usize,
    t0: f32,
) -> Option<Certificate> {
    let geometry = problem.geometry()?;
    let opts = RolloutOptions::new(nt, Mode::Eval)
        .span(t0, 1.0)
        .recording();
    let trajectory = rollout(value_fn, problem, states, opts).trajectory?;
    let path = GridPath::from_trajectory(problem, &trajectory);
    Some(certify_path_to(&geometry, &path, problem.target()))
}

/// [`certify`] of each of `states` on its own, without the distance to target: `[n]`.
///
/// # Shapes
/// - `states`: `[n, d]`
pub fn certify_each(
    value_fn: &ValueFn,
    problem: &dyn Problem,
    states: Tensor<2>,
    nt: usize,
) -> Option<Vec<Certificate>> {
    let geometry = problem.geometry()?;
    let opts = RolloutOptions::new(nt, Mode::Eval).recording();
    let trajectory = rollout(value_fn, problem, states, opts).trajectory?;
    let path = GridPath::from_trajectory(problem, &trajectory);
    Some(certify_path_rows(&geometry, &path, POINTS_PER_STEP))
}

#[cfg(test)]
mod tests;
