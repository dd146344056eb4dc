//! The four panels of agents in space, which the swarm's figure ([`super::space`]) and the
//! quadcopters' ([`super::quadcopter`]) share: a projected 3-D view and the top (x–y), front
//! (x–z) and side (y–z) views, each under its name. The charts are set up here, once, in each
//! figure's proportions ([`Look`]); so are the marks both figures draw in every view (the
//! network's paths, the starts and the targets). The rest is each figure's own.

use plotters::coord::Shift;
use plotters::coord::cartesian::Cartesian3d;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::scene::Scene;
use super::style::{
    self, Drawn, INK, OBSTACLE_EDGE, OBSTACLE_FACE, Sizes, circle_points, colour_of, crowd_scale,
    equal_aspect, text, tick,
};

/// The drawn ranges of x, y and z.
pub type Window = [(f64, f64); 3];

/// The orthographic views: the coordinates across and up, and the view's name.
pub const VIEWS: [((usize, usize), &str); 3] = [
    ((0, 1), "top view (x–y)"),
    ((0, 2), "front view (x–z)"),
    ((1, 2), "side view (y–z)"),
];

/// The chart of the 3-D view: plotters' axes are (x, z, y), its y axis being up.
pub type Chart3d<'a, DB> =
    ChartContext<'a, DB, Cartesian3d<RangedCoordf64, RangedCoordf64, RangedCoordf64>>;

/// A panel, or the whole figure.
pub type Area<DB> = DrawingArea<DB, Shift>;

/// The chart of an orthographic view.
pub type Chart2d<'a, DB> = ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// A figure's proportions of the panels: sizes in units of [`Sizes`] (`subtitle`, `tick`,
/// `label`, or pixels at unit scale through [`Sizes::px`]) and tick counts.
pub struct Look {
    /// The caption strip's height, in subtitle sizes.
    pub caption_strip: f64,
    /// The name's distance from the top of the strip, in subtitle sizes.
    pub caption_top: f64,
    /// The name's size, in subtitle sizes.
    pub caption_size: f64,
    /// The 3-D projection's scale.
    pub scale_3d: f64,
    /// The 3-D view's tick labels, in tick sizes.
    pub tick_3d: f64,
    /// Tick labels per axis in the 3-D view.
    pub ticks_3d: usize,
    /// An orthographic view's margin and right margin, in pixels at unit scale.
    pub margin: (f64, f64),
    /// An orthographic view's x and y label areas, in pixels at unit scale.
    pub label_areas: (f64, f64),
    /// An orthographic view's axis names, in label sizes.
    pub axis_name: f64,
    /// An orthographic view's tick labels, in tick sizes.
    pub tick: f64,
    /// Tick labels per axis in an orthographic view.
    pub ticks: usize,
}

/// What [`figure_areas`] leaves of a figure.
pub struct FigureAreas<DB: DrawingBackend> {
    /// The figure's sizes.
    pub sizes: Sizes,
    /// The area for the panels, between the title and the legend.
    pub main: Area<DB>,
    /// The strip at the bottom for a legend of three lines.
    pub legend: Area<DB>,
}

/// Clears `root` and writes the scene's title (with the time of the animation frame `frame` =
/// (leg, k)) and subtitle at its top; returns what is left, and the sizes.
pub fn figure_areas<DB: DrawingBackend>(
    root: &Area<DB>,
    scene: &Scene,
    frame: Option<(usize, usize)>,
    raster: bool,
) -> Result<FigureAreas<DB>, DrawingAreaErrorKind<DB::ErrorType>> {
    root.fill(&WHITE)?;
    let (w, h) = root.dim_in_pixel();
    let sizes = Sizes::of(w, h).raster(raster);
    let title = match frame {
        Some((l, k)) => format!("{}   t = {:.2}", scene.title, scene.nn[l].times[k]),
        None => scene.title.clone(),
    };
    let rest = style::title_strip(root, &sizes, &title, scene.subtitle.as_deref())?;
    let (_, rest_h) = rest.dim_in_pixel();
    let legend_h = (sizes.legend * 3.0).round() as u32;
    let (main, legend_area) = rest.split_vertically(rest_h.saturating_sub(legend_h));
    Ok(FigureAreas {
        sizes,
        main,
        legend: legend_area,
    })
}

/// Writes a panel's name centred at its top; returns the area below.
pub fn caption<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    sizes: &Sizes,
    name: &str,
    look: &Look,
) -> Result<DrawingArea<DB, Shift>, DrawingAreaErrorKind<DB::ErrorType>> {
    let (w, _) = area.dim_in_pixel();
    let (top, rest) = area.split_vertically((sizes.subtitle * look.caption_strip).round() as u32);
    style::put_text(
        &top,
        sizes,
        name,
        ((w / 2) as i32, (sizes.subtitle * look.caption_top) as i32),
        &text(sizes.subtitle * look.caption_size, INK).pos(Pos::new(HPos::Center, VPos::Top)),
    )?;
    Ok(rest)
}

