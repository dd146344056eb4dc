//! Tests of the figures: every format is written, non-empty, and decodes as an image of the
//! requested size; the heat map is the corridor's Q; text renders from the embedded font; saved
//! trajectories split into their legs at a shock.

use std::path::{Path, PathBuf};

use burn::tensor::Device;
use clap::Parser;

use super::*;
use crate::config::RunConfig;
use crate::experiments::shock::Shock;
use crate::problem::{Mode, Problem};
use crate::rollout::{RolloutOptions, rollout};
use crate::tensor_io::matrix;
use crate::train::{RunDir, Trainer, checkpoint};
use crate::value_fn::ValueFn;

fn device() -> Device {
    crate::device::device_by_name("ndarray").expect("ndarray is compiled in")
}

/// A fresh, empty temporary directory for one test.
fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("neural-oc-plot-{}-{name}", std::process::id()));
    if dir.exists() {
        std::fs::remove_dir_all(&dir).expect("clear the old temp dir");
    }
    std::fs::create_dir_all(&dir).expect("create the temp dir");
    dir
}

/// A run directory holding a freshly initialised corridor Φ (no shared files needed).
fn fresh_corridor_run(name: &str) -> PathBuf {
    let dir = temp_dir(name);
    let config = RunConfig::default_corridor();
    checkpoint::save_config(&config, &dir).expect("save the config");
    Trainer::new(config, &device())
        .expect("trainer")
        .save_checkpoint(&dir)
        .expect("save the checkpoint");
    dir
}

fn fresh_corridor_model(name: &str) -> ValueFn {
    let run = RunDir::open(&fresh_corridor_run(name)).expect("open the run");
    run.best_model(&device()).expect("load Φ")
}

/// Width, height and RGB(A) pixels of a PNG, decoded.
fn decode_png(path: &Path) -> (u32, u32, usize, Vec<u8>) {
    let file = std::fs::File::open(path).expect("open the PNG");
    let mut reader = png::Decoder::new(file).read_info().expect("a PNG header");
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).expect("PNG pixels");
    buf.truncate(info.buffer_size());
    (info.width, info.height, info.color_type.samples(), buf)
}

/// A GIF decoded: its size, frame count, total delay (hundredths of a second) and the last
/// picture as shown (the frames composed over each other, RGB).
struct DecodedGif {
    width: u32,
    height: u32,
    frames: usize,
    delay_cs: u32,
    last: Vec<u8>,
}

fn decode_gif(path: &Path) -> DecodedGif {
    let file = std::fs::File::open(path).expect("open the GIF");
    let mut options = gif::DecodeOptions::new();
    options.set_color_output(gif::ColorOutput::RGBA);
    let mut decoder = options.read_info(file).expect("a GIF header");
    let (w, h) = (decoder.width() as usize, decoder.height() as usize);
    let mut canvas = vec![0u8; w * h * 3];
    let (mut frames, mut delay_cs) = (0, 0u32);
    while let Some(frame) = decoder.read_next_frame().expect("a GIF frame") {
        let (fw, fh) = (frame.width as usize, frame.height as usize);
        assert_eq!(frame.buffer.len(), fw * fh * 4);
        for y in 0..fh {
            for x in 0..fw {
                let p = &frame.buffer[(y * fw + x) * 4..(y * fw + x + 1) * 4];
                if p[3] > 0 {
                    let o = ((frame.top as usize + y) * w + frame.left as usize + x) * 3;
                    canvas[o..o + 3].copy_from_slice(&p[..3]);
                }
            }
        }
        frames += 1;
        delay_cs += frame.delay as u32;
    }
    DecodedGif {
        width: w as u32,
        height: h as u32,
        frames,
        delay_cs,
        last: canvas,
    }
}

/// The `width` and `height` attributes of the root `<svg>` element.
fn svg_size(text: &str) -> (u32, u32) {
    let open = &text[text.find("<svg").expect("an <svg> element")..];
    let open = &open[..open.find('>').expect("the <svg> tag closes")];
    let attr = |name: &str| -> u32 {
        let key = format!("{name}=\"");
        let start = open.find(&key).expect("the attribute") + key.len();
        let len = open[start..].find('"').expect("closing quote");
        open[start..start + len].parse().expect("a number")
    };
    (attr("width"), attr("height"))
}

fn count_near(pixels: &[u8], samples: usize, colour: [u8; 3], tol: i32) -> usize {
    pixels
        .chunks(samples)
        .filter(|p| (0..3).all(|k| (p[k] as i32 - colour[k] as i32).abs() <= tol))
        .count()
}

#[test]
fn size_and_format_parse() {
    assert_eq!(
        Size::parse("640x480").expect("valid"),
        Size {
            width: 640,
            height: 480
        }
    );
    assert!(Size::parse("640").is_err());
    assert!(Size::parse("0x480").is_err());
    assert!(Size::parse("axb").is_err());
    assert!(Size::parse("99999x10").is_err());
    assert_eq!(Format::of(Path::new("a/b.SVG")).expect("svg"), Format::Svg);
    assert_eq!(Format::of(Path::new("b.png")).expect("png"), Format::Png);
    assert_eq!(Format::of(Path::new("b.gif")).expect("gif"), Format::Gif);
    assert!(Format::of(Path::new("b.jpg")).is_err());
    assert_eq!(slug("no shock"), "no-shock");
    assert_eq!(slug("minor shock |ξ| = 0.94"), "minor-shock-0-94");
}

