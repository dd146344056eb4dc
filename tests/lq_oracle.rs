//! The whole method against the LQ problem's closed-form value function (STYLE §1's oracle):
//! f = u, L = ½|u|², G = (α/2)|x − y|²  ⇒  Φ(x, t) = α|x − y|² / (2(1 + α(1 − t))), and the
//! optimal cost from x₀ is α|x₀ − y|² / (2(1 + α)).

use neural_oc::config::RunConfig;
use neural_oc::device::device_by_name;
use neural_oc::eval::evaluate;
use neural_oc::problem::{LinearQuadratic, Mode, Problem};
use neural_oc::rollout::{RolloutOptions, rollout, space_time};
use neural_oc::tensor_io::{matrix, values};
use neural_oc::train::Trainer;

const CONFIG: &str = r#"
[problem]
name = "lq"
dim = 2
alpha = [10.0, 0.0, 0.0]
beta = [0.1, 0.1, 0.1]

[model]
width = 16
depth = 2

[train]
iters = 800
n_train = 256
nt = 10
nt_val = 10
lr = 0.02
lr_decay = 0.1
lr_freq = 500
sample_freq = 50
val_freq = 25
seed = 3
"#;

#[test]
fn training_on_lq_reaches_the_closed_form_optimum() {
    let device = device_by_name("ndarray").unwrap();
    let config = RunConfig::from_toml(CONFIG, "lq test config").unwrap();
    let mut trainer = Trainer::new(config.clone(), &device).unwrap();
    trainer.run(&mut []).unwrap();
    let model = trainer.best_model().clone();
    let problem = LinearQuadratic::new(2, config.problem_spec().multipliers());
    let alpha = 10.0f64;

    for x0 in [[-1.0f32, -1.0], [-0.5, -1.5], [-1.4, -0.7], [-0.8, -1.2]] {
        let optimum: f64 = problem.exact_value(&x0, 0.0);
        let states = matrix(x0.to_vec(), 1, 2, &device);
        let report = evaluate(&model, &problem, states.clone(), 50, 0.0);
        let gap = (report.l_plus_g - optimum) / optimum;
        assert!(
            gap.abs() < 0.01,
            "from {x0:?}: rollout cost {} vs optimum {optimum} ({:.2} %)",
            report.l_plus_g,
            100.0 * gap
        );
        assert!(
            report.l_plus_g >= optimum * (1.0 - 1e-3),
            "below the optimum: impossible"
        );

        // Φ along the trajectory against the closed form.
        let out = rollout(
            &model,
            &problem,
            states,
            RolloutOptions::new(10, Mode::Eval).recording(),
        );
        let tr = out.trajectory.unwrap();
        for (&t, z) in tr.times.iter().zip(&tr.states) {
            let z = values(z.clone());
            let phi =
                values(model.value(space_time(matrix(z.clone(), 1, 2, &device), t)))[0] as f64;
            let exact = problem.exact_value(&z, t);
            let scale = exact.max(alpha * 0.05);
            assert!(
                (phi - exact).abs() / scale < 0.05,
                "Φ({z:?}, {t}) = {phi}, closed form {exact}"
            );
        }
    }
    let _ = problem.state_dim();
}
