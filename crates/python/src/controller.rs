//! `neural_oc.Controller`: the library's real-time [`controller::Controller`] (u, ∇ₛΦ, RK4
//! steps of the closed loop) and Φ from the value function, for one state or a batch.

use std::sync::Mutex;

use burn::tensor::Device;
use neural_oc::controller;
use neural_oc::tensor_io::{matrix, values};
use neural_oc::value_fn::ValueFn;
use pyo3::prelude::*;

use crate::arrays::{States, output, states};

/// The feedback law of a trained run: `control(t, x)`, `value(t, x)`, `gradient(t, x)`,
/// `step(t, x, dt)`, for `x` of shape `(d,)` or `(n, d)`, float32 or float64 (other inputs are
/// read as float64); results come back in the dtype of `x`.
///
/// Safe to share between Python threads: one state at a time goes through one workspace under
/// a lock; a batch copies the workspace and runs without the GIL, its rows as matrix products
/// (the library's batched host kernel) spread over the cores.
#[pyclass(frozen, module = "neural_oc")]
pub struct Controller {
    /// The library's controller; its workspace is reused by one-state calls.
    inner: Mutex<controller::Controller>,
    /// Φ for `value`, evaluated with tensors on `device`.
    value_fn: Mutex<ValueFn>,
    device: Device,
    state_dim: usize,
    control_dim: usize,
}

impl Controller {
    pub fn new(inner: controller::Controller, value_fn: ValueFn, device: Device) -> Self {
        Controller {
            state_dim: inner.state_dim(),
            control_dim: inner.control_dim(),
            inner: Mutex::new(inner),
            value_fn: Mutex::new(value_fn),
            device,
        }
    }

    /// `one(controller, x)` for one state, under the lock with the GIL held (a call of a few
    /// microseconds); `batch(controller, x)` for `(n, d)` on a copy of the controller (θ is
    /// shared, not copied) without the GIL, so that other threads run meanwhile.
    fn compute(
        &self,
        py: Python<'_>,
        x: &States,
        one: impl FnOnce(&mut controller::Controller, &[f32]) -> Vec<f32>,
        batch: impl FnOnce(&mut controller::Controller, &[f32]) -> Vec<f32> + Send,
    ) -> Vec<f32> {
        if x.rows.is_none() {
            let mut ctl = self.inner.lock().unwrap_or_else(|e| e.into_inner());
            return one(&mut ctl, &x.values);
        }
        let mut ctl = self.inner.lock().unwrap_or_else(|e| e.into_inner()).clone();
        py.detach(|| batch(&mut ctl, &x.values))
    }
}

#[pymethods]
impl Controller {
    /// The state dimension d.
    #[getter]
    fn state_dim(&self) -> usize {
        self.state_dim
    }

    /// The control dimension c.
    #[getter]
    fn control_dim(&self) -> usize {
        self.control_dim
    }

    /// The feedback control u*(t, x, ∇ₓΦ(x, t)): shape `(c,)` for `x` of shape `(d,)`,
    /// `(n, c)` for `(n, d)`.
    fn control<'py>(
        &self,
        py: Python<'py>,
        t: f32,
        x: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let x = states(x, self.state_dim, "x")?;
        let c = self.control_dim;
        let one = |ctl: &mut controller::Controller, x: &[f32]| {
            let mut u = vec![0.0; c];
            ctl.control(t, x, &mut u);
            u
        };
        let u = self.compute(py, &x, one, |ctl, x| ctl.control_batch(t, x));
        output(py, u, x.rows, Some(c), x.dtype)
    }

    /// ∇ₛΦ(x, t) = (∇ₓΦ, ∂ₜΦ): shape `(d+1,)` for `x` of shape `(d,)`, `(n, d+1)` for `(n, d)`.
    fn gradient<'py>(
        &self,
        py: Python<'py>,
        t: f32,
        x: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let x = states(x, self.state_dim, "x")?;
        let d1 = self.state_dim + 1;
        let one = |ctl: &mut controller::Controller, x: &[f32]| {
            let mut g = vec![0.0; d1];
            ctl.gradient(t, x, &mut g);
            g
        };
        let g = self.compute(py, &x, one, |ctl, x| ctl.gradient_batch(t, x));
        output(py, g, x.rows, Some(d1), x.dtype)
    }

    /// One classical RK4 step of the closed loop from (t, x) to t + dt: the new state, of the
    /// shape of `x` (which is left as it is). With the safety filter, a step that would step
    /// over a barrier is done as half steps (`Controller::step`), each row of a batch on its own.
    fn step<'py>(
        &self,
        py: Python<'py>,
        t: f32,
        x: &Bound<'py, PyAny>,
        dt: f32,
    ) -> PyResult<Bound<'py, PyAny>> {
        let x = states(x, self.state_dim, "x")?;
        let one = |ctl: &mut controller::Controller, x: &[f32]| {
            let mut z = x.to_vec();
            ctl.step(t, &mut z, dt);
            z
        };
        let batch = |ctl: &mut controller::Controller, x: &[f32]| {
            let mut z = x.to_vec();
            ctl.step_batch(t, &mut z, dt);
            z
        };
        let z = self.compute(py, &x, one, batch);
        output(py, z, x.rows, Some(self.state_dim), x.dtype)
    }

    /// The value Φ(x, t): shape `()` for `x` of shape `(d,)`, `(n,)` for `(n, d)`.
    fn value<'py>(
        &self,
        py: Python<'py>,
        t: f32,
        x: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let x = states(x, self.state_dim, "x")?;
        let (n, d) = (x.n(), self.state_dim);
        let mut s = Vec::with_capacity(n * (d + 1));
        for xi in x.values.chunks_exact(d) {
            s.extend_from_slice(xi);
            s.push(t);
        }
        let phi = py.detach(|| {
            let value_fn = self.value_fn.lock().unwrap_or_else(|e| e.into_inner());
            // [n, d+1] → [n, 1]
            values(value_fn.value(matrix(s, n, d + 1, &self.device)))
        });
        output(py, phi, x.rows, None, x.dtype)
    }

    fn __repr__(&self) -> String {
        format!(
            "Controller(state_dim={}, control_dim={})",
            self.state_dim, self.control_dim
        )
    }
}