/// The heat map is the one-agent density Σ_k N(p; μ_k, 0.2 I), computed here by hand.
#[test]
fn obstacle_field_is_the_corridor_density() {
    let problem = crate::problem::tests::named("corridor");
    let agents = Agents::of(&problem).expect("corridor layout");
    assert_eq!((agents.dim, agents.count, agents.radius), (2, 2, 0.5));
    let field = ObstacleField::sample(&problem, &agents, (-4.0, 4.0), (-3.0, 3.0), 81, &device())
        .expect("the corridor has an obstacle");
    let centres = [(-2.5, 0.0), (2.5, 0.0), (-1.5, 0.0), (1.5, 0.0)];
    let density = |x: f64, y: f64| -> f64 {
        centres
            .iter()
            .map(|(mx, my)| {
                let r2 = (x - mx).powi(2) + (y - my).powi(2);
                (-r2 / (2.0 * 0.2)).exp() / (2.0 * std::f64::consts::PI * 0.2)
            })
            .sum()
    };
    // Grid points (spacing 0.1 in x and 0.075 in y), where bilinear sampling is exact.
    for (x, y) in [
        (-1.5, 0.0),
        (-2.0, 0.0),
        (0.0, 0.0),
        (1.6, 0.3),
        (3.0, -2.25),
    ] {
        let want = density(x, y);
        let got = field.at(x, y);
        assert!(
            (got - want).abs() <= 1e-5 * want.max(1.0),
            "Q({x}, {y}) = {got}, the density is {want}"
        );
    }
    let peak = field.values.iter().copied().fold(0.0, f64::max);
    assert_eq!(field.max, peak);
    assert!((peak - density(-2.0, 0.0).max(density(-1.5, 0.0))).abs() < 0.05);
}

#[test]
fn a_track_splits_into_legs_at_the_shock() {
    let xi = [1.0, -1.0];
    let track = Track {
        times: vec![0.0, 0.1, 0.1, 0.2, 0.3],
        states: vec![
            vec![0.0, 0.0],
            vec![0.1, 0.1],
            vec![1.1, -0.9],
            vec![1.2, -0.8],
            vec![1.3, -0.7],
        ],
    };
    let legs = track.legs(None);
    assert_eq!(legs.len(), 2);
    assert_eq!(legs[0].states.len(), 2);
    assert_eq!(legs[1].times, vec![0.1, 0.2, 0.3]);
    // Without the repeated time, the jump by ξ still splits.
    let mut jumped = track.clone();
    jumped.times = vec![0.0, 0.1, 0.12, 0.2, 0.3];
    assert_eq!(jumped.legs(Some(&xi)).len(), 2);
    assert_eq!(jumped.legs(None).len(), 1);
}

/// Each format is written, non-empty, of the requested size; the GIF has one frame per grid
/// time plus the held end.
#[test]
fn every_format_decodes_at_the_requested_size() {
    let model = fresh_corridor_model("formats");
    let problem = crate::problem::tests::named("corridor");
    let (dev, nt) = (device(), 6);
    let shock = Shock::parse("0.5:0.3,-0.2,0,0.4", 4).expect("a shock");
    let mut scene = rollout_scene(
        &model,
        &problem,
        problem.initial_state(),
        nt,
        Some(&shock),
        &dev,
    )
    .expect("the scene");
    scene.sample_obstacle(&problem, &dev);
    let dir = temp_dir("formats-out");
    let size = Size {
        width: 420,
        height: 300,
    };

    let png = dir.join("nested/fig.png");
    write_figure(&scene, &png, size).expect("write the PNG");
    let (w, h, samples, pixels) = decode_png(&png);
    assert_eq!((w, h), (420, 300));
    assert!(std::fs::metadata(&png).expect("png").len() > 1000);
    // The heat map's dark end and both agents' colours are there.
    assert!(count_near(&pixels, samples, style::heat_colour(0.9), 12) > 50);
    for c in &style::AGENT_COLOURS[..2] {
        assert!(count_near(&pixels, samples, [c.0, c.1, c.2], 10) > 30);
    }
    assert!(
        count_near(&pixels, samples, [213, 0, 0], 20) > 10,
        "the shock arrows"
    );

    let svg = dir.join("fig.svg");
    write_figure(&scene, &svg, size).expect("write the SVG");
    let text = std::fs::read_to_string(&svg).expect("read the SVG");
    assert_eq!(svg_size(&text), (420, 300));
    assert!(
        text.contains("href=\"data:image/png;base64,"),
        "the heat map image"
    );
    assert!(text.contains("<text") && text.contains("corridor"));
    assert!(text.trim_end().ends_with("</svg>"));

    let gif = dir.join("fig.gif");
    write_figure(&scene, &gif, size).expect("write the GIF");
    let decoded = decode_gif(&gif);
    assert_eq!((decoded.width, decoded.height), (420, 300));
    let grid = shock.steps_before(nt) + 1 + shock.steps_after(nt) + 1;
    assert_eq!(scene.frames().len(), grid);
    // A frame that shows nothing new lengthens the one before; the end is held.
    assert!(
        decoded.frames > 1 && decoded.frames <= grid,
        "{}",
        decoded.frames
    );
    assert_eq!(
        decoded.delay_cs,
        (grid + HOLD_FRAMES) as u32 * FRAME_MS / 10
    );

    // No temporary file is left beside the figures.
    let names: Vec<String> = std::fs::read_dir(&dir)
        .expect("list")
        .map(|e| e.expect("entry").file_name().to_string_lossy().to_string())
        .collect();
    assert!(names.iter().all(|n| !n.contains(".tmp-")), "{names:?}");
    assert!(write_figure(&scene, &dir.join("fig.jpg"), size).is_err());
}

