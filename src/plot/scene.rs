//! What a figure shows, independent of how it is drawn: the agents' layout, the trajectories
//! (the network's legs, the baseline's), the shocks, the targets and, for agents in the plane,
//! the obstacle term Q sampled on a grid.

use burn::tensor::Device;

use super::style::number;
use crate::controller::Controller;
use crate::error::{Error, Result};
use crate::experiments::filtered::evaluate_filtered;
use crate::experiments::shock::{Shock, ShockedRollout, shocked_rollout};
use crate::problem::{AxisBox, HardRegion, Mode, Problem};
use crate::rollout::{CostSummary, RolloutOptions, Trajectory, rollout};
use crate::tensor_io::{matrix, values};
use crate::value_fn::ValueFn;

/// How the state splits into agents: x = (p_1, …, p_n), p_i ∈ R^dim.
#[derive(Debug, Clone, PartialEq)]
pub struct Agents {
    /// 2 (drawn in the plane) or 3 (drawn in space).
    pub dim: usize,
    pub count: usize,
    /// The agents' radius r (0 for point agents).
    pub radius: f64,
    /// State entries per agent (its position is the first `dim` of them).
    pub stride: usize,
    /// Hard obstacles, boxes (for agents in space, a missing floor is drawn at z = 0).
    pub boxes: Vec<AxisBox>,
    /// Hard discs (agents in the plane) or balls: (centre, radius).
    pub balls: Vec<(Vec<f64>, f64)>,
    /// For agents that start as a block on a grid ([`Problem::starts_on_grid`]), each agent's
    /// start column: its start's coordinates across the direction of travel, each scaled to
    /// [0, 1] over the block (in the plane the second is ½). The figures colour by it, so that
    /// a column's agents share a colour and lanes can be followed; `None` otherwise (colour by
    /// agent).
    pub columns: Option<Vec<[f64; 2]>>,
}

impl Agents {
    /// The layout of `problem`, from its [`Problem::geometry`]; a problem without one whose
    /// state dimension is even is drawn as point agents in the plane.
    pub fn of(problem: &dyn Problem) -> Result<Self> {
        let d = problem.state_dim();
        let (dim, stride, radius, hard) = match problem.geometry() {
            Some(g) => (g.agent_dim(), g.layout.stride, g.radius as f64, g.hard),
            None if d.is_multiple_of(2) => (2, 2, 0.0, Vec::new()),
            None => {
                return Err(Error::Invalid(format!(
                    "no figure for problem `{}`: its state (d = {d}) is not a stack of agent \
                     positions in the plane or in space",
                    problem.name()
                )));
            }
        };
        if !(dim == 2 || dim == 3) || stride < dim || !d.is_multiple_of(stride) {
            return Err(Error::Invalid(format!(
                "no figure for problem `{}`: agents of dimension {dim} in a state of dimension {d}",
                problem.name()
            )));
        }
        let mut boxes = Vec::new();
        let mut balls = Vec::new();
        for region in hard {
            match region {
                HardRegion::Box(b) => boxes.push(b),
                HardRegion::Ball(b) => balls.push((
                    b.centre.iter().map(|&c| c as f64).collect(),
                    b.radius as f64,
                )),
            }
        }
        let mut agents = Agents {
            dim,
            count: d / stride,
            stride,
            radius,
            boxes,
            balls,
            columns: None,
        };
        if problem.starts_on_grid() {
            let as_f64 = |z: &[f32]| z.iter().map(|&v| v as f64).collect::<Vec<_>>();
            agents.columns =
                agents.start_columns(&as_f64(problem.initial_state()), &as_f64(problem.target()));
        }
        Ok(agents)
    }

