//! Figures (paper Fig. 2 for the corridor, Fig. 4 for the swarm, and the reference's videos as
//! GIFs): the feedback law's trajectories from saved results or from one rollout of a trained Φ,
//! for every problem whose state is a stack of agent positions.
//!
//! A figure is a [`Scene`] (what is shown) drawn by [`write_figure`] as SVG, PNG or an animated
//! GIF ([`animation`]: one palette, frame differencing), chosen by the file's extension. Agents
//! in the plane (corridor, swap, midcross) are drawn over a heat map of the soft obstacles' Q —
//! the problem's own `obstacle` evaluated with agent 1 at each point and the other agents far
//! away (their Gaussian terms underflow to exactly 0, so what is drawn is the one-agent density
//! Σ_k N(p; μ_k, Σ)) — with the hard obstacles as filled shapes. Agents in space (the swarm) get
//! a 3-D view and three orthographic views with the obstacle boxes and balls. More than six
//! agents share one legend entry and a palette of ten hues in several lightnesses.
//!
//! Text uses a font embedded in the binary ([`font`]); nothing depends on system fonts. In SVG
//! files the heat map is an embedded PNG image (plotters' `evcxr_bitmap` feature is what turns
//! on its SVG image support).

pub mod ablation;
mod animation;
mod font;
mod plane;
mod quadcopter;
mod scene;
mod space;
mod style;
mod trajectories;
mod views;

use std::path::{Path, PathBuf};

use plotters::coord::Shift;
use plotters::prelude::*;

pub use animation::GIF_BYTES_PER_PIXEL;
pub use quadcopter::ControlTrack;
pub use scene::{
    Agents, ObstacleField, Scene, ShockArrow, Track, cost_text, filtered_scene, rollout_scene,
    shock_text, vector_text,
};
pub use trajectories::{
    ShockRecord, TrajectoryRecord, add_record, read_trajectories, write_trajectories,
};

use crate::config::RunConfig;
use crate::device::{default_device_name, device_by_name};
use crate::error::{Error, Result};
use crate::problem::{Problem, build_problem, named_problem};
use crate::train::RunDir;
use crate::train::checkpoint::create_dir;

/// The file formats, by extension.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    Svg,
    Png,
    /// An animation over the grid times.
    Gif,
}

impl Format {
    /// The format of `path` from its extension.
    pub fn of(path: &Path) -> Result<Self> {
        match path
            .extension()
            .and_then(|e| e.to_str())
            .map(|e| e.to_ascii_lowercase())
            .as_deref()
        {
            Some("svg") => Ok(Format::Svg),
            Some("png") => Ok(Format::Png),
            Some("gif") => Ok(Format::Gif),
            _ => Err(Error::Invalid(format!(
                "{}: unsupported figure format; the file must end in .svg, .png or .gif",
                path.display()
            ))),
        }
    }
}

/// A figure's size in pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Size {
    pub width: u32,
    pub height: u32,
}

impl Size {
    pub const DEFAULT: Size = Size {
        width: 800,
        height: 800,
    };

    /// Parses `WxH`, e.g. `800x800`; each side from 100 to 8000 pixels.
    pub fn parse(text: &str) -> Result<Self> {
        let bad = || {
            Error::Invalid(format!(
                "--size `{text}`: expected WIDTHxHEIGHT in pixels, each 100 to 8000, e.g. 800x800"
            ))
        };
        let (w, h) = text.trim().split_once(['x', 'X', '×']).ok_or_else(bad)?;
        let side = |s: &str| {
            s.trim()
                .parse::<u32>()
                .ok()
                .filter(|v| (100..=8000).contains(v))
                .ok_or_else(bad)
        };
        Ok(Size {
            width: side(w)?,
            height: side(h)?,
        })
    }
}

/// Animation timing: each grid time is shown for this long.
const FRAME_MS: u32 = 100;
/// How many frame times the animation holds its last frame (one GIF frame with a long delay).
const HOLD_FRAMES: usize = 10;