/// Titles are drawn by the embedded font: pixels in the title strip turn dark, with no system
/// font anywhere (plotters is built without font-kit; its ab_glyph backend knows only the
/// fonts registered in `font`).
#[test]
fn text_renders_from_the_embedded_font() {
    font::register().expect("the embedded font");
    let problem = crate::problem::tests::named("corridor");
    let mut scene = Scene::new(&problem, "ℓ+G ξ corridor title").expect("scene");
    scene.nn.push(Track {
        times: vec![0.0, 1.0],
        states: vec![vec![-2.0, -2.0, 2.0, -2.0], vec![2.0, 2.0, -2.0, 2.0]],
    });
    let (w, h) = (400u32, 300u32);
    let mut buf = vec![0u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        draw_static(&root, &scene, true).expect("draw");
        root.present().expect("present");
    }
    // The title strip (top 30 px) holds no line or marker, only the title's glyphs.
    let strip = &buf[..(30 * w * 3) as usize];
    let dark = strip
        .chunks(3)
        .filter(|p| p.iter().all(|&c| c < 100))
        .count();
    assert!(dark > 40, "only {dark} dark pixels in the title strip");
}

/// The shocked scene: the first leg is the plain rollout up to the shock grid point, the arrow
/// adds ξ, and the second leg starts where the arrow ends.
#[test]
fn the_shocked_scene_follows_the_shock_protocol() {
    let model = fresh_corridor_model("shock");
    let problem = crate::problem::tests::named("corridor");
    let dev = device();
    let nt = 20;
    let xi = [-0.2f32, -0.7, 0.0, -0.6];
    let shock = Shock {
        time: 0.1,
        xi: xi.to_vec(),
    };
    let x0 = problem.initial_state().to_vec();
    let scene = rollout_scene(&model, &problem, &x0, nt, Some(&shock), &dev).expect("scene");
    assert_eq!(scene.nn.len(), 2);
    assert_eq!(scene.shocks.len(), 1);
    let plain = rollout(
        &model,
        &problem,
        matrix(x0.clone(), 1, 4, &dev),
        RolloutOptions::new(nt, Mode::Eval).recording(),
    );
    let plain = Track::from_trajectory(plain.trajectory.as_ref().expect("recorded"), 0);
    let k = shock.steps_before(nt);
    assert_eq!(scene.nn[0].states, plain.states[..=k].to_vec());
    let arrow = &scene.shocks[0];
    assert_eq!(arrow.from, scene.nn[0].last().to_vec());
    for (got, want) in arrow.xi().iter().zip(xi) {
        assert!((got - want as f64).abs() < 1e-6);
    }
    assert_eq!(arrow.to, scene.nn[1].first().to_vec());
    assert!((scene.nn[1].times[0] - 0.1).abs() < 1e-6);
    assert!((scene.nn[1].last().len() == 4) && (scene.nn[1].times.last() == Some(&1.0)));
    assert!(
        scene.title.contains("ℓ+G = ")
            && scene
                .subtitle
                .as_deref()
                .is_some_and(|s| s.contains("|ξ| = 0.94"))
    );
}