/// The 3-D view on `area`, named and with the axes of `win` drawn, then `draw` in it. Positions
/// go in as (x, z, y), so that z is the height.
pub fn in_3d_view<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    sizes: &Sizes,
    win: &Window,
    look: &Look,
    draw: impl FnOnce(&mut Chart3d<'_, DB>) -> Drawn<DB>,
) -> Drawn<DB> {
    let [wx, wy, wz] = *win;
    let area = &caption(area, sizes, "3-D view", look)?;
    let mut chart = ChartBuilder::on(area)
        .margin(sizes.px(6.0))
        .build_cartesian_3d(wx.0..wx.1, wz.0..wz.1, wy.0..wy.1)?;
    chart.with_projection(|mut pb| {
        pb.yaw = 0.75;
        pb.pitch = 0.28;
        pb.scale = look.scale_3d;
        pb.into_matrix()
    });
    chart
        .configure_axes()
        .label_style(text(sizes.tick * look.tick_3d, INK))
        .x_formatter(&tick)
        .y_formatter(&tick)
        .z_formatter(&tick)
        .x_labels(look.ticks_3d)
        .y_labels(look.ticks_3d)
        .z_labels(look.ticks_3d)
        .max_light_lines(0)
        .bold_grid_style(BLACK.mix(0.08))
        .axis_panel_style(RGBColor(246, 246, 246).mix(0.6))
        .draw()?;
    draw(&mut chart)
}

/// One orthographic view on `area` under `name`: coordinates `a` (across) and `b` (up) of `win`,
/// widened to an equal aspect, with the mesh drawn; then `draw` in it.
pub fn in_view<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    sizes: &Sizes,
    win: &Window,
    ((a, b), name): ((usize, usize), &str),
    look: &Look,
    draw: impl FnOnce(&mut Chart2d<'_, DB>) -> Drawn<DB>,
) -> Drawn<DB> {
    const AXES: [&str; 3] = ["x", "y", "z"];
    let area = &caption(area, sizes, name, look)?;
    let build = |x: (f64, f64), y: (f64, f64)| {
        ChartBuilder::on(area)
            .margin(sizes.px(look.margin.0))
            .margin_right(sizes.px(look.margin.1))
            .x_label_area_size(sizes.px(look.label_areas.0))
            .y_label_area_size(sizes.px(look.label_areas.1))
            .build_cartesian_2d(x.0..x.1, y.0..y.1)
    };
    let pixels = build(win[a], win[b])?.plotting_area().dim_in_pixel();
    let (x, y, _) = equal_aspect(win[a], win[b], pixels);
    let mut chart = build(x, y)?;
    chart
        .configure_mesh()
        .x_desc(AXES[a])
        .y_desc(AXES[b])
        .axis_desc_style(text(sizes.label * look.axis_name, INK))
        .label_style(text(sizes.tick * look.tick, INK))
        .x_label_formatter(&tick)
        .y_label_formatter(&tick)
        .x_labels(look.ticks)
        .y_labels(look.ticks)
        .bold_line_style(BLACK.mix(0.08))
        .light_line_style(TRANSPARENT)
        .draw()?;
    draw(&mut chart)
}

/// The states of each network leg up to the frame (all when not animating).
pub fn shown_legs(scene: &Scene, frame: Option<(usize, usize)>) -> Vec<&[Vec<f64>]> {
    scene
        .nn
        .iter()
        .enumerate()
        .filter_map(|(l, t)| match frame {
            None => Some(&t.states[..]),
            Some((fl, _)) if l < fl => Some(&t.states[..]),
            Some((fl, k)) if l == fl => Some(&t.states[..=k]),
            _ => None,
        })
        .collect()
}

