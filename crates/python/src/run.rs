//! `neural_oc.train`, `neural_oc.Run`, `neural_oc.import_weights`, `neural_oc.scenarios`: the
//! CLI's commands called as functions, results as dicts and numpy arrays.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use neural_oc::cli::{
    BaselineArgs, CompareArgs, EvalArgs, ExportArgs, ImportArgs, PlotArgs, TrainArgs,
};
use neural_oc::config::RunConfig;
use neural_oc::device::{default_device_name, device_by_name};
use neural_oc::train::{Interrupt, IterationReport, Observer, RunDir, Trainer};
use pyo3::exceptions::PyKeyboardInterrupt;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList, PyString};

use crate::arrays::{Dtype, matrix_f64, output, states};
use crate::controller::Controller;
use crate::errors::{ConfigError, to_py};

/// How a config given as a dict is named in errors (`ConfigError.file`).
const DICT_ORIGIN: &str = "<config dict>";

/// `serde_json` text as Python objects (through the standard `json` module).
fn from_json<'py>(py: Python<'py>, text: &str) -> PyResult<Bound<'py, PyAny>> {
    py.import("json")?.call_method1("loads", (text,))
}

/// A config dict as the library's [`RunConfig`], with the checks of a TOML file: the dict goes
/// through JSON to TOML text, which [`RunConfig::from_toml`] parses.
fn config_from_dict(dict: &Bound<'_, PyDict>) -> PyResult<RunConfig> {
    let py = dict.py();
    let text: String = py
        .import("json")?
        .call_method1("dumps", (dict,))?
        .extract()?;
    let bad = |message: String| {
        let err = ConfigError::new_err(format!("{DICT_ORIGIN}: {message}"));
        let value = err.value(py);
        let _ = value.setattr("file", DICT_ORIGIN);
        let _ = value.setattr("key", py.None());
        err
    };
    let value: serde_json::Value = serde_json::from_str(&text).map_err(|e| bad(e.to_string()))?;
    let toml_text = toml::to_string(&value).map_err(|e| {
        bad(format!(
            "not expressible as TOML ({e}); None is not a value"
        ))
    })?;
    RunConfig::from_toml(&toml_text, DICT_ORIGIN).map_err(to_py)
}

/// Hands each logged row to the Python callback and turns a pending Ctrl-C (or an exception
/// of the callback) into the library's interrupt, so the training commits a checkpoint and
/// stops.
struct PythonObserver {
    callback: Option<Py<PyAny>>,
    interrupt: Interrupt,
    /// What stopped the training from Python: KeyboardInterrupt, or the callback's exception.
    error: Arc<Mutex<Option<PyErr>>>,
}

impl Observer for PythonObserver {
    fn on_iteration(&mut self, trainer: &Trainer, r: &IterationReport) -> neural_oc::Result<()> {
        let freq = trainer.config().train.log_freq;
        let logged = r.iteration.is_multiple_of(freq) || r.val.is_some() || r.iteration == r.iters;
        Python::attach(|py| {
            let mut result = py.check_signals();
            if result.is_ok()
                && logged
                && let Some(callback) = &self.callback
            {
                let row = serde_json::to_string(r).expect("report serialises");
                result = from_json(py, &row).and_then(|row| callback.call1(py, (row,)).map(drop));
            }
            if let Err(e) = result {
                let mut slot = self.error.lock().unwrap_or_else(|p| p.into_inner());
                slot.get_or_insert(e);
                self.interrupt.raise();
            }
        });
        Ok(())
    }
}

/// Trains (fresh or resumed) as `neural-oc train` with `args`, without the GIL; a Ctrl-C or a
/// callback's exception commits a checkpoint and is raised.
fn train_with(
    py: Python<'_>,
    args: TrainArgs,
    config: Option<(RunConfig, String)>,
    callback: Option<Py<PyAny>>,
) -> PyResult<Run> {
    let device = args.device.clone();
    let interrupt = Interrupt::new();
    let error = Arc::new(Mutex::new(None));
    let observer = PythonObserver {
        callback,
        interrupt: interrupt.clone(),
        error: Arc::clone(&error),
    };
    let result = py.detach(move || {
        let extra: Vec<Box<dyn Observer>> = vec![Box::new(observer)];
        neural_oc::cli::train_run(&args, config, extra, &interrupt)
    });
    let stopped = error.lock().unwrap_or_else(|p| p.into_inner()).take();
    match (result, stopped) {
        (Ok(dir), _) => Ok(Run { dir, device }),
        (Err(e @ neural_oc::Error::Interrupted { .. }), Some(cause)) => {
            if cause.is_instance_of::<PyKeyboardInterrupt>(py) {
                Err(PyKeyboardInterrupt::new_err(e.to_string()))
            } else {
                // The callback's own exception, its cause the checkpoint that was committed.
                let note = PyKeyboardInterrupt::new_err(e.to_string());
                cause.set_cause(py, Some(note));
                Err(cause)
            }
        }
        (Err(e), _) => Err(to_py(e)),
    }
}