    /// Each agent's start column in `x0` for the travel to `y`: the start's coordinates along
    /// two unit vectors e₁, e₂ across the mean direction of travel u (in space e₂ is the
    /// height, or y when u is nearly vertical, with u's share taken out, and e₁ = e₂ × u; in the
    /// plane e₁ is u turned by 90°), each scaled to [0, 1] over the agents. `None` when the
    /// agents do not travel.
    fn start_columns(&self, x0: &[f64], y: &[f64]) -> Option<Vec<[f64; 2]>> {
        let mut u = [0.0f64; 3];
        for i in 0..self.count {
            let (s, t) = (self.position(x0, i), self.position(y, i));
            for k in 0..3 {
                u[k] += t[k] - s[k];
            }
        }
        let unit = |v: [f64; 3]| {
            let norm = v.iter().map(|a| a * a).sum::<f64>().sqrt();
            (norm > 0.0 && norm.is_finite()).then(|| v.map(|a| a / norm))
        };
        let u = unit(u)?;
        let (e1, e2) = if self.dim == 2 {
            ([-u[1], u[0], 0.0], None)
        } else {
            let up = if u[2].abs() > 0.9 {
                [0.0, 1.0, 0.0]
            } else {
                [0.0, 0.0, 1.0]
            };
            let along: f64 = (0..3).map(|k| up[k] * u[k]).sum();
            let e2 = unit([0, 1, 2].map(|k| up[k] - along * u[k]))?;
            let e1 = [
                e2[1] * u[2] - e2[2] * u[1],
                e2[2] * u[0] - e2[0] * u[2],
                e2[0] * u[1] - e2[1] * u[0],
            ];
            (e1, Some(e2))
        };
        let dot = |p: [f64; 3], e: [f64; 3]| (0..3).map(|k| p[k] * e[k]).sum::<f64>();
        let raw: Vec<[f64; 2]> = (0..self.count)
            .map(|i| {
                let p = self.position(x0, i);
                [dot(p, e1), e2.map_or(0.0, |e| dot(p, e))]
            })
            .collect();
        let ranges = [0, 1].map(|k| {
            raw.iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), c| {
                    (a.min(c[k]), b.max(c[k]))
                })
        });
        let scaled = |k: usize, v: f64| {
            let (lo, hi) = ranges[k];
            let s = if hi - lo > 1e-9 * (1.0 + hi.abs()) {
                (v - lo) / (hi - lo)
            } else {
                0.5
            };
            // Rounded, so that the float noise of the projection does not split a column.
            (s * 1e6).round() / 1e6
        };
        Some(
            raw.iter()
                .map(|c| [scaled(0, c[0]), scaled(1, c[1])])
                .collect(),
        )
    }

    /// Whether the point `p` (length `dim`) lies inside a hard obstacle.
    pub fn is_hard(&self, p: &[f64]) -> bool {
        self.boxes.iter().any(|b| b.contains(p))
            || self.balls.iter().any(|(c, r)| {
                let d2: f64 = p.iter().zip(c).map(|(a, b)| (a - b).powi(2)).sum();
                d2 < r * r
            })
    }

    /// The smallest box holding every hard obstacle's finite bounds, per coordinate (length
    /// `dim`; (∞, −∞) where there are none).
    pub fn hard_extent(&self) -> Vec<(f64, f64)> {
        let mut ext = vec![(f64::INFINITY, f64::NEG_INFINITY); self.dim];
        for (k, e) in ext.iter_mut().enumerate() {
            for b in &self.boxes {
                for v in [b.lo[k], b.hi[k]].into_iter().filter(|v| v.is_finite()) {
                    *e = (e.0.min(v as f64), e.1.max(v as f64));
                }
            }
            for (c, r) in &self.balls {
                *e = (e.0.min(c[k] - r), e.1.max(c[k] + r));
            }
        }
        ext
    }

    /// The position of agent `i` in the state `z`, padded with zeros to length 3.
    pub fn position(&self, z: &[f64], i: usize) -> [f64; 3] {
        let mut p = [0.0; 3];
        p[..self.dim].copy_from_slice(&z[i * self.stride..i * self.stride + self.dim]);
        p
    }
}

/// One trajectory of the whole state: z(t_k) at the times t_k.
#[derive(Debug, Clone, PartialEq)]
pub struct Track {
    pub times: Vec<f64>,
    /// `states[k]` is z(t_k), length d.
    pub states: Vec<Vec<f64>>,
}

impl Track {
    /// Row `row` of a recorded rollout (each state `[n, d]`).
    pub fn from_trajectory(trajectory: &Trajectory, row: usize) -> Self {
        let states = trajectory
            .states
            .iter()
            .map(|z| {
                let d = z.dims()[1];
                let v = values(z.clone().narrow(0, row, 1));
                v.iter().take(d).map(|&x| x as f64).collect()
            })
            .collect();
        Track {
            times: trajectory.times.iter().map(|&t| t as f64).collect(),
            states,
        }
    }

