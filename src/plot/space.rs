//! Agents in space (the swarm, paper Fig. 4): a projected 3-D view and the top (x–y), front
//! (x–z) and side (y–z) views, each with the hard obstacles — boxes (drawn down to the floor
//! z = 0 when they have none; other infinite bounds stop at the window's edge) and balls (a
//! wire sphere in 3-D, discs in the views) — the paths, starts and targets.

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::scene::{Scene, Track};
use super::style::{
    self, BASELINE, Drawn, Glyph, INK, OBSTACLE_FACE, SHOCK, Sizes, circle_points, colour_of,
    crowd_scale, text,
};
use super::views::{self, Look, VIEWS, Window};

/// The swarm figure's proportions of the four panels.
const LOOK: Look = Look {
    caption_strip: 1.8,
    caption_top: 0.4,
    caption_size: 1.0,
    scale_3d: 0.88,
    tick_3d: 0.8,
    ticks_3d: 5,
    margin: (8.0, 16.0),
    label_areas: (40.0, 44.0),
    axis_name: 0.85,
    tick: 0.85,
    ticks: 6,
};

/// Draws `scene` on `root` as four panels; with `frame` = (leg, k), the state at that grid point
/// of the network's trajectory and the paths up to it.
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
    let window = window(scene);
    let panels = main.split_evenly((2, 2));
    draw_3d(&panels[0], scene, frame, &sizes, &window)?;
    for (panel, view) in panels[1..].iter().zip(VIEWS) {
        draw_projection(panel, scene, frame, &sizes, &window, view)?;
    }
    let n = scene.agents.count;
    let by = if scene.agents.columns.is_some() {
        "start column"
    } else {
        "agent"
    };
    let mut entries = vec![
        (
            Glyph::Path(colour_of(&scene.agents, 0)),
            format!("{n} agents (NN), colour by {by}"),
        ),
        (Glyph::Ring(INK), "start".into()),
        (Glyph::Cross(INK), "target".into()),
    ];
    if !(scene.agents.boxes.is_empty() && scene.agents.balls.is_empty()) {
        entries.push((Glyph::Swatch(OBSTACLE_FACE), "obstacle".into()));
    }
    if !scene.baseline.is_empty() {
        entries.insert(1, (Glyph::Dashed(BASELINE), "baseline".into()));
    }
    if !scene.shocks.is_empty() {
        entries.push((Glyph::Arrow(SHOCK), "shock ξ".into()));
    }
    style::legend(&legend_area, &sizes, &[entries])
}

/// Every position and target, padded, every box's finite bounds (a box without a floor starts
/// at z = 0) and every ball.
pub(super) fn window(scene: &Scene) -> Window {
    let ext = scene.extent();
    let pad = 0.5 + scene.agents.radius;
    let mut win = [ext[0], ext[1], ext[2]].map(|(a, b)| (a - pad, b + pad));
    views::include_hard(&mut win, scene);
    win
}

/// What the 3-D view and the orthographic views draw alike, with positions mapped by `project`:
/// the baseline's paths, the network's, the shocks, the starts and the targets (up to the time
/// of `frame` when animating).
fn draw_tracks<DB: DrawingBackend, CT: CoordTranslate>(
    chart: &mut ChartContext<'_, DB, CT>,
    project: impl Fn([f64; 3]) -> CT::From + Copy,
    scene: &Scene,
    frame: Option<(usize, usize)>,
    sizes: &Sizes,
) -> Drawn<DB>
where
    CT::From: Clone + 'static,
{
    let agents = &scene.agents;
    let n = agents.count;
    let now = frame.map(|(l, k)| scene.nn[l].times[k]);
    for track in &scene.baseline {
        let states = baseline_until(track, now);
        for i in 0..n {
            let pts = states.iter().map(|z| project(agents.position(z, i)));
            chart.draw_series(LineSeries::new(pts, BASELINE.stroke_width(sizes.px(1.0))))?;
        }
    }
    views::draw_paths(chart, project, scene, frame, sizes)?;
    for s in &scene.shocks {
        for i in 0..n {
            let (a, b) = (agents.position(&s.from, i), agents.position(&s.to, i));
            chart.draw_series(LineSeries::new(
                [project(a), project(b)],
                SHOCK.stroke_width(sizes.px(2.0)),
            ))?;
        }
    }
    views::draw_starts_and_targets(chart, project, scene, sizes, (3.0, 3.5))
}

