//! Turning reference weights into a native run directory, and a run back into reference weights.

use std::collections::BTreeMap;
use std::path::Path;

use burn::tensor::Device;
use serde::Deserialize;

use super::{ReferenceModel, write_safetensors};
use crate::config::{ModelSection, ProblemSection, RunConfig};
use crate::error::{Error, Result};
use crate::problem::scenario::canonical_name;
use crate::problem::{Multipliers, build_problem, problem_names};
use crate::train::checkpoint::{create_dir, save_config};
use crate::train::{RunDir, Trainer};

/// What the user may pass where the file's settings are missing or to be overridden.
#[derive(Debug, Clone, Default)]
pub struct ImportOptions {
    /// `--problem`: the problem name (native or reference).
    pub problem: Option<String>,
    /// `--alph`: α₁ α₂ α₃ β₁ β₂ β₃.
    pub multipliers: Option<Multipliers>,
}

/// A config file read for its `[problem]` only (`import --config`): `[model]` and `[train]` may
/// be there and are not used, since the weights give the shape and their file the settings.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ProblemFile {
    problem: ProblemSection,
    #[serde(default)]
    #[allow(dead_code)]
    model: Option<toml::Value>,
    #[serde(default)]
    #[allow(dead_code)]
    train: Option<toml::Value>,
}

/// The `[problem]` section of the config at `path`, resolved and checked (errors name the file).
pub fn problem_from_file(path: &Path) -> Result<ProblemSection> {
    let origin = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let file: ProblemFile = toml::from_str(&text).map_err(|e| Error::Config {
        path: origin.clone(),
        message: e.to_string().trim_end().to_string(),
    })?;
    let mut section = file.problem;
    section
        .resolve()
        .map_err(|(key, message)| Error::ConfigKey {
            path: origin,
            key: format!("problem.{key}"),
            message,
        })?;
    Ok(section)
}

/// The resolved config of an imported model: problem and multipliers from the file's settings
/// (or the options), shape from the tensors, training settings from the file where present and
/// otherwise from the shipped corridor schedule, so that `train --resume` can fine-tune it.
pub fn imported_config(model: &ReferenceModel, options: &ImportOptions) -> Result<RunConfig> {
    let name = options
        .problem
        .clone()
        .or_else(|| model.problem_name().map(str::to_string))
        .ok_or_else(|| {
            Error::Invalid(format!(
                "{}: the file names no problem; pass --problem NAME (one of: {})",
                model.source,
                problem_names().join(", ")
            ))
        })?;
    let canonical = canonical_name(&name).ok_or_else(|| Error::UnknownProblem {
        name: name.clone(),
        allowed: problem_names().join(", "),
    })?;
    let multipliers = match options.multipliers {
        Some(m) => m,
        None => model.multipliers()?.ok_or_else(|| {
            Error::Invalid(format!(
                "{}: the file carries no multipliers; pass --alph a1,a2,a3,b1,b2,b3",
                model.source
            ))
        })?,
    };
    let problem = ProblemSection {
        name: canonical.clone(),
        alpha: Some(multipliers.alpha),
        beta: Some(multipliers.beta),
        dim: (canonical == "lq").then_some(model.value_fn_config()?.d),
        ..Default::default()
    };
    imported_config_for(model, options, problem, &model.source)
}

/// The run config of `model`'s weights for the problem `problem` (`import --config`: a
/// config's `[problem]`, e.g. your own dynamics, instead of the one the file names): multipliers
/// from `--alph`, else the section's, else the weights' file's; the shape from the tensors (which
/// must fit the problem's d); the training settings from the file where present, else the
/// shipped corridor schedule. `origin` names the problem's source in errors.
pub fn imported_config_for(
    model: &ReferenceModel,
    options: &ImportOptions,
    mut problem: ProblemSection,
    origin: &str,
) -> Result<RunConfig> {
    if let Some(m) = options.multipliers {
        problem.alpha = Some(m.alpha);
        problem.beta = Some(m.beta);
    } else if problem.alpha.is_none() || problem.beta.is_none() {
        let m = model.multipliers()?.ok_or_else(|| {
            Error::Invalid(format!(
                "{}: the file carries no multipliers; pass --alph a1,a2,a3,b1,b2,b3",
                model.source
            ))
        })?;
        problem.alpha.get_or_insert(m.alpha);
        problem.beta.get_or_insert(m.beta);
    }
    let shape = model.value_fn_config()?;
    check_settings(model)?;
    let mut train = RunConfig::default_corridor().train;
    if let Some(nt) = model.setting::<usize>("nt")? {
        train.nt = nt;
    }
    if let Some(nt) = model.setting::<usize>("nt_val")? {
        train.nt_val = nt;
    }
    if let Some(n) = model.setting::<usize>("n_train")? {
        train.n_train = n;
    }
    let mut config = RunConfig {
        problem,
        model: ModelSection {
            width: shape.m,
            depth: shape.n_th,
            init: Default::default(),
        },
        train,
        safety_filter: Default::default(),
    };
    config.resolve(origin)?;
    let problem = build_problem(&config.problem_spec())?;
    if problem.state_dim() != shape.d {
        return Err(Error::Invalid(format!(
            "{}: the weights are for d = {}, but problem `{}` ({origin}) has d = {}",
            model.source,
            shape.d,
            config.problem.name,
            problem.state_dim()
        )));
    }
    Ok(config)
}

