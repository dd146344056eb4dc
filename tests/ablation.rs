//! The penalizer study on a tiny config: runs, skips what finished, writes its figure and table.

use neural_oc::config::RunConfig;
use neural_oc::device::device_by_name;
use neural_oc::experiments::ablation::{
    StudyOptions, VARIANTS, read_study, run_dir, run_study, study_table, variant, variant_config,
};
use neural_oc::plot::ablation::write_study_figure;

fn tiny() -> RunConfig {
    let mut c = RunConfig::default_corridor();
    c.model.width = 8;
    c.train.iters = 6;
    c.train.n_train = 32;
    c.train.nt = 3;
    c.train.nt_val = 3;
    c.train.val_freq = 2;
    c.train.lr_freq = 4;
    c.train.sample_freq = 3;
    c.train.checkpoint_freq = 3;
    c
}

#[test]
fn each_variant_differs_only_in_the_multipliers_it_claims() {
    let base = RunConfig::default_corridor();
    let [b1, b2, b3] = base.problem.beta.unwrap();
    let expect = [
        ("none", [0.0, 0.0, 0.0], 0.0),
        ("hjt", [b1, 0.0, 0.0], 0.0),
        ("hjfin", [0.0, b2, 0.0], 0.0),
        ("hjgrad", [0.0, 0.0, b3], 0.0),
        ("all", [b1, b2, b3], 0.0),
        ("none-wd", [0.0, 0.0, 0.0], 1e-3),
    ];
    assert_eq!(VARIANTS.len(), expect.len());
    for (name, beta, wd) in expect {
        let c = variant_config(&base, &variant(name).unwrap(), 7, 1e-3);
        assert_eq!(c.problem.beta, Some(beta), "{name}");
        assert_eq!(c.train.weight_decay, wd, "{name}");
        assert_eq!(c.train.seed, 7, "{name}");
        // Everything else is the base config's.
        let mut same = c.clone();
        same.problem.beta = base.problem.beta;
        same.train.weight_decay = base.train.weight_decay;
        same.train.seed = base.train.seed;
        assert_eq!(same, base, "{name} changes more than its multipliers");
    }
    assert!(variant("hjx").unwrap_err().to_string().contains("hjgrad"));
}

#[test]
fn a_tiny_study_writes_its_table_and_figure_and_skips_finished_runs() {
    let out = std::env::temp_dir().join(format!("neural-oc-ablation-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let device = device_by_name("ndarray").unwrap();
    let options = StudyOptions {
        variants: vec![variant("none").unwrap(), variant("all").unwrap()],
        seeds: 1,
        jobs: 2,
        weight_decay: 1e-3,
    };
    let base = tiny();
    run_study(&base, &out, &options, &device, &|_| {}).unwrap();
    let curves = read_study(&out, &options, base.train.seed).unwrap();
    assert_eq!(curves.len(), 2);
    assert_eq!(
        curves[0].1[0]
            .iter()
            .map(|p| p.iteration)
            .collect::<Vec<_>>(),
        vec![2, 4, 6]
    );
    let table = study_table(&curves);
    assert!(
        table.contains("| no penalizer |") && table.contains("| all three |"),
        "{table}"
    );

    // A second run finds everything finished and trains nothing.
    let seen = std::sync::Mutex::new(Vec::new());
    run_study(&base, &out, &options, &device, &|line| {
        seen.lock().unwrap().push(line.to_string())
    })
    .unwrap();
    let seen = seen.into_inner().unwrap();
    assert!(
        seen.iter().all(|l| l.ends_with("finished, skipped")),
        "{seen:?}"
    );
    assert!(
        run_dir(&out, &options.variants[0], base.train.seed)
            .join("state.json")
            .is_file()
    );

    write_study_figure(&curves, &out.join("ablation"), 700, 300).unwrap();
    let png = std::fs::read(out.join("ablation.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    assert_eq!(u32::from_be_bytes(png[16..20].try_into().unwrap()), 700);
    assert_eq!(u32::from_be_bytes(png[20..24].try_into().unwrap()), 300);
    let svg = std::fs::read_to_string(out.join("ablation.svg")).unwrap();
    assert!(svg.contains("width=\"700\"") && svg.contains("height=\"300\""));
}
