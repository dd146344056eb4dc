//! The quadcopter figure: the body frame is the dynamics' frame, and a rollout of a fresh Φ on
//! `singlequad` draws as SVG, PNG and GIF with its controls panel.

use super::*;
use crate::problem::dynamics::quadcopter::Quadcopter;
use crate::problem::named_problem;
use crate::value_fn::ValueFnConfig;

#[test]
fn body_frame_is_a_rotation_whose_third_axis_is_the_thrust_axis() {
    for angles in [[0.0, 0.0, 0.0], [0.3, -0.7, 1.1], [2.0, 0.4, -2.5]] {
        let r = body_axes(&angles);
        for i in 0..3 {
            for j in 0..3 {
                let dot: f64 = (0..3).map(|k| r[i][k] * r[j][k]).sum();
                let want = if i == j { 1.0 } else { 0.0 };
                assert!((dot - want).abs() < 1e-12, "axes {i}·{j} = {dot}");
            }
        }
        // Right-handed: x × y = z.
        let [x, y, z] = r;
        let cross = [
            x[1] * y[2] - x[2] * y[1],
            x[2] * y[0] - x[0] * y[2],
            x[0] * y[1] - x[1] * y[0],
        ];
        let f = Quadcopter::thrust_axis(&angles.map(|a| a as f32));
        for k in 0..3 {
            assert!((cross[k] - z[k]).abs() < 1e-12);
            assert!((z[k] - f[k] as f64).abs() < 1e-6, "{z:?} vs {f:?}");
        }
    }
}

#[test]
fn a_singlequad_rollout_draws_in_every_format() {
    let device = crate::device::device_by_name("ndarray").expect("ndarray");
    let problem = named_problem("singlequad").expect("singlequad");
    let value_fn = ValueFnConfig {
        d: 12,
        m: 8,
        n_th: 2,
    }
    .init(1, &device);
    let scene = super::super::rollout_scene(
        &value_fn,
        problem.as_ref(),
        problem.initial_state(),
        8,
        None,
        &device,
    )
    .expect("a scene");
    assert!(is_quadcopter(&scene));
    let controls = scene.controls.as_ref().expect("the controls are kept");
    assert_eq!((controls.times.len(), controls.values[0].len()), (9, 4));
    let dir = std::env::temp_dir().join(format!("neural-oc-quad-plot-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let size = super::super::Size {
        width: 400,
        height: 400,
    };
    for ext in ["svg", "png", "gif"] {
        let path = dir.join(format!("quad.{ext}"));
        super::super::write_figure(&scene, &path, size).expect("draws");
        let bytes = std::fs::read(&path).expect("written");
        assert!(bytes.len() > 1000, "{ext}: {} bytes", bytes.len());
    }
    let svg = std::fs::read_to_string(dir.join("quad.svg")).expect("svg");
    assert!(
        svg.contains("thrust u and torques"),
        "the controls panel is drawn"
    );
    assert!(svg.contains("side view"), "the three views are drawn");
    std::fs::remove_dir_all(&dir).ok();
}

/// quad4's column (a box infinite in z) is drawn in every panel of the quadcopters' figure, and
/// the legend names it; singlequad, without hard obstacles, has no obstacle face.
#[test]
fn quadcopter_figures_draw_their_hard_obstacles() {
    let device = crate::device::device_by_name("ndarray").expect("ndarray");
    let dir = std::env::temp_dir().join(format!("neural-oc-quad-hard-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let face = {
        let f = style::OBSTACLE_FACE;
        [f.0, f.1, f.2].map(|c| (255.0 + 0.45 * (c as f64 - 255.0)).round() as i32)
    };
    let mut faces = Vec::new();
    for name in ["quad4", "singlequad"] {
        let problem = named_problem(name).expect("shipped");
        let d = problem.state_dim();
        let value_fn = ValueFnConfig { d, m: 8, n_th: 2 }.init(1, &device);
        let x0 = problem.initial_state();
        let scene = super::super::rollout_scene(&value_fn, problem.as_ref(), x0, 4, None, &device)
            .expect("a scene");
        assert!(is_quadcopter(&scene));
        let path = dir.join(format!("{name}.png"));
        let size = super::super::Size {
            width: 600,
            height: 600,
        };
        super::super::write_figure(&scene, &path, size).expect("draws");
        let file = std::fs::File::open(&path).expect("png");
        let mut reader = png::Decoder::new(std::io::BufReader::new(file))
            .read_info()
            .expect("png header");
        let mut pixels = vec![0; reader.output_buffer_size()];
        let info = reader.next_frame(&mut pixels).expect("png frame");
        let samples = info.color_type.samples();
        let near = pixels[..info.buffer_size()]
            .chunks_exact(samples)
            .filter(|p| (0..3).all(|c| (p[c] as i32 - face[c]).abs() <= 6))
            .count();
        faces.push(near);
        let svg = dir.join(format!("{name}.svg"));
        super::super::write_figure(&scene, &svg, size).expect("draws");
        let text = std::fs::read_to_string(&svg).expect("svg");
        let legend = text.contains(">\nobstacle\n</text>");
        assert_eq!(legend, name == "quad4", "{name}: the legend");
    }
    assert!(
        faces[0] > 300,
        "quad4: {} pixels of the column's faces",
        faces[0]
    );
    assert!(
        faces[1] < 50,
        "singlequad: {} pixels of obstacle faces",
        faces[1]
    );
    std::fs::remove_dir_all(&dir).ok();
}
