//! The closed loop of a [`Controller`] that carries a safety filter
//! ([`Controller::set_safety_filter`]), on the host: the evaluation columns and the
//! certificate of that path, and the path itself (for the figures).
//!
//! The cost columns are those of the rollout ([`crate::rollout`]) for the filtered control:
//! ℓ = ∫L(t, z, u) dt with RK4's stage weights h/6 · (1, 2, 2, 1), G = (α₁/2)|z(1) − y|², ∫Q
//! and ∫W in evaluation mode. The HJ columns measure Φ against its own feedback law, which the
//! filter overrides, so they are not reported.
//!
//! A step the controller split where it broke a barrier ([`Controller::step`]) enters the
//! integrals with the stages of its half steps. The certificate looks between the steps' starts
//! at RK4's own dense output ([`rk4_dense_output`]) from the stages each step took, at
//! [`POINTS_PER_STEP`] points a step: the filtered velocity at a grid state can differ from the
//! stages' by a kink, so the Hermite interpolant of the grid (which Φ's rollouts are certified
//! on) would not follow the path the integrator took.

use burn::tensor::Device;
use neural_oc_kernels::pairs::CellGrid;
use serde::Serialize;

use crate::controller::{Controller, Stage, rk4_dense_output};
use crate::experiments::certificate::{Certificate, POINTS_PER_STEP, certify_points, worst_to};
use crate::experiments::shock::Shock;
use crate::problem::dynamics::HostClosedLoop;
use crate::problem::{Mode, Problem};
use crate::rollout::Trajectory;
use crate::safety::FilterStats;
use crate::tensor_io::{matrix, values};

/// The evaluation of the host closed loop, with `eval --json`'s keys.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FilteredReport {
    #[serde(rename = "l_plus_G")]
    pub l_plus_g: f64,
    pub l: f64,
    #[serde(rename = "G")]
    pub g: f64,
    #[serde(rename = "Q")]
    pub q: f64,
    #[serde(rename = "W")]
    pub w: f64,
    #[serde(flatten)]
    pub certificate: Option<Certificate>,
    /// How often and how much the filter changed u*.
    pub safety_filter: FilterStats,
}

impl FilteredReport {
    /// A table of the columns and a line of the filter's interventions.
    pub fn table(&self) -> String {
        format!(
            "{:>10} {:>10} {:>10} {:>10} {:>10}\n{:>10.4} {:>10.4} {:>10.4} {:>10.4} {:>10.4}\n\
             safety filter: {}",
            "l+G",
            "l",
            "G",
            "Q",
            "W",
            self.l_plus_g,
            self.l,
            self.g,
            self.q,
            self.w,
            self.safety_filter.summary()
        )
    }
}

/// The closed loop of `controller` (with its safety filter, if it has one) from each of the
/// `n` states in `states` (row-major `[n, d]`) over [t0, 1] with `nt` RK4 steps: its columns
/// (means over the states, the certificate worst over them; `None` for a problem without
/// agents) and its path as a recorded trajectory.
pub fn evaluate_filtered(
    controller: &mut Controller,
    problem: &dyn Problem,
    states: &[f32],
    nt: usize,
    t0: f32,
    device: &Device,
) -> (FilteredReport, Trajectory) {
    controller.reset_safety_stats();
    leg(controller, problem, states, nt, (t0, 1.0), device)
}

/// [`evaluate_filtered`] with a shock, as `eval --shock` evaluates the network: the filtered
/// loop from `states` to the shock's grid time t_s (`shock.steps_before(nt)` steps), the jump
/// z(t_s) + ξ, and the filtered loop on to 1 (`shock.steps_after(nt)` steps). The columns and
/// the certificate are those of the leg [t_s, 1]; the interventions count both legs. Returns
/// the report and the two legs' trajectories (before, after).
pub fn evaluate_filtered_shocked(
    controller: &mut Controller,
    problem: &dyn Problem,
    states: &[f32],
    nt: usize,
    shock: &Shock,
    device: &Device,
) -> (FilteredReport, Trajectory, Trajectory) {
    controller.reset_safety_stats();
    let ts = shock.start_time(nt);
    let (_, before) = leg(
        controller,
        problem,
        states,
        shock.steps_before(nt),
        (0.0, ts),
        device,
    );
    let d = problem.state_dim();
    let mut shocked = values(before.states.last().expect("a final state").clone());
    for row in shocked.chunks_exact_mut(d) {
        for (z, xi) in row.iter_mut().zip(&shock.xi) {
            *z += xi;
        }
    }
    let (report, after) = leg(
        controller,
        problem,
        &shocked,
        shock.steps_after(nt),
        (ts, 1.0),
        device,
    );
    (report, before, after)
}