/// Each agent's path along the network's legs up to the frame, in its colour, with positions
/// mapped by `project`; thinner and fainter for a crowd ([`crowd_scale`]).
pub fn draw_paths<DB: DrawingBackend, CT: CoordTranslate>(
    chart: &mut ChartContext<'_, DB, CT>,
    project: impl Fn([f64; 3]) -> CT::From,
    scene: &Scene,
    frame: Option<(usize, usize)>,
    sizes: &Sizes,
) -> Drawn<DB>
where
    CT::From: Clone + 'static,
{
    let agents = &scene.agents;
    let crowd = crowd_scale(agents.count);
    for states in shown_legs(scene, frame) {
        for i in 0..agents.count {
            let pts = states.iter().map(|z| project(agents.position(z, i)));
            chart.draw_series(LineSeries::new(
                pts,
                colour_of(agents, i)
                    .mix(0.8 * crowd.sqrt())
                    .stroke_width(sizes.px(1.5 * crowd)),
            ))?;
        }
    }
    Ok(())
}

/// Each agent's start (a ring of radius `ring`, when there is a network trajectory) and target
/// (a cross of size `cross`), in pixels at unit scale and smaller for a crowd
/// ([`crowd_scale`]), with positions mapped by `project`.
pub fn draw_starts_and_targets<DB: DrawingBackend, CT: CoordTranslate>(
    chart: &mut ChartContext<'_, DB, CT>,
    project: impl Fn([f64; 3]) -> CT::From,
    scene: &Scene,
    sizes: &Sizes,
    (ring, cross): (f64, f64),
) -> Drawn<DB>
where
    CT::From: Clone + 'static,
{
    let agents = &scene.agents;
    let crowd = crowd_scale(agents.count);
    let start = scene.nn.first().map(|t| t.first().to_vec());
    for i in 0..agents.count {
        let colour = colour_of(agents, i);
        let stroke = colour.stroke_width(sizes.px(1.5 * crowd));
        if let Some(z) = &start {
            chart.draw_series(std::iter::once(Circle::new(
                project(agents.position(z, i)),
                sizes.px(ring * crowd),
                stroke,
            )))?;
        }
        chart.draw_series(std::iter::once(Cross::new(
            project(agents.position(&scene.targets, i)),
            sizes.px(cross * crowd) as i32,
            stroke,
        )))?;
    }
    Ok(())
}

/// Whether `b` is a tower: no floor under a finite top (the swarm's boxes), drawn from the
/// ground z = 0 up. A box infinite both ways in z (quad4's column) reaches both edges of the
/// window instead, so that it does not look like a box on the ground.
fn tower(b: &crate::problem::AxisBox) -> bool {
    !b.lo[2].is_finite() && b.hi[2].is_finite()
}

/// The box `b` clipped to the window (a tower's missing floor becomes z = 0, other infinite
/// bounds the window's edge).
pub fn clipped(b: &crate::problem::AxisBox, win: &Window) -> [(f64, f64); 3] {
    [0, 1, 2].map(|k| {
        let lo = if b.lo[k].is_finite() {
            b.lo[k] as f64
        } else if k == 2 && tower(b) {
            win[k].0.max(0.0)
        } else {
            win[k].0
        };
        let hi = if b.hi[k].is_finite() {
            b.hi[k] as f64
        } else {
            win[k].1
        };
        (lo.max(win[k].0), hi.min(win[k].1))
    })
}

/// A wire sphere of radius `r` about `c`: five circles of latitude and six meridians, each
/// closed.
fn sphere_rings(c: [f64; 3], r: f64) -> Vec<Vec<[f64; 3]>> {
    let circle = |f: &dyn Fn(f64) -> [f64; 3]| -> Vec<[f64; 3]> {
        (0..=48)
            .map(|k| f(k as f64 * std::f64::consts::TAU / 48.0))
            .collect()
    };
    let mut rings = Vec::new();
    for k in 1..=5 {
        let lat = std::f64::consts::PI * (k as f64 / 6.0 - 0.5);
        let (rz, z) = (r * lat.cos(), c[2] + r * lat.sin());
        rings.push(circle(&|a| [c[0] + rz * a.cos(), c[1] + rz * a.sin(), z]));
    }
    for k in 0..6 {
        let lon = std::f64::consts::PI * k as f64 / 6.0;
        rings.push(circle(&|a| {
            [
                c[0] + r * a.cos() * lon.cos(),
                c[1] + r * a.cos() * lon.sin(),
                c[2] + r * a.sin(),
            ]
        }));
    }
    rings
}

