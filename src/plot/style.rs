//! Colours, sizes and the small drawing helpers the figures share.

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::font::FAMILY;
use super::scene::Agents;

/// The result of a drawing step on backend `DB`.
pub type Drawn<DB> = Result<(), DrawingAreaErrorKind<<DB as DrawingBackend>::ErrorType>>;

/// The agents' colours in the plane (agent 1 first); red is kept for the shock.
pub const AGENT_COLOURS: [RGBColor; 6] = [
    RGBColor(0, 114, 178),   // blue
    RGBColor(230, 159, 0),   // orange
    RGBColor(0, 158, 115),   // green
    RGBColor(204, 121, 167), // purple
    RGBColor(86, 180, 233),  // sky
    RGBColor(120, 94, 20),   // brown
];
/// The shock arrows (the paper's red arrows).
pub const SHOCK: RGBColor = RGBColor(213, 0, 0);
/// The baseline's trajectory.
pub const BASELINE: RGBColor = RGBColor(95, 95, 95);
/// Text and outlines.
pub const INK: RGBColor = RGBColor(30, 30, 30);
/// The hard obstacles' faces and edges.
pub const OBSTACLE_FACE: RGBColor = RGBColor(150, 120, 100);
pub const OBSTACLE_EDGE: RGBColor = RGBColor(90, 70, 55);
/// The heat map's legend swatch (its colour at 70 %).
pub const PLUM: RGBColor = RGBColor(140, 100, 170);

/// The hues of the large palette ([`agent_colour`] for more than six agents): matplotlib's
/// "tab10" with its red (the shock's) and grey (the baseline's) replaced by navy and gold.
const MANY_COLOURS: [RGBColor; 10] = [
    RGBColor(31, 119, 180),  // blue
    RGBColor(255, 127, 14),  // orange
    RGBColor(44, 160, 44),   // green
    RGBColor(148, 103, 189), // purple
    RGBColor(140, 86, 75),   // brown
    RGBColor(227, 119, 194), // pink
    RGBColor(215, 160, 0),   // gold
    RGBColor(23, 190, 207),  // cyan
    RGBColor(57, 59, 121),   // navy
    RGBColor(188, 189, 34),  // olive
];

/// The colour of agent `i` of `n`: the fixed palette for a few agents; for more, ten hues
/// cycled, each round in another lightness (as is, darker, lighter, …), so agents i and i + 1
/// differ in hue and i and i + 10 in lightness.
pub fn agent_colour(i: usize, n: usize) -> RGBColor {
    if n <= AGENT_COLOURS.len() {
        return AGENT_COLOURS[i % AGENT_COLOURS.len()];
    }
    let RGBColor(r, g, b) = MANY_COLOURS[i % MANY_COLOURS.len()];
    // Towards black (negative) or white (positive), by round.
    const ROUNDS: [f64; 5] = [0.0, -0.45, 0.4, -0.7, -0.2];
    let t = ROUNDS[(i / MANY_COLOURS.len()) % ROUNDS.len()];
    let shade = |c: u8| {
        let c = c as f64;
        let v = if t < 0.0 {
            c * (1.0 + t)
        } else {
            c + (255.0 - c) * t
        };
        v.round().clamp(0.0, 255.0) as u8
    };
    RGBColor(shade(r), shade(g), shade(b))
}

/// The colour of agent `i` of `agents`: by its start column where the agents start on a grid
/// ([`column_colour`]), else by agent ([`agent_colour`]).
pub fn colour_of(agents: &Agents, i: usize) -> RGBColor {
    match &agents.columns {
        Some(columns) => column_colour(columns[i]),
        None => agent_colour(i, agents.count),
    }
}

/// The colour of a start column at (a, b) ∈ [0, 1]² across the direction of travel: the hue by
/// a (from orange through green and blue to purple, 30° to 300°, clear of the shock's red), the
/// lightness by b (dark at 0, light at 1), so that columns side by side differ in hue and
/// columns one above the other in lightness.
pub fn column_colour([a, b]: [f64; 2]) -> RGBColor {
    let hue = 30.0 + 270.0 * a.clamp(0.0, 1.0);
    let lightness = 0.28 + 0.42 * b.clamp(0.0, 1.0);
    hsl(hue, 0.85, lightness)
}

/// The colour of hue `h` (degrees), saturation `s` and lightness `l` (both in [0, 1]).
fn hsl(h: f64, s: f64, l: f64) -> RGBColor {
    let c = (1.0 - (2.0 * l - 1.0).abs()) * s;
    let hp = h.rem_euclid(360.0) / 60.0;
    let x = c * (1.0 - (hp % 2.0 - 1.0).abs());
    let (r, g, b) = match hp as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    let m = l - c / 2.0;
    let byte = |v: f64| ((v + m) * 255.0).round().clamp(0.0, 255.0) as u8;
    RGBColor(byte(r), byte(g), byte(b))
}