    /// Checks that times and states match and every state has length `d`; `what` names the
    /// track in errors.
    pub fn check(&self, d: usize, what: &str) -> Result<()> {
        if self.times.len() != self.states.len() {
            return Err(Error::Invalid(format!(
                "{what}: {} times but {} states",
                self.times.len(),
                self.states.len()
            )));
        }
        if self.states.is_empty() {
            return Err(Error::Invalid(format!("{what}: no states")));
        }
        for (k, z) in self.states.iter().enumerate() {
            if z.len() != d {
                return Err(Error::Dimension {
                    what: format!("{what}: state {k}"),
                    expected: d,
                    found: z.len(),
                });
            }
            if let Some(v) = z.iter().find(|v| !v.is_finite()) {
                return Err(Error::NotFinite {
                    what: format!("{what}: state {k}"),
                    value: v.to_string(),
                });
            }
        }
        Ok(())
    }

    /// Splits a track that runs through a shock into its continuous legs: a new leg starts
    /// where a time repeats (the shocked state is stored at the shock time after the state it
    /// jumped from) or, when `xi` is given, where consecutive states differ by ξ.
    pub fn legs(&self, xi: Option<&[f64]>) -> Vec<Track> {
        let mut legs = Vec::new();
        let mut start = 0;
        for k in 1..self.states.len() {
            let repeated = (self.times[k] - self.times[k - 1]).abs() <= 1e-9;
            let jumped = xi.is_some_and(|xi| is_jump(&self.states[k - 1], &self.states[k], xi));
            if repeated || jumped {
                legs.push(self.slice(start, k));
                start = k;
            }
        }
        legs.push(self.slice(start, self.states.len()));
        legs
    }

    fn slice(&self, a: usize, b: usize) -> Track {
        Track {
            times: self.times[a..b].to_vec(),
            states: self.states[a..b].to_vec(),
        }
    }

    pub fn first(&self) -> &[f64] {
        &self.states[0]
    }

    pub fn last(&self) -> &[f64] {
        &self.states[self.states.len() - 1]
    }
}

/// Whether `b − a` equals ξ (to 1e-3 relative), i.e. the step from `a` to `b` is the shock.
fn is_jump(a: &[f64], b: &[f64], xi: &[f64]) -> bool {
    let norm: f64 = xi.iter().map(|v| v * v).sum::<f64>().sqrt();
    if norm == 0.0 || a.len() != xi.len() {
        return false;
    }
    let err: f64 = a
        .iter()
        .zip(b)
        .zip(xi)
        .map(|((a, b), x)| (b - a - x).powi(2))
        .sum::<f64>()
        .sqrt();
    err <= 1e-3 * norm + 1e-5
}

/// A shock, drawn as one arrow per agent from the state before to the state after.
#[derive(Debug, Clone, PartialEq)]
pub struct ShockArrow {
    pub time: f64,
    /// z(t_s), length d.
    pub from: Vec<f64>,
    /// z(t_s) + ξ, length d.
    pub to: Vec<f64>,
}

impl ShockArrow {
    pub fn xi(&self) -> Vec<f64> {
        self.to.iter().zip(&self.from).map(|(b, a)| b - a).collect()
    }
}

/// Q over a rectangle of the plane for one agent: `values[j * nx + i]` at
/// (x₀ + i·(x₁ − x₀)/(nx − 1), y₀ + j·(y₁ − y₀)/(ny − 1)).
#[derive(Debug, Clone, PartialEq)]
pub struct ObstacleField {
    pub x: (f64, f64),
    pub y: (f64, f64),
    pub nx: usize,
    pub ny: usize,
    pub values: Vec<f64>,
    /// The largest value on the grid (the colour scale's top).
    pub max: f64,
}

/// Where the other agents sit while Q is sampled for agent 1: far enough that their Gaussian
/// terms underflow to exactly 0 in f32.
const FAR_AWAY: f32 = 1.0e4;