/// The hard obstacles in the 3-D view: boxes as cuboids clipped to the window, balls as wire
/// spheres.
pub fn draw_hard_3d<DB: DrawingBackend>(
    chart: &mut Chart3d<'_, DB>,
    scene: &Scene,
    win: &Window,
    sizes: &Sizes,
) -> Drawn<DB> {
    let p3 = |p: [f64; 3]| (p[0], p[2], p[1]);
    for b in &scene.agents.boxes {
        let [bx, by, bz] = clipped(b, win);
        chart.draw_series(std::iter::once(Cubiod::new(
            [(bx.0, bz.0, by.0), (bx.1, bz.1, by.1)],
            OBSTACLE_FACE.mix(0.35),
            OBSTACLE_EDGE.stroke_width(sizes.px(1.5)),
        )))?;
    }
    for (c, r) in &scene.agents.balls {
        for ring in sphere_rings([c[0], c[1], c[2]], *r) {
            chart.draw_series(LineSeries::new(
                ring.into_iter().map(p3),
                OBSTACLE_EDGE.mix(0.8).stroke_width(sizes.px(1.0)),
            ))?;
        }
    }
    Ok(())
}

/// The hard obstacles in the orthographic view of coordinates (a, b): filled rectangles and
/// discs with their edges.
pub fn draw_hard_in_view<DB: DrawingBackend>(
    chart: &mut Chart2d<'_, DB>,
    scene: &Scene,
    win: &Window,
    (a, b): (usize, usize),
    sizes: &Sizes,
) -> Drawn<DB> {
    for bx in &scene.agents.boxes {
        let c = clipped(bx, win);
        let rect = [(c[a].0, c[b].0), (c[a].1, c[b].1)];
        chart.draw_series(std::iter::once(Rectangle::new(
            rect,
            OBSTACLE_FACE.mix(0.45).filled(),
        )))?;
        chart.draw_series(std::iter::once(Rectangle::new(
            rect,
            OBSTACLE_EDGE.stroke_width(sizes.px(1.5)),
        )))?;
    }
    for (c, r) in &scene.agents.balls {
        let ring = circle_points((c[a], c[b]), *r);
        chart.draw_series(std::iter::once(Polygon::new(
            ring.clone(),
            OBSTACLE_FACE.mix(0.45).filled(),
        )))?;
        chart.draw_series(std::iter::once(PathElement::new(
            ring,
            OBSTACLE_EDGE.stroke_width(sizes.px(1.5)),
        )))?;
    }
    Ok(())
}

/// The boxes' edges again in the view of (a, b), over the paths, so the obstacles stay visible.
pub fn draw_box_edges_in_view<DB: DrawingBackend>(
    chart: &mut Chart2d<'_, DB>,
    scene: &Scene,
    win: &Window,
    (a, b): (usize, usize),
    sizes: &Sizes,
) -> Drawn<DB> {
    for bx in &scene.agents.boxes {
        let c = clipped(bx, win);
        chart.draw_series(std::iter::once(Rectangle::new(
            [(c[a].0, c[b].0), (c[a].1, c[b].1)],
            OBSTACLE_EDGE.stroke_width(sizes.px(1.5)),
        )))?;
    }
    Ok(())
}

/// Widens `win` to every hard obstacle's finite bounds, and to z = 0 where a box is a tower
/// (drawn from the ground up).
pub fn include_hard(win: &mut Window, scene: &Scene) {
    for (k, (w, h)) in win.iter_mut().zip(scene.agents.hard_extent()).enumerate() {
        *w = (w.0.min(h.0), w.1.max(h.1));
        if k == 2 && scene.agents.boxes.iter().any(tower) {
            *w = (w.0.min(0.0), w.1.max(0.0));
        }
    }
}