/// `trajectories.json` as `compare --out` writes it gives one Fig. 2 per scenario, SVG and PNG
/// at 800×800, through the library function and through `plot --from-compare`.
#[test]
fn table_one_figures_from_saved_trajectories() {
    let model = fresh_corridor_model("table");
    let problem = crate::problem::tests::named("corridor");
    let dev = device();
    let nt = 10;
    let x0 = problem.initial_state().to_vec();
    let plain = rollout_scene(&model, &problem, &x0, nt, None, &dev).expect("scene");
    let shock = Shock::parse("0.1:-0.2,-0.7,0,-0.6", 4).expect("shock");
    let shocked = rollout_scene(&model, &problem, &x0, nt, Some(&shock), &dev).expect("scene");
    let both: Track = Track {
        times: [shocked.nn[0].times.clone(), shocked.nn[1].times.clone()].concat(),
        states: [shocked.nn[0].states.clone(), shocked.nn[1].states.clone()].concat(),
    };
    // A straight-line "baseline" from the shocked state (only the leg after the shock).
    let start = shocked.shocks[0].to.clone();
    let y: Vec<f64> = problem.target().iter().map(|&v| v as f64).collect();
    let line = |t0: f64, from: &[f64]| TrajectoryRecord {
        scenario: String::new(),
        method: "baseline".into(),
        times: (0..=4).map(|k| t0 + (1.0 - t0) * k as f64 / 4.0).collect(),
        states: (0..=4)
            .map(|k| {
                let s = k as f64 / 4.0;
                from.iter().zip(&y).map(|(a, b)| a + s * (b - a)).collect()
            })
            .collect(),
        shock: None,
        l_plus_g: Some(61.33),
        problem: None,
    };
    let shock_record = ShockRecord {
        time: 0.1,
        xi: shock.xi.iter().map(|&v| v as f64).collect(),
    };
    let records = vec![
        TrajectoryRecord {
            scenario: "no shock".into(),
            method: "NN".into(),
            times: plain.nn[0].times.clone(),
            states: plain.nn[0].states.clone(),
            shock: None,
            l_plus_g: Some(62.19),
            problem: Some("corridor".into()),
        },
        TrajectoryRecord {
            scenario: "no shock".into(),
            ..line(0.0, &plain.nn[0].states[0])
        },
        TrajectoryRecord {
            scenario: "minor shock |ξ| = 0.94".into(),
            method: "NN".into(),
            times: both.times.clone(),
            states: both.states.clone(),
            shock: Some(shock_record.clone()),
            l_plus_g: None,
            problem: None,
        },
        TrajectoryRecord {
            scenario: "minor shock |ξ| = 0.94".into(),
            shock: Some(shock_record),
            ..line(0.1, &start)
        },
    ];
    let dir = temp_dir("table");
    let json = dir.join("trajectories.json");
    write_trajectories(&json, &records).expect("write the trajectories");
    // serde_json's float parsing may differ from the written value in the last bit.
    let back = read_trajectories(&json).expect("read them back");
    assert_eq!(back.len(), records.len());
    for (a, b) in back.iter().zip(&records) {
        assert_eq!(
            (&a.scenario, &a.method, a.l_plus_g),
            (&b.scenario, &b.method, b.l_plus_g)
        );
        assert_eq!(a.shock.is_some(), b.shock.is_some());
        let close = |p: &f64, q: &f64| (p - q).abs() <= 1e-12 * q.abs().max(1.0);
        assert!(a.times.iter().zip(&b.times).all(|(p, q)| close(p, q)));
        assert!(
            a.states
                .iter()
                .flatten()
                .zip(b.states.iter().flatten())
                .all(|(p, q)| close(p, q))
        );
    }

    let scenes = table_one_scenes(&json, None).expect("scenes");
    assert_eq!(scenes.len(), 2);
    let (_, minor) = &scenes[1];
    assert_eq!((minor.nn.len(), minor.baseline.len()), (2, 1));
    assert_eq!(
        minor.shocks.len(),
        1,
        "the NN's and the baseline's arrow are the same"
    );
    assert!(minor.field.is_some());
    assert!(
        scenes[0]
            .1
            .subtitle
            .as_deref()
            .is_some_and(|s| s.contains("baseline ℓ+G = 61.33"))
    );

    let out = dir.join("figs");
    let written = table_one_figures(&json, &out).expect("the figures");
    let names: Vec<String> = written
        .iter()
        .map(|p| p.file_name().expect("name").to_string_lossy().to_string())
        .collect();
    assert_eq!(
        names,
        [
            "fig2-no-shock.svg",
            "fig2-no-shock.png",
            "fig2-minor-shock-0-94.svg",
            "fig2-minor-shock-0-94.png"
        ]
    );
    let (w, h, samples, pixels) = decode_png(&out.join("fig2-minor-shock-0-94.png"));
    assert_eq!((w, h), (800, 800));
    let grey = [style::BASELINE.0, style::BASELINE.1, style::BASELINE.2];
    assert!(
        count_near(&pixels, samples, grey, 12) > 100,
        "the grey baseline"
    );
    let svg = std::fs::read_to_string(out.join("fig2-no-shock.svg")).expect("svg");
    assert_eq!(svg_size(&svg), (800, 800));

    // The same through the command line, at another size, and a baseline file for one plot.
    let out2 = dir.join("cli");
    let cli = crate::cli::Cli::try_parse_from([
        "neural-oc",
        "plot",
        "--from-compare",
        dir.to_str().expect("utf-8"),
        "--out",
        out2.to_str().expect("utf-8"),
        "--size",
        "300x200",
    ])
    .expect("the arguments parse");
    crate::cli::run(cli).expect("plot --from-compare");
    assert_eq!(decode_png(&out2.join("fig2-no-shock.png")).0, 300);

    let run = fresh_corridor_run("table-cli");
    let fig = dir.join("one.png");
    let cli = crate::cli::Cli::try_parse_from([
        "neural-oc",
        "plot",
        "--checkpoint",
        run.to_str().expect("utf-8"),
        "--shock",
        "0.1:-0.2,-0.7,0,-0.6",
        "--nt",
        "10",
        "--baseline",
        json.to_str().expect("utf-8"),
        "--out",
        fig.to_str().expect("utf-8"),
        "--size",
        "320x320",
    ])
    .expect("the arguments parse");
    crate::cli::run(cli).expect("plot --checkpoint --baseline");
    let (w, h, samples, pixels) = decode_png(&fig);
    assert_eq!((w, h), (320, 320));
    assert!(
        count_near(&pixels, samples, grey, 12) > 20,
        "the grey baseline"
    );
    // A baseline file without a row for the plotted scenario is an error that says so.
    let wrong = crate::cli::Cli::try_parse_from([
        "neural-oc",
        "plot",
        "--checkpoint",
        run.to_str().expect("utf-8"),
        "--shock",
        "0.1:1,1,1,1",
        "--baseline",
        json.to_str().expect("utf-8"),
        "--out",
        fig.to_str().expect("utf-8"),
    ])
    .expect("the arguments parse");
    let err = crate::cli::run(wrong).expect_err("no baseline row for that shock");
    assert!(err.to_string().contains("no baseline trajectory"), "{err}");
}

