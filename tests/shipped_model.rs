//! The models that ship in checkpoints/ (corridor, swarm50, singlequad, quad4, swarm1000, …) meet their
//! issues' bars, and each was trained with its shipped config.

use neural_oc::config::RunConfig;
use neural_oc::device::device_by_name;
use neural_oc::eval::{EvalReport, evaluate};
use neural_oc::experiments::certificate::{Certificate, certify};
use neural_oc::tensor_io::matrix;
use neural_oc::train::RunDir;

/// Opens `checkpoints/NAME`, checks that it is a finished run of `configs/CONFIG.toml`, and
/// evaluates its best model from the problem's x₀ with `nt` RK4 steps; also returns the
/// collision certificate of that path (`None` for a problem without agents).
fn shipped(name: &str, config: &str, nt: usize) -> (EvalReport, Option<Certificate>) {
    let device = device_by_name("ndarray").unwrap();
    let run = RunDir::open(std::path::Path::new(&format!("checkpoints/{name}"))).unwrap();
    assert_eq!(
        run.config,
        RunConfig::from_file(format!("configs/{config}.toml").as_ref()).unwrap(),
        "checkpoints/{name} was trained with configs/{config}.toml"
    );
    match &run.state.certify {
        None => assert_eq!(run.state.iteration, run.config.train.iters),
        Some(phase) => {
            assert_eq!(phase.schedule_iters, run.config.train.iters);
            assert!(
                !phase.pending(),
                "checkpoints/{name}: the certify phase ended"
            );
        }
    }
    let problem = run.problem().unwrap();
    let x0 = problem.initial_state().to_vec();
    let x0 = matrix(x0.clone(), 1, x0.len(), &device);
    let model = run.best_model(&device).unwrap();
    let report = evaluate(&model, problem.as_ref(), x0.clone(), nt, 0.0);
    (report, certify(&model, problem.as_ref(), x0, nt, 0.0))
}

#[test]
fn the_shipped_corridor_model_reproduces_table_one() {
    let (report, _) = shipped("corridor", "corridor", 50);
    // The paper: 62.19 (61.98, 0.21); its baseline 61.33.
    assert!(report.l_plus_g <= 62.5, "l+G = {}", report.l_plus_g);
    assert!(report.g <= 0.5, "G = {}", report.g);
    assert!(
        report.l_plus_g > 61.0,
        "below the baseline's optimum: l+G = {}",
        report.l_plus_g
    );
}

#[test]
fn the_shipped_swarm_model_flies_without_collisions() {
    let (report, _) = shipped("swarm50", "swarm50-cpu", 80);
    // Exactly 0: no agent inside a box and no pair closer than 2r at any evaluated time.
    assert_eq!(report.q, 0.0, "∫Q");
    assert_eq!(report.w, 0.0, "∫W");
    // The authors' model: 1596.9; the bar for our CPU recipe (issue 15; README, "The swarm on
    // a CPU"): 1620. The shipped model gives 1511.9; far below would mean a broken evaluation.
    assert!(report.l_plus_g <= 1620.0, "l+G = {}", report.l_plus_g);
    assert!(report.l_plus_g > 1400.0, "l+G = {}", report.l_plus_g);
}

#[test]
fn the_shipped_quadcopter_model_is_within_five_percent_of_the_reference() {
    let (report, _) = shipped("singlequad", "singlequad-cpu", 50);
    // The authors' model: 2184.9154; the bar is 5 % above it. Far below the authors'
    // model and the baseline (2182.76) would mean a broken evaluation, not a better model.
    assert!(report.l_plus_g <= 2294.0, "l+G = {}", report.l_plus_g);
    assert!(report.l_plus_g > 2000.0, "l+G = {}", report.l_plus_g);
}

/// Collision-free by the certificate (no pair closer than 2r and no centre inside a hard
/// obstacle at any of 10 points per RK4 step) and by the grid's integrals (∫Q = ∫W = 0).
fn assert_collision_free(report: &EvalReport, cert: Option<Certificate>) {
    let cert = cert.expect("a multi-agent certificate");
    let closest = cert.min_pair_distance_over_2r.expect("pairs of agents");
    assert!(closest > 1.0, "closest pair at {closest} · 2r");
    assert_eq!(cert.max_obstacle_penetration, 0.0, "penetration");
    assert_eq!(report.q, 0.0, "∫Q");
    assert_eq!(report.w, 0.0, "∫W");
}

#[test]
fn the_shipped_quad4_model_crosses_without_collisions() {
    let (report, cert) = shipped("quad4", "quad4", 50);
    // On the quadcopters' positions, around the column.
    assert_collision_free(&report, cert);
    // README, "The quadcopter": the shipped model gives 9047.5 (8986.6 before its certify
    // phase); a broken one lands far above, and far below only if it skipped part of the cost.
    assert!(
        (9000.0..=9095.0).contains(&report.l_plus_g),
        "l+G = {}",
        report.l_plus_g
    );
}

#[test]
fn the_shipped_double_integrators_cross_without_collisions() {
    // Your own dynamics (issue 24): four double integrators with drag written in the config.
    let (report, cert) = shipped("double-integrators", "double-integrators", 50);
    assert_collision_free(&report, cert);
    // README, "Your own dynamics": the shipped model gives 503.76.
    assert!(report.l_plus_g <= 520.0, "l+G = {}", report.l_plus_g);
    assert!(report.l_plus_g > 400.0, "l+G = {}", report.l_plus_g);
}

