//! The closed loop of a [`Controller`] that carries a safety filter
//! ([`Controller::set_safety_filter`]), on the host: the evaluation columns and the
//! certificate of that path, and the path itself (for the figures).
//!
//! The cost columns are those of the rollout ([`crate::rollout`]) for the filtered control:
//! ℓ = ∫L(t, z, u) dt with RK4's stage weights h/6 · (1, 2, 2, 1), G = (α₁/2)|z(1) − y|², ∫Q
//! and ∫W in evaluation mode. The HJ columns measure Φ against its own feedback law, which the
//! filter overrides, so they are not reported.

use burn::tensor::Device;
use serde::Serialize;

use crate::controller::Controller;
use crate::experiments::certificate::{Certificate, GridPath, certify_path_to};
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
    // Stage states and controls, [nt · 4] of row-major [n, d] and [n, c].
    let mut stage_z = vec![vec![0.0f32; n * d]; 4 * nt];
    let mut stage_u = vec![vec![0.0f32; n * c]; 4 * nt];
    let mut grid = vec![vec![0.0f32; n * d]; nt + 1];
    let mut grid_v = vec![vec![0.0f32; n * d]; nt + 1];
    let mut final_u = vec![0.0f32; n * c];
    let mut stage_t = vec![0.0f32; 4 * nt];
    let system = problem.system();
    for row in 0..n {
        let mut x = states[row * d..(row + 1) * d].to_vec();
        for k in 0..nt {
            grid[k][row * d..(row + 1) * d].copy_from_slice(&x);
            let mut stage = 0;
            controller.step_with(times[k], &mut x, h, |ts, z, u| {
                let s = 4 * k + stage;
                stage_t[s] = ts;
                stage_z[s][row * d..(row + 1) * d].copy_from_slice(z);
                stage_u[s][row * c..(row + 1) * c].copy_from_slice(u);
                stage += 1;
            });
            let (z, u) = (
                &stage_z[4 * k][row * d..(row + 1) * d],
                &stage_u[4 * k][row * c..(row + 1) * c],
            );
            HostClosedLoop::velocity(
                system,
                times[k],
                z,
                u,
                &mut grid_v[k][row * d..(row + 1) * d],
            );
        }
        grid[nt][row * d..(row + 1) * d].copy_from_slice(&x);
        let u = &mut final_u[row * c..(row + 1) * c];
        controller.control(t1, &x, u);
        HostClosedLoop::velocity(system, t1, &x, u, &mut grid_v[nt][row * d..(row + 1) * d]);
    }
    // ∫L, ∫Q, ∫W per state with RK4's stage weights.
    let mut sums = vec![[0.0f64; 3]; n];
    let weights = [1.0, 2.0, 2.0, 1.0];
    for k in 0..nt {
        for s in 0..4 {
            let ts = stage_t[4 * k + s];
            let z = matrix(stage_z[4 * k + s].clone(), n, d, device);
            let u = matrix(stage_u[4 * k + s].clone(), n, c, device);
            let (cost, q, w) = problem.running_cost(ts, z, u, Mode::Eval);
            let columns = [Some(cost), q, w].map(|v| v.map(values));
            let factor = weights[s] * h as f64 / 6.0;
            for (col, values) in columns.iter().enumerate() {
                if let Some(values) = values {
                    for (sum, &v) in sums.iter_mut().zip(values) {
                        sum[col] += factor * v as f64;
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
        controls: (0..nt)
            .map(|k| &stage_u[4 * k])
            .chain([&final_u])
            .map(|u| matrix(u.clone(), n, c, device))
            .collect(),
    };
    let path = GridPath {
        n,
        d,
        times,
        states: grid,
        velocities: grid_v,
    };
    let certificate = problem
        .geometry()
        .map(|geometry| certify_path_to(&geometry, &path, problem.target()));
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
