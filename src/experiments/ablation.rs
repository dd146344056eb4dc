//! The penalizer study (paper Sec. V-B, Fig. 3): does each HJB penalty speed up training?
//!
//! Six variants of one config differ only in β (and one in weight decay): no penalizer, HJt
//! only, HJfin only, HJgrad only, all three, and no penalizer with weight decay. Each is trained
//! with several seeds into `OUT/<variant>/seed-<s>/`, a normal run directory whose
//! `metrics.jsonl` holds the validation curve. Finished runs are skipped and unfinished ones
//! resumed, so an interrupted study picks up where it stopped; Ctrl-C (SIGINT) or SIGTERM
//! makes the runs in progress commit a checkpoint and starts no new one.

use std::collections::{BTreeMap, VecDeque};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use burn::tensor::Device;
use serde::{Deserialize, Serialize};

use crate::config::RunConfig;
use crate::error::{Error, Result};
use crate::train::checkpoint::{create_dir, save_config};
use crate::train::{Checkpointer, Interrupt, MetricsFile, Observer, RunDir, RunLock, Trainer};

/// One variant of the study.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Variant {
    /// Folder and command-line name.
    pub name: &'static str,
    /// Legend label.
    pub label: &'static str,
    /// Which of β₁ (HJt), β₂ (HJfin), β₃ (HJgrad) keep the config's value; the others are 0.
    pub keep_beta: [bool; 3],
    /// Train with weight decay.
    pub weight_decay: bool,
}

/// The paper's six variants.
pub const VARIANTS: [Variant; 6] = [
    Variant {
        name: "none",
        label: "no penalizer",
        keep_beta: [false, false, false],
        weight_decay: false,
    },
    Variant {
        name: "hjt",
        label: "HJt only",
        keep_beta: [true, false, false],
        weight_decay: false,
    },
    Variant {
        name: "hjfin",
        label: "HJfin only",
        keep_beta: [false, true, false],
        weight_decay: false,
    },
    Variant {
        name: "hjgrad",
        label: "HJgrad only",
        keep_beta: [false, false, true],
        weight_decay: false,
    },
    Variant {
        name: "all",
        label: "all three",
        keep_beta: [true, true, true],
        weight_decay: false,
    },
    Variant {
        name: "none-wd",
        label: "no penalizer, weight decay",
        keep_beta: [false, false, false],
        weight_decay: true,
    },
];

/// The variant called `name`.
pub fn variant(name: &str) -> Result<Variant> {
    VARIANTS
        .iter()
        .copied()
        .find(|v| v.name == name)
        .ok_or_else(|| {
            Error::Invalid(format!(
                "unknown variant `{name}`; allowed: {}",
                VARIANTS.map(|v| v.name).join(", ")
            ))
        })
}

/// `base` with the variant's multipliers and weight decay and the given seed; nothing else
/// changes. A config whose β are all 0 would make every variant but the weight-decay one the
/// same, which is allowed but pointless.
pub fn variant_config(base: &RunConfig, v: &Variant, seed: u64, weight_decay: f64) -> RunConfig {
    let mut c = base.clone();
    let beta = base.problem.beta.unwrap_or_default();
    c.problem.beta = Some([0, 1, 2].map(|i| if v.keep_beta[i] { beta[i] } else { 0.0 }));
    if let Some(s) = c.train.switch.as_mut() {
        s.beta = [0, 1, 2].map(|i| if v.keep_beta[i] { s.beta[i] } else { 0.0 });
    }
    c.train.weight_decay = if v.weight_decay { weight_decay } else { 0.0 };
    c.train.seed = seed;
    c
}

/// How to run the study.
#[derive(Debug, Clone)]
pub struct StudyOptions {
    pub variants: Vec<Variant>,
    /// Seeds 0 … seeds−1 (offset by the config's seed).
    pub seeds: usize,
    /// Runs trained at the same time.
    pub jobs: usize,
    /// The weight decay of the `none-wd` variant.
    pub weight_decay: f64,
}

/// The run directory of one variant and seed.
pub fn run_dir(out: &Path, v: &Variant, seed: u64) -> PathBuf {
    out.join(v.name).join(format!("seed-{seed}"))
}

