//! `neural-oc train`.

use std::io::IsTerminal;
use std::path::Path;

use super::TrainArgs;
use crate::config::{DEFAULT_CONFIG_NAME, RunConfig};
use crate::device::device_by_name;
use crate::error::{Error, Result};
use crate::train::checkpoint::{create_dir, save_config};
use crate::train::{Checkpointer, ConsoleLog, MetricsFile, Observer, Trainer};

pub fn run(args: TrainArgs) -> Result<()> {
    let device = device_by_name(&args.device)?;
    let (mut trainer, dir) = match &args.resume {
        Some(dir) => {
            let trainer = Trainer::resume(dir, args.iters, &device)?;
            eprintln!(
                "resuming {} at iteration {} of {}",
                dir.display(),
                trainer.iteration(),
                trainer.config().train.iters
            );
            (trainer, dir.clone())
        }
        None => {
            let (mut config, name) = match &args.config {
                Some(path) => (RunConfig::from_file(path)?, config_name(path)),
                None => (
                    RunConfig::default_corridor(),
                    DEFAULT_CONFIG_NAME.to_string(),
                ),
            };
            if let Some(n) = args.iters {
                config.train.iters = n;
            }
            if let Some(seed) = args.seed {
                config.train.seed = seed;
            }
            config.resolve("command line")?;
            let dir = args
                .out
                .clone()
                .unwrap_or_else(|| Path::new("runs").join(&name));
            if dir.join("state.json").exists() {
                return Err(Error::Invalid(format!(
                    "{} already holds a run; continue it with `neural-oc train --resume {}` \
                     or choose another directory with --out",
                    dir.display(),
                    dir.display()
                )));
            }
            create_dir(&dir)?;
            save_config(&config, &dir)?;
            eprintln!("training {} into {}", config.problem.name, dir.display());
            (Trainer::new(config, &device)?, dir)
        }
    };
    let t = trainer.config().train.clone();
    let progress = !args.quiet && std::io::stderr().is_terminal();
    let mut observers: Vec<Box<dyn Observer>> = vec![
        Box::new(ConsoleLog::new(
            t.log_freq,
            t.iters,
            trainer.iteration(),
            progress,
        )),
        Box::new(MetricsFile::open(&dir, t.log_freq)?),
        Box::new(Checkpointer {
            dir: dir.clone(),
            freq: t.checkpoint_freq,
        }),
    ];
    match trainer.run(&mut observers) {
        Err(Error::Diverged {
            iteration, value, ..
        }) => Err(Error::Diverged {
            iteration,
            value,
            run_dir: dir,
        }),
        Err(e) => Err(e),
        Ok(()) => {
            eprintln!(
                "done: {} iterations, best validation loss {:.4}; evaluate with `neural-oc eval --checkpoint {}`",
                trainer.iteration(),
                trainer.best_val(),
                dir.display()
            );
            Ok(())
        }
    }
}

/// The run name of a config file: its file stem.
fn config_name(path: &Path) -> String {
    path.file_stem()
        .map(|s| s.to_string_lossy().to_string())
        .unwrap_or_else(|| "run".into())
}