/// The settings an import takes from the file into the run's `[train]`.
const TRAIN_SETTINGS: [(&str, &str); 3] = [
    ("nt", "train.nt"),
    ("nt_val", "train.nt_val"),
    ("n_train", "train.n_train"),
];

/// Refuses a file whose settings say what no training has: a step or sample count (`nt`,
/// `nt_val`, `n_train`) that is not a whole number ≥ 1 (an int wider than 64 bits included),
/// or an initial spread `var0` or learning rate `lr` that is not a finite number > 0. The last
/// two are not used (see [`settings_note`]), but such values mean the file's settings are
/// broken, and a run would otherwise take the others from it silently.
fn check_settings(model: &ReferenceModel) -> Result<()> {
    for (key, _) in TRAIN_SETTINGS {
        if model.setting::<usize>(key)? == Some(0) {
            return Err(Error::Invalid(format!(
                "{}: the setting `{key}` = 0; it must be a whole number ≥ 1",
                model.source
            )));
        }
    }
    let stated = [
        ("var0", model.settings.get("var0")),
        ("lr", model.unused.get("lr")),
    ];
    for (key, text) in stated {
        let Some(text) = text else { continue };
        let value = text.trim().parse::<f64>().ok();
        if !value.is_some_and(|v| v.is_finite() && v > 0.0) {
            return Err(Error::Invalid(format!(
                "{}: the setting `{key}` = {text}; it must be a finite number > 0 (the file's \
                 settings look broken: correct `{key}` in the file's args)",
                model.source
            )));
        }
    }
    Ok(())
}

/// What of `model`'s settings the imported `config` took, and what it left, for the user: the
/// `[train]` counts `nt`, `nt_val` and `n_train` are taken; `m` and `nTh` are read off the
/// tensors instead; `var0` is the problem's initial spread (`initial_std`), `lr` the run's
/// `[train]` schedule, neither taken from the file. `None` when the file has no settings.
pub fn settings_note(model: &ReferenceModel, config: &RunConfig) -> Option<String> {
    let taken: Vec<String> = TRAIN_SETTINGS
        .iter()
        .filter_map(|(key, into)| Some(format!("{into} = {}", model.settings.get(*key)?.trim())))
        .collect();
    let mut left = Vec::new();
    if let Some(v) = model.settings.get("var0") {
        left.push(format!(
            "var0 = {} (the problem's own initial spread is used)",
            v.trim()
        ));
    }
    if let Some(v) = model.unused.get("lr") {
        left.push(format!(
            "lr = {} (the run's schedule starts at train.lr = {})",
            v.trim(),
            config.train.lr
        ));
    }
    if taken.is_empty() && left.is_empty() {
        return None;
    }
    let mut note = format!("{}: ", model.source);
    if !taken.is_empty() {
        note.push_str(&format!("took {} from the file", taken.join(", ")));
    }
    if !left.is_empty() {
        if !taken.is_empty() {
            note.push_str("; ");
        }
        note.push_str(&format!("not used: {}", left.join(", ")));
    }
    Some(note)
}

/// Writes a run directory at `out` holding `model`'s weights as its best and last parameters.
pub fn import_run(
    model: &ReferenceModel,
    options: &ImportOptions,
    out: &Path,
    device: &Device,
) -> Result<RunDir> {
    import_run_config(model, imported_config(model, options)?, out, device)
}

/// Writes a run directory at `out` for the resolved `config` holding `model`'s weights.
pub fn import_run_config(
    model: &ReferenceModel,
    config: RunConfig,
    out: &Path,
    device: &Device,
) -> Result<RunDir> {
    let value_fn = model.to_value_fn(config.value_fn_config(model.value_fn_config()?.d), device)?;
    create_dir(out)?;
    save_config(&config, out)?;
    let mut trainer = Trainer::from_model(config, value_fn, device)?;
    trainer.set_origin(model.source.clone());
    trainer.save_checkpoint(out)?;
    RunDir::open(out)
}

/// The reference's `--data` name of a problem: the scenario's `reference_name`, else its own.
pub fn reference_name(section: &ProblemSection) -> &str {
    section.reference_name.as_deref().unwrap_or(&section.name)
}

/// Writes the best parameters of the run in `run` as a reference safetensors file.
pub fn export_run(run: &RunDir, out: &Path, device: &Device) -> Result<()> {
    let value_fn = run.best_model(device)?;
    let tensors = ReferenceModel::from_value_fn(&value_fn);
    let c = &run.config;
    let alph = c.problem_spec().multipliers().to_array();
    let problem = build_problem(&c.problem_spec())?;
    let mut settings = BTreeMap::new();
    settings.insert("data".to_string(), reference_name(&c.problem).to_string());
    settings.insert("m".to_string(), c.model.width.to_string());
    settings.insert("nTh".to_string(), c.model.depth.to_string());
    settings.insert(
        "alph".to_string(),
        format!(
            "[{}]",
            alph.iter()
                .map(|a| format!("{a:?}"))
                .collect::<Vec<_>>()
                .join(", ")
        ),
    );
    settings.insert("nt".to_string(), c.train.nt.to_string());
    settings.insert("nt_val".to_string(), c.train.nt_val.to_string());
    settings.insert("var0".to_string(), format!("{:?}", problem.initial_std()));
    settings.insert("n_train".to_string(), c.train.n_train.to_string());
    write_safetensors(out, &tensors, &settings)
}