/// The bounds of the shipped unicycles' controls: |acc| ≤ 16, |ω| ≤ 2.5 (configs/unicycles.toml).
const UNICYCLE_BOUNDS: [[f32; 2]; 2] = [[-16.0, 16.0], [-2.5, 2.5]];

#[test]
fn the_shipped_unicycles_pass_the_gap_without_collisions() {
    // Your own dynamics with control bounds (issue 24): three unicycles close up through a gap.
    let (report, cert) = shipped("unicycles", "unicycles", 50);
    assert_collision_free(&report, cert);
    // The bounded baseline from the network's own controls (projected L-BFGS in the box, 50
    // Euler steps): `neural-oc baseline --checkpoint checkpoints/unicycles --warm-start` gives
    // UNICYCLE_BASELINE (README, "Your own dynamics"; it takes about ten seconds, too long for
    // here). The bar: the network within 3 % above it. Far below it would mean a
    // broken evaluation, not a better controller.
    assert!(
        report.l_plus_g <= 1.03 * UNICYCLE_BASELINE,
        "l+G = {} is more than 3 % above the bounded baseline's {UNICYCLE_BASELINE}",
        report.l_plus_g
    );
    assert!(
        report.l_plus_g > 0.97 * UNICYCLE_BASELINE,
        "l+G = {}",
        report.l_plus_g
    );
}

/// ℓ + G of the bounded baseline on the shipped unicycles (see the test above).
const UNICYCLE_BASELINE: f64 = 166.19;

#[test]
fn the_shipped_unicycles_keep_their_bounds_everywhere_on_the_path() {
    use neural_oc::controller::Controller;
    use neural_oc::problem::Mode;
    use neural_oc::rollout::{RolloutOptions, rollout};
    use neural_oc::tensor_io::values;

    let device = device_by_name("ndarray").unwrap();
    let dir = std::path::Path::new("checkpoints/unicycles");
    let run = RunDir::open(dir).unwrap();
    let problem = run.problem().unwrap();
    assert_eq!(
        problem.system().control_bounds().expect("bounded").to_vec(),
        UNICYCLE_BOUNDS.repeat(3),
        "the bounds of configs/unicycles.toml"
    );
    let model = run.best_model(&device).unwrap();
    let x0 = problem.initial_state().to_vec();
    // Each control within its bounds; returns how many sit on one (the bounds are active).
    let check = |u: &[f32], what: &str| -> usize {
        let mut on_bound = 0;
        for (i, &v) in u.iter().enumerate() {
            let [lo, hi] = UNICYCLE_BOUNDS[i % 2];
            assert!(
                v >= lo && v <= hi,
                "{what}: u[{i}] = {v} outside [{lo}, {hi}]"
            );
            on_bound += usize::from(v == lo || v == hi);
        }
        on_bound
    };
    // The tensor rollout of eval (n_t = 50), every grid point.
    let out = rollout(
        &model,
        problem.as_ref(),
        matrix(x0.clone(), 1, x0.len(), &device),
        RolloutOptions::new(50, Mode::Eval).recording(),
    );
    let mut tensor_on_bound = 0;
    for u in out.trajectory.expect("recorded").controls {
        tensor_on_bound += check(&values(u), "rollout");
    }
    // The real-time controller's closed loop, every RK4 stage of 1000 steps.
    let mut controller = Controller::new(&model, problem.as_ref()).unwrap();
    let mut x = x0.clone();
    let (mut stages, mut on_bound) = (0, [0usize; 2]);
    for k in 0..1000 {
        controller.step_recorded(k as f32 * 1e-3, &mut x, 1e-3, |stage| {
            stages += 1;
            for (j, v) in stage.u.iter().enumerate() {
                let [lo, hi] = UNICYCLE_BOUNDS[j % 2];
                assert!(
                    *v >= lo && *v <= hi,
                    "controller: u[{j}] = {v} outside [{lo}, {hi}]"
                );
                on_bound[j % 2] += usize::from(*v == lo || *v == hi);
            }
        });
    }
    assert_eq!(stages, 4000);
    // Both bounds are active somewhere on the path: the test tests something.
    assert!(tensor_on_bound > 0, "no control of the rollout on a bound");
    assert!(on_bound[0] > 0, "the acceleration never reached its bound");
    assert!(on_bound[1] > 0, "the turn rate never reached its bound");
}

#[test]
fn the_shipped_thousand_agents_cross_the_wall_without_collisions_onto_their_targets() {
    let (report, cert) = shipped("swarm1000", "swarm1000-cpu", 50);
    // Issue 28: from x₀ at n_t = 50, no pair closer than 2r, no centre in the wall, ∫Q = ∫W = 0,
    // and every one of the 1000 agents ends within 2r of its target.
    assert_collision_free(&report, cert);
    let cert = cert.expect("a multi-agent certificate");
    let farthest = cert.max_target_distance_over_2r.expect("the path's end");
    assert!(
        farthest < 1.0,
        "an agent ends {farthest} · 2r from its target"
    );
    // Without the wall the optimum is the straight line stopped at α₁/(1 + α₁) of the way:
    // 1000 · ½ · 12² · 300/301 = 71760.8; the detours through the openings add a little.
    assert!(
        report.l_plus_g > 71760.0 && report.l_plus_g < 72500.0,
        "l+G = {}",
        report.l_plus_g
    );
}