/// Trains every variant and seed that has not finished; returns the run directories.
/// `report` is called with a line of text as each run starts and ends.
pub fn run_study(
    base: &RunConfig,
    out: &Path,
    options: &StudyOptions,
    device: &Device,
    report: &(dyn Fn(&str) + Sync),
) -> Result<Vec<(Variant, u64, PathBuf)>> {
    run_study_until(base, out, options, device, report, &Interrupt::new())
}

/// [`run_study`], stopping when `interrupt` is raised: the runs in progress commit a checkpoint
/// and no new one starts, and the result is [`Error::Interrupted`] (the same command then
/// continues the study: finished runs are skipped, unfinished ones resumed).
pub fn run_study_until(
    base: &RunConfig,
    out: &Path,
    options: &StudyOptions,
    device: &Device,
    report: &(dyn Fn(&str) + Sync),
    interrupt: &Interrupt,
) -> Result<Vec<(Variant, u64, PathBuf)>> {
    let mut runs = Vec::new();
    for v in &options.variants {
        for k in 0..options.seeds as u64 {
            let seed = base.train.seed + k;
            runs.push((*v, seed, run_dir(out, v, seed)));
        }
    }
    let queue = Mutex::new(runs.iter().cloned().collect::<VecDeque<_>>());
    let errors = Mutex::new(Vec::new());
    std::thread::scope(|scope| {
        for _ in 0..options.jobs.max(1) {
            scope.spawn(|| {
                loop {
                    if interrupt.is_raised() {
                        break;
                    }
                    let next = queue.lock().expect("queue lock").pop_front();
                    let Some((v, seed, dir)) = next else { break };
                    let config = variant_config(base, &v, seed, options.weight_decay);
                    if let Err(e) = train_one(&config, &dir, device, report, interrupt) {
                        errors.lock().expect("error lock").push(e);
                    }
                }
            });
        }
    });
    let mut errors = errors.into_inner().expect("error lock");
    // A real failure first; else an interrupt, said once for the whole study.
    if let Some(i) = errors
        .iter()
        .position(|e| !matches!(e, Error::Interrupted { .. }))
    {
        return Err(errors.swap_remove(i));
    }
    if interrupt.is_raised() {
        let iteration = match errors.first() {
            Some(Error::Interrupted { iteration, .. }) => *iteration,
            _ => 0,
        };
        return Err(Error::Interrupted {
            iteration,
            message: format!(
                "the runs in progress committed their checkpoints in {}; run the same command \
                 again to continue the study (finished runs are skipped, the others resumed)",
                out.display()
            ),
        });
    }
    Ok(runs)
}

fn train_one(
    config: &RunConfig,
    dir: &Path,
    device: &Device,
    report: &(dyn Fn(&str) + Sync),
    interrupt: &Interrupt,
) -> Result<()> {
    // The study compares the penalizers over one schedule: no certify rounds after it.
    let config = &RunConfig {
        train: crate::config::TrainSection {
            certify: crate::config::Certify::Off,
            ..config.train.clone()
        },
        ..config.clone()
    };
    let iters = config.train.iters;
    // One writer per run, as for `train` (a second study on the same --out fails here).
    create_dir(dir)?;
    let _lock = RunLock::acquire(dir)?;
    let mut trainer = if dir.join("state.json").is_file() {
        let run = RunDir::open(dir)?;
        if run.config.problem != config.problem || run.config.model != config.model {
            return Err(Error::Invalid(format!(
                "{} holds a run of another config; remove it or choose another --out",
                dir.display()
            )));
        }
        if run.state.iteration >= iters {
            report(&format!("{}: finished, skipped", dir.display()));
            return Ok(());
        }
        report(&format!(
            "{}: resuming at iteration {}",
            dir.display(),
            run.state.iteration
        ));
        Trainer::resume(dir, Some(iters), device)?
    } else {
        save_config(config, dir)?;
        report(&format!("{}: training", dir.display()));
        Trainer::new(config.clone(), device)?
    };
    let t = &config.train;
    let mut observers: Vec<Box<dyn Observer>> = vec![
        // Rows after the checkpoint (or, for a fresh run, left by one killed before its
        // first checkpoint) are cut: the study owns its run directories.
        Box::new(MetricsFile::resume(dir, t.log_freq, trainer.iteration())?),
        Box::new(Checkpointer {
            dir: dir.to_path_buf(),
            freq: t.checkpoint_freq,
        }),
    ];
    trainer.run_until(&mut observers, interrupt)?;
    report(&format!(
        "{}: done, best validation loss {:.4}",
        dir.display(),
        trainer.best_val()
    ));
    Ok(())
}