/// Draws `scene` to `path` (`.svg`, `.png`, or `.gif` for an animation over the network's grid
/// times), creating the parent folder; the file appears complete or not at all.
pub fn write_figure(scene: &Scene, path: &Path, size: Size) -> Result<()> {
    font::register()?;
    let format = Format::of(path)?;
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        create_dir(dir)?;
    }
    let dims = (size.width, size.height);
    let fail = |e: &dyn std::fmt::Display| {
        Error::Invalid(format!(
            "{}: drawing the figure failed: {e}",
            path.display()
        ))
    };
    match format {
        Format::Svg => {
            let mut svg = String::new();
            {
                let root = SVGBackend::with_string(&mut svg, dims).into_drawing_area();
                draw_static(&root, scene, false).map_err(|e| fail(&e))?;
                root.present().map_err(|e| fail(&e))?;
            }
            // plotters writes `data:png`; viewers want the media type `image/png`.
            let svg = svg.replace("href=\"data:png;base64,", "href=\"data:image/png;base64,");
            crate::train::checkpoint::write_atomic(path, svg.as_bytes())
        }
        Format::Png => with_temporary(path, |tmp| {
            let root = BitMapBackend::new(tmp, dims).into_drawing_area();
            draw_static(&root, scene, true).map_err(|e| fail(&e))?;
            root.present().map_err(|e| fail(&e))
        }),
        Format::Gif => {
            let frames = scene.frames();
            if frames.is_empty() {
                return Err(Error::Invalid(format!(
                    "{}: an animation needs the network's trajectory",
                    path.display()
                )));
            }
            let last = frames.len() - 1;
            let draw = |k: usize| {
                let mut pixels = vec![255u8; (size.width * size.height * 3) as usize];
                {
                    let root = BitMapBackend::with_buffer(&mut pixels, dims).into_drawing_area();
                    draw_frame(&root, scene, frames[k]).map_err(|e| fail(&e))?;
                    root.present().map_err(|e| fail(&e))?;
                }
                let shown = if k == last { 1 + HOLD_FRAMES } else { 1 };
                Ok(animation::RgbFrame {
                    pixels,
                    delay_cs: (FRAME_MS as usize * shown / 10) as u16,
                })
            };
            with_temporary(path, |tmp| {
                animation::write_gif(tmp, dims, frames.len(), draw)
            })
        }
    }
}

/// Runs `write` on a temporary file beside `path` (same extension, so the encoder picks the
/// same format), then renames it to `path`; removes it on failure.
fn with_temporary(path: &Path, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    let dir = path.parent().unwrap_or(Path::new("."));
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_default();
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("");
    let tmp = dir.join(format!(".{name}.tmp-{}.{ext}", std::process::id()));
    let result =
        write(&tmp).and_then(|()| std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e)));
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

fn draw_static<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    scene: &Scene,
    raster: bool,
) -> style::Drawn<DB> {
    if quadcopter::is_quadcopter(scene) {
        return quadcopter::draw(root, scene, None, raster);
    }
    match scene.agents.dim {
        3 => space::draw(root, scene, None, raster),
        _ => plane::draw(root, scene, None, raster),
    }
}

fn draw_frame<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    scene: &Scene,
    frame: (usize, usize),
) -> style::Drawn<DB> {
    if quadcopter::is_quadcopter(scene) {
        return quadcopter::draw(root, scene, Some(frame), true);
    }
    match scene.agents.dim {
        3 => space::draw(root, scene, Some(frame), true),
        _ => plane::draw(root, scene, Some(frame), true),
    }
}

/// The file-name form of a scenario: `no shock` → `no-shock`, `minor shock |ξ| = 0.94` →
/// `minor-shock-0-94`.
pub fn slug(scenario: &str) -> String {
    let mut out = String::new();
    for c in scenario.chars() {
        if c.is_ascii_alphanumeric() {
            out.push(c.to_ascii_lowercase());
        } else if !out.ends_with('-') && !out.is_empty() {
            out.push('-');
        }
    }
    let out = out.trim_end_matches('-').to_string();
    if out.is_empty() {
        "trajectory".into()
    } else {
        out
    }
}

/// The problem a `trajectories.json` of `compare --out` was computed for (the figures only
/// use its layout, targets and obstacles), first found of:
/// 1. the run directory `run` (the one compare was given): its resolved `[problem]`;
/// 2. a `config.toml` beside the trajectories (a run's config copied there);
/// 3. the problem named in the file, when it is a shipped scenario.
///
/// A problem posed only in a run's config (not shipped) needs 1 or 2; the error says so.
pub fn compare_problem(
    trajectories_json: &Path,
    name: &str,
    run: Option<&Path>,
) -> Result<Box<dyn Problem>> {
    if let Some(dir) = run {
        return RunDir::open(dir)?.problem();
    }
    let beside = trajectories_json
        .parent()
        .unwrap_or(Path::new("."))
        .join("config.toml");
    if beside.is_file() {
        let config = RunConfig::from_file(&beside)?;
        return build_problem(&config.problem_spec());
    }
    named_problem(name).map_err(|e| {
        Error::Invalid(format!(
            "{}: the trajectories are of problem `{name}`, which is not a shipped scenario \
             ({e}); pass the run compare was given, `plot --from-compare DIR --checkpoint RUN`, \
             or put its config.toml beside the trajectories, so that its [problem] is read",
            trajectories_json.display()
        ))
    })
}

