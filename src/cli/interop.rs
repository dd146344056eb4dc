//! `neural-oc import` and `neural-oc export`.

use std::path::Path;

use super::{ExportArgs, ImportArgs};
use crate::deploy::{OPSET, export_onnx, parse_outputs};
use crate::device::device_by_name;
use crate::error::{Error, Result};
use crate::eval::parse_vector;
use crate::interop::{
    ImportOptions, ReferenceModel, export_run, import_run_config, imported_config,
    imported_config_for, problem_from_file, read_pth, read_safetensors, settings_note,
};
use crate::problem::Multipliers;
use crate::train::checkpoint::{create_dir, non_finite_parameters, refuse_inside_run};
use crate::train::{RunDir, RunLock};

pub fn import(args: ImportArgs) -> Result<()> {
    let device = device_by_name(&args.device)?;
    if args.out.join("state.json").exists() {
        return Err(Error::Invalid(format!(
            "{} already holds a run; choose another --out",
            args.out.display()
        )));
    }
    let model = read_reference(&args.weights)?;
    let multipliers = match &args.alph {
        Some(text) => {
            let v = parse_vector(text, 6, "--alph")?;
            Some(Multipliers::from_array([
                v[0], v[1], v[2], v[3], v[4], v[5],
            ]))
        }
        None => None,
    };
    let options = ImportOptions {
        problem: args.problem.clone(),
        multipliers,
    };
    // Every check before anything is written: a bad file leaves no directory behind.
    let config = match &args.config {
        Some(path) => {
            let origin = path.display().to_string();
            imported_config_for(&model, &options, problem_from_file(path)?, &origin)?
        }
        None => imported_config(&model, &options)?,
    };
    let existed = args.out.exists();
    // Nothing may train into the directory while it is written.
    create_dir(&args.out)?;
    let lock = RunLock::acquire(&args.out)?;
    let run = match import_run_config(&model, config, &args.out, &device) {
        Ok(run) => run,
        Err(e) => {
            drop(lock);
            if !existed {
                let _ = std::fs::remove_dir_all(&args.out);
            }
            return Err(e);
        }
    };
    if let Some(note) = settings_note(&model, &run.config) {
        eprintln!("{note}");
    }
    eprintln!(
        "imported {} ({}, d = {}, m = {}, n_th = {}) into {}",
        args.weights.display(),
        run.config.problem.name,
        model.value_fn_config()?.d,
        run.config.model.width,
        run.config.model.depth,
        args.out.display()
    );
    Ok(())
}

/// Reads reference weights by their file's extension.
fn read_reference(path: &Path) -> Result<ReferenceModel> {
    match path.extension().and_then(|e| e.to_str()) {
        Some("safetensors") => read_safetensors(path),
        Some("pth" | "pt") => read_pth(path),
        _ => Err(Error::Invalid(format!(
            "{}: unsupported weights file; expected .safetensors, .pth or .pt",
            path.display()
        ))),
    }
}

pub fn export(args: ExportArgs) -> Result<()> {
    // The output list is checked before the run is opened: a typo costs nothing.
    let outputs = match &args.onnx {
        Some(_) => parse_outputs(args.outputs.as_deref().unwrap_or("control"))?,
        None => Vec::new(),
    };
    let device = device_by_name(&args.device)?;
    let run = RunDir::open(&args.checkpoint)?;
    for (flag, out) in [("--out", &args.out), ("--onnx", &args.onnx)] {
        if let Some(out) = out {
            refuse_inside_run(out, flag)?;
        }
    }
    if let Some(out) = &args.out {
        if out.extension().and_then(|e| e.to_str()) != Some("safetensors") {
            return Err(Error::Invalid(format!(
                "--out {}: the reference's weights are written as FILE.safetensors",
                out.display()
            )));
        }
        let bad = non_finite_parameters(&run.best_model(&device)?);
        if bad > 0 {
            return Err(Error::NotFinite {
                what: format!(
                    "{}: {bad} of the best parameters (not exported; `import` refuses them)",
                    run.file("best.bpk").display()
                ),
                value: "NaN or ∞".into(),
            });
        }
        let tmp = temporary_beside(out);
        export_run(&run, &tmp, &device)
            .and_then(|()| std::fs::rename(&tmp, out).map_err(|e| Error::io(out, e)))
            .inspect_err(|_| {
                let _ = std::fs::remove_file(&tmp);
            })?;
        eprintln!("wrote {}", out.display());
    }
    if let Some(path) = &args.onnx {
        let written = export_onnx(&run, path, &outputs, &device)?;
        let names: Vec<&str> = written.outputs.iter().map(|o| o.name()).collect();
        eprintln!(
            "wrote {} ({} bytes, opset {OPSET}, problem {}, outputs {})",
            written.path.display(),
            written.bytes,
            written.problem,
            names.join(",")
        );
    }
    Ok(())
}

/// A temporary name beside `path`, with its extension.
fn temporary_beside(path: &Path) -> std::path::PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_default();
    path.with_file_name(format!(".{name}.tmp-{}", std::process::id()))
}
