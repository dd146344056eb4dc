//! Training, checkpoints and resume on small configs.

mod common;
use common::temp_dir;

use burn::tensor::Device;
use neural_oc::config::RunConfig;
use neural_oc::device::device_by_name;
use neural_oc::error::Error;
use neural_oc::interop::ReferenceModel;
use neural_oc::train::checkpoint::{load_model, save_config, save_model};
use neural_oc::train::{RunDir, Trainer};

fn device() -> Device {
    device_by_name("ndarray").unwrap()
}

/// A small corridor config: fast, but the same code path as the real one.
fn small_config(iters: usize) -> RunConfig {
    let mut c = RunConfig::default_corridor();
    c.model.width = 8;
    c.train.iters = iters;
    c.train.n_train = 64;
    c.train.nt = 4;
    c.train.nt_val = 4;
    c.train.lr_freq = 6;
    c.train.sample_freq = 4;
    c.train.val_freq = 3;
    c.train.checkpoint_freq = 5;
    c.train.seed = 11;
    // The schedule and its resume are tested here; tests/certify.rs tests the certify phase.
    c.train.certify = neural_oc::config::Certify::Off;
    c
}

fn parameters(model: &neural_oc::value_fn::ValueFn) -> Vec<(String, Vec<f32>)> {
    ReferenceModel::from_value_fn(model)
        .into_iter()
        .map(|(k, t)| (k, t.values))
        .collect()
}

#[test]
fn a_short_run_lowers_the_loss() {
    let mut trainer = Trainer::new(small_config(40), &device()).unwrap();
    let first = trainer.step().unwrap().train.loss;
    trainer.run(&mut []).unwrap();
    let last = trainer.validate(4).loss;
    assert!(last < 0.7 * first, "loss {first} → {last}");
}

#[test]
fn a_checkpoint_round_trip_restores_the_parameters_bit_for_bit() {
    let dir = temp_dir("roundtrip");
    let trainer = Trainer::new(small_config(1), &device()).unwrap();
    let model = trainer.model();
    let path = dir.join("m.bpk");
    save_model(&model, &path).unwrap();
    let blank = small_config(1).value_fn_config(4).init(999, &device());
    let loaded = load_model(blank, &path).unwrap();
    assert_eq!(parameters(&model), parameters(&loaded));
}

#[test]
fn resuming_continues_exactly_where_the_run_stopped() {
    // 10 iterations in one go against 5 + resume for 5: the schedule crosses a batch redraw
    // (every 4), a validation (every 3) and an LR decay with reset to the best (every 6).
    let whole_dir = temp_dir("whole");
    let config = small_config(10);
    save_config(&config, &whole_dir).unwrap();
    let mut whole = Trainer::new(config.clone(), &device()).unwrap();
    whole.run(&mut []).unwrap();

    let split_dir = temp_dir("split");
    let mut half = config.clone();
    half.train.iters = 5;
    save_config(&half, &split_dir).unwrap();
    let mut first = Trainer::new(half, &device()).unwrap();
    first.run(&mut []).unwrap();
    first.save_checkpoint(&split_dir).unwrap();
    drop(first);
    let mut second = Trainer::resume(&split_dir, Some(10), &device()).unwrap();
    assert_eq!(second.iteration(), 5);
    second.run(&mut []).unwrap();

    assert_eq!(parameters(&whole.model()), parameters(&second.model()));
    assert_eq!(
        parameters(whole.best_model()),
        parameters(second.best_model())
    );
    assert_eq!(whole.best_val().to_bits(), second.best_val().to_bits());
}

#[test]
fn a_refinement_phase_trains_on_its_batch_at_its_rate_and_resumes_exactly() {
    // From iteration 7: 96 samples per batch (the batch is redrawn at once, between the redraws
    // every 4) at a fixed rate; iteration 12 is a decay point of the schedule (every 6), which
    // the phase ignores. Against one run of 14 iterations, runs stopped before and inside the
    // phase and resumed continue bit for bit.
    let mut config = small_config(14);
    config.train.refine = Some(neural_oc::config::RefineSection {
        iter: 7,
        n_train: Some(96),
        lr: Some(3e-3),
    });
    let mut whole = Trainer::new(config.clone(), &device()).unwrap();
    for itr in 1..=14 {
        let report = whole.step().unwrap();
        let (rows, lr) = if itr < 7 {
            (64, None)
        } else {
            (96, Some(3e-3))
        };
        assert_eq!(whole.batch_size(), Some(rows), "iteration {itr}");
        if let Some(lr) = lr {
            assert_eq!(report.lr, lr, "iteration {itr}");
        } else {
            assert!(
                report.lr >= 1e-3,
                "iteration {itr}: the schedule's rate, got {}",
                report.lr
            );
        }
    }
    for stop in [5, 9] {
        let dir = temp_dir(&format!("refine-{stop}"));
        let mut half = config.clone();
        half.train.iters = stop;
        save_config(&half, &dir).unwrap();
        let mut first = Trainer::new(half, &device()).unwrap();
        first.run(&mut []).unwrap();
        first.save_checkpoint(&dir).unwrap();
        drop(first);
        let mut second = Trainer::resume(&dir, Some(14), &device()).unwrap();
        second.run(&mut []).unwrap();
        assert_eq!(
            parameters(&whole.model()),
            parameters(&second.model()),
            "stopped at {stop}"
        );
        assert_eq!(whole.best_val().to_bits(), second.best_val().to_bits());
    }
}