/// How the marks of `n` agents in space shrink so that a crowd stays readable: 1 up to 100
/// agents (the swarm's figure as it was), then √(100/n), down to 0.3 (0.32 at 1,000 agents).
/// Line widths, markers and the paths' opacity scale with it.
pub fn crowd_scale(n: usize) -> f64 {
    (100.0 / n.max(1) as f64).sqrt().clamp(0.3, 1.0)
}

/// Whether `n` agents are too many to tell apart by a legend entry each or to draw with the
/// few-agent line widths.
pub fn crowded(n: usize) -> bool {
    n > AGENT_COLOURS.len()
}

/// The heat map of Q: white where Q = 0, through light lilac to a deep plum at the peak, so the
/// coloured paths stay readable on top.
pub fn heat_colour(v: f64) -> [u8; 3] {
    const STOPS: [(f64, [f64; 3]); 5] = [
        (0.0, [255.0, 255.0, 255.0]),
        (0.15, [236.0, 226.0, 240.0]),
        (0.4, [198.0, 170.0, 214.0]),
        (0.7, [140.0, 100.0, 170.0]),
        (1.0, [84.0, 39.0, 120.0]),
    ];
    let v = v.clamp(0.0, 1.0);
    for w in STOPS.windows(2) {
        let ((a, ca), (b, cb)) = (w[0], w[1]);
        if v <= b {
            let u = (v - a) / (b - a);
            return [0, 1, 2].map(|k| (ca[k] + u * (cb[k] - ca[k])).round() as u8);
        }
    }
    STOPS[STOPS.len() - 1].1.map(|c| c as u8)
}

/// Font sizes in pixels, scaled with the figure (800 px wide gives the nominal sizes).
#[derive(Debug, Clone, Copy)]
pub struct Sizes {
    /// Drawing into pixels (PNG, GIF): text is set glyph by glyph, see
    /// [`super::font::glyph_positions`]; SVG keeps whole `<text>` elements.
    pub raster: bool,
    pub unit: f64,
    pub title: f64,
    pub subtitle: f64,
    pub label: f64,
    pub tick: f64,
    pub legend: f64,
}

impl Sizes {
    pub fn of(w: u32, h: u32) -> Self {
        let unit = (w.min(h) as f64 / 800.0).clamp(0.35, 4.0);
        Sizes {
            raster: false,
            unit,
            title: 26.0 * unit,
            subtitle: 18.0 * unit,
            label: 20.0 * unit,
            tick: 16.0 * unit,
            legend: 17.0 * unit,
        }
    }

    /// The same sizes for a raster (`true`) or vector target.
    pub fn raster(mut self, raster: bool) -> Self {
        self.raster = raster;
        self
    }

    /// A length of `px` nominal pixels, at least 1.
    pub fn px(&self, px: f64) -> u32 {
        (px * self.unit).round().max(1.0) as u32
    }
}

/// The text style of size `size` in `colour`.
pub fn text(size: f64, colour: RGBColor) -> TextStyle<'static> {
    TextStyle {
        font: FontDesc::new(FontFamily::Name(FAMILY), size, FontStyle::Normal),
        color: colour.to_backend_color(),
        pos: Pos::default(),
    }
}

/// Draws `label` at `at` with `style` (its anchor included): whole for SVG, glyph by glyph on
/// a raster, where plotters would drop the glyphs' side bearings.
pub fn put_text<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    sizes: &Sizes,
    label: &str,
    at: (i32, i32),
    style: &TextStyle,
) -> Drawn<DB> {
    if !sizes.raster {
        return area.draw(&Text::new(label.to_string(), at, style.clone()));
    }
    let (glyphs, width) = super::font::glyph_positions(label, style.font.get_size());
    let left = match style.pos.h_pos {
        HPos::Left => at.0 as f64,
        HPos::Center => at.0 as f64 - width / 2.0,
        HPos::Right => at.0 as f64 - width,
    };
    let one = style.pos(Pos::new(HPos::Left, style.pos.v_pos));
    for (c, x) in glyphs {
        area.draw(&Text::new(
            c.to_string(),
            ((left + x).round() as i32, at.1),
            one.clone(),
        ))?;
    }
    Ok(())
}

