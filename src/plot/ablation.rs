//! The penalizer study's figure (paper Fig. 3): validation ℓ + G and validation G against the
//! iteration, log scale, one line per variant (the mean over seeds) with a band from min to max.

use std::path::Path;

use plotters::coord::Shift;
use plotters::prelude::*;

use super::font;
use super::style::{agent_colour, text, tick};
use crate::error::{Error, Result};
use crate::experiments::ablation::{CurvePoint, StudyCurves, band};
use crate::train::checkpoint::write_atomic;

/// Writes the figure as `<stem>.svg` and `<stem>.png` of `width`×`height` pixels.
pub fn write_study_figure(
    curves: &StudyCurves,
    stem: &Path,
    width: u32,
    height: u32,
) -> Result<()> {
    font::register()?;
    let fail = |e: &dyn std::fmt::Display| {
        Error::Invalid(format!(
            "{}: drawing the figure failed: {e}",
            stem.display()
        ))
    };
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (width, height)).into_drawing_area();
        draw(&root, curves).map_err(|e| fail(&e))?;
        root.present().map_err(|e| fail(&e))?;
    }
    write_atomic(&stem.with_extension("svg"), svg.as_bytes())?;
    // The PNG is drawn under a temporary name (the encoder picks the format by extension)
    // and renamed, so the figure appears complete or not at all.
    let png = stem.with_extension("png");
    let tmp = stem.with_extension("tmp.png");
    {
        let root = BitMapBackend::new(&tmp, (width, height)).into_drawing_area();
        draw(&root, curves).map_err(|e| fail(&e))?;
        root.present().map_err(|e| fail(&e))?;
    }
    std::fs::rename(&tmp, &png).map_err(|e| Error::io(&png, e))
}

/// Which value of a validation point a panel shows.
type Metric = fn(&CurvePoint) -> f64;

fn draw<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    curves: &StudyCurves,
) -> std::result::Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    root.fill(&WHITE)?;
    let (w, _) = root.dim_in_pixel();
    let unit = (w as f64 / 1400.0).clamp(0.5, 3.0);
    let panels = root.split_evenly((1, 2));
    let series: [(&str, Metric); 2] = [
        ("validation ℓ + G", |p| p.l_plus_g),
        ("validation G", |p| p.g),
    ];
    for (panel, (name, value)) in panels.iter().zip(series) {
        let bands: Vec<_> = curves
            .iter()
            .map(|(v, runs)| (v, band(runs, value)))
            .collect();
        let (mut lo, mut hi, mut last) = (f64::INFINITY, 0.0f64, 1usize);
        for (_, b) in &bands {
            for &(it, _, min, max) in b {
                if min > 0.0 {
                    lo = lo.min(min);
                }
                hi = hi.max(max);
                last = last.max(it);
            }
        }
        if !lo.is_finite() || hi <= 0.0 {
            (lo, hi) = (1e-3, 1.0);
        }
        let mut chart = ChartBuilder::on(panel)
            .caption(name, text(26.0 * unit, BLACK))
            .margin((20.0 * unit) as u32)
            .x_label_area_size((50.0 * unit) as u32)
            .y_label_area_size((80.0 * unit) as u32)
            .build_cartesian_2d(0usize..last, (lo * 0.8..hi * 1.25).log_scale())?;
        chart
            .configure_mesh()
            .x_desc("iteration")
            .y_labels(10)
            .y_label_formatter(&tick)
            .label_style(text(16.0 * unit, BLACK))
            .axis_desc_style(text(18.0 * unit, BLACK))
            .light_line_style(RGBColor(235, 235, 235))
            .draw()?;
        for (i, (v, b)) in bands.iter().enumerate() {
            let colour = agent_colour(i, bands.len());
            let mut area: Vec<(usize, f64)> = b
                .iter()
                .map(|&(it, _, min, _)| (it, min.max(lo * 0.8)))
                .collect();
            area.extend(b.iter().rev().map(|&(it, _, _, max)| (it, max)));
            chart.draw_series(std::iter::once(Polygon::new(
                area,
                colour.mix(0.18).filled(),
            )))?;
            chart
                .draw_series(LineSeries::new(
                    b.iter().map(|&(it, mean, _, _)| (it, mean.max(lo * 0.8))),
                    colour.stroke_width((2.5 * unit).max(1.0) as u32),
                ))?
                .label(v.label)
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(3))
                });
        }
        chart
            .configure_series_labels()
            .label_font(text(16.0 * unit, BLACK))
            .background_style(WHITE.mix(0.85))
            .border_style(RGBColor(180, 180, 180))
            .position(SeriesLabelPosition::UpperRight)
            .draw()?;
    }
    Ok(())
}
