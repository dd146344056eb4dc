//! Run directories and checkpoints.
//!
//! A run directory holds
//! - `config.toml`, the resolved config the run was started with;
//! - `state.json`, the commit point: the iteration, the best validation loss and the name of the
//!   checkpoint folder that holds the matching files;
//! - `ckpt-NNNNNN/` with `model.bpk` (the last parameters), `best.bpk` (the best validated ones),
//!   `optimizer.bpk` and `scheduler.bpk`, all through burn's record system (burnpack), and
//!   while the certify phase trains rounds `schedule-best.bpk` (the schedule's best, which a
//!   phase that does not certify restores);
//! - `metrics.jsonl`, the training log for plots.
//!
//! Every file is written to a temporary name and renamed; `state.json` is renamed last and only
//! then are older checkpoint folders removed (all but the new one and the previous one, which a
//! concurrent reader may be loading). A kill at any moment leaves the previous `state.json` and
//! the files it names intact.

use std::io::Write;
use std::path::{Path, PathBuf};

use burn::module::{Module, ModuleVisitor, Param};
use burn::store::ModuleRecord;
use burn::tensor::{Bytes, Device, Tensor};
use serde::{Deserialize, Serialize};

use super::budget;
use crate::config::RunConfig;
use crate::error::{Error, Result};
use crate::input::{MAX_TEXT_BYTES, read_text_capped};
use crate::problem::{Problem, build_problem};
use crate::tensor_io::values;
use crate::value_fn::ValueFn;

/// The version of the run-directory layout.
pub const FORMAT: u32 = 1;

/// The contents of `state.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunState {
    pub format: u32,
    /// Iterations completed.
    pub iteration: usize,
    /// The folder holding this state's files.
    pub checkpoint: String,
    /// The best validation loss so far (∞ before the first validation).
    pub best_val: Option<f64>,
    pub best_iteration: usize,
    /// Where the parameters came from (`trained`, or the file they were imported from).
    #[serde(default = "trained")]
    pub origin: String,
    /// What identifies the checkpoint's `optimizer.bpk` (absent in runs written before it was
    /// recorded, which resume unchecked).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub optimizer: Option<StateId>,
    /// What identifies the checkpoint's `scheduler.bpk`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scheduler: Option<StateId>,
    /// The certify phase, from the end of the schedule on ([`super::certify`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub certify: Option<super::CertifyState>,
    /// The threads the run's steps are laid out for, over all the ranks of its job
    /// (`train/data_parallel.rs`: a batch of n samples is cut into min(threads, n/64) shards, a
    /// single shard's kernels as for this many threads; a job of K ranks lays each rank's slice
    /// out for threads / K): those of the job that started the run, reused on every resume
    /// whatever `NEURAL_OC_THREADS` or the rank count says then, so that a run's numbers do not
    /// depend on them (K ranks of one thread each are one process of K threads, bit for bit).
    /// Runs written before it was recorded resume laid out for the resuming process's threads.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub layout_threads: Option<usize>,
}

/// What identifies a saved optimizer or scheduler state: the iteration it was saved at and a
/// hash of its bytes, so that a state of another run or of an older checkpoint is refused.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StateId {
    pub iteration: usize,
    /// FNV-1a (64 bits) of the file's bytes, in hexadecimal.
    pub fnv1a64: String,
}

impl StateId {
    /// The identity of `bytes` saved at `iteration`.
    pub fn of(bytes: &[u8], iteration: usize) -> Self {
        let hash = bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
            (h ^ u64::from(*b)).wrapping_mul(0x100_0000_01b3)
        });
        StateId {
            iteration,
            fnv1a64: format!("{hash:016x}"),
        }
    }
}

fn trained() -> String {
    "trained".to_string()
}

/// The name of the checkpoint folder for `iteration`.
pub fn checkpoint_name(iteration: usize) -> String {
    format!("ckpt-{iteration:06}")
}