/// The swarm: four panels with the boxes, in PNG, SVG and GIF, from a freshly initialised Φ.
#[test]
fn swarm_figures_decode_at_the_requested_size() {
    let problem = crate::problem::tests::named("swarm50");
    let dev = device();
    let agents = Agents::of(&problem).expect("swarm layout");
    assert_eq!((agents.dim, agents.count, agents.boxes.len()), (3, 50, 2));
    let config = RunConfig::default_corridor();
    let model = config.value_fn_config(problem.state_dim()).init(3, &dev);
    let mut scene =
        rollout_scene(&model, &problem, problem.initial_state(), 3, None, &dev).expect("scene");
    scene.sample_obstacle(&problem, &dev);
    assert!(scene.field.is_none(), "no heat map in space");
    let dir = temp_dir("swarm");
    let size = Size {
        width: 500,
        height: 460,
    };
    for name in ["swarm.png", "swarm.svg", "swarm.gif"] {
        write_figure(&scene, &dir.join(name), size).expect("write");
    }
    let (w, h, samples, pixels) = decode_png(&dir.join("swarm.png"));
    assert_eq!((w, h), (500, 460));
    let face = style::OBSTACLE_FACE;
    assert!(
        count_near(&pixels, samples, [face.0, face.1, face.2], 60) > 100,
        "the obstacle boxes"
    );
    let svg = std::fs::read_to_string(dir.join("swarm.svg")).expect("svg");
    assert_eq!(svg_size(&svg), (500, 460));
    let gif = decode_gif(&dir.join("swarm.gif"));
    assert_eq!((gif.width, gif.height), (500, 460));
    assert!(gif.frames > 1 && gif.frames <= 4, "{}", gif.frames);
    assert_eq!(gif.delay_cs, (4 + HOLD_FRAMES) as u32 * FRAME_MS / 10);
}

/// The reference's corridor weights: the figure's title carries ℓ+G = 62.19 of the published
/// model (skipped with a notice without `../shared`, a failure under CI).
#[test]
fn reference_corridor_figure() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/reference/neuraloc-pretrained/softcorridor.safetensors");
    if !path.is_file() {
        if std::env::var("CI").as_deref() == Ok("true") {
            panic!(
                "CI=true but the reference file {} is absent",
                path.display()
            );
        }
        eprintln!(
            "skipped: the reference file is absent (looked for {})",
            path.display()
        );
        return;
    }
    let dev = device();
    let reference = crate::interop::read_safetensors(&path).expect("read the reference");
    let dir = temp_dir("reference");
    let options = crate::interop::ImportOptions {
        problem: None,
        multipliers: None,
    };
    let run =
        crate::interop::import_run(&reference, &options, &dir.join("run"), &dev).expect("import");
    let problem = run.problem().expect("problem");
    let model = run.best_model(&dev).expect("Φ");
    let mut scene = rollout_scene(
        &model,
        problem.as_ref(),
        problem.initial_state(),
        50,
        None,
        &dev,
    )
    .expect("scene");
    assert!(scene.title.contains("ℓ+G = 62.19"), "{}", scene.title);
    // The agents end within 0.1 of their targets (G = 0.21 = 50 |z − y|²).
    for (z, y) in scene.nn[0].last().iter().zip(&scene.targets) {
        assert!((z - y).abs() < 0.1, "final {z} vs target {y}");
    }
    scene.sample_obstacle(problem.as_ref(), &dev);
    let png = dir.join("fig2.png");
    write_figure(&scene, &png, Size::DEFAULT).expect("write");
    assert_eq!(decode_png(&png).0, 800);
}

/// The shipped corridor model's 50-step rollout as an 800×800 GIF stays under 1 MB (plotters'
/// own encoder wrote 3.9 MB), and what it finally shows is the last frame as drawn, up to the
/// palette's rounding.
#[test]
fn the_corridor_gif_is_small_and_shows_the_drawn_frames() {
    let dev = device();
    let run = RunDir::open(&Path::new(env!("CARGO_MANIFEST_DIR")).join("checkpoints/corridor"))
        .expect("the shipped corridor run");
    let problem = run.problem().expect("problem");
    let model = run.best_model(&dev).expect("Φ");
    let mut scene = rollout_scene(
        &model,
        problem.as_ref(),
        problem.initial_state(),
        50,
        None,
        &dev,
    )
    .expect("scene");
    scene.sample_obstacle(problem.as_ref(), &dev);
    let gif = temp_dir("small-gif").join("corridor.gif");
    write_figure(&scene, &gif, Size::DEFAULT).expect("write the GIF");
    let bytes = std::fs::metadata(&gif).expect("the GIF").len();
    assert!(bytes < 1_000_000, "{bytes} bytes");

    let decoded = decode_gif(&gif);
    assert_eq!((decoded.width, decoded.height), (800, 800));
    assert_eq!(decoded.delay_cs, (51 + HOLD_FRAMES) as u32 * FRAME_MS / 10);
    let frames = scene.frames();
    let mut drawn = vec![255u8; 800 * 800 * 3];
    {
        let root = BitMapBackend::with_buffer(&mut drawn, (800, 800)).into_drawing_area();
        draw_frame(&root, &scene, frames[frames.len() - 1]).expect("draw");
        root.present().expect("present");
    }
    let diffs: Vec<i32> = drawn
        .iter()
        .zip(&decoded.last)
        .map(|(a, b)| (*a as i32 - *b as i32).abs())
        .collect();
    let mean = diffs.iter().sum::<i32>() as f64 / diffs.len() as f64;
    let far = diffs.iter().filter(|d| **d > 48).count();
    assert!(mean < 2.0, "mean channel error {mean}");
    assert!(
        far < diffs.len() / 200,
        "{far} channels off by more than 48"
    );
}

