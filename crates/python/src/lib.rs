//! `import neural_oc`: the Python binding of the library (PyO3), a thin shell like the CLI.
//!
//! It converts types (numpy arrays, dicts, paths), releases the GIL around the library's work
//! and maps [`neural_oc::Error`] to Python exceptions ([`errors`]); every computation is the
//! library's, called as the CLI calls it ([`neural_oc::cli::train_run`],
//! [`neural_oc::cli::eval_report`], [`neural_oc::cli::import`], [`neural_oc::cli::export`],
//! [`neural_oc::controller::Controller`]).

mod arrays;
mod controller;
mod errors;
mod run;

use pyo3::prelude::*;

/// The compiled part of the `neural_oc` package (see `python/neural_oc/__init__.py`).
#[pymodule]
fn _neural_oc(m: &Bound<'_, PyModule>) -> PyResult<()> {
    errors::register(m)?;
    // A bad NEURAL_OC_ISA fails the import with the package's InvalidInputError.
    neural_oc::ops::check_environment().map_err(errors::to_py)?;
    m.add_class::<run::Run>()?;
    m.add_class::<controller::Controller>()?;
    m.add_function(wrap_pyfunction!(run::train, m)?)?;
    m.add_function(wrap_pyfunction!(run::import_weights, m)?)?;
    m.add_function(wrap_pyfunction!(run::scenarios, m)?)?;
    Ok(())
}
