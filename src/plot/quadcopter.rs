//! Quadcopters (SPEC §5.3, the reference's `singlequad` figure): the path in a 3-D view and
//! the top (x–y), front (x–z) and side (y–z) views, each quadcopter's body drawn at regular
//! times (its two arms along the body's x and y axes, its thrust axis (f₇, f₈, f₉) from the
//! Euler angles), start and target; below, the thrust u and the torques τ against time.
//! An animation shows the body at each grid time and the paths and controls up to it.

use plotters::coord::Shift;
use plotters::prelude::*;

use super::scene::Scene;
use super::style::{
    self, Drawn, Glyph, INK, OBSTACLE_FACE, PLUM, SHOCK, Sizes, colour_of, text, tick,
};
use super::views::{self, Look, VIEWS, Window, caption};
use crate::problem::dynamics::quadcopter::{QUAD_CONTROL_DIM, QUAD_STATE_DIM};
use crate::rollout::Trajectory;
use crate::tensor_io::values;

/// The controls along the network's trajectory: `values[k]` is u(t_k) of sample 0, length c.
#[derive(Debug, Clone, PartialEq)]
pub struct ControlTrack {
    pub times: Vec<f64>,
    pub values: Vec<Vec<f64>>,
}

impl ControlTrack {
    /// Row 0 of the recorded controls of a rollout's legs, in time order (legs that kept no
    /// trajectory are skipped).
    pub fn of_legs<'a>(legs: impl IntoIterator<Item = &'a Option<Trajectory>>) -> Self {
        let mut out = ControlTrack {
            times: Vec::new(),
            values: Vec::new(),
        };
        for leg in legs.into_iter().flatten() {
            let one = Self::of(leg);
            out.times.extend(one.times);
            out.values.extend(one.values);
        }
        out
    }

    /// Row 0 of a recorded rollout's controls.
    pub fn of(trajectory: &Trajectory) -> Self {
        let values = trajectory
            .controls
            .iter()
            .map(|u| {
                let c = u.dims()[1];
                values(u.clone().narrow(0, 0, 1))
                    .into_iter()
                    .take(c)
                    .map(f64::from)
                    .collect()
            })
            .collect();
        ControlTrack {
            times: trajectory.times.iter().map(|&t| t as f64).collect(),
            values,
        }
    }
}

/// Whether the scene's agents are quadcopters (12 state entries behind a 3-D position).
pub fn is_quadcopter(scene: &Scene) -> bool {
    scene.agents.dim == 3 && scene.agents.stride == QUAD_STATE_DIM
}

/// The colours of τ₁, τ₂, τ₃ in the controls panel.
const TORQUE_COLOURS: [RGBColor; 3] = [
    RGBColor(213, 94, 0),
    RGBColor(0, 158, 115),
    RGBColor(230, 159, 0),
];
/// Bodies drawn along a static figure's path.
const BODIES: usize = 10;

/// The quadcopter figure's proportions of the four panels (smaller than the swarm's: the
/// controls panel takes a third of the height).
const LOOK: Look = Look {
    caption_strip: 1.6,
    caption_top: 0.3,
    caption_size: 0.9,
    scale_3d: 0.9,
    tick_3d: 0.75,
    ticks_3d: 4,
    margin: (6.0, 14.0),
    label_areas: (34.0, 40.0),
    axis_name: 0.8,
    tick: 0.8,
    ticks: 5,
};

/// The body frame of Euler angles (ψ, θ, φ): the columns of R = R_z(ψ) R_y(θ) R_x(φ), whose
/// third column is the thrust axis (f₇, f₈, f₉) of the dynamics.
pub fn body_axes(angles: &[f64]) -> [[f64; 3]; 3] {
    let (sp, cp) = angles[0].sin_cos();
    let (st, ct) = angles[1].sin_cos();
    let (sf, cf) = angles[2].sin_cos();
    [
        [cp * ct, sp * ct, -st],
        [cp * st * sf - sp * cf, sp * st * sf + cp * cf, ct * sf],
        [cp * st * cf + sp * sf, sp * st * cf - cp * sf, ct * cf],
    ]
}

/// The segments of one body at state `z`: two arms and the thrust axis, `arm` long.
fn body(scene: &Scene, z: &[f64], i: usize, arm: f64) -> [([f64; 3], [f64; 3]); 3] {
    let c = scene.agents.position(z, i);
    let off = i * scene.agents.stride;
    let [bx, by, bz] = body_axes(&z[off + 3..off + 6]);
    let at = |v: [f64; 3], s: f64| [0, 1, 2].map(|k| c[k] + s * v[k]);
    [
        (at(bx, -arm), at(bx, arm)),
        (at(by, -arm), at(by, arm)),
        (c, at(bz, 1.6 * arm)),
    ]
}