/// The scenes of a `trajectories.json` written by `compare --out`: one per scenario, in the
/// file's order, with the network's paths, the baseline in grey and the shock arrows; the
/// problem comes from [`compare_problem`] (`run`: the run directory compare was given).
pub fn table_one_scenes(
    trajectories_json: &Path,
    run: Option<&Path>,
) -> Result<Vec<(String, Scene)>> {
    let records = read_trajectories(trajectories_json)?;
    let device = device_by_name(default_device_name())?;
    let mut scenarios: Vec<String> = Vec::new();
    for r in &records {
        if !scenarios.contains(&r.scenario) {
            scenarios.push(r.scenario.clone());
        }
    }
    let mut scenes = Vec::new();
    for scenario in scenarios {
        let rows: Vec<&TrajectoryRecord> =
            records.iter().filter(|r| r.scenario == scenario).collect();
        let name = rows
            .iter()
            .find_map(|r| r.problem.clone())
            .unwrap_or_else(|| "corridor".to_string());
        let problem = compare_problem(trajectories_json, &name, run)?;
        if problem.state_dim() != rows[0].states.first().map_or(0, |z| z.len()) {
            return Err(Error::Invalid(format!(
                "{}: scenario `{scenario}` has states of length {}, but problem `{}` has d = {}; \
                 is --checkpoint the run compare was given?",
                trajectories_json.display(),
                rows[0].states.first().map_or(0, |z| z.len()),
                problem.name(),
                problem.state_dim()
            )));
        }
        let mut scene = Scene::new(problem.as_ref(), "")?;
        for (i, r) in rows.iter().enumerate() {
            let what = format!(
                "{}: scenario `{scenario}`, row {} ({})",
                trajectories_json.display(),
                i + 1,
                r.method
            );
            add_record(&mut scene, r, &what)?;
        }
        let label = if scenario.is_empty() {
            "trajectory"
        } else {
            &scenario
        };
        scene.title = format!("{name} — {label}");
        let cost = |baseline: bool| {
            rows.iter()
                .find(|r| r.is_baseline() == baseline)
                .and_then(|r| r.l_plus_g)
        };
        let mut parts = Vec::new();
        if let Some(v) = cost(false) {
            parts.push(format!("NN ℓ+G = {v:.2}"));
        }
        if let Some(v) = cost(true) {
            parts.push(format!("baseline ℓ+G = {v:.2}"));
        }
        if let Some(s) = rows.iter().find_map(|r| r.shock.as_ref()) {
            parts.push(shock_text(s.time, &s.xi));
        }
        scene.subtitle = (!parts.is_empty()).then(|| parts.join("; "));
        scene.sample_obstacle(problem.as_ref(), &device);
        scenes.push((scenario, scene));
    }
    Ok(scenes)
}

/// The paper's Fig. 2 from `compare --out`'s `trajectories.json`: for each scenario
/// `out_dir/fig2-<scenario>.svg` and `.png` (800×800). Returns the files written.
pub fn table_one_figures(trajectories_json: &Path, out_dir: &Path) -> Result<Vec<PathBuf>> {
    table_one_figures_sized(trajectories_json, None, out_dir, Size::DEFAULT)
}

/// [`table_one_figures`] at another size, with the problem of the run directory `run` when
/// given (see [`compare_problem`]).
pub fn table_one_figures_sized(
    trajectories_json: &Path,
    run: Option<&Path>,
    out_dir: &Path,
    size: Size,
) -> Result<Vec<PathBuf>> {
    create_dir(out_dir)?;
    let mut written = Vec::new();
    for (scenario, scene) in table_one_scenes(trajectories_json, run)? {
        for ext in ["svg", "png"] {
            let path = out_dir.join(format!("fig2-{}.{ext}", slug(&scenario)));
            write_figure(&scene, &path, size)?;
            written.push(path);
        }
    }
    Ok(written)
}

#[cfg(test)]
mod tests;