/// Writes `bytes` to `path` atomically: a temporary file in the same folder, created new (never
/// opened through a link or over an old file), synced, and renamed over `path` (which replaces
/// a link there rather than writing through it).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = path.parent().unwrap_or(Path::new("."));
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy())
        .unwrap_or_default();
    let tmp = dir.join(format!(".{name}.tmp-{}", std::process::id()));
    let create = || {
        std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&tmp)
    };
    let write = || -> std::io::Result<()> {
        let mut file = match create() {
            // A leftover of a killed process that had this pid, or a planted link: removed
            // (the link itself, not what it points to), then created afresh.
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                std::fs::remove_file(&tmp)?;
                create()?
            }
            other => other?,
        };
        file.write_all(bytes)?;
        file.sync_all()?;
        std::fs::rename(&tmp, path)
    };
    write().map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        Error::io(path, e)
    })
}

/// Removes the temporary files ([`write_atomic`]'s `.NAME.tmp-PID`) that processes killed in a
/// write left in the run directory `dir` and its checkpoint folders; only the holder of the
/// run's lock calls it, so no live writer owns them.
pub fn remove_temporaries(dir: &Path) {
    let folders = std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with("ckpt-"))
        .filter(|e| e.file_type().is_ok_and(|t| t.is_dir()))
        .map(|e| e.path());
    for folder in std::iter::once(dir.to_path_buf()).chain(folders) {
        for entry in std::fs::read_dir(&folder).into_iter().flatten().flatten() {
            let name = entry.file_name().to_string_lossy().to_string();
            if name.starts_with('.') && name.contains(".tmp-") {
                let _ = std::fs::remove_file(entry.path());
            }
        }
    }
}

/// Creates `dir` and its parents, with a clear error.
pub fn create_dir(dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))
}

/// Creates the folder `dir` inside a run directory, or checks that it is a real folder: a link
/// there would receive the run's files somewhere else.
pub fn create_run_folder(dir: &Path) -> Result<()> {
    match std::fs::create_dir(dir) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
            let meta = std::fs::symlink_metadata(dir).map_err(|e| Error::io(dir, e))?;
            if meta.file_type().is_symlink() {
                Err(link_in_run(dir))
            } else if meta.is_dir() {
                Ok(())
            } else {
                Err(Error::checkpoint(dir, "is not a folder"))
            }
        }
        Err(e) => Err(Error::io(dir, e)),
    }
}

fn link_in_run(path: &Path) -> Error {
    Error::checkpoint(
        path,
        format!(
            "is a symbolic link; nothing of a run is written through a link (it could point \
             outside the run directory): remove it (`rm {}`) and run again",
            path.display()
        ),
    )
}

/// Refuses a run directory that holds a symbolic link (a lock file, a checkpoint folder, a
/// log linked elsewhere), naming the first.
pub fn refuse_links(dir: &Path) -> Result<()> {
    let entries = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    let mut links: Vec<PathBuf> = entries
        .flatten()
        .filter(|e| e.file_type().is_ok_and(|t| t.is_symlink()))
        .map(|e| e.path())
        .collect();
    links.sort();
    match links.first() {
        Some(link) => Err(link_in_run(link)),
        None => Ok(()),
    }
}

/// Saves a module's parameters as burnpack bytes at `path`, atomically.
/// The file of a checkpoint that holds the schedule's best parameters while the certify phase
/// trains rounds: the run ends with them where the rounds do not certify.
pub const SCHEDULE_BEST: &str = "schedule-best.bpk";

pub fn save_model(model: &ValueFn, path: &Path) -> Result<()> {
    let bytes = model
        .clone()
        .into_record()
        .into_bytes()
        .map_err(|e| Error::checkpoint(path, e))?;
    write_atomic(path, &bytes)
}

/// The number of parameters of `model` that are NaN or infinite.
pub fn non_finite_parameters(model: &ValueFn) -> usize {
    struct Count(usize);
    impl ModuleVisitor for Count {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            self.0 += values(param.val())
                .iter()
                .filter(|v| !v.is_finite())
                .count();
        }
    }
    let mut count = Count(0);
    model.visit(&mut count);
    count.0
}

