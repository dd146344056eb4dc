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