/// The grid indices (of the last network leg's states) where a body is drawn.
fn body_indices(scene: &Scene, frame: Option<(usize, usize)>) -> Vec<(usize, usize)> {
    if let Some(f) = frame {
        return vec![f];
    }
    let mut out = Vec::new();
    for (l, t) in scene.nn.iter().enumerate() {
        let n = t.states.len();
        let step = (n / BODIES).max(1);
        out.extend(
            (0..n)
                .filter(|k| k % step == 0 || *k == n - 1)
                .map(|k| (l, k)),
        );
    }
    out
}

fn window(scene: &Scene) -> Window {
    let ext = scene.extent();
    let side = ext.iter().map(|e| e.1 - e.0).fold(1.0, f64::max);
    let pad = 0.15 * side + scene.agents.radius;
    let mut win = [ext[0], ext[1], ext[2]].map(|(a, b)| (a - pad, b + pad));
    views::include_hard(&mut win, scene);
    win
}

/// Draws a quadcopter scene on `root`; with `frame` = (leg, k), the animation frame at that
/// grid point.
pub fn draw<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    scene: &Scene,
    frame: Option<(usize, usize)>,
    raster: bool,
) -> Drawn<DB> {
    let views::FigureAreas {
        sizes,
        main,
        legend: legend_area,
    } = views::figure_areas(root, scene, frame, raster)?;
    let (_, main_h) = main.dim_in_pixel();
    let (paths, controls) = main.split_vertically((main_h as f64 * 0.68).round() as u32);
    let win = window(scene);
    let arm = 0.06 * win.iter().map(|e| e.1 - e.0).fold(0.0, f64::max);
    let panels = paths.split_evenly((2, 2));
    draw_3d(&panels[0], scene, frame, &sizes, &win, arm)?;
    for (panel, view) in panels[1..].iter().zip(VIEWS) {
        draw_projection(panel, scene, frame, &sizes, &win, view, arm)?;
    }
    draw_controls(&controls, scene, frame, &sizes)?;
    let n = scene.agents.count;
    let what = if n == 1 {
        "path (NN)".to_string()
    } else {
        format!("{n} quadcopters (NN)")
    };
    let mut entries = vec![
        (Glyph::Path(colour_of(&scene.agents, 0)), what),
        (Glyph::Ring(INK), "start".into()),
        (Glyph::Cross(INK), "target".into()),
        (Glyph::Path(PLUM), "thrust axis".into()),
        (Glyph::Path(INK), "thrust u".into()),
        (Glyph::Path(TORQUE_COLOURS[0]), "τ₁".into()),
        (Glyph::Path(TORQUE_COLOURS[1]), "τ₂".into()),
        (Glyph::Path(TORQUE_COLOURS[2]), "τ₃".into()),
    ];
    if !(scene.agents.boxes.is_empty() && scene.agents.balls.is_empty()) {
        entries.insert(3, (Glyph::Swatch(OBSTACLE_FACE), "obstacle".into()));
    }
    style::legend(&legend_area, &sizes, &[entries])
}

fn draw_3d<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    scene: &Scene,
    frame: Option<(usize, usize)>,
    sizes: &Sizes,
    win: &Window,
    arm: f64,
) -> Drawn<DB> {
    // Positions go in as (x, z, y): z is the height.
    views::in_3d_view(area, sizes, win, &LOOK, |chart| {
        views::draw_hard_3d(chart, scene, win, sizes)?;
        draw_marks(chart, |p| (p[0], p[2], p[1]), scene, frame, sizes, arm)
    })
}

/// One orthographic view ([`VIEWS`]: coordinates `a` across and `b` up, and its name) of the
/// positions, with the bodies projected.
fn draw_projection<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    scene: &Scene,
    frame: Option<(usize, usize)>,
    sizes: &Sizes,
    win: &Window,
    view: ((usize, usize), &str),
    arm: f64,
) -> Drawn<DB> {
    let ((a, b), _) = view;
    views::in_view(area, sizes, win, view, &LOOK, |chart| {
        views::draw_hard_in_view(chart, scene, win, (a, b), sizes)?;
        draw_marks(chart, |p| (p[a], p[b]), scene, frame, sizes, arm)?;
        views::draw_box_edges_in_view(chart, scene, win, (a, b), sizes)
    })
}