fn baseline_until(track: &Track, now: Option<f64>) -> &[Vec<f64>] {
    match now {
        None => &track.states,
        Some(t) => {
            let k = track.times.iter().take_while(|s| **s <= t + 1e-9).count();
            &track.states[..k]
        }
    }
}

fn now_state(scene: &Scene, frame: Option<(usize, usize)>) -> Option<&[f64]> {
    match frame {
        Some((l, k)) => Some(&scene.nn[l].states[k]),
        None => scene.nn.last().map(|t| t.last()),
    }
}

fn draw_3d<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    scene: &Scene,
    frame: Option<(usize, usize)>,
    sizes: &Sizes,
    win: &Window,
) -> Drawn<DB> {
    views::in_3d_view(area, sizes, win, &LOOK, |chart| {
        // Positions go in as (x, z, y): z is the height.
        let [wx, wy, wz] = *win;
        let label = text(sizes.label * 0.85, INK).pos(Pos::new(HPos::Center, VPos::Center));
        let (cx, cz) = ((wx.0 + wx.1) / 2.0, (wz.0 + wz.1) / 2.0);
        // The tick labels sit on the edges nearest the viewer: x along y = max, y along x = max,
        // z up the corner (x, y) = (min, max); the axis names go just outside them.
        let (sx, sy) = (wx.1 - wx.0, wy.1 - wy.0);
        chart.draw_series(
            [
                ("x", (cx, wz.0, wy.1 + 0.3 * sy)),
                ("y", (wx.1 + 0.3 * sx, wz.0, (wy.0 + wy.1) / 2.0)),
                ("z", (wx.0, cz, wy.1 + 0.22 * sy)),
            ]
            .map(|(s, p)| Text::new(s, p, label.clone())),
        )?;

        let p3 = |p: [f64; 3]| (p[0], p[2], p[1]);
        views::draw_hard_3d(chart, scene, win, sizes)?;
        let agents = &scene.agents;
        draw_tracks(chart, p3, scene, frame, sizes)?;
        if let Some(z) = now_state(scene, frame).filter(|_| frame.is_some()) {
            let crowd = crowd_scale(agents.count);
            chart.draw_series((0..agents.count).map(|i| {
                Circle::new(
                    p3(agents.position(z, i)),
                    sizes.px(4.0 * crowd),
                    colour_of(agents, i).filled(),
                )
            }))?;
        }
        Ok(())
    })
}

/// One orthographic view ([`VIEWS`]: coordinates `a` across and `b` up, and its name) of the
/// agents' positions.
fn draw_projection<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    scene: &Scene,
    frame: Option<(usize, usize)>,
    sizes: &Sizes,
    win: &Window,
    view: ((usize, usize), &str),
) -> Drawn<DB> {
    let ((a, b), _) = view;
    views::in_view(area, sizes, win, view, &LOOK, |chart| {
        views::draw_hard_in_view(chart, scene, win, (a, b), sizes)?;
        let agents = &scene.agents;
        let p2 = |p: [f64; 3]| (p[a], p[b]);
        draw_tracks(chart, p2, scene, frame, sizes)?;
        views::draw_box_edges_in_view(chart, scene, win, (a, b), sizes)?;
        // The agents' extent r, now (animation) or at t = T.
        if let Some(z) = now_state(scene, frame).filter(|_| agents.radius > 0.0) {
            for i in 0..agents.count {
                let colour = colour_of(agents, i);
                let ring = circle_points(p2(agents.position(z, i)), agents.radius);
                let alpha = if frame.is_some() { 0.7 } else { 0.3 };
                chart.draw_series(std::iter::once(Polygon::new(ring, colour.mix(alpha))))?;
            }
        }
        Ok(())
    })
}