/// Reads a whole file.
pub fn read_bytes(path: &Path) -> Result<Bytes> {
    let bytes = crate::input::read_capped(path, "a checkpoint", crate::input::MAX_WEIGHT_BYTES)?;
    Ok(Bytes::from_bytes_vec(bytes))
}

/// Loads parameters saved by [`save_model`] into `model` (which fixes d, m and n_th); a file that
/// is corrupt or of another shape is an error naming it.
pub fn load_model(model: ValueFn, path: &Path) -> Result<ValueFn> {
    let bytes = read_bytes(path)?;
    let record = ModuleRecord::from_bytes(bytes)
        .map_err(|e| Error::checkpoint(path, format!("not a readable model checkpoint: {e}")))?;
    model.try_load_record(record).map_err(|e| {
        Error::checkpoint(
            path,
            format!("the parameters do not fit the run's config (d, m, n_th): {e}"),
        )
    })
}

/// Writes the resolved config to `dir/config.toml`.
pub fn save_config(config: &RunConfig, dir: &Path) -> Result<()> {
    write_atomic(&dir.join("config.toml"), config.to_toml().as_bytes())
}

/// Writes `state` as the run's commit point, then removes the checkpoint folders it no longer
/// needs: all but the new one and the one the previous `state.json` named, which a reader
/// (`eval` of a run in training) that read that state just before may still be loading.
pub fn commit_state(dir: &Path, state: &RunState) -> Result<()> {
    let previous = std::fs::read_to_string(dir.join("state.json"))
        .ok()
        .and_then(|text| serde_json::from_str::<RunState>(&text).ok())
        .map(|s| s.checkpoint);
    let json = serde_json::to_string_pretty(state).expect("state serialises");
    write_atomic(&dir.join("state.json"), json.as_bytes())?;
    if let Ok(entries) = std::fs::read_dir(dir) {
        for entry in entries.flatten() {
            let name = entry.file_name().to_string_lossy().to_string();
            let kept = name == state.checkpoint || Some(&name) == previous.as_ref();
            if name.starts_with("ckpt-") && !kept {
                let _ = std::fs::remove_dir_all(entry.path());
            }
        }
    }
    Ok(())
}

/// Whether `dir` is a run directory (it holds a run's state or its lock).
pub fn is_run_dir(dir: &Path) -> bool {
    dir.join("state.json").exists() || dir.join(super::LOCK_FILE).exists()
}

/// Refuses an output file `out` (given as `flag`) that is a run directory or lies inside one:
/// a command that reads a run must not overwrite it, nor any other run.
pub fn refuse_inside_run(out: &Path, flag: &str) -> Result<()> {
    let parent = out.parent().filter(|p| !p.as_os_str().is_empty());
    let start = std::fs::canonicalize(parent.unwrap_or(Path::new(".")))
        .unwrap_or_else(|_| parent.unwrap_or(Path::new(".")).to_path_buf());
    let inside = std::iter::once(out)
        .chain(start.ancestors())
        .find(|dir| dir.is_dir() && is_run_dir(dir));
    match inside {
        Some(run) => Err(Error::Invalid(format!(
            "{flag} {}: inside the run directory {}; write it elsewhere (a run's files are \
             written only by `train`)",
            out.display(),
            run.display()
        ))),
        None => Ok(()),
    }
}

/// What to do with a run directory that holds no committed checkpoint.
pub fn no_checkpoint_advice(dir: &Path) -> String {
    format!(
        "no checkpoint was committed in this run directory (the run stopped before its first \
         checkpoint, or it is not a run); to start over, remove it (`rm -r {}`) and train again",
        dir.display()
    )
}

/// Whether `dir` holds a committed checkpoint.
pub fn has_checkpoint(dir: &Path) -> bool {
    dir.join("state.json").is_file()
}