impl ObstacleField {
    /// Samples the soft part of the problem's own evaluation-mode Q on an `n`×`n` grid over
    /// `x` × `y`, with agent 1 at the grid point and every other agent [`FAR_AWAY`]: Q sums one
    /// density over the agents, so what is left is that density, the obstacle one agent sees.
    /// In evaluation mode a hard obstacle's term is the indicator of its region, which the
    /// figure draws as a shape instead: grid points inside a hard region of `agents` are set
    /// to 0, and outside every hard region Q is the soft obstacles' alone. `None` when the
    /// problem has no obstacle term or only hard ones.
    pub fn sample(
        problem: &dyn Problem,
        agents: &Agents,
        x: (f64, f64),
        y: (f64, f64),
        n: usize,
        device: &Device,
    ) -> Option<Self> {
        let (n, d) = (n.max(2), problem.state_dim());
        let mut states = vec![FAR_AWAY; n * n * d];
        for j in 0..n {
            for i in 0..n {
                let row = &mut states[(j * n + i) * d..(j * n + i + 1) * d];
                row[0] = lerp(x, i, n) as f32;
                row[1] = lerp(y, j, n) as f32;
                // Spread the far agents apart so that no interaction-like coupling wakes up.
                for (a, v) in row[agents.dim..].iter_mut().enumerate() {
                    *v = FAR_AWAY * (2 + a) as f32;
                }
            }
        }
        let z = matrix(states, n * n, d, device);
        let q = problem.obstacle(z, Mode::Eval)?; // [n², 1]
        let mut q: Vec<f64> = values(q).into_iter().map(|v| v as f64).collect();
        for j in 0..n {
            for i in 0..n {
                if agents.is_hard(&[lerp(x, i, n), lerp(y, j, n)]) {
                    q[j * n + i] = 0.0;
                }
            }
        }
        let max = q.iter().copied().fold(0.0, f64::max);
        if max <= 0.0 {
            return None;
        }
        Some(ObstacleField {
            x,
            y,
            nx: n,
            ny: n,
            values: q,
            max,
        })
    }

    /// Q at (x, y), bilinear between grid points, clamped at the edges.
    pub fn at(&self, x: f64, y: f64) -> f64 {
        let fx = ((x - self.x.0) / (self.x.1 - self.x.0) * (self.nx - 1) as f64)
            .clamp(0.0, (self.nx - 1) as f64);
        let fy = ((y - self.y.0) / (self.y.1 - self.y.0) * (self.ny - 1) as f64)
            .clamp(0.0, (self.ny - 1) as f64);
        let (i, j) = (
            (fx as usize).min(self.nx - 2),
            (fy as usize).min(self.ny - 2),
        );
        let (u, v) = (fx - i as f64, fy - j as f64);
        let q = |i: usize, j: usize| self.values[j * self.nx + i];
        (1.0 - v) * ((1.0 - u) * q(i, j) + u * q(i + 1, j))
            + v * ((1.0 - u) * q(i, j + 1) + u * q(i + 1, j + 1))
    }
}

fn lerp((a, b): (f64, f64), i: usize, n: usize) -> f64 {
    a + (b - a) * i as f64 / (n - 1) as f64
}

/// Everything one figure shows.
#[derive(Debug, Clone)]
pub struct Scene {
    /// The problem's name (`corridor`, `swarm50`, …).
    pub problem: String,
    pub title: String,
    /// A second, smaller title line (the shock, the baseline's cost).
    pub subtitle: Option<String>,
    pub agents: Agents,
    /// The targets y, length d.
    pub targets: Vec<f64>,
    /// The network's trajectory, one track per continuous leg, in time order.
    pub nn: Vec<Track>,
    /// The baseline's trajectory legs, drawn in grey.
    pub baseline: Vec<Track>,
    pub shocks: Vec<ShockArrow>,
    /// Q over the plane (agents in the plane only), sampled by [`Scene::sample_obstacle`].
    pub field: Option<ObstacleField>,
    /// The network's controls along its trajectory (drawn for quadcopters).
    pub controls: Option<super::ControlTrack>,
}

impl Scene {
    /// An empty scene of `problem`: its layout and targets, no tracks yet.
    pub fn new(problem: &dyn Problem, title: impl Into<String>) -> Result<Self> {
        Ok(Scene {
            problem: problem.name().to_string(),
            title: title.into(),
            subtitle: None,
            agents: Agents::of(problem)?,
            targets: problem.target().iter().map(|&v| v as f64).collect(),
            nn: Vec::new(),
            baseline: Vec::new(),
            shocks: Vec::new(),
            field: None,
            controls: None,
        })
    }