/// Trains the value function Φ and returns the run.
///
/// `config` is a path to a TOML file, a dict with the same sections and keys (the same checks
/// and errors; ``ConfigError.file`` is then ``"<config dict>"``), or None for the corridor.
/// `out` is the run directory (default ``runs/<config name>/``, for a dict
/// ``runs/<problem name>/``); `iters` and `seed` override the config's. `callback(row)` is
/// called with each logged row (the dicts of ``Run.metrics()``). Ctrl-C commits a checkpoint
/// of the last iteration and raises KeyboardInterrupt; resume with ``Run(out).resume()``.
/// The GIL is released while training.
#[pyfunction]
#[pyo3(signature = (config=None, *, out=None, iters=None, seed=None, device=None, progress=true, callback=None))]
#[allow(clippy::too_many_arguments)]
pub fn train(
    py: Python<'_>,
    config: Option<&Bound<'_, PyAny>>,
    out: Option<PathBuf>,
    iters: Option<usize>,
    seed: Option<u64>,
    device: Option<String>,
    progress: bool,
    callback: Option<Py<PyAny>>,
) -> PyResult<Run> {
    let (path, parsed) = match config {
        None => (None, None),
        Some(c) => match c.cast::<PyDict>() {
            Ok(dict) => {
                let config = config_from_dict(dict)?;
                let name = config.problem.name.clone();
                (None, Some((config, name)))
            }
            Err(_) => (Some(c.extract::<PathBuf>()?), None),
        },
    };
    let args = TrainArgs {
        config: path,
        resume: None,
        iters,
        seed,
        out,
        device: device.unwrap_or_else(|| default_device_name().to_string()),
        quiet: !progress,
        reset_optimizer: false,
        no_certify: false,
    };
    train_with(py, args, parsed, callback)
}

/// Imports weights trained with the reference implementation (``NAME.safetensors`` or
/// ``NAME.pth``) into the new run directory `out`, as ``neural-oc import``. `problem` names the
/// problem when the file does not (or overrides it); `alph` gives the multipliers
/// (α₁, α₂, α₃, β₁, β₂, β₃) when the file does not carry them; `config` is a TOML file whose
/// ``[problem]`` the weights are for (your own dynamics, say), as ``import --config``.
#[pyfunction]
#[pyo3(signature = (file, out, config=None, *, problem=None, alph=None, device=None))]
pub fn import_weights(
    py: Python<'_>,
    file: PathBuf,
    out: PathBuf,
    config: Option<PathBuf>,
    problem: Option<String>,
    alph: Option<Vec<f64>>,
    device: Option<String>,
) -> PyResult<Run> {
    let device = device.unwrap_or_else(|| default_device_name().to_string());
    let args = ImportArgs {
        weights: file,
        out: out.clone(),
        problem,
        config,
        alph: alph.map(|v| join(&v)),
        device: device.clone(),
    };
    py.detach(|| neural_oc::cli::import(args)).map_err(to_py)?;
    Ok(Run { dir: out, device })
}

/// The names a config's ``[problem] name`` may give for a shipped problem.
#[pyfunction]
pub fn scenarios() -> Vec<String> {
    neural_oc::problem::scenario::problem_names()
}

/// A shock given as ``"T:ξ1,…,ξd"`` or ``(T, ξ)``, as the CLI's text.
fn shock_text(shock: Option<&Bound<'_, PyAny>>) -> PyResult<Option<String>> {
    match shock {
        None => Ok(None),
        Some(s) if s.is_instance_of::<PyString>() => Ok(Some(s.extract::<String>()?)),
        Some(s) => {
            let (time, xi): (f64, Vec<f64>) = s.extract()?;
            Ok(Some(format!("{time}:{}", join(&xi))))
        }
    }
}