/// The filtered closed loop over `[t0, t1]` with `nt` RK4 steps (the terminal cost G is that
/// of the state at t1); the filter's counts are not reset.
fn leg(
    controller: &mut Controller,
    problem: &dyn Problem,
    states: &[f32],
    nt: usize,
    (t0, t1): (f32, f32),
    device: &Device,
) -> (FilteredReport, Trajectory) {
    let (d, c) = (problem.state_dim(), problem.control_dim());
    let n = states.len() / d;
    let h = (t1 - t0) / nt as f32;
    let times: Vec<f32> = (0..=nt).map(|k| t0 + k as f32 * h).collect();
    // The RK4 stages of the steps taken, row after row in time order (more than 4 · nt for a
    // row whose steps were split).
    let mut stages = Stages::default();
    let mut grid = vec![vec![0.0f32; n * d]; nt + 1];
    let mut node_u = vec![vec![0.0f32; n * c]; nt + 1];
    for row in 0..n {
        stages.start_row();
        let mut x = states[row * d..(row + 1) * d].to_vec();
        for k in 0..nt {
            grid[k][row * d..(row + 1) * d].copy_from_slice(&x);
            let first = stages.len();
            controller.step_recorded(times[k], &mut x, h, |stage| stages.push(&stage));
            // The first stage is the state at t_k and its control.
            node_u[k][row * c..(row + 1) * c].copy_from_slice(stages.u(first, c));
        }
        grid[nt][row * d..(row + 1) * d].copy_from_slice(&x);
        controller.control(t1, &x, &mut node_u[nt][row * c..(row + 1) * c]);
    }
    stages.start_row();
    // ∫L, ∫Q, ∫W per state with RK4's stage weights: the stages at one time in one batch, then
    // each row's sum in time order.
    let mut at_time: std::collections::BTreeMap<u32, Vec<usize>> = Default::default();
    for (s, t) in stages.t.iter().enumerate() {
        at_time.entry(t.to_bits()).or_default().push(s);
    }
    let mut columns = vec![[None::<f32>; 3]; stages.len()];
    for (bits, members) in at_time {
        let pick = |width: usize, from: &[f32]| -> Vec<f32> {
            members
                .iter()
                .flat_map(|&s| from[s * width..(s + 1) * width].iter().copied())
                .collect()
        };
        let z = matrix(pick(d, &stages.z), members.len(), d, device);
        let u = matrix(pick(c, &stages.u), members.len(), c, device);
        let (cost, q, w) = problem.running_cost(f32::from_bits(bits), z, u, Mode::Eval);
        for (col, v) in [Some(cost), q, w].into_iter().enumerate() {
            if let Some(v) = v.map(values) {
                for (&s, v) in members.iter().zip(v) {
                    columns[s][col] = Some(v);
                }
            }
        }
    }
    let mut sums = vec![[0.0f64; 3]; n];
    for (row, sum) in sums.iter_mut().enumerate() {
        for &(first, _) in stages.steps_of(row) {
            let step = columns[first..first + 4]
                .iter()
                .zip(&stages.weight[first..]);
            for (stage_columns, &weight) in step {
                for (col, v) in stage_columns.iter().enumerate() {
                    if let Some(v) = v {
                        sum[col] += weight * *v as f64;
                    }
                }
            }
        }
    }
    let g = values(problem.terminal_cost(matrix(grid[nt].clone(), n, d, device)));
    let mean = |f: &dyn Fn(usize) -> f64| (0..n).map(f).sum::<f64>() / n as f64;
    let l = mean(&|i| sums[i][0]);
    let g = mean(&|i| g[i] as f64);
    let trajectory = Trajectory {
        times: times.clone(),
        states: grid
            .iter()
            .map(|z| matrix(z.clone(), n, d, device))
            .collect(),
        controls: node_u
            .iter()
            .map(|u| matrix(u.clone(), n, c, device))
            .collect(),
    };
    // Each row's path between the steps' starts is RK4's own dense output from the stages it
    // took (the half steps' too), at POINTS_PER_STEP points a step, then its end.
    let certificate = problem.geometry().map(|geometry| {
        let system = problem.system();
        let mut cells = CellGrid::new();
        let (mut k, mut dense, mut point) =
            (vec![vec![0.0f32; d]; 4], vec![0.0f32; d], vec![0.0f64; d]);
        let rows: Vec<Certificate> = (0..n)
            .map(|row| {
                certify_points(&geometry, &mut cells, |visit| {
                    for &(s, dt) in stages.steps_of(row) {
                        for (j, kj) in k.iter_mut().enumerate() {
                            let (t, z, u) =
                                (stages.t[s + j], stages.z(s + j, d), stages.u(s + j, c));
                            HostClosedLoop::velocity(system, t, z, u, kj);
                        }
                        for j in 0..POINTS_PER_STEP {
                            let theta = j as f32 / POINTS_PER_STEP as f32;
                            rk4_dense_output(
                                stages.z(s, d),
                                [&k[0], &k[1], &k[2], &k[3]],
                                dt,
                                theta,
                                &mut dense,
                            );
                            point
                                .iter_mut()
                                .zip(&dense)
                                .for_each(|(p, &v)| *p = v as f64);
                            visit(&point);
                        }
                    }
                    let end = &grid[nt][row * d..(row + 1) * d];
                    point.iter_mut().zip(end).for_each(|(p, &v)| *p = v as f64);
                    visit(&point);
                })
            })
            .collect();
        worst_to(&geometry, &rows, &grid[nt], problem.target())
    });
    let report = FilteredReport {
        l_plus_g: l + g,
        l,
        g,
        q: mean(&|i| sums[i][1]),
        w: mean(&|i| sums[i][2]),
        certificate,
        safety_filter: controller.safety_stats().unwrap_or_default(),
    };
    (report, trajectory)
}