/// Tick labels carry no spurious decimals: 600 is `600` (the penalizer figure printed
/// `600.000`), 0.25 is `0.25`, float noise goes, and tiny or huge values are scientific.
#[test]
fn tick_labels_have_no_spurious_decimals() {
    for (v, want) in [
        (600.0, "600"),
        (0.25, "0.25"),
        (-1.5, "−1.5"),
        (0.1 + 0.2, "0.3"),
        (0.001, "0.001"),
        (2000.0, "2000"),
        (123456.0, "123456"),
        (2e6, "2e6"),
        (2.5e-5, "2.5e−5"),
        (0.0, "0"),
        (-0.0, "0"),
        (-3.0000000000000004, "−3"),
    ] {
        assert_eq!(style::tick(&v), want, "tick({v:e})");
    }

    // The penalizer figure's log axis: no label ends in `.000` any more.
    let variant = crate::experiments::ablation::Variant {
        name: "full",
        label: "all penalizers",
        keep_beta: [true; 3],
        weight_decay: false,
    };
    let curve: Vec<crate::experiments::ablation::CurvePoint> = (0..5)
        .map(|k| crate::experiments::ablation::CurvePoint {
            iteration: 25 * k,
            loss: 0.0,
            l: 0.0,
            g: 0.5 / (k + 1) as f64,
            l_plus_g: 2000.0 / (k + 1) as f64 + 400.0,
        })
        .collect();
    let stem = temp_dir("ablation").join("ablation");
    ablation::write_study_figure(&vec![(variant, vec![curve])], &stem, 700, 300)
        .expect("the study figure");
    let svg = std::fs::read_to_string(stem.with_extension("svg")).expect("the SVG");
    // The SVG backend writes each label on a line of its own.
    assert!(svg.contains("\n1000\n</text>"), "a tick at 1000");
    assert!(
        !svg.contains(".000\n</text>"),
        "a label with spurious decimals"
    );
}

/// Thirty agents get thirty different colours, none the shock's red, neighbours far apart in
/// colour, and one legend entry for all of them.
#[test]
fn thirty_agents_stay_distinguishable() {
    let n = 30;
    let colours: Vec<[i32; 3]> = (0..n)
        .map(|i| {
            let c = style::agent_colour(i, n);
            [c.0 as i32, c.1 as i32, c.2 as i32]
        })
        .collect();
    let dist = |a: &[i32; 3], b: &[i32; 3]| -> i32 { (0..3).map(|k| (a[k] - b[k]).abs()).sum() };
    for i in 0..n {
        assert!(
            dist(&colours[i], &[213, 0, 0]) > 90,
            "agent {i} looks like a shock"
        );
        for j in 0..i {
            assert!(dist(&colours[i], &colours[j]) > 40, "agents {j} and {i}");
        }
        if i > 0 {
            assert!(dist(&colours[i], &colours[i - 1]) > 70, "neighbours {i}");
        }
    }

    let problem = crate::problem::tests::named("midcross30");
    let scene = Scene::new(&problem, "").expect("scene");
    let legend = plane::legend_entries(&scene);
    assert_eq!(legend[0].len(), 1, "one entry for the agents");
    assert_eq!(legend[0][0].1, "30 agents (NN), colour by agent");
    let corridor = Scene::new(&crate::problem::tests::named("corridor"), "").expect("scene");
    assert_eq!(plane::legend_entries(&corridor)[0].len(), 2);
}

/// The colour of a hard obstacle as drawn: its face at 45 % over white.
fn hard_face() -> [u8; 3] {
    let f = style::OBSTACLE_FACE;
    [f.0, f.1, f.2].map(|c| (255.0 + 0.45 * (c as f64 - 255.0)).round() as u8)
}

/// A scene of `problem` with one straight track from x₀ to the targets.
fn straight_scene(problem: &dyn Problem) -> Scene {
    let mut scene = Scene::new(problem, "straight").expect("scene");
    let (x0, y) = (problem.initial_state(), problem.target());
    scene.nn.push(Track {
        times: (0..=10).map(|k| k as f64 / 10.0).collect(),
        states: (0..=10)
            .map(|k| {
                let s = k as f32 / 10.0;
                x0.iter()
                    .zip(y)
                    .map(|(a, b)| (a + s * (b - a)) as f64)
                    .collect()
            })
            .collect(),
    });
    scene
}

/// swap2's two hard discs are drawn as filled circles, with no heat map (its Q is their
/// indicator in evaluation mode).
#[test]
fn swap2_draws_its_hard_discs() {
    let problem = crate::problem::tests::named("swap2");
    let dev = device();
    let mut scene = straight_scene(&problem);
    assert_eq!((scene.agents.balls.len(), scene.agents.boxes.len()), (2, 0));
    scene.sample_obstacle(&problem, &dev);
    assert!(scene.field.is_none(), "only hard obstacles: no heat map");
    let png = temp_dir("swap2").join("swap2.png");
    write_figure(&scene, &png, Size::DEFAULT).expect("write");
    let (_, _, samples, pixels) = decode_png(&png);
    // Two discs of radius 2 in a window about 26 wide over about 600 pixels: ~ 2 · 5900 px.
    let faces = count_near(&pixels, samples, hard_face(), 6);
    assert!(faces > 8000, "{faces} pixels of the discs' face");
    assert_eq!(count_near(&pixels, samples, style::heat_colour(0.9), 12), 0);
    assert!(
        plane::legend_entries(&scene)[1]
            .iter()
            .any(|(_, l)| l == "hard obstacle")
    );

    // compare --out names the problem once, beside the trajectories: swap2 (d = 4 like the
    // corridor) must not be drawn as the corridor.
    let track = &scene.nn[0];
    let file = serde_json::json!({
        "problem": "swap2",
        "nt": 10,
        "trajectories": [{
            "scenario": "no shock",
            "method": "NN",
            "times": track.times,
            "states": track.states,
            "shock": null,
        }],
    });
    let json = png.with_file_name("trajectories.json");
    std::fs::write(&json, file.to_string()).expect("write");
    let scenes = table_one_scenes(&json, None).expect("scenes");
    assert_eq!(scenes[0].1.problem, "swap2");
    assert_eq!(scenes[0].1.agents.balls.len(), 2);
}