    /// The smallest box holding every drawn position and target, per coordinate (length
    /// `agents.dim`): (min, max).
    pub fn extent(&self) -> Vec<(f64, f64)> {
        let mut ext = vec![(f64::INFINITY, f64::NEG_INFINITY); self.agents.dim];
        let mut add = |z: &[f64]| {
            for i in 0..self.agents.count {
                let p = self.agents.position(z, i);
                for (k, e) in ext.iter_mut().enumerate() {
                    e.0 = e.0.min(p[k]);
                    e.1 = e.1.max(p[k]);
                }
            }
        };
        for track in self.nn.iter().chain(&self.baseline) {
            track.states.iter().for_each(|z| add(z));
        }
        for s in &self.shocks {
            add(&s.from);
            add(&s.to);
        }
        add(&self.targets);
        ext
    }

    /// The square window of the plane the figure shows: the extent with the hard obstacles'
    /// finite bounds, padded by r plus a tenth of its larger side, at least 1 (the corridor's
    /// x₀ and y give [−3.5, 3.5]²).
    pub fn plane_window(&self) -> ((f64, f64), (f64, f64)) {
        // Hard obstacles are shown whole unless they reach far beyond the agents (a long wall),
        // where the window stops a side's length out.
        let mut ext = self.extent();
        let reach = ext.iter().map(|e| e.1 - e.0).fold(1.0, f64::max);
        for (e, h) in ext.iter_mut().zip(self.agents.hard_extent()) {
            let (lo, hi) = (e.0 - reach, e.1 + reach);
            *e = (e.0.min(h.0.max(lo)), e.1.max(h.1.min(hi)));
        }
        let (ex, ey) = (ext[0], ext[1]);
        let side = (ex.1 - ex.0).max(ey.1 - ey.0).max(1.0);
        let half = side / 2.0 + self.agents.radius + (side / 10.0).max(1.0);
        let (cx, cy) = ((ex.0 + ex.1) / 2.0, (ey.0 + ey.1) / 2.0);
        ((cx - half, cx + half), (cy - half, cy + half))
    }

    /// Samples Q on a grid covering the plane window with room to spare (the drawn window is
    /// stretched to the plotting area's aspect ratio); agents in the plane only.
    pub fn sample_obstacle(&mut self, problem: &dyn Problem, device: &Device) {
        if self.agents.dim != 2 {
            return;
        }
        let ((x0, x1), (y0, y1)) = self.plane_window();
        let pad = 0.5 * (x1 - x0);
        self.field = ObstacleField::sample(
            problem,
            &self.agents,
            (x0 - pad, x1 + pad),
            (y0 - pad, y1 + pad),
            480,
            device,
        );
    }

    /// Every NN frame of an animation, in time order: (leg, index in the leg).
    pub fn frames(&self) -> Vec<(usize, usize)> {
        self.nn
            .iter()
            .enumerate()
            .flat_map(|(l, t)| (0..t.states.len()).map(move |k| (l, k)))
            .collect()
    }
}

/// The costs in a title: `ℓ+G = 62.19 (ℓ 61.98, G 0.21)`.
pub fn cost_text(s: &CostSummary) -> String {
    format!("ℓ+G = {:.2} (ℓ {:.2}, G {:.2})", s.l_plus_g, s.l, s.g)
}

/// A vector as `(−0.2, −0.7, 0, −0.6)`, with true minus signs.
pub fn vector_text(v: &[f64]) -> String {
    let parts: Vec<String> = v.iter().map(|&x| number(x, 2)).collect();
    format!("({})", parts.join(", "))
}

/// The subtitle of a shock: `shock at t = 0.1: ξ = (…), |ξ| = 0.94`.
pub fn shock_text(time: f64, xi: &[f64]) -> String {
    let norm = xi.iter().map(|v| v * v).sum::<f64>().sqrt();
    format!(
        "shock at t = {}: ξ = {}, |ξ| = {:.2}",
        trim_number(time),
        vector_text(xi),
        norm
    )
}

fn trim_number(v: f64) -> String {
    number(v, 3)
}