/// `safety_filter=`: off (`None`, `False`), the run's `[safety_filter]` (`True`), or a dict of
/// its keys that replace the run's (``{"gamma": 10, "max_splits": 6}``), as `--filter`'s text.
/// The dict's keys and values are checked here, so that an error names `safety_filter`.
fn filter_arg(arg: Option<&Bound<'_, PyAny>>) -> PyResult<(bool, Option<String>)> {
    let Some(arg) = arg else {
        return Ok((false, None));
    };
    if let Ok(on) = arg.extract::<bool>() {
        return Ok((on, None));
    }
    let dict = arg.cast::<PyDict>().map_err(|_| {
        invalid(format!(
            "safety_filter must be True, False or a dict of the filter's settings ({}), got {}",
            neural_oc::safety::FILTER_KEYS,
            arg.get_type()
                .name()
                .map_or_else(|_| "?".to_string(), |n| n.to_string())
        ))
    })?;
    let mut pairs = Vec::new();
    for (key, value) in dict.iter() {
        let key: String = key.extract().map_err(|_| {
            invalid(format!(
                "safety_filter: the keys must be strings ({})",
                neural_oc::safety::FILTER_KEYS
            ))
        })?;
        let value = match value.extract::<i64>() {
            Ok(i) if !value.is_instance_of::<pyo3::types::PyBool>() => i.to_string(),
            _ => match value.extract::<f64>() {
                Ok(x) if !value.is_instance_of::<pyo3::types::PyBool>() => format!("{x:?}"),
                _ => {
                    return Err(to_py(neural_oc::Error::ConfigKey {
                        path: "safety_filter".into(),
                        key,
                        message: "must be a number".into(),
                    }));
                }
            },
        };
        pairs.push(format!("{key}={value}"));
    }
    let text = pairs.join(",");
    neural_oc::safety::FilterOptions::default()
        .with_overrides(&text, "safety_filter")
        .map_err(to_py)?;
    Ok((true, Some(text)))
}

/// An error of the arguments, as the library's (an [`crate::errors::InvalidInputError`]).
fn invalid(message: String) -> PyErr {
    to_py(neural_oc::Error::Invalid(message))
}

/// `v` as the CLI's comma-separated vector.
fn join(v: &[f64]) -> String {
    v.iter().map(f64::to_string).collect::<Vec<_>>().join(",")
}

/// A run directory (from ``train`` or ``import_weights``): evaluate it, roll it out, read its
/// metrics and config, resume it, take its controller.
#[pyclass(frozen, module = "neural_oc")]
pub struct Run {
    dir: PathBuf,
    device: String,
}

impl Run {
    /// `eval --json`'s arguments for this run (no states file, no filter).
    fn eval_args(
        &self,
        nt: usize,
        x0: Option<String>,
        shock: Option<&Bound<'_, PyAny>>,
        last: bool,
    ) -> PyResult<EvalArgs> {
        Ok(EvalArgs {
            checkpoint: self.dir.clone(),
            nt,
            x0,
            states: None,
            last,
            shock: shock_text(shock)?,
            safety_filter: false,
            filter: None,
            certify: false,
            json: true,
            device: self.device.clone(),
        })
    }

    fn open(&self) -> PyResult<RunDir> {
        RunDir::open(&self.dir).map_err(to_py)
    }

    fn controller_parts(
        &self,
        (safety_filter, filter): (bool, Option<String>),
    ) -> neural_oc::Result<Controller> {
        let device = device_by_name(&self.device)?;
        let run = RunDir::open(&self.dir)?;
        let problem = run.problem()?;
        let value_fn = run.best_model(&device)?;
        let mut inner = neural_oc::controller::Controller::new(&value_fn, problem.as_ref())?;
        if let Some(options) =
            neural_oc::cli::filter_options_if(&run, safety_filter, filter.as_deref())?
        {
            let filter = neural_oc::safety::SafetyFilter::new(problem.as_ref(), options)?;
            inner.set_safety_filter(Some(filter));
        }
        Ok(Controller::new(inner, value_fn, device))
    }
}

#[pymethods]
impl Run {
    /// Opens the run in `path` (a directory with ``state.json``).
    #[new]
    #[pyo3(signature = (path, *, device=None))]
    fn new(path: PathBuf, device: Option<String>) -> PyResult<Self> {
        let run = Run {
            dir: path,
            device: device.unwrap_or_else(|| default_device_name().to_string()),
        };
        run.open()?;
        Ok(run)
    }

