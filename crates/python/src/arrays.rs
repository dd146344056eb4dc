//! numpy arrays in and out: states `(d,)` or `(n, d)` of float32 or float64 (anything else
//! array-like is read as float64), results in the caller's dtype.

use numpy::ndarray::{Array2, ArrayD, IxDyn};
use numpy::{IntoPyArray, PyArrayDyn, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::prelude::*;

use crate::errors::dimension;

/// The dtype results are returned in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dtype {
    F32,
    F64,
}

/// States read from Python: `values` row-major `[n, d]`; `rows` is `None` for one state of
/// shape `(d,)`.
#[derive(Debug)]
pub struct States {
    pub values: Vec<f32>,
    pub rows: Option<usize>,
    pub dtype: Dtype,
}

impl States {
    /// The number of states.
    pub fn n(&self) -> usize {
        self.rows.unwrap_or(1)
    }
}

/// Reads `x` as states of dimension `d`: shape `(d,)` or `(n, d)`.
pub fn states(x: &Bound<'_, PyAny>, d: usize, what: &str) -> PyResult<States> {
    if let Ok(a) = x.cast::<PyArrayDyn<f32>>() {
        let shape = a.shape().to_vec();
        // `to_vec` copies memory order: only row-major arrays may take that short cut.
        let values = match a.is_c_contiguous().then(|| a.to_vec().ok()).flatten() {
            Some(values) => values,
            None => a.readonly().as_array().iter().copied().collect(),
        };
        return checked(values, &shape, Dtype::F32, d, what);
    }
    let a = match x.cast::<PyArrayDyn<f64>>() {
        Ok(a) => a.clone(),
        Err(_) => {
            let np = x.py().import("numpy")?;
            let converted = np.call_method1("asarray", (x, np.getattr("float64")?))?;
            converted
                .cast::<PyArrayDyn<f64>>()
                .map_err(|_| dimension(format!("{what}: not an array of numbers")))?
                .clone()
        }
    };
    let shape = a.shape().to_vec();
    let values = a.readonly().as_array().iter().map(|&v| v as f32).collect();
    checked(values, &shape, Dtype::F64, d, what)
}

fn checked(
    values: Vec<f32>,
    shape: &[usize],
    dtype: Dtype,
    d: usize,
    what: &str,
) -> PyResult<States> {
    let rows = match *shape {
        [k] if k == d => None,
        [n, k] if k == d => Some(n),
        _ => {
            return Err(dimension(format!(
                "{what}: expected shape ({d},) or (n, {d}), got {}",
                shape_text(shape)
            )));
        }
    };
    Ok(States {
        values,
        rows,
        dtype,
    })
}

/// `(a, b)` as Python writes a shape.
fn shape_text(shape: &[usize]) -> String {
    match shape {
        [k] => format!("({k},)"),
        _ => format!(
            "({})",
            shape
                .iter()
                .map(usize::to_string)
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

/// `values` (`[rows, width]` row-major) as an array of shape `(width,)` for one state or
/// `(n, width)`, in `dtype`; `width` `None` drops that axis (shape `()` or `(n,)`).
pub fn output<'py>(
    py: Python<'py>,
    values: Vec<f32>,
    rows: Option<usize>,
    width: Option<usize>,
    dtype: Dtype,
) -> PyResult<Bound<'py, PyAny>> {
    let mut shape = Vec::with_capacity(2);
    shape.extend(rows);
    shape.extend(width);
    let scalar = shape.is_empty();
    let array = match dtype {
        Dtype::F32 => shaped(values, &shape).into_pyarray(py).into_any(),
        Dtype::F64 => {
            let wide: Vec<f64> = values.into_iter().map(f64::from).collect();
            shaped(wide, &shape).into_pyarray(py).into_any()
        }
    };
    if scalar {
        // A numpy scalar of the dtype, as `a[i]` of a 1-d array gives.
        return array.get_item(());
    }
    Ok(array)
}

fn shaped<T>(values: Vec<T>, shape: &[usize]) -> ArrayD<T> {
    ArrayD::from_shape_vec(IxDyn(shape), values).expect("values fill the shape")
}

/// `values` `[rows, cols]` as a float64 array of that shape.
pub fn matrix_f64(py: Python<'_>, values: Vec<f32>, rows: usize, cols: usize) -> Bound<'_, PyAny> {
    let wide: Vec<f64> = values.into_iter().map(f64::from).collect();
    Array2::from_shape_vec((rows, cols), wide)
        .expect("values fill the shape")
        .into_pyarray(py)
        .into_any()
}
