//! `neural-oc ablation`: the penalizer study.

use super::AblationArgs;
use crate::config::RunConfig;
use crate::device::device_by_name;
use crate::error::{Error, Result};
use crate::experiments::ablation::{
    StudyOptions, VARIANTS, read_study, run_study_until, study_table, variant,
};
use crate::plot::ablation::write_study_figure;
use crate::train::Interrupt;
use crate::train::checkpoint::{create_dir, write_atomic};

pub fn run(args: AblationArgs) -> Result<()> {
    let device = device_by_name(&args.device)?;
    let mut base = match &args.config {
        Some(path) => RunConfig::from_file(path)?,
        None => RunConfig::default_corridor(),
    };
    if let Some(n) = args.iters {
        base.train.iters = n;
    }
    base.resolve("command line")?;
    if args.seeds == 0 || args.jobs == 0 {
        return Err(Error::Invalid(
            "--seeds and --jobs must be at least 1".into(),
        ));
    }
    if !(args.weight_decay.is_finite() && args.weight_decay > 0.0) {
        return Err(Error::Invalid(format!(
            "--weight-decay must be > 0, got {}",
            args.weight_decay
        )));
    }
    let variants = match &args.variants {
        Some(list) => list
            .split(',')
            .map(|v| variant(v.trim()))
            .collect::<Result<Vec<_>>>()?,
        None => VARIANTS.to_vec(),
    };
    let options = StudyOptions {
        variants,
        seeds: args.seeds,
        jobs: args.jobs,
        weight_decay: args.weight_decay,
    };
    create_dir(&args.out)?;
    eprintln!(
        "penalizer study: {} variants × {} seeds, {} iterations each, {} at a time, into {}",
        options.variants.len(),
        options.seeds,
        base.train.iters,
        options.jobs,
        args.out.display()
    );
    let interrupt = Interrupt::install()?;
    let report = |line: &str| eprintln!("{line}");
    run_study_until(&base, &args.out, &options, &device, &report, &interrupt)?;
    let curves = read_study(&args.out, &options, base.train.seed)?;
    let table = study_table(&curves);
    write_atomic(&args.out.join("ablation.md"), table.as_bytes())?;
    write_study_figure(&curves, &args.out.join("ablation"), 1400, 600)?;
    crate::stdout::line(&table)?;
    eprintln!(
        "wrote {0}/ablation.md, {0}/ablation.svg and {0}/ablation.png",
        args.out.display()
    );
    Ok(())
}
