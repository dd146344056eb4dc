//! `neural-oc train`; under `mpirun` (the `mpi` feature) one rank of a data-parallel job
//! ([`ranks`]).

#[cfg(feature = "mpi")]
mod ranks;

use std::io::IsTerminal;
use std::path::{Path, PathBuf};

use super::TrainArgs;
use crate::config::{DEFAULT_CONFIG_NAME, RunConfig};
use crate::device::device_by_name;
use crate::error::{Error, Result};
use crate::train::certify::Terms;
use crate::train::checkpoint::{create_dir, has_checkpoint, no_checkpoint_advice, save_config};
use crate::train::{
    Checkpointer, ConsoleLog, Interrupt, LOCK_FILE, MetricsFile, Observer, RunDir, RunLock, Trainer,
};

pub fn run(args: TrainArgs) -> Result<()> {
    #[cfg(feature = "mpi")]
    if let Some(job) = crate::distributed::Job::start() {
        return ranks::run(args, job);
    }
    if args.reset_optimizer && args.resume.is_none() {
        return Err(Error::Invalid(
            "--reset-optimizer applies to a resumed run only: use it with --resume DIR".into(),
        ));
    }
    if let Some(warning) = crate::train::test_hook_warning() {
        eprintln!("{warning}");
    }
    let device = device_by_name(&args.device)?;
    let (trainer, dir, _lock) = open(&args, &device, true)?;
    train(trainer, &dir, &args, true)
}

/// `neural-oc train` for a library caller (the Python binding): the run `args` names, or, in
/// place of `args.config`, the already parsed `config` with the run's name (the default
/// directory is `runs/<name>/`); trained with the CLI's observers followed by `extra`, and
/// stopped (a checkpoint committed, [`Error::Interrupted`]) when `interrupt` is raised instead
/// of by the CLI's signal handlers. Returns the run directory.
pub fn train_run(
    args: &TrainArgs,
    config: Option<(RunConfig, String)>,
    extra: Vec<Box<dyn Observer>>,
    interrupt: &Interrupt,
) -> Result<PathBuf> {
    let device = device_by_name(&args.device)?;
    let (trainer, dir, _lock) = open_with(args, config, &device, true)?;
    train_observed(trainer, &dir, args, true, extra, interrupt)?;
    Ok(dir)
}

/// The trainer of a fresh or resumed run, its directory, and (for the `writer`) the
/// directory's lock. The writer creates the directory and saves the resolved config; the other
/// ranks of a job only read (the config file, or the checkpoint to resume).
fn open(
    args: &TrainArgs,
    device: &burn::tensor::Device,
    writer: bool,
) -> Result<(Trainer, PathBuf, Option<RunLock>)> {
    open_with(args, None, device, writer)
}