#[test]
fn a_checkpoint_of_another_shape_or_a_corrupt_one_is_a_clear_error() {
    let dir = temp_dir("mismatch");
    let config = small_config(1);
    save_config(&config, &dir).unwrap();
    Trainer::new(config.clone(), &device())
        .unwrap()
        .save_checkpoint(&dir)
        .unwrap();
    let run = RunDir::open(&dir).unwrap();
    let wider = RunConfig {
        model: neural_oc::config::ModelSection {
            width: 16,
            depth: 2,
            init: Default::default(),
        },
        ..config.clone()
    };
    let err = load_model(
        wider.value_fn_config(4).init(0, &device()),
        &run.file("best.bpk"),
    )
    .unwrap_err()
    .to_string();
    assert!(
        err.contains("best.bpk") && err.contains("do not fit"),
        "{err}"
    );

    std::fs::write(run.file("best.bpk"), b"not a checkpoint").unwrap();
    let err = run.best_model(&device()).unwrap_err().to_string();
    assert!(
        err.contains("best.bpk") && err.contains("not a readable"),
        "{err}"
    );
}

#[test]
fn a_nan_stops_training_and_keeps_the_last_good_checkpoint() {
    let dir = temp_dir("nan");
    let config = small_config(20);
    save_config(&config, &dir).unwrap();
    let mut trainer = Trainer::new(config.clone(), &device()).unwrap();
    trainer.step().unwrap();
    trainer.save_checkpoint(&dir).unwrap();
    let state_before = std::fs::read_to_string(dir.join("state.json")).unwrap();
    let good = parameters(&RunDir::open(&dir).unwrap().best_model(&device()).unwrap());

    // Poison the parameters: every later loss is NaN.
    let mut tensors = ReferenceModel::from_value_fn(&trainer.model());
    for t in tensors.values_mut() {
        t.values.iter_mut().for_each(|v| *v = f32::NAN);
    }
    let poisoned = ReferenceModel {
        source: "poison".into(),
        tensors,
        settings: Default::default(),
        unused: Default::default(),
    };
    // The importer refuses such weights; build Φ from them by hand, as a diverged run would.
    assert!(
        poisoned
            .to_value_fn(config.value_fn_config(4), &device())
            .is_err()
    );
    let mut bad = Trainer::new(config.clone(), &device()).unwrap();
    let nan_model = {
        let mut m = bad.model();
        m.c = burn::module::Param::from_tensor(m.c.val().mul_scalar(f32::NAN));
        m
    };
    bad = Trainer::from_model(config, nan_model, &device()).unwrap();

    // Writing a checkpoint from these parameters into the run is refused, and the run's
    // committed checkpoint is untouched.
    match bad.save_checkpoint(&dir) {
        Err(Error::Diverged { what, .. }) => assert!(what.contains("non-finite"), "{what}"),
        other => panic!("expected Diverged, got {other:?}"),
    }
    // Training them stops at the first iteration, with the checkpointer writing every one.
    let mut observers: Vec<Box<dyn neural_oc::train::Observer>> =
        vec![Box::new(neural_oc::train::Checkpointer {
            dir: dir.clone(),
            freq: 1,
        })];
    match bad.run(&mut observers) {
        Err(Error::Diverged {
            iteration, value, ..
        }) => {
            assert_eq!(iteration, 1);
            assert!(value.is_nan());
        }
        other => panic!("expected Diverged, got {other:?}"),
    }
    assert_eq!(
        std::fs::read_to_string(dir.join("state.json")).unwrap(),
        state_before
    );
    let kept = RunDir::open(&dir).unwrap().best_model(&device()).unwrap();
    assert_eq!(parameters(&kept), good);
    assert!(good.iter().all(|(_, v)| v.iter().all(|x| x.is_finite())));
}

#[test]
fn a_nan_validation_loss_stops_training_before_any_checkpoint() {
    // lr = 1000: the first step is finite, the parameters it makes are not usable.
    let dir = temp_dir("nan-val");
    let mut config = small_config(20);
    config.train.lr = 1000.0;
    config.train.val_freq = 1;
    save_config(&config, &dir).unwrap();
    let mut trainer = Trainer::new(config, &device()).unwrap();
    let mut observers: Vec<Box<dyn neural_oc::train::Observer>> =
        vec![Box::new(neural_oc::train::Checkpointer {
            dir: dir.clone(),
            freq: 1,
        })];
    match trainer.run(&mut observers) {
        Err(Error::Diverged {
            iteration, what, ..
        }) => {
            assert_eq!(iteration, 1);
            assert!(what.contains("validation"), "{what}");
        }
        other => panic!("expected Diverged, got {other:?}"),
    }
    assert!(!dir.join("state.json").exists());
}