    /// The run directory.
    #[getter]
    fn path(&self) -> PathBuf {
        self.dir.clone()
    }

    /// The resolved config as a dict (the run's ``config.toml``, every default written out).
    #[getter]
    fn config<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let run = self.open()?;
        from_json(
            py,
            &serde_json::to_string(&run.config).expect("config serialises"),
        )
    }

    /// The logged rows of ``metrics.jsonl``, one dict per row, in order.
    fn metrics<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let path = self.dir.join("metrics.jsonl");
        let text = match std::fs::read_to_string(&path) {
            Ok(text) => text,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => String::new(),
            Err(e) => return Err(to_py(neural_oc::Error::io(path, e))),
        };
        let rows: Vec<&str> = text.lines().filter(|l| !l.trim().is_empty()).collect();
        from_json(py, &format!("[{}]", rows.join(",")))
    }

    /// Evaluates the best validated Φ (``last=True``: the last parameters) from `x0` (default:
    /// the problem's x₀) with `nt` RK4 steps, as ``neural-oc eval --json``; `shock` is
    /// ``"T:ξ1,…,ξd"`` or ``(T, ξ)``. Returns the dict of the JSON keys.
    #[pyo3(signature = (x0=None, nt=50, shock=None, last=false))]
    fn eval<'py>(
        &self,
        py: Python<'py>,
        x0: Option<Vec<f64>>,
        nt: usize,
        shock: Option<&Bound<'py, PyAny>>,
        last: bool,
    ) -> PyResult<Bound<'py, PyAny>> {
        let args = self.eval_args(nt, x0.map(|v| join(&v)), shock, last)?;
        let report = py
            .detach(|| neural_oc::cli::eval_report(&args))
            .map_err(to_py)?;
        from_json(
            py,
            &serde_json::to_string(&report).expect("report serialises"),
        )
    }

    /// Certifies the best validated Φ as training's certify phase does, as ``neural-oc eval
    /// --certify --json``: from x₀ and over the first validation starts that do not collide
    /// at t = 0. With ``safety_filter=True`` (``--safety-filter``), of the closed loop with
    /// the safety filter (a dict of its settings replaces the run's ``[safety_filter]`` keys,
    /// as ``--filter``), and the dict has the filter's ``interventions``. Returns the dict
    /// (``certified``, ``safety_filter``, ``check`` with the certificates ``x0``,
    /// ``x0_eval_nt`` and ``starts``, ``violated``, ``terms``, ``pair_bound``). The GIL is
    /// released.
    #[pyo3(signature = (safety_filter = None))]
    fn certify<'py>(
        &self,
        py: Python<'py>,
        safety_filter: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let (on, filter) = filter_arg(safety_filter)?;
        let (dir, device) = (self.dir.clone(), self.device.clone());
        let report = py
            .detach(|| -> neural_oc::Result<_> {
                let device = device_by_name(&device)?;
                let run = RunDir::open(&dir)?;
                let options = neural_oc::cli::filter_options_if(&run, on, filter.as_deref())?;
                neural_oc::cli::certify_check(&run, &device, options)
            })
            .map_err(to_py)?;
        from_json(
            py,
            &serde_json::to_string(&report).expect("report serialises"),
        )
    }

    /// Evaluates each of the initial states `x` (shape ``(n, d)``; one state ``(d,)`` counts
    /// as n = 1; float32 or float64) as :meth:`eval` does all of them (``eval --states``
    /// prints the means of these columns): a dict of float64 arrays of shape ``(n,)`` with
    /// the keys of ``eval --json`` (``l_plus_G``, ``l``, ``G``, ``HJt``, ``HJfin``,
    /// ``HJgrad``, ``Q``, ``W``; not the collision certificate, a worst case over the states).
    /// `shock` (as in :meth:`eval`) is applied to every state. The GIL is released.
    #[pyo3(signature = (x, nt=50, shock=None, last=false))]
    fn eval_states<'py>(
        &self,
        py: Python<'py>,
        x: &Bound<'py, PyAny>,
        nt: usize,
        shock: Option<&Bound<'py, PyAny>>,
        last: bool,
    ) -> PyResult<Bound<'py, PyDict>> {
        let d = self.open()?.problem().map_err(to_py)?.state_dim();
        let x = states(x, d, "x")?;
        let args = self.eval_args(nt, None, shock, last)?;
        let columns = py
            .detach(|| neural_oc::cli::eval_state_columns(&args, Some(&x.values)))
            .map_err(to_py)?;
        let dict = PyDict::new(py);
        for (key, values) in columns.columns() {
            dict.set_item(key, numpy::PyArray1::from_slice(py, values))?;
        }
        Ok(dict)
    }

    /// Solves the discrete problem of one initial state with the paper's baseline (L-BFGS on
    /// the controls of an Euler grid), as ``neural-oc baseline --checkpoint RUN --json``: from
    /// `x0` (default: the problem's x₀) at `t0` (default 0) on `nt` Euler steps; with `shock`
    /// (``"T:ξ"`` or ``(T, ξ)``) from the network's state at T plus ξ, re-solved on [T, 1];
    /// `warm_start` starts from the network's own controls; `out` also writes the solution's
    /// JSON file. Returns the ``--json`` dict (``l_plus_G``, ``l``, ``G``, ``iterations``,
    /// ``evaluations``, ``seconds``, ``status``) with the solution as float64 arrays:
    /// ``times`` ``(nt+1,)``, ``states`` ``(nt+1, d)``, ``controls`` ``(nt, c)``. The GIL is
    /// released.
    #[pyo3(signature = (x0=None, *, t0=None, nt=50, shock=None, warm_start=false, max_iters=1000, out=None))]
    #[allow(clippy::too_many_arguments)]
    fn baseline<'py>(
        &self,
        py: Python<'py>,
        x0: Option<Vec<f64>>,
        t0: Option<f32>,
        nt: usize,
        shock: Option<&Bound<'py, PyAny>>,
        warm_start: bool,
        max_iters: usize,
        out: Option<PathBuf>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let shock = shock_text(shock)?;
        if t0.is_some() && shock.is_some() {
            // The CLI's parser refuses --t0 with --shock.
            return Err(invalid("baseline: give t0 or shock, not both".into()));
        }
        let args = BaselineArgs {
            config: None,
            checkpoint: Some(self.dir.clone()),
            x0: x0.map(|v| join(&v)),
            t0,
            nt,
            shock,
            warm_start,
            max_iters,
            json: true,
            out,
            device: self.device.clone(),
        };
        let solved = py
            .detach(|| neural_oc::cli::baseline_solve(&args))
            .map_err(to_py)?;
        let report = &solved.report;
        let summary = serde_json::to_string(&report.summary()).expect("summary serialises");
        let dict = from_json(py, &summary)?;
        let rows = |m: &[Vec<f32>]| {
            let cols = m.first().map_or(0, Vec::len);
            matrix_f64(py, m.concat(), m.len(), cols)
        };
        let times: Vec<f64> = report.times.iter().map(|&t| f64::from(t)).collect();
        dict.set_item("times", numpy::PyArray1::from_vec(py, times))?;
        dict.set_item("states", rows(&report.states))?;
        dict.set_item("controls", rows(&report.controls))?;
        Ok(dict)
    }

    /// Table I of the paper for this run, as ``neural-oc compare --json``: the network against
    /// the baseline from x₀ and after each of the problem's shocks, `nt` RK4 steps of the
    /// network (and Euler steps of the baseline). `warm_start` starts the baseline from the
    /// network's controls; `safety_filter` adds a row ``"NN + safety filter"`` per scenario
    /// (the network through the run-time safety filter; a dict of its settings replaces the
    /// run's ``[safety_filter]`` keys); `last` takes the last parameters;
    /// `out` is a folder for
    /// ``table.md``, ``results.json`` and ``trajectories.json`` (for ``plot(...,
    /// from_compare=out)``). Returns ``{"problem", "nt", "rows": [...]}``. The GIL is
    /// released.
    #[pyo3(signature = (*, nt=50, warm_start=false, safety_filter=None, last=false, out=None))]
    fn compare<'py>(
        &self,
        py: Python<'py>,
        nt: usize,
        warm_start: bool,
        safety_filter: Option<&Bound<'py, PyAny>>,
        last: bool,
        out: Option<PathBuf>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let (safety_filter, filter) = filter_arg(safety_filter)?;
        let args = CompareArgs {
            checkpoint: self.dir.clone(),
            nt,
            warm_start,
            safety_filter,
            filter,
            last,
            json: true,
            out,
            device: self.device.clone(),
        };
        let results = py
            .detach(|| neural_oc::cli::compare_results(&args))
            .map_err(to_py)?;
        from_json(
            py,
            &serde_json::to_string(&results).expect("results serialise"),
        )
    }

    /// Draws one closed-loop rollout to `path` (``.svg``, ``.png``, or ``.gif`` an animation),
    /// as ``neural-oc plot``: from `x0` (default: the problem's x₀) with `nt` RK4 steps, a
    /// `shock` (``"T:ξ"`` or ``(T, ξ)``) drawn as arrows, or the closed loop with the
    /// `safety_filter` (``True`` or a dict of its settings); `baseline` a JSON file of a baseline trajectory to draw in grey
    /// (``baseline(out=...)``'s file, or a ``compare`` folder's ``trajectories.json``);
    /// `size` ``(width, height)`` or ``"WxH"`` in pixels. Returns `path`.
    ///
    /// With ``from_compare=DIR`` (a ``compare(out=DIR)`` folder) it draws the paper's Fig. 2
    /// instead, one ``fig2-<scenario>.svg`` and ``.png`` per scenario, into the folder `path`,
    /// and returns the list of files. The GIL is released.
    #[pyo3(signature = (path, *, x0=None, nt=50, shock=None, safety_filter=None, baseline=None, size=None, last=false, from_compare=None))]
    #[allow(clippy::too_many_arguments)]
    fn plot<'py>(
        &self,
        py: Python<'py>,
        path: PathBuf,
        x0: Option<Vec<f64>>,
        nt: usize,
        shock: Option<&Bound<'py, PyAny>>,
        safety_filter: Option<&Bound<'py, PyAny>>,
        baseline: Option<PathBuf>,
        size: Option<&Bound<'py, PyAny>>,
        last: bool,
        from_compare: Option<PathBuf>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let size = match size {
            None => "800x800".to_string(),
            Some(s) if s.is_instance_of::<PyString>() => s.extract::<String>()?,
            Some(s) => {
                let (w, h): (u32, u32) = s.extract()?;
                format!("{w}x{h}")
            }
        };
        let shock = shock_text(shock)?;
        let (safety_filter, filter) = filter_arg(safety_filter)?;
        if from_compare.is_some() && (x0.is_some() || shock.is_some() || baseline.is_some() || last)
        {
            // The CLI's parser refuses --from-compare with these.
            return Err(invalid(
                "plot: from_compare draws the saved trajectories; x0, shock, baseline and last \
                 do not apply"
                    .into(),
            ));
        }
        let compare_figures = from_compare.is_some();
        let args = PlotArgs {
            checkpoint: Some(self.dir.clone()),
            from_compare,
            x0: x0.map(|v| join(&v)),
            shock,
            safety_filter,
            filter,
            nt,
            baseline,
            out: path,
            size,
            last,
            device: self.device.clone(),
        };
        let written = py
            .detach(|| neural_oc::cli::plot_figures(&args))
            .map_err(to_py)?;
        let paths: Vec<PathBuf> = written.into_iter().map(|w| w.path).collect();
        if compare_figures {
            return Ok(PyList::new(py, paths)?.into_any());
        }
        Ok(paths.into_iter().next().into_pyobject(py)?.into_any())
    }

    /// The closed loop from `x0` (default: the problem's x₀) on `nt` RK4 steps over [0, 1]:
    /// ``(t, x, u)`` of shapes ``(nt+1,)``, ``(nt+1, d)``, ``(nt+1, c)`` (float64; the
    /// controller's float32 numbers), u the feedback control at each grid point.
    #[pyo3(signature = (x0=None, nt=50))]
    fn rollout<'py>(
        &self,
        py: Python<'py>,
        x0: Option<Vec<f64>>,
        nt: usize,
    ) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>, Bound<'py, PyAny>)> {
        if nt == 0 {
            return Err(to_py(neural_oc::Error::Invalid(
                "nt must be at least 1".into(),
            )));
        }
        let dir = self.dir.clone();
        let device = self.device.clone();
        let (ts, xs, us, d, c) = py
            .detach(move || closed_loop(&dir, &device, x0, nt))
            .map_err(to_py)?;
        Ok((
            output(py, ts, Some(nt + 1), None, Dtype::F64)?,
            matrix_f64(py, xs, nt + 1, d),
            matrix_f64(py, us, nt + 1, c),
        ))
    }

    /// The run's feedback law (best validated Φ) as a :class:`Controller`. With
    /// ``safety_filter=True`` its ``control`` and ``step`` return the safety filter's least
    /// change of u* that keeps agents 2r apart and out of hard obstacles (``eval
    /// --safety-filter``), with the run's ``[safety_filter]`` settings; a dict of them
    /// (``{"gamma": 10, "max_splits": 6}``) replaces those keys. ``value`` and ``gradient``
    /// are Φ's.
    #[pyo3(signature = (*, safety_filter=None))]
    fn controller(
        &self,
        py: Python<'_>,
        safety_filter: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Controller> {
        let filter = filter_arg(safety_filter)?;
        py.detach(|| self.controller_parts(filter)).map_err(to_py)
    }

    /// Continues the training from its last checkpoint, to `iters` in all (default: the
    /// config's), as ``neural-oc train --resume``. Returns this run.
    #[pyo3(signature = (iters=None, *, progress=true, callback=None, reset_optimizer=false))]
    fn resume(
        &self,
        py: Python<'_>,
        iters: Option<usize>,
        progress: bool,
        callback: Option<Py<PyAny>>,
        reset_optimizer: bool,
    ) -> PyResult<Run> {
        let args = TrainArgs {
            config: None,
            resume: Some(self.dir.clone()),
            iters,
            seed: None,
            out: None,
            device: self.device.clone(),
            quiet: !progress,
            reset_optimizer,
            no_certify: false,
        };
        train_with(py, args, None, callback)
    }

    /// Writes the best parameters to `path`: ``*.onnx`` the feedback law as an ONNX model
    /// (`outputs` among ``"control"``, ``"value"``, ``"gradient"``; default control), any
    /// other name the reference's safetensors layout. As ``neural-oc export``.
    #[pyo3(signature = (path, *, outputs=None))]
    fn export(&self, py: Python<'_>, path: PathBuf, outputs: Option<Vec<String>>) -> PyResult<()> {
        let onnx = path.extension().is_some_and(|e| e == "onnx");
        let args = ExportArgs {
            checkpoint: self.dir.clone(),
            out: (!onnx).then(|| path.clone()),
            onnx: onnx.then(|| path.clone()),
            outputs: outputs.map(|o| o.join(",")),
            device: self.device.clone(),
        };
        py.detach(|| neural_oc::cli::export(args)).map_err(to_py)
    }

    fn __repr__(&self) -> String {
        format!("Run({:?})", self.dir.display().to_string())
    }
}