/// Thrust (solid, each quadcopter's colour) and torques (τ₁ τ₂ τ₃) against time; in an
/// animation, up to the frame's time.
fn draw_controls<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    scene: &Scene,
    frame: Option<(usize, usize)>,
    sizes: &Sizes,
) -> Drawn<DB> {
    let area = &caption(area, sizes, "thrust u and torques τ against time", &LOOK)?;
    let Some(track) = scene.controls.as_ref().filter(|c| !c.values.is_empty()) else {
        return Ok(());
    };
    let (lo, hi) = track
        .values
        .iter()
        .flatten()
        .fold((0.0f64, 0.0f64), |(lo, hi), &v| (lo.min(v), hi.max(v)));
    let pad = 0.05 * (hi - lo).max(1.0);
    let t_end = track.times.last().copied().unwrap_or(1.0).max(1e-6);
    let t0 = track
        .times
        .first()
        .copied()
        .unwrap_or(0.0)
        .min(t_end - 1e-6);
    let mut chart = ChartBuilder::on(area)
        .margin(sizes.px(6.0))
        .margin_right(sizes.px(20.0))
        .x_label_area_size(sizes.px(34.0))
        .y_label_area_size(sizes.px(48.0))
        .build_cartesian_2d(t0..t_end, (lo - pad)..(hi + pad))?;
    chart
        .configure_mesh()
        .x_desc("t")
        .axis_desc_style(text(sizes.label * 0.8, INK))
        .label_style(text(sizes.tick * 0.8, INK))
        .x_label_formatter(&tick)
        .y_label_formatter(&tick)
        .x_labels(6)
        .y_labels(5)
        .bold_line_style(BLACK.mix(0.08))
        .light_line_style(TRANSPARENT)
        .draw()?;
    let now = frame.map(|(l, k)| scene.nn[l].times[k]);
    let upto = track
        .times
        .iter()
        .take_while(|&&t| now.is_none_or(|s| t <= s + 1e-9))
        .count();
    let n = scene.agents.count;
    for i in 0..n {
        let series = |j: usize| {
            track.times[..upto]
                .iter()
                .zip(&track.values[..upto])
                .map(move |(&t, u)| (t, u[i * QUAD_CONTROL_DIM + j]))
        };
        let thrust = if n == 1 {
            INK
        } else {
            colour_of(&scene.agents, i)
        };
        chart.draw_series(LineSeries::new(
            series(0),
            thrust.stroke_width(sizes.px(2.0)),
        ))?;
        for (j, colour) in TORQUE_COLOURS.iter().enumerate() {
            chart.draw_series(LineSeries::new(
                series(1 + j),
                colour.stroke_width(sizes.px(1.5)),
            ))?;
        }
    }
    if let Some(t) = now {
        chart.draw_series(LineSeries::new(
            [(t, lo - pad), (t, hi + pad)],
            SHOCK.mix(0.6).stroke_width(sizes.px(1.0)),
        ))?;
    }
    Ok(())
}

/// What the 3-D view and the three orthographic views draw alike: the paths, the bodies at
/// [`body_indices`], the starts and the targets, with positions mapped by `project`.
fn draw_marks<DB: DrawingBackend, CT: CoordTranslate>(
    chart: &mut ChartContext<'_, DB, CT>,
    project: impl Fn([f64; 3]) -> CT::From,
    scene: &Scene,
    frame: Option<(usize, usize)>,
    sizes: &Sizes,
    arm: f64,
) -> Drawn<DB>
where
    CT::From: Clone + 'static,
{
    views::draw_paths(chart, &project, scene, frame, sizes)?;
    let n = scene.agents.count;
    for (l, k) in body_indices(scene, frame) {
        let z = &scene.nn[l].states[k];
        for i in 0..n {
            let [a1, a2, thrust] = body(scene, z, i, arm);
            for (p, q) in [a1, a2] {
                chart.draw_series(LineSeries::new(
                    [project(p), project(q)],
                    INK.stroke_width(sizes.px(2.0)),
                ))?;
            }
            chart.draw_series(LineSeries::new(
                [project(thrust.0), project(thrust.1)],
                PLUM.stroke_width(sizes.px(2.0)),
            ))?;
        }
    }
    views::draw_starts_and_targets(chart, project, scene, sizes, (4.0, 4.0))
}

#[cfg(test)]
mod tests;