/// The RK4 stages of a filtered closed loop, in the order they were taken: row after row,
/// each row's steps in time order, a step's four stages together.
#[derive(Default)]
struct Stages {
    t: Vec<f32>,
    weight: Vec<f64>,
    /// States `[len, d]` and controls `[len, c]`, row-major.
    z: Vec<f32>,
    u: Vec<f32>,
    /// Each step taken (a half step where one was split): its first stage and its length.
    steps: Vec<(usize, f32)>,
    /// Where each row's steps begin in `steps`, then their end: `[n + 1]` once complete.
    row_starts: Vec<usize>,
}

impl Stages {
    fn len(&self) -> usize {
        self.t.len()
    }

    /// Begins the next row (and, after the last, ends it).
    fn start_row(&mut self) {
        self.row_starts.push(self.steps.len());
    }

    fn push(&mut self, stage: &Stage<'_>) {
        if stage.index == 0 {
            self.steps.push((self.len(), stage.dt));
        }
        self.t.push(stage.t);
        self.weight.push(stage.weight());
        self.z.extend_from_slice(stage.z);
        self.u.extend_from_slice(stage.u);
    }

    /// The control of stage `s`, `[c]`.
    fn u(&self, s: usize, c: usize) -> &[f32] {
        &self.u[s * c..(s + 1) * c]
    }

    /// The state of stage `s`, `[d]`.
    fn z(&self, s: usize, d: usize) -> &[f32] {
        &self.z[s * d..(s + 1) * d]
    }

    /// The steps `row` took, in time order: (first stage, length).
    fn steps_of(&self, row: usize) -> &[(usize, f32)] {
        &self.steps[self.row_starts[row]..self.row_starts[row + 1]]
    }
}