/// Draws the title (and subtitle) centred in a strip at the top of `root`; returns the rest.
pub fn title_strip<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    sizes: &Sizes,
    title: &str,
    subtitle: Option<&str>,
) -> Result<DrawingArea<DB, Shift>, DrawingAreaErrorKind<DB::ErrorType>> {
    let (w, _) = root.dim_in_pixel();
    let gap = 10.0 * sizes.unit;
    let mut height = gap + sizes.title * 1.25;
    if subtitle.is_some() {
        height += sizes.subtitle * 1.3;
    }
    height += gap * 0.5;
    let (top, rest) = root.split_vertically(height.round() as u32);
    let centre = Pos::new(HPos::Center, VPos::Top);
    put_text(
        &top,
        sizes,
        title,
        ((w / 2) as i32, gap as i32),
        &text(sizes.title, INK).pos(centre),
    )?;
    if let Some(sub) = subtitle {
        put_text(
            &top,
            sizes,
            sub,
            ((w / 2) as i32, (gap + sizes.title * 1.3) as i32),
            &text(sizes.subtitle, RGBColor(70, 70, 70)).pos(centre),
        )?;
    }
    Ok(rest)
}

/// What a legend entry shows in front of its label.
#[derive(Debug, Clone, Copy)]
pub enum Glyph {
    /// A line with dots, as the trajectories are drawn.
    Path(RGBColor),
    /// A dashed line (the baseline).
    Dashed(RGBColor),
    /// A hollow circle (the starts).
    Ring(RGBColor),
    /// A cross (the targets).
    Cross(RGBColor),
    /// A translucent disc (the agents' extent).
    Disc(RGBColor),
    /// An arrow (the shock).
    Arrow(RGBColor),
    /// A filled rectangle (obstacles, the heat map).
    Swatch(RGBColor),
}

/// Draws legend rows centred in `area`, each entry a glyph and its label; a row too wide for
/// the area wraps.
pub fn legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    sizes: &Sizes,
    groups: &[Vec<(Glyph, String)>],
) -> Drawn<DB> {
    let (w, h) = area.dim_in_pixel();
    let style = text(sizes.legend, INK);
    let glyph_w = (30.0 * sizes.unit) as i32;
    let pad = (8.0 * sizes.unit) as i32;
    let spacing = (26.0 * sizes.unit) as i32;
    let entries: Vec<&(Glyph, String)> = groups.iter().flatten().collect();
    // The estimate leaves out the last glyph's overhang: a few pixels of slack per entry.
    let widths: Vec<i32> = entries
        .iter()
        .map(|(_, label)| {
            let (tw, _) = area.estimate_text_size(label, &style).unwrap_or((0, 0));
            glyph_w + pad + (tw as f64 * 1.05) as i32 + 4
        })
        .collect();
    let mut rows: Vec<Vec<usize>> = Vec::new();
    let mut i = 0;
    for group in groups {
        let mut row: Vec<usize> = Vec::new();
        let mut used = 0;
        for _ in group {
            let ew = widths[i];
            if !row.is_empty() && used + spacing + ew > w as i32 - 2 * pad {
                rows.push(std::mem::take(&mut row));
                used = 0;
            }
            used += if row.is_empty() { ew } else { spacing + ew };
            row.push(i);
            i += 1;
        }
        if !row.is_empty() {
            rows.push(row);
        }
    }
    let line_h = (sizes.legend * 1.7) as i32;
    let mut y = (h as i32 - line_h * rows.len() as i32) / 2 + line_h / 2;
    for row in rows {
        let total: i32 =
            row.iter().map(|&i| widths[i]).sum::<i32>() + spacing * (row.len() as i32 - 1).max(0);
        let mut x = (w as i32 - total) / 2;
        for i in row {
            let (glyph, label) = entries[i];
            draw_glyph(area, sizes, *glyph, (x, y), glyph_w)?;
            put_text(
                area,
                sizes,
                label,
                (x + glyph_w + pad, y),
                &style.pos(Pos::new(HPos::Left, VPos::Center)),
            )?;
            x += widths[i] + spacing;
        }
        y += line_h;
    }
    Ok(())
}