/// Rolls Φ out from `x0` (length d) over [0, 1] with `nt` RK4 steps in evaluation mode — with
/// the shock when one is given — and returns the scene of the network's trajectory, with the
/// costs (of [t_s, 1] after a shock, as `eval --shock` reports them) in the title.
pub fn rollout_scene(
    value_fn: &ValueFn,
    problem: &dyn Problem,
    x0: &[f32],
    nt: usize,
    shock: Option<&Shock>,
    device: &Device,
) -> Result<Scene> {
    let d = problem.state_dim();
    check_start(problem, x0, nt)?;
    let x = matrix(x0.to_vec(), 1, d, device);
    let multipliers = problem.multipliers();
    let mut scene = Scene::new(problem, "")?;
    let summary = match shock {
        None => {
            let from = if d <= 8 {
                let x0: Vec<f64> = x0.iter().map(|&v| v as f64).collect();
                format!("from x₀ = {}", vector_text(&x0))
            } else if x0 == problem.initial_state() {
                format!("from the problem's x₀ (d = {d})")
            } else {
                format!("from the given x₀ (d = {d})")
            };
            scene.subtitle = Some(format!("{from}, n_t = {nt}, no shock"));
            let out = rollout(
                value_fn,
                problem,
                x,
                RolloutOptions::new(nt, Mode::Eval).recording(),
            );
            scene.nn.push(recorded(&out.trajectory)?);
            scene.controls = Some(super::ControlTrack::of_legs([&out.trajectory]));
            out.costs.summary(&multipliers)
        }
        Some(shock) => {
            if shock.xi.len() != d {
                return Err(Error::Dimension {
                    what: "--shock ξ".into(),
                    expected: d,
                    found: shock.xi.len(),
                });
            }
            let ShockedRollout { before, after } =
                shocked_rollout(value_fn, problem, x, nt, shock, Mode::Eval, true);
            let (a, b) = (recorded(&before.trajectory)?, recorded(&after.trajectory)?);
            scene.shocks.push(ShockArrow {
                time: a.times[a.times.len() - 1],
                from: a.last().to_vec(),
                to: b.first().to_vec(),
            });
            scene.nn.push(a);
            scene.nn.push(b);
            scene.controls = Some(super::ControlTrack::of_legs([
                &before.trajectory,
                &after.trajectory,
            ]));
            scene.subtitle = Some(format!(
                "{}; costs on [{}, 1]",
                shock_text(
                    shock.start_time(nt) as f64,
                    &shock.xi.iter().map(|&v| v as f64).collect::<Vec<_>>()
                ),
                trim_number(shock.start_time(nt) as f64)
            ));
            after.costs.summary(&multipliers)
        }
    };
    for (l, track) in scene.nn.iter().enumerate() {
        track.check(d, &format!("NN leg {}", l + 1))?;
    }
    scene.title = format!("{} — NN, {}", problem.name(), cost_text(&summary));
    Ok(scene)
}

/// The scene of the closed loop of `controller` with its safety filter from `x0` over [0, 1]
/// with `nt` RK4 steps (`plot --safety-filter`): the filtered path, its costs and how often the
/// filter acted.
pub fn filtered_scene(
    controller: &mut Controller,
    problem: &dyn Problem,
    x0: &[f32],
    nt: usize,
    device: &Device,
) -> Result<Scene> {
    check_start(problem, x0, nt)?;
    let mut scene = Scene::new(problem, "")?;
    let (report, trajectory) = evaluate_filtered(controller, problem, x0, nt, 0.0, device);
    let trajectory = Some(trajectory);
    let track = recorded(&trajectory)?;
    track.check(problem.state_dim(), "the filtered path")?;
    scene.nn.push(track);
    scene.controls = Some(super::ControlTrack::of_legs([&trajectory]));
    let stats = report.safety_filter;
    scene.subtitle = Some(format!(
        "n_t = {nt}, safety filter on: it changed {} of {} controls",
        stats.corrected, stats.calls
    ));
    scene.title = format!(
        "{} — NN + safety filter, ℓ+G = {:.2} (ℓ {:.2}, G {:.2})",
        problem.name(),
        report.l_plus_g,
        report.l,
        report.g
    );
    Ok(scene)
}

/// An initial state of d entries and at least one step, or the error that says which is wrong.
fn check_start(problem: &dyn Problem, x0: &[f32], nt: usize) -> Result<()> {
    let d = problem.state_dim();
    if x0.len() != d {
        return Err(Error::Dimension {
            what: "the initial state".into(),
            expected: d,
            found: x0.len(),
        });
    }
    if nt == 0 {
        return Err(Error::Invalid("--nt must be at least 1".into()));
    }
    Ok(())
}

fn recorded(trajectory: &Option<Trajectory>) -> Result<Track> {
    trajectory
        .as_ref()
        .map(|t| Track::from_trajectory(t, 0))
        .ok_or_else(|| Error::Invalid("the rollout kept no trajectory".into()))
}