/// The closed loop of the run's controller: t `[nt+1]`, x `[nt+1, d]`, u `[nt+1, c]`, d, c.
type Path3 = (Vec<f32>, Vec<f32>, Vec<f32>, usize, usize);

fn closed_loop(
    dir: &Path,
    device: &str,
    x0: Option<Vec<f64>>,
    nt: usize,
) -> neural_oc::Result<Path3> {
    let device = device_by_name(device)?;
    let run = RunDir::open(dir)?;
    let problem = run.problem()?;
    let value_fn = run.best_model(&device)?;
    let mut ctl = neural_oc::controller::Controller::new(&value_fn, problem.as_ref())?;
    let (d, c) = (ctl.state_dim(), ctl.control_dim());
    let mut x: Vec<f32> = match x0 {
        Some(v) => {
            if v.len() != d {
                return Err(neural_oc::Error::Dimension {
                    what: "x0".into(),
                    expected: d,
                    found: v.len(),
                });
            }
            v.into_iter().map(|v| v as f32).collect()
        }
        None => problem.initial_state().to_vec(),
    };
    let h = 1.0 / nt as f32;
    let (mut ts, mut xs, mut us) = (Vec::new(), Vec::new(), Vec::new());
    let mut u = vec![0.0f32; c];
    for k in 0..=nt {
        // The grid of Controller::rollout: t_k = k h.
        let t = k as f32 * h;
        ctl.control(t, &x, &mut u);
        ts.push(t);
        xs.extend_from_slice(&x);
        us.extend_from_slice(&u);
        if k < nt {
            ctl.step(t, &mut x, h);
        }
    }
    Ok((ts, xs, us, d, c))
}