/// A run directory that has been read back: its config, its state, and where its files are.
#[derive(Debug, Clone)]
pub struct RunDir {
    pub dir: PathBuf,
    pub config: RunConfig,
    pub state: RunState,
}

impl RunDir {
    /// Reads `dir/config.toml` and `dir/state.json`.
    pub fn open(dir: &Path) -> Result<Self> {
        if !dir.is_dir() {
            return Err(Error::checkpoint(dir, "no such run directory"));
        }
        let config_path = dir.join("config.toml");
        if !config_path.is_file() {
            return Err(Error::checkpoint(
                dir,
                "not a run directory: config.toml is missing",
            ));
        }
        let config = RunConfig::from_file(&config_path)?;
        let state_path = dir.join("state.json");
        let text = match read_text_capped(&state_path, "a run state", MAX_TEXT_BYTES) {
            Ok(text) => text,
            Err(Error::Io { source, .. }) if source.kind() == std::io::ErrorKind::NotFound => {
                return Err(Error::checkpoint(dir, no_checkpoint_advice(dir)));
            }
            Err(e) => return Err(e),
        };
        let state: RunState = serde_json::from_str(&text)
            .map_err(|e| Error::checkpoint(&state_path, format!("unreadable run state: {e}")))?;
        // The checkpoint must be a folder of this run, named after its iteration: a state that
        // points elsewhere (`../other/ckpt-…`) would read another run's parameters.
        if state.checkpoint != checkpoint_name(state.iteration) {
            return Err(Error::checkpoint(
                &state_path,
                format!(
                    "`checkpoint` is `{}`, but a run at iteration {} keeps its files in `{}` \
                     inside the run directory",
                    state.checkpoint,
                    state.iteration,
                    checkpoint_name(state.iteration)
                ),
            ));
        }
        if state.format != FORMAT {
            return Err(Error::checkpoint(
                &state_path,
                format!(
                    "run-directory format {} (this build reads {FORMAT})",
                    state.format
                ),
            ));
        }
        Ok(RunDir {
            dir: dir.to_path_buf(),
            config,
            state,
        })
    }

    /// The path of file `name` in the current checkpoint folder.
    pub fn file(&self, name: &str) -> PathBuf {
        self.dir.join(&self.state.checkpoint).join(name)
    }

    /// The run's problem with the multipliers its model was last trained with (after a
    /// `[train.switch]` the switched ones): what evaluating the run means.
    pub fn problem(&self) -> Result<Box<dyn Problem>> {
        let mut problem = build_problem(&self.config.problem_spec())?;
        problem.set_multipliers(self.config.multipliers_at(self.state.iteration.max(1)));
        Ok(problem)
    }

    /// An untrained Φ of the run's shape on `device`.
    pub fn blank_model(&self, device: &Device) -> Result<ValueFn> {
        let origin = self.dir.join("config.toml").display().to_string();
        budget::check_model(&self.config, self.config.problem.dim.unwrap_or(1), &origin)?;
        let problem = build_problem(&self.config.problem_spec())?;
        budget::check_model(&self.config, problem.state_dim(), &origin)?;
        Ok(self
            .config
            .value_fn_config(problem.state_dim())
            .init(self.config.train.seed, device))
    }

    /// The best validated Φ (the one evaluation uses), on `device`.
    pub fn best_model(&self, device: &Device) -> Result<ValueFn> {
        load_model(self.blank_model(device)?, &self.file("best.bpk"))
    }

    /// The schedule's best validated Φ kept through a certify phase that has begun a round
    /// (`schedule-best.bpk`), on `device`; `None` when the checkpoint has none.
    pub fn schedule_best_model(&self, device: &Device) -> Result<Option<ValueFn>> {
        let path = self.file(SCHEDULE_BEST);
        if !path.exists() {
            return Ok(None);
        }
        load_model(self.blank_model(device)?, &path).map(Some)
    }

    /// The last trained Φ, on `device`.
    pub fn last_model(&self, device: &Device) -> Result<ValueFn> {
        load_model(self.blank_model(device)?, &self.file("model.bpk"))
    }
}
