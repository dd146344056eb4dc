//! ∇ₛΦ as one host operation with its own reverse pass ([`crate::ops`]).
//!
//! On the CPU devices (ndarray, flex) the rollout evaluates ∇ₛΦ at every RK4 stage through
//! [`value_fn_gradient`]: the forward pass runs the host kernel of [`super::host_gradient`]
//! and, when autodiff tracks the inputs, keeps its intermediate values (the [`Tape`]) for the
//! hand-derived reverse pass. The autodiff graph then holds one node per stage for the whole
//! value function instead of a few dozen. Other devices keep the tensor formula
//! ([`super::ValueFn::gradient`]).

use std::sync::Arc;

use burn::tensor::Tensor;
use neural_oc_kernels::Parallelism;

use super::host_gradient::{self, Tape};
use super::layout::PackedTheta;
use crate::ops::{HostOp, HostTensor, InputBar, OutputBar, Saved, apply};

/// ∇ₛΦ at (z, t) of the inputs [z `[n, d]`, θ `[len]`]; θ's values come packed, θ itself is
/// the input its gradient flows to.
#[derive(Debug)]
struct Gradient {
    packed: Arc<PackedTheta>,
    t: f32,
    par: Parallelism,
}

impl HostOp for Gradient {
    fn reads(&self, input: usize) -> bool {
        input == 0
    }

    fn forward(&self, inputs: Vec<HostTensor>, record: bool) -> (HostTensor, Option<Saved>) {
        let z = inputs.into_iter().next().expect("z");
        let (n, d) = (z.rows(), self.packed.layout().d);
        let zs = Arc::new(z.values);
        let (out, tape) =
            host_gradient::gradient(self.packed.clone(), zs, self.t, record, self.par);
        let saved = tape.map(|tape| Arc::new(tape) as Saved);
        (HostTensor::new(out, vec![n, d + 1]), saved)
    }

    fn backward(&self, saved: &Saved, g_bar: &OutputBar, _: &[bool]) -> Vec<Option<InputBar>> {
        let tape = saved.downcast_ref::<Tape>().expect("the kernel's tape");
        let (z_bar, theta_bar) = host_gradient::gradient_backward(tape, &g_bar.host().values);
        let lay = tape.layout();
        let rows = z_bar.len() / lay.d;
        vec![
            Some(InputBar::Host(HostTensor::new(z_bar, vec![rows, lay.d]))),
            Some(InputBar::Host(HostTensor::new(
                theta_bar,
                vec![1, lay.len()],
            ))),
        ]
    }
}

/// ∇ₛΦ at (z, t) through the host operation; `packed` holds the values of `theta`.
///
/// # Shapes
/// - `z`: `[n, d]`, `theta`: `[1, layout.len()]`; returns `[n, d+1]`
pub fn value_fn_gradient(
    theta: Tensor<2>,
    packed: Arc<PackedTheta>,
    z: Tensor<2>,
    t: f32,
    par: Parallelism,
) -> Tensor<2> {
    apply(Arc::new(Gradient { packed, t, par }), vec![z, theta])
}