fn draw_glyph<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    sizes: &Sizes,
    glyph: Glyph,
    (x, y): (i32, i32),
    w: i32,
) -> Drawn<DB> {
    let r = (6.0 * sizes.unit) as i32;
    let c = (x + w / 2, y);
    match glyph {
        Glyph::Path(col) => {
            area.draw(&PathElement::new(
                vec![(x, y), (x + w, y)],
                col.stroke_width(sizes.px(3.0)),
            ))?;
            for dx in [w / 6, w / 2, 5 * w / 6] {
                area.draw(&Circle::new((x + dx, y), sizes.px(2.5), col.filled()))?;
            }
        }
        Glyph::Dashed(col) => {
            let dash = w / 4;
            for k in [0, 2] {
                area.draw(&PathElement::new(
                    vec![
                        (x + k * dash + dash / 4, y),
                        (x + (k + 1) * dash + dash / 2, y),
                    ],
                    col.stroke_width(sizes.px(2.5)),
                ))?;
            }
        }
        Glyph::Ring(col) => {
            area.draw(&Circle::new(c, r as u32, WHITE.filled()))?;
            area.draw(&Circle::new(c, r as u32, col.stroke_width(sizes.px(2.5))))?;
        }
        Glyph::Cross(col) => {
            area.draw(&Cross::new(c, r, col.stroke_width(sizes.px(3.0))))?;
        }
        Glyph::Disc(col) => {
            area.draw(&Circle::new(c, (r * 3 / 2) as u32, col.mix(0.25).filled()))?;
            area.draw(&Circle::new(
                c,
                (r * 3 / 2) as u32,
                col.stroke_width(sizes.px(2.0)),
            ))?;
        }
        Glyph::Arrow(col) => {
            let head = arrow_head(
                (x as f64, y as f64),
                ((x + w) as f64, y as f64),
                12.0 * sizes.unit,
            );
            area.draw(&PathElement::new(
                vec![(x, y), (x + w - (8.0 * sizes.unit) as i32, y)],
                col.stroke_width(sizes.px(3.0)),
            ))?;
            let head: Vec<(i32, i32)> = head.iter().map(|&(a, b)| (a as i32, b as i32)).collect();
            area.draw(&Polygon::new(head, col.filled()))?;
        }
        Glyph::Swatch(col) => {
            area.draw(&Rectangle::new(
                [(x + w / 6, y - r), (x + 5 * w / 6, y + r)],
                col.filled(),
            ))?;
            area.draw(&Rectangle::new(
                [(x + w / 6, y - r), (x + 5 * w / 6, y + r)],
                INK.stroke_width(1),
            ))?;
        }
    }
    Ok(())
}

/// The triangle of an arrow head at `to` pointing away from `from`, `len` long and `len`·0.8
/// wide (in the units of the points).
pub fn arrow_head(from: (f64, f64), to: (f64, f64), len: f64) -> [(f64, f64); 3] {
    let (dx, dy) = (to.0 - from.0, to.1 - from.1);
    let norm = (dx * dx + dy * dy).sqrt().max(1e-12);
    let (ux, uy) = (dx / norm, dy / norm);
    let len = len.min(norm);
    let base = (to.0 - ux * len, to.1 - uy * len);
    let half = 0.4 * len;
    [
        to,
        (base.0 - uy * half, base.1 + ux * half),
        (base.0 + uy * half, base.1 - ux * half),
    ]
}

/// Points on the circle of radius `r` about `c`, closed.
pub fn circle_points(c: (f64, f64), r: f64) -> Vec<(f64, f64)> {
    (0..=72)
        .map(|k| {
            let a = k as f64 * std::f64::consts::TAU / 72.0;
            (c.0 + r * a.cos(), c.1 + r * a.sin())
        })
        .collect()
}

/// Widens the ranges `x`, `y` about their centres so that one data unit has the same length in
/// pixels along both axes of a `w`×`h` plotting area; returns the ranges and data units per
/// pixel.
pub fn equal_aspect(
    x: (f64, f64),
    y: (f64, f64),
    (w, h): (u32, u32),
) -> ((f64, f64), (f64, f64), f64) {
    let (w, h) = (w.max(1) as f64, h.max(1) as f64);
    let s = ((x.1 - x.0) / w).max((y.1 - y.0) / h);
    let (cx, cy) = ((x.0 + x.1) / 2.0, (y.0 + y.1) / 2.0);
    (
        (cx - s * w / 2.0, cx + s * w / 2.0),
        (cy - s * h / 2.0, cy + s * h / 2.0),
        s,
    )
}

/// A number with at most `digits` decimals and no trailing zeros, with a true minus sign.
pub fn number(v: f64, digits: usize) -> String {
    let s = format!("{v:.digits$}");
    let s = if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    };
    if s == "-0" {
        "0".into()
    } else {
        s.replace('-', "−")
    }
}

/// A tick label: six significant digits at most, so the float noise of tick positions goes
/// (0.30000000000000004 is `0.3`), without trailing zeros or a spurious decimal point (600 is
/// `600`, 0.25 is `0.25`), with a true minus sign; below 10⁻⁴ and from 10⁶ on in scientific
/// form (`2.5e−5`, `1e6`).
pub fn tick(v: &f64) -> String {
    let v = *v;
    if v == 0.0 || !v.is_finite() {
        return number(if v.is_finite() { 0.0 } else { v }, 0);
    }
    // The exponent after rounding to six significant digits (9.999999 becomes 10).
    let rounded: f64 = format!("{v:.5e}").parse().unwrap_or(v);
    let e = rounded.abs().log10().floor() as i32;
    if !(-4..6).contains(&e) {
        let text = format!("{rounded:.5e}");
        let (mantissa, exponent) = text.split_once('e').unwrap_or((&text, "0"));
        let mantissa: f64 = mantissa.parse().unwrap_or(rounded);
        return format!("{}e{}", number(mantissa, 5), exponent.replace('-', "−"));
    }
    number(rounded, (5 - e).max(0) as usize)
}