/// A scenario of a soft hill and a hard box, posed in a config (not shipped).
const HILL_AND_BOX: &str = r#"
[problem]
name = "hill-and-box"
agent_dim = 2
radius = 0.25
initial_std = 0.5
alpha = [100.0, 10000.0, 300.0]
beta = [0.02, 0.02, 0.02]

[problem.agents]
starts = [[-3.0, -3.0], [3.0, -3.0]]
targets = [[3.0, 3.0], [-3.0, 3.0]]

[[problem.obstacles]]
kind = "gaussian_hills"
centres = [[-1.5, 0.0]]
variance = [0.3, 0.3]

[[problem.obstacles]]
kind = "boxes"
boxes = [{ lo = [1.0, -0.5], hi = [2.0, 0.5] }]
plateau = 1.0

[problem.interaction]
train_cutoff = 2.2
eval_cutoff = 2.0

[model]
width = 8

[train]
iters = 1
n_train = 8
nt = 4
nt_val = 4
lr = 0.01
lr_freq = 100
sample_freq = 100
val_freq = 1
"#;

/// The heat map holds the soft hill alone (0 inside the box, the density elsewhere), the box
/// is drawn as a rectangle, and `plot --from-compare` reads the unshipped problem from a
/// config.toml beside the trajectories (or refuses, saying how to give it).
#[test]
fn soft_obstacles_are_a_heat_map_and_hard_ones_shapes() {
    let config = RunConfig::from_toml(HILL_AND_BOX, "HILL_AND_BOX").expect("the config");
    let problem = crate::problem::build_problem(&config.problem_spec()).expect("the problem");
    let dev = device();
    let mut scene = straight_scene(problem.as_ref());
    assert_eq!(scene.agents.boxes.len(), 1);
    scene.sample_obstacle(problem.as_ref(), &dev);
    let field = scene.field.as_ref().expect("the soft hill");
    let hill = |x: f64, y: f64| {
        let r2 = (x + 1.5).powi(2) + y * y;
        (-r2 / 0.6).exp() / (2.0 * std::f64::consts::PI * 0.3)
    };
    assert!((field.max - hill(-1.5, 0.0)).abs() < 0.02 * hill(-1.5, 0.0));
    assert!(
        field.at(1.5, 0.0) < 1e-6,
        "inside the box: {}",
        field.at(1.5, 0.0)
    );
    assert!((field.at(-1.0, 0.5) - hill(-1.0, 0.5)).abs() < 0.02);
    let dir = temp_dir("hill-and-box");
    let png = dir.join("fig.png");
    write_figure(&scene, &png, Size::DEFAULT).expect("write");
    let (_, _, samples, pixels) = decode_png(&png);
    assert!(
        count_near(&pixels, samples, hard_face(), 6) > 1000,
        "the box"
    );
    assert!(
        count_near(&pixels, samples, style::heat_colour(0.9), 12) > 50,
        "the hill"
    );

    // From compare's trajectories: only with the problem's config at hand.
    let track = &scene.nn[0];
    let record = TrajectoryRecord {
        scenario: "no shock".into(),
        method: "NN".into(),
        times: track.times.clone(),
        states: track.states.clone(),
        shock: None,
        l_plus_g: None,
        problem: Some("hill-and-box".into()),
    };
    let json = dir.join("trajectories.json");
    write_trajectories(&json, &[record]).expect("write");
    let err = table_one_figures(&json, &dir.join("figs")).expect_err("an unshipped problem");
    assert!(err.to_string().contains("--checkpoint RUN"), "{err}");
    std::fs::write(dir.join("config.toml"), HILL_AND_BOX).expect("the config beside");
    let written = table_one_figures(&json, &dir.join("figs")).expect("the figures");
    assert_eq!(written.len(), 2);
    let (_, _, samples, pixels) = decode_png(&written[1]);
    assert!(
        count_near(&pixels, samples, hard_face(), 6) > 1000,
        "the box"
    );
}

/// Agents in space with a ball and a box that has every bound finite: both are drawn in the
/// four panels (the window takes them in).
#[test]
fn space_draws_balls_and_any_box() {
    let text = HILL_AND_BOX
        .replace("agent_dim = 2", "agent_dim = 3")
        .replace(
            "starts = [[-3.0, -3.0], [3.0, -3.0]]",
            "starts = [[-3.0, -3.0, 1.0], [3.0, -3.0, 1.0]]",
        )
        .replace(
            "targets = [[3.0, 3.0], [-3.0, 3.0]]",
            "targets = [[3.0, 3.0, 2.0], [-3.0, 3.0, 2.0]]",
        )
        .replace(
            "kind = \"gaussian_hills\"\ncentres = [[-1.5, 0.0]]\nvariance = [0.3, 0.3]",
            "kind = \"truncated_gaussians\"\ncentres = [[-1.5, 0.0, 1.5]]\n\
             variance = [0.3, 0.3, 0.3]\nradius = 1.0",
        )
        .replace(
            "boxes = [{ lo = [1.0, -0.5], hi = [2.0, 0.5] }]",
            "boxes = [{ lo = [1.0, -0.5, 3.0], hi = [2.0, 0.5, 4.0] }]",
        );
    let config = RunConfig::from_toml(&text, "3-D HILL_AND_BOX").expect("the config");
    let problem = crate::problem::build_problem(&config.problem_spec()).expect("the problem");
    let scene = straight_scene(problem.as_ref());
    assert_eq!(scene.agents.dim, 3);
    assert_eq!((scene.agents.balls.len(), scene.agents.boxes.len()), (1, 1));
    let win = space::window(&scene);
    assert!(win[2].1 >= 4.0 && win[0].0 <= -2.5, "{win:?}");
    let png = temp_dir("space-shapes").join("space.png");
    write_figure(&scene, &png, Size::DEFAULT).expect("write");
    let (_, _, samples, pixels) = decode_png(&png);
    // A disc of radius 1 in each view (~ 3 · 1700 px) and the box's faces.
    let faces = count_near(&pixels, samples, hard_face(), 6);
    assert!(faces > 3000, "{faces} pixels of obstacle faces");
}

