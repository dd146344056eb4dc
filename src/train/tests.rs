use super::*;
use crate::train::collective::tests::on_ranks;

fn small(seed: u64) -> RunConfig {
    let mut c = RunConfig::default_corridor();
    c.model.width = 8;
    c.train.n_train = 128;
    c.train.nt = 4;
    c.train.nt_val = 4;
    c.train.val_freq = 2;
    c.train.iters = 4;
    c.train.seed = seed;
    c
}

fn bits(model: &ValueFn) -> Vec<u32> {
    model
        .params()
        .flat_map(|p| crate::tensor_io::values(p.val()))
        .map(f32::to_bits)
        .collect()
}

#[test]
fn ranks_keep_one_model_and_stop_together_when_one_holds_another() {
    // ndarray, not burn's default device (wgpu in a build with that feature, as CI's is).
    let device = crate::device::device_by_name("ndarray").expect("ndarray is compiled in");
    // The same run on both ranks: after validations and steps, one model, bit for bit.
    let models = on_ranks(2, |ranks| {
        let mut trainer = Trainer::new(small(5), &device)
            .expect("a trainer")
            .with_ranks(Box::new(ranks.handle()));
        assert_eq!(trainer.rank(), ranks.rank());
        for _ in 0..4 {
            trainer.step().expect("a step");
        }
        (bits(&trainer.model()), trainer.best_val())
    });
    assert_eq!(models[0], models[1]);
    // Rank 1 started from other parameters: the first validation stops both ranks.
    let outcomes = on_ranks(2, |ranks| {
        let seed = if ranks.rank() == 0 { 5 } else { 6 };
        let mut trainer = Trainer::new(small(seed), &device)
            .expect("a trainer")
            .with_ranks(Box::new(ranks.handle()));
        trainer.step().expect("no validation in the first step");
        trainer.step()
    });
    for outcome in outcomes {
        match outcome {
            Err(Error::Diverged {
                iteration,
                what,
                value,
                ..
            }) => {
                assert_eq!(iteration, 2);
                assert!(what.contains("differ from rank 0"), "{what}");
                assert_eq!(value, 1.0);
            }
            other => panic!(
                "expected the ranks to disagree, got {:?}",
                other.map(|r| r.iteration)
            ),
        }
    }
}

/// `[model] init = "straight"`: b is the line from x₀ to y (bₓ = x₀ − y, b_t = ½|x₀ − y|² for
/// the corridor's unit weights), every other parameter is the reference's of the same seed,
/// and the untrained Φ already ends near the target where the reference start leaves the
/// agents at x₀. Dynamics other than ż = u are refused, naming the key and the values.
#[test]
fn a_straight_start_sets_the_linear_term_to_the_line_and_refuses_other_dynamics() {
    use crate::config::ModelInit;
    let device = crate::device::device_by_name("ndarray").expect("ndarray is compiled in");
    let mut straight = small(3);
    straight.model.init = ModelInit::Straight;
    let problem = build_problem(&straight.problem_spec()).expect("the corridor");
    let (x0, y) = (problem.initial_state().to_vec(), problem.target().to_vec());
    let d = x0.len();
    let started = Trainer::new(straight, &device).expect("a trainer").model();
    let reference = Trainer::new(small(3), &device).expect("a trainer").model();
    let b = crate::tensor_io::values(started.b.val());
    let half_sq: f64 = x0
        .iter()
        .zip(&y)
        .map(|(a, t)| 0.5 * ((a - t) as f64).powi(2))
        .sum();
    for k in 0..d {
        assert_eq!(b[k], x0[k] - y[k], "b_x[{k}]");
    }
    assert!(
        ((b[d] as f64) - half_sq).abs() < 1e-6 * half_sq,
        "b_t {} vs {half_sq}",
        b[d]
    );
    let others = |m: &ValueFn| {
        let mut m = m.clone();
        m.b = burn::module::Param::from_tensor(crate::tensor_io::matrix(
            vec![0.0; d + 1],
            1,
            d + 1,
            &device,
        ));
        bits(&m)
    };
    assert_eq!(others(&started), others(&reference), "only b differs");
    let x = crate::tensor_io::matrix(x0.clone(), 1, d, &device);
    let g_straight = crate::eval::evaluate(&started, problem.as_ref(), x.clone(), 20, 0.0).g;
    let g_reference = crate::eval::evaluate(&reference, problem.as_ref(), x, 20, 0.0).g;
    assert!(
        g_straight < 0.1 * g_reference,
        "the straight start ends near y: G {g_straight} against {g_reference}"
    );
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/double-integrators.toml");
    let mut second_order = RunConfig::from_file(&path).expect("the shipped config");
    second_order.model.init = ModelInit::Straight;
    let err = Trainer::new(second_order, &device)
        .err()
        .expect("refused")
        .to_string();
    assert!(
        err.contains("model.init") && err.contains("`reference`") && err.contains("`straight`"),
        "{err}"
    );
}
