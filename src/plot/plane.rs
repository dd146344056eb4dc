//! Agents in the plane (the corridor, paper Fig. 2; swap, midcross): the soft obstacles' Q as
//! a heat map, the hard obstacles as filled shapes (boxes as rectangles, discs as circles, in
//! the colour of the 3-D views), the agents' paths with a dot at every grid time, starts,
//! targets, the agents' extent r at the final positions, the shocks as red arrows and the
//! baseline in grey. Many agents (more than six) get thinner lines and smaller marks, and one
//! legend entry for all of them.

use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::scene::{Scene, Track};
use super::style::{
    self, BASELINE, Drawn, Glyph, INK, OBSTACLE_EDGE, OBSTACLE_FACE, SHOCK, Sizes, arrow_head,
    circle_points, colour_of, crowded, equal_aspect, heat_colour, text, tick,
};

/// Line widths and mark sizes in nominal pixels, for a few agents or for many.
struct Marks {
    path: f64,
    dot: f64,
    start: f64,
    target: f64,
    ring: f64,
}

impl Marks {
    fn of(n: usize) -> Self {
        if crowded(n) {
            Marks {
                path: 1.5,
                dot: 1.5,
                start: 4.0,
                target: 4.5,
                ring: 1.0,
            }
        } else {
            Marks {
                path: 3.0,
                dot: 3.0,
                start: 7.0,
                target: 8.0,
                ring: 2.0,
            }
        }
    }
}

