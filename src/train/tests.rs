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