/// swarm1000's agents start on a grid: each gets the colour of its start column across the
/// direction of travel (x), its start's (y, z). The ten agents of a column share a colour,
/// the hundred columns have a hundred colours, columns side by side differ; no agent has the
/// shock's red.
#[test]
fn grid_agents_are_coloured_by_start_column() {
    let problem = crate::problem::tests::named("swarm1000");
    let agents = Agents::of(&problem).expect("swarm1000's layout");
    assert_eq!(agents.count, 1000);
    let columns = agents.columns.as_ref().expect("start columns of a grid");
    let x0: Vec<f64> = problem.initial_state().iter().map(|&v| v as f64).collect();
    let mut by_column: std::collections::BTreeMap<(i64, i64), Vec<usize>> = Default::default();
    for i in 0..agents.count {
        let p = agents.position(&x0, i);
        let key = ((p[1] * 1e3).round() as i64, (p[2] * 1e3).round() as i64);
        by_column.entry(key).or_default().push(i);
    }
    assert_eq!(by_column.len(), 100, "a 10 × 10 face");
    let colour = |i: usize| {
        let c = style::colour_of(&agents, i);
        [c.0 as i32, c.1 as i32, c.2 as i32]
    };
    let mut seen: Vec<([i32; 3], (i64, i64))> = Vec::new();
    for (key, members) in &by_column {
        assert_eq!(members.len(), 10, "column {key:?}");
        for &i in members {
            assert_eq!(colour(i), colour(members[0]), "column {key:?}, agent {i}");
            assert_eq!(columns[i], columns[members[0]], "column {key:?}, agent {i}");
        }
        let c = colour(members[0]);
        let dist =
            |a: &[i32; 3], b: &[i32; 3]| -> i32 { (0..3).map(|k| (a[k] - b[k]).abs()).sum() };
        assert!(
            dist(&c, &[213, 0, 0]) > 90,
            "column {key:?} looks like a shock"
        );
        for (other, at) in &seen {
            let d = dist(&c, other);
            assert!(d > 0, "columns {at:?} and {key:?} share a colour");
            // Neighbours on the grid (0.5 apart in y or z).
            let step = (at.0 - key.0).abs() + (at.1 - key.1).abs();
            assert!(step != 500 || d >= 20, "neighbours {at:?} and {key:?}: {d}");
        }
        seen.push((c, *key));
    }
}

/// Scenarios whose agents do not start on a grid keep their colours by agent: the swarm's
/// fifty, two agents, the corridor.
#[test]
fn other_scenarios_keep_their_colours_by_agent() {
    for name in ["swarm50", "swap2", "corridor", "midcross30"] {
        let problem = crate::problem::tests::named(name);
        let agents = Agents::of(&problem).expect("layout");
        assert!(agents.columns.is_none(), "{name}: start columns");
        for i in 0..agents.count {
            assert_eq!(
                style::colour_of(&agents, i),
                style::agent_colour(i, agents.count),
                "{name}, agent {i}"
            );
        }
        assert_eq!(style::crowd_scale(agents.count), 1.0, "{name}: the marks");
    }
}

/// A figure of 1,000 agents in space (straight paths, 11 grid times) is drawn in bounded
/// time; it shows the columns' colours.
#[test]
fn a_thousand_agents_plot_in_bounded_time() {
    let problem = crate::problem::tests::named("swarm1000");
    let scene = straight_scene(&problem);
    let png = temp_dir("swarm1000").join("swarm1000.png");
    let clock = std::time::Instant::now();
    write_figure(&scene, &png, Size::DEFAULT).expect("write");
    let elapsed = clock.elapsed().as_secs_f64();
    assert!(elapsed < 60.0, "{elapsed:.1} s for the figure");
    let (w, h, samples, pixels) = decode_png(&png);
    assert_eq!((w, h), (800, 800));
    // Paths of columns far apart in colour: a column of the first hue, dark and light.
    for (a, b) in [(0.0, 0.0), (0.0, 1.0), (1.0, 0.5)] {
        let c = style::column_colour([a, b]);
        // The paths' colour over white at the crowd's opacity, or the solid markers'.
        let alpha = 0.8 * style::crowd_scale(1000).sqrt();
        let over_white = [c.0, c.1, c.2].map(|v| (255.0 + alpha * (v as f64 - 255.0)) as u8);
        let near = count_near(&pixels, samples, over_white, 30)
            + count_near(&pixels, samples, [c.0, c.1, c.2], 30);
        assert!(near > 20, "column ({a}, {b}): {near} pixels");
    }
}