/// Draws `scene` on `root`: the whole trajectory, or with `frame` = (leg, k) the state at that
/// grid point of the network's trajectory and the paths up to it; `raster` for PNG and GIF.
pub fn draw<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    scene: &Scene,
    frame: Option<(usize, usize)>,
    raster: bool,
) -> Drawn<DB> {
    root.fill(&WHITE)?;
    let (w, h) = root.dim_in_pixel();
    let sizes = Sizes::of(w, h).raster(raster);
    let rest = style::title_strip(root, &sizes, &scene.title, scene.subtitle.as_deref())?;
    let (_, rest_h) = rest.dim_in_pixel();
    let legend_h = (sizes.legend * 4.4).round() as u32;
    let (main, legend_area) = rest.split_vertically(rest_h.saturating_sub(legend_h));

    let (x, y) = scene.plane_window();
    let margin = sizes.px(14.0);
    let build = |x: (f64, f64), y: (f64, f64)| {
        ChartBuilder::on(&main)
            .margin_left(margin)
            .margin_right(sizes.px(24.0))
            .margin_top(margin)
            .x_label_area_size(sizes.px(52.0))
            .y_label_area_size(sizes.px(60.0))
            .build_cartesian_2d(x.0..x.1, y.0..y.1)
    };
    let pixels = build(x, y)?.plotting_area().dim_in_pixel();
    let (x, y, per_px) = equal_aspect(x, y, pixels);
    let mut chart = build(x, y)?;

    // Q under everything, one pixel per pixel.
    if let Some(field) = &scene.field {
        let (pw, ph) = pixels;
        let mut buf = vec![0u8; (pw * ph * 3) as usize];
        let top = field.max.max(1e-12);
        for j in 0..ph {
            let py = y.1 - (j as f64 + 0.5) * per_px;
            for i in 0..pw {
                let px = x.0 + (i as f64 + 0.5) * per_px;
                let c = heat_colour(field.at(px, py) / top);
                let o = ((j * pw + i) * 3) as usize;
                buf[o..o + 3].copy_from_slice(&c);
            }
        }
        if let Some(image) = BitMapElement::with_owned_buffer((x.0, y.1), (pw, ph), buf) {
            chart.draw_series(std::iter::once(image))?;
        }
    }

    chart
        .configure_mesh()
        .x_desc("x")
        .y_desc("y")
        .axis_desc_style(text(sizes.label, INK))
        .label_style(text(sizes.tick, INK))
        .x_label_formatter(&tick)
        .y_label_formatter(&tick)
        .bold_line_style(BLACK.mix(0.12))
        .light_line_style(TRANSPARENT)
        .axis_style(INK.stroke_width(sizes.px(1.5)))
        .draw()?;
    draw_hard(&mut chart, scene, (x, y), &sizes)?;
    chart.draw_series(std::iter::once(Rectangle::new(
        [(x.0, y.0), (x.1, y.1)],
        INK.stroke_width(sizes.px(1.5)),
    )))?;

    let agents = &scene.agents;
    let n = agents.count;
    let marks = Marks::of(n);
    let time_now = frame.map(|(l, k)| scene.nn[l].times[k]);
    let pos = |z: &[f64], i: usize| {
        let p = agents.position(z, i);
        (p[0], p[1])
    };

    // The network's legs.
    for (l, track) in scene.nn.iter().enumerate() {
        let shown = until(track, time_now, frame.map(|(fl, k)| (fl, k, l)));
        for i in 0..n {
            let colour = colour_of(agents, i);
            let pts: Vec<(f64, f64)> = shown.iter().map(|z| pos(z, i)).collect();
            chart.draw_series(LineSeries::new(
                pts.clone(),
                colour.stroke_width(sizes.px(marks.path)),
            ))?;
            chart.draw_series(
                pts.iter()
                    .map(|&p| Circle::new(p, sizes.px(marks.dot), colour.filled())),
            )?;
        }
    }

    // The baseline, dashed grey over the network's paths (they often coincide).
    for track in &scene.baseline {
        let shown = until(track, time_now, None);
        for i in 0..n {
            let pts: Vec<(f64, f64)> = shown.iter().map(|z| pos(z, i)).collect();
            chart.draw_series(DashedLineSeries::new(
                pts,
                sizes.px(9.0),
                sizes.px(6.0),
                BASELINE.stroke_width(sizes.px(2.5)),
            ))?;
        }
    }
    if let Some(last) = scene.baseline.last().filter(|_| frame.is_none()) {
        for i in 0..n {
            chart.draw_series(DashedLineSeries::new(
                circle_points(pos(last.last(), i), agents.radius),
                sizes.px(6.0),
                sizes.px(5.0),
                BASELINE.stroke_width(sizes.px(1.5)),
            ))?;
        }
    }

    // The shocks: red arrows from z(t_s) to z(t_s) + ξ, per agent.
    for (s, shock) in scene.shocks.iter().enumerate() {
        let visible = match frame {
            None => true,
            Some((l, _)) => l > s,
        };
        if !visible {
            continue;
        }
        for i in 0..n {
            let (a, b) = (pos(&shock.from, i), pos(&shock.to, i));
            if ((b.0 - a.0).powi(2) + (b.1 - a.1).powi(2)).sqrt() < 2.0 * per_px {
                continue;
            }
            let head = arrow_head(a, b, 18.0 * sizes.unit * per_px);
            let base = ((head[1].0 + head[2].0) / 2.0, (head[1].1 + head[2].1) / 2.0);
            chart.draw_series(std::iter::once(PathElement::new(
                vec![a, base],
                SHOCK.stroke_width(sizes.px(3.5)),
            )))?;
            chart.draw_series(std::iter::once(Polygon::new(head.to_vec(), SHOCK.filled())))?;
        }
    }

    // The agents: their extent r now (animation) or at t = T, starts and targets.
    let now: Option<&[f64]> = match frame {
        Some((l, k)) => Some(&scene.nn[l].states[k]),
        None => scene.nn.last().map(|t| t.last()),
    };
    if let Some(z) = now.filter(|_| agents.radius > 0.0) {
        for i in 0..n {
            let colour = colour_of(agents, i);
            let ring = circle_points(pos(z, i), agents.radius);
            let alpha = if frame.is_some() { 0.45 } else { 0.22 };
            chart.draw_series(std::iter::once(Polygon::new(
                ring.clone(),
                colour.mix(alpha),
            )))?;
            chart.draw_series(std::iter::once(PathElement::new(
                ring,
                colour.stroke_width(sizes.px(marks.ring)),
            )))?;
        }
    }
    let start = scene
        .nn
        .first()
        .or(scene.baseline.first())
        .map(|t| t.first().to_vec());
    for i in 0..n {
        let colour = colour_of(agents, i);
        if let Some(z) = &start {
            chart.draw_series(std::iter::once(Circle::new(
                pos(z, i),
                sizes.px(marks.start),
                WHITE.filled(),
            )))?;
            chart.draw_series(std::iter::once(Circle::new(
                pos(z, i),
                sizes.px(marks.start),
                colour.stroke_width(sizes.px(marks.path * 0.85)),
            )))?;
        }
        let target = pos(&scene.targets, i);
        chart.draw_series(std::iter::once(Cross::new(
            target,
            sizes.px(marks.target) as i32,
            WHITE.stroke_width(sizes.px(marks.path * 2.0)),
        )))?;
        chart.draw_series(std::iter::once(Cross::new(
            target,
            sizes.px(marks.target) as i32,
            colour.stroke_width(sizes.px(marks.path)),
        )))?;
    }

    // The clock of an animation, top left inside the plot.
    if let Some(t) = time_now {
        let area = chart.plotting_area();
        let label = format!("t = {t:.2}");
        let style = text(sizes.label, INK);
        let (tw, th) = area.estimate_text_size(&label, &style).unwrap_or((0, 0));
        let p = chart.backend_coord(&(x.0, y.1));
        let (left, topy) = (p.0 + sizes.px(10.0) as i32, p.1 + sizes.px(10.0) as i32);
        root.draw(&Rectangle::new(
            [
                (left - 6, topy - 4),
                (left + tw as i32 + 6, topy + th as i32 + 6),
            ],
            WHITE.mix(0.85).filled(),
        ))?;
        style::put_text(
            root,
            &sizes,
            &label,
            (left, topy),
            &style.pos(Pos::new(HPos::Left, VPos::Top)),
        )?;
    }

    style::legend(&legend_area, &sizes, &legend_entries(scene))
}

