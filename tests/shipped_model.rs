//! The model that ships in checkpoints/corridor/ meets the core issue's bar, and it was trained
//! with the shipped config.

use neural_oc::config::RunConfig;
use neural_oc::device::device_by_name;
use neural_oc::eval::evaluate;
use neural_oc::problem::build_problem;
use neural_oc::tensor_io::matrix;
use neural_oc::train::RunDir;

#[test]
fn the_shipped_corridor_model_reproduces_table_one() {
    let device = device_by_name("ndarray").unwrap();
    let run = RunDir::open(std::path::Path::new("checkpoints/corridor")).unwrap();
    assert_eq!(
        run.config,
        RunConfig::from_file("configs/corridor.toml".as_ref()).unwrap()
    );
    assert_eq!(run.state.iteration, run.config.train.iters);
    let problem = build_problem(&run.config.problem_spec()).unwrap();
    let x0 = matrix(problem.initial_state().to_vec(), 1, 4, &device);
    let report = evaluate(
        &run.best_model(&device).unwrap(),
        problem.as_ref(),
        x0,
        50,
        0.0,
    );
    // The paper: 62.19 (61.98, 0.21); its baseline 61.33.
    assert!(report.l_plus_g <= 62.5, "l+G = {}", report.l_plus_g);
    assert!(report.g <= 0.5, "G = {}", report.g);
    assert!(
        report.l_plus_g > 61.0,
        "below the baseline's optimum: l+G = {}",
        report.l_plus_g
    );
}