/// One point of a validation curve.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CurvePoint {
    pub iteration: usize,
    pub loss: f64,
    pub l: f64,
    pub g: f64,
    pub l_plus_g: f64,
}

/// The validation curve in a run's `metrics.jsonl`; a resumed run's repeated iterations keep
/// their last record.
pub fn read_curve(dir: &Path) -> Result<Vec<CurvePoint>> {
    let path = dir.join("metrics.jsonl");
    let text = std::fs::read_to_string(&path).map_err(|e| Error::io(&path, e))?;
    let mut points = BTreeMap::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let v: serde_json::Value = serde_json::from_str(line)
            .map_err(|e| Error::Invalid(format!("{} line {}: {e}", path.display(), i + 1)))?;
        let (Some(it), Some(val)) = (v["iteration"].as_u64(), v.get("val")) else {
            continue;
        };
        if val.is_null() {
            continue;
        }
        let f = |k: &str| val[k].as_f64().unwrap_or(f64::NAN);
        points.insert(
            it as usize,
            CurvePoint {
                iteration: it as usize,
                loss: f("loss"),
                l: f("l"),
                g: f("g"),
                l_plus_g: f("l_plus_g"),
            },
        );
    }
    Ok(points.into_values().collect())
}

/// Per variant, the curves of its seeds.
pub type StudyCurves = Vec<(Variant, Vec<Vec<CurvePoint>>)>;

/// Reads the curves of every run of the study.
pub fn read_study(out: &Path, options: &StudyOptions, first_seed: u64) -> Result<StudyCurves> {
    options
        .variants
        .iter()
        .map(|v| {
            let curves = (0..options.seeds as u64)
                .map(|k| read_curve(&run_dir(out, v, first_seed + k)))
                .collect::<Result<Vec<_>>>()?;
            Ok((*v, curves))
        })
        .collect()
}

/// The mean, minimum and maximum over seeds of a value at each validation iteration the seeds
/// share: (iteration, mean, min, max).
pub fn band(
    curves: &[Vec<CurvePoint>],
    value: impl Fn(&CurvePoint) -> f64,
) -> Vec<(usize, f64, f64, f64)> {
    let Some(first) = curves.first() else {
        return Vec::new();
    };
    first
        .iter()
        .filter_map(|p| {
            let vals: Vec<f64> = curves
                .iter()
                .filter_map(|c| c.iter().find(|q| q.iteration == p.iteration).map(&value))
                .collect();
            (vals.len() == curves.len()).then(|| {
                let mean = vals.iter().sum::<f64>() / vals.len() as f64;
                let min = vals.iter().copied().fold(f64::INFINITY, f64::min);
                let max = vals.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                (p.iteration, mean, min, max)
            })
        })
        .collect()
}

/// `mean ± half-spread` of `values`.
fn mean_spread(values: &[f64]) -> String {
    let mean = values.iter().sum::<f64>() / values.len().max(1) as f64;
    let min = values.iter().copied().fold(f64::INFINITY, f64::min);
    let max = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    format!("{mean:.3} ± {:.3}", 0.5 * (max - min))
}

/// The Markdown table of the final and the best validation values per variant, mean ± half the
/// spread (max − min) over seeds.
pub fn study_table(curves: &StudyCurves) -> String {
    let mut out = String::from(
        "| variant | final ℓ+G | best ℓ+G | final G | best G | final loss |\n| --- | --- | --- | --- | --- | --- |\n",
    );
    for (v, runs) in curves {
        let last = |f: &dyn Fn(&CurvePoint) -> f64| -> Vec<f64> {
            runs.iter().filter_map(|c| c.last().map(f)).collect()
        };
        let best = |f: &dyn Fn(&CurvePoint) -> f64| -> Vec<f64> {
            runs.iter()
                .map(|c| c.iter().map(f).fold(f64::INFINITY, f64::min))
                .collect()
        };
        out.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} |\n",
            v.label,
            mean_spread(&last(&|p| p.l_plus_g)),
            mean_spread(&best(&|p| p.l_plus_g)),
            mean_spread(&last(&|p| p.g)),
            mean_spread(&best(&|p| p.g)),
            mean_spread(&last(&|p| p.loss)),
        ));
    }
    out
}