/// The hard obstacles as filled shapes: boxes (their first two coordinates, infinite bounds
/// cut at the window's edge) and discs.
fn draw_hard<DB: DrawingBackend>(
    chart: &mut ChartContext<'_, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
    scene: &Scene,
    (x, y): ((f64, f64), (f64, f64)),
    sizes: &Sizes,
) -> Drawn<DB> {
    let face = OBSTACLE_FACE.mix(0.45).filled();
    let edge = OBSTACLE_EDGE.stroke_width(sizes.px(1.5));
    let cut = |v: f32, (lo, hi): (f64, f64)| (v as f64).clamp(lo, hi);
    for b in &scene.agents.boxes {
        let rect = [
            (cut(b.lo[0], x), cut(b.lo[1], y)),
            (cut(b.hi[0], x), cut(b.hi[1], y)),
        ];
        chart.draw_series(std::iter::once(Rectangle::new(rect, face)))?;
        chart.draw_series(std::iter::once(Rectangle::new(rect, edge)))?;
    }
    for (c, r) in &scene.agents.balls {
        let ring = circle_points((c[0], c[1]), *r);
        chart.draw_series(std::iter::once(Polygon::new(ring.clone(), face)))?;
        chart.draw_series(std::iter::once(PathElement::new(ring, edge)))?;
    }
    Ok(())
}

/// The states of `track` up to the animation's current time (all when not animating). `at`
/// is (frame leg, frame index, this leg) for the network's legs, so the current leg stops at
/// the frame's index exactly and later legs are hidden.
fn until(track: &Track, now: Option<f64>, at: Option<(usize, usize, usize)>) -> Vec<Vec<f64>> {
    match (now, at) {
        (None, _) => track.states.clone(),
        (Some(_), Some((fl, k, l))) => {
            if l < fl {
                track.states.clone()
            } else if l == fl {
                track.states[..=k].to_vec()
            } else {
                Vec::new()
            }
        }
        (Some(t), None) => track
            .times
            .iter()
            .zip(&track.states)
            .take_while(|(s, _)| **s <= t + 1e-9)
            .map(|(_, z)| z.clone())
            .collect(),
    }
}

/// Two legend rows: the paths (one entry per agent, or one for all of many), then the
/// markers.
pub(super) fn legend_entries(scene: &Scene) -> Vec<Vec<(Glyph, String)>> {
    let n = scene.agents.count;
    let mut paths: Vec<(Glyph, String)> = if crowded(n) {
        let by = if scene.agents.columns.is_some() {
            "start column"
        } else {
            "agent"
        };
        vec![(
            Glyph::Path(colour_of(&scene.agents, 0)),
            format!("{n} agents (NN), colour by {by}"),
        )]
    } else {
        (0..n)
            .map(|i| {
                (
                    Glyph::Path(colour_of(&scene.agents, i)),
                    format!("agent {} (NN)", i + 1),
                )
            })
            .collect()
    };
    if !scene.baseline.is_empty() {
        paths.push((Glyph::Dashed(BASELINE), "baseline".into()));
    }
    if !scene.shocks.is_empty() {
        paths.push((Glyph::Arrow(SHOCK), "shock ξ".into()));
    }
    let mut marks = vec![
        (Glyph::Ring(INK), "start".into()),
        (Glyph::Cross(INK), "target".into()),
    ];
    if scene.agents.radius > 0.0 {
        marks.push((
            Glyph::Disc(INK),
            format!("agent radius r = {}", style::number(scene.agents.radius, 2)),
        ));
    }
    if scene.field.is_some() {
        marks.push((Glyph::Swatch(style::PLUM), "soft obstacle Q".into()));
    }
    if !(scene.agents.boxes.is_empty() && scene.agents.balls.is_empty()) {
        marks.push((Glyph::Swatch(OBSTACLE_FACE), "hard obstacle".into()));
    }
    vec![paths, marks]
}