/// [`open`], with `config` (parsed, and the run's name) in place of `args.config`.
fn open_with(
    args: &TrainArgs,
    config: Option<(RunConfig, String)>,
    device: &burn::tensor::Device,
    writer: bool,
) -> Result<(Trainer, PathBuf, Option<RunLock>)> {
    Ok(match &args.resume {
        Some(dir) => {
            let lock = if writer {
                Some(lock_existing(dir)?)
            } else {
                None
            };
            let trainer = resume(dir, args, device, writer)?;
            (trainer, dir.clone(), lock)
        }
        None => {
            let (mut config, name) = match (config, &args.config) {
                (Some(given), _) => given,
                (None, Some(path)) => (RunConfig::from_file(path)?, config_name(path)),
                (None, None) => (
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
            if args.no_certify {
                config.train.certify = crate::config::Certify::Off;
            }
            config.resolve("command line")?;
            let origin = args
                .config
                .as_ref()
                .map_or("the default config".to_string(), |p| {
                    p.display().to_string()
                });
            let new_trainer =
                |config: RunConfig| Trainer::new(config, device).map_err(|e| e.in_config(&origin));
            let dir = args
                .out
                .clone()
                .unwrap_or_else(|| Path::new("runs").join(&name));
            if !writer {
                return Ok((new_trainer(config)?, dir, None));
            }
            create_dir(&dir)?;
            let lock = RunLock::acquire(&dir)?;
            check_fresh(&dir)?;
            // Sizes are checked before anything of the run is written.
            let trainer = new_trainer(config.clone())?;
            save_config(&config, &dir)?;
            eprintln!("training {} into {}", config.problem.name, dir.display());
            (trainer, dir, Some(lock))
        }
    })
}

/// Trains to the end; the `writer` (rank 0 of a job) logs, writes the metrics and the
/// checkpoints.
fn train(trainer: Trainer, dir: &Path, args: &TrainArgs, writer: bool) -> Result<()> {
    let interrupt = Interrupt::install()?;
    train_observed(trainer, dir, args, writer, Vec::new(), &interrupt)
}

/// [`train`], with `extra` observers after the CLI's and the caller's `interrupt`.
fn train_observed(
    mut trainer: Trainer,
    dir: &Path,
    args: &TrainArgs,
    writer: bool,
    extra: Vec<Box<dyn Observer>>,
    interrupt: &Interrupt,
) -> Result<()> {
    let dir = dir.to_path_buf();
    let t = trainer.config().train.clone();
    let progress = !args.quiet && std::io::stderr().is_terminal();
    let mut observers: Vec<Box<dyn Observer>> = Vec::new();
    if writer {
        let metrics = match args.resume {
            Some(_) => MetricsFile::resume(&dir, t.log_freq, trainer.iteration())?,
            None => MetricsFile::open(&dir, t.log_freq)?,
        };
        observers = vec![
            Box::new(ConsoleLog::new(
                t.log_freq,
                t.iters,
                trainer.iteration(),
                progress,
            )),
            Box::new(metrics),
            Box::new(Checkpointer {
                dir: dir.clone(),
                freq: t.checkpoint_freq,
            }),
        ];
    }
    observers.extend(extra);
    match trainer.run_until(&mut observers, interrupt) {
        Err(Error::Diverged {
            iteration,
            what,
            value,
            ..
        }) => Err(Error::Diverged {
            iteration,
            what,
            value,
            kept: kept_checkpoint(&dir),
        }),
        Err(Error::Interrupted { iteration, .. }) => Err(Error::Interrupted {
            iteration,
            message: format!(
                "the checkpoint of iteration {iteration} is committed in {}; continue with \
                 `neural-oc train --resume {}`",
                dir.display(),
                dir.display()
            ),
        }),
        Err(e) => Err(e),
        Ok(()) if !writer => Ok(()),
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

/// Reopens the run in `dir` for `--resume`, refusing an `--iters` that would do nothing.
fn resume(
    dir: &Path,
    args: &TrainArgs,
    device: &burn::tensor::Device,
    writer: bool,
) -> Result<Trainer> {
    let run = RunDir::open(dir)?;
    let at = run.state.iteration;
    let total = args.iters.unwrap_or(run.config.train.iters);
    // A run stopped in its certify phase goes on with it (without a new --iters), and a run
    // at the end of its schedule that never had the phase (trained with `certify = false`, or
    // before the phase existed) runs it where its config has it on and there is something to
    // certify.
    let certifying = match &run.state.certify {
        Some(c) => c.pending() && c.schedule_iters == total,
        None => {
            at == total
                && run.config.train.certify.settings().is_some()
                && Terms::of(
                    run.problem()?.as_ref(),
                    &run.config.multipliers_at(total),
                    device,
                )
                .is_some()
        }
    };
    if total <= at && !certifying {
        let asked = match args.iters {
            Some(n) => format!("--iters {n} asks for"),
            None => format!("its config asks for {total} iterations,"),
        };
        return Err(Error::Invalid(format!(
            "{} is at iteration {at} and {asked} no more; to train it further pass \
             --iters N with N > {at}",
            dir.display()
        )));
    }
    let trainer = Trainer::resume_with(dir, args.iters, args.reset_optimizer, device)?;
    if !writer {
        return Ok(trainer);
    }
    let of = match trainer.certify_state().filter(|c| c.pending()) {
        Some(c) if c.round > 0 => format!(
            "{} (certify round {}, to iteration {})",
            trainer.config().train.iters,
            c.round,
            c.round_end
        ),
        Some(_) => format!(
            "{} (the certificate after the schedule)",
            trainer.config().train.iters
        ),
        None if certifying => format!(
            "{} (the certify phase, which this run has not had)",
            trainer.config().train.iters
        ),
        None => trainer.config().train.iters.to_string(),
    };
    eprintln!(
        "resuming {} at iteration {} of {of}{}",
        dir.display(),
        trainer.iteration(),
        if args.reset_optimizer {
            " (--reset-optimizer: Adam and the schedule start afresh where their state is \
             missing or does not fit)"
        } else {
            ""
        }
    );
    Ok(trainer)
}

/// Takes the lock of an existing run directory (without creating it).
fn lock_existing(dir: &Path) -> Result<RunLock> {
    if !dir.is_dir() {
        return Err(Error::checkpoint(dir, "no such run directory"));
    }
    let lock = RunLock::acquire(dir)?;
    crate::train::checkpoint::remove_temporaries(dir);
    Ok(lock)
}

/// Refuses to start a fresh run in a directory that holds one, or the files of one that was
/// stopped before its first checkpoint (its metrics would mix with the new run's).
fn check_fresh(dir: &Path) -> Result<()> {
    if has_checkpoint(dir) {
        return Err(Error::Invalid(format!(
            "{} already holds a run; continue it with `neural-oc train --resume {}` \
             or choose another directory with --out",
            dir.display(),
            dir.display()
        )));
    }
    let entries = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    let mut leftovers: Vec<String> = entries
        .flatten()
        .map(|e| e.file_name().to_string_lossy().to_string())
        .filter(|name| name != LOCK_FILE)
        .collect();
    if leftovers.is_empty() {
        return Ok(());
    }
    leftovers.sort();
    Err(Error::checkpoint(
        dir,
        format!(
            "the directory is not empty ({}); {}",
            leftovers.join(", "),
            no_checkpoint_advice(dir)
        ),
    ))
}

/// Which checkpoint a stopped training leaves, as a sentence.
fn kept_checkpoint(dir: &Path) -> String {
    match RunDir::open(dir) {
        Ok(run) => format!(
            "the last good checkpoint, {} (iteration {}), is kept in {}",
            run.state.checkpoint,
            run.state.iteration,
            dir.display()
        ),
        Err(_) => format!(
            "no checkpoint was committed in {}; nothing there can be resumed",
            dir.display()
        ),
    }
}

/// The run name of a config file: its file stem.
fn config_name(path: &Path) -> String {
    path.file_stem()
        .map(|s| s.to_string_lossy().to_string())
        .unwrap_or_else(|| "run".into())
}
