//! The one backend extension behind every operation of [`super`], and its autodiff glue.
//!
//! An operation is a [`HostOp`]: from its inputs' values (row-major, with their shapes) it
//! computes its output and, when autodiff tracks an input, keeps what its reverse pass needs;
//! the reverse pass maps the output's gradient to the inputs'. Everything between that and
//! burn (reading the tensors back, the untracked and tracked forward passes, the backward
//! node, registering the gradients) is written once here, for operations of one to five
//! inputs.

use std::any::Any;
use std::cell::OnceCell;
use std::fmt::Debug;
use std::future::Future;
use std::pin::pin;
use std::sync::Arc;
use std::task::{Context, Poll, Waker};

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, Backend, TensorMetadata, backend_extension};
use burn::tensor::{Tensor, TensorData};

/// A tensor's values on the host, row-major, with its shape.
#[derive(Debug, Clone, PartialEq)]
pub struct HostTensor {
    pub values: Vec<f32>,
    pub shape: Vec<usize>,
}

impl HostTensor {
    /// `values` with the shape `shape`.
    ///
    /// # Panics
    /// If the shape does not hold `values.len()` values.
    pub fn new(values: Vec<f32>, shape: Vec<usize>) -> Self {
        assert_eq!(
            values.len(),
            shape.iter().product::<usize>(),
            "{} values for the shape {shape:?}",
            values.len()
        );
        HostTensor { values, shape }
    }

    /// The first dimension (the batch's rows).
    pub fn rows(&self) -> usize {
        self.shape.first().copied().unwrap_or(1)
    }

    /// The second dimension of a matrix.
    pub fn cols(&self) -> usize {
        self.shape.get(1).copied().unwrap_or(1)
    }
}

/// What an operation's forward pass keeps for its reverse pass (the operation's own type,
/// recovered with `downcast_ref`).
pub type Saved = Arc<dyn Any + Send + Sync>;

/// The gradient of an operation's output, read back to the host when the reverse pass asks.
pub struct OutputBar<'a> {
    read: &'a dyn Fn() -> HostTensor,
    host: OnceCell<HostTensor>,
}

impl OutputBar<'_> {
    /// The gradient's values (read back once).
    pub fn host(&self) -> &HostTensor {
        self.host.get_or_init(self.read)
    }
}

/// The gradient an operation hands one of its inputs.
#[derive(Debug, Clone, PartialEq)]
pub enum InputBar {
    /// Computed on the host.
    Host(HostTensor),
    /// The output's gradient times a factor, formed on the device without reading it back
    /// (a linear combination's reverse pass).
    Scaled(f32),
}

/// An operation on host values with a hand-written reverse pass, run by [`apply`].
pub trait HostOp: Debug + Send + Sync + 'static {
    /// Whether the forward pass reads the values of input `i` (default: every input). An input
    /// that is there only for its gradient (θ of ∇Φ, whose values come packed) is not read
    /// back; its [`HostTensor`] then has its shape and no values.
    fn reads(&self, input: usize) -> bool {
        let _ = input;
        true
    }

    /// The output from the inputs (in the order given to [`apply`]); with `record`, also what
    /// [`HostOp::backward`] needs.
    fn forward(&self, inputs: Vec<HostTensor>, record: bool) -> (HostTensor, Option<Saved>);

    /// The gradients of the inputs from the output's gradient `output_bar` and what the
    /// forward pass saved; `wanted[i]` says whether input `i` needs one (an entry may be `None`
    /// where it does not).
    fn backward(
        &self,
        saved: &Saved,
        output_bar: &OutputBar,
        wanted: &[bool],
    ) -> Vec<Option<InputBar>>;
}

/// A shared [`HostOp`], the extension's argument.
#[derive(Debug, Clone)]
pub struct OpRef(pub Arc<dyn HostOp>);

/// `op` applied to `inputs` (one to five, on one device): one operation on the CPU devices.
/// The caller checks [`super::supports_host_kernels`] first and keeps a tensor formula for
/// other devices.
///
/// # Panics
/// With no input or more than five.
pub fn apply(op: Arc<dyn HostOp>, inputs: Vec<Tensor<2>>) -> Tensor<2> {
    type D = burn::backend::Dispatch;
    let op = OpRef(op);
    let mut x: Vec<_> = inputs.into_iter().map(Tensor::into_dispatch).collect();
    let out = match x.len() {
        1 => <D as HostOps>::host_op_1(x.remove(0), op),
        2 => {
            let [a, b] = <[_; 2]>::try_from(x).expect("two");
            <D as HostOps>::host_op_2(a, b, op)
        }
        3 => {
            let [a, b, c] = <[_; 3]>::try_from(x).expect("three");
            <D as HostOps>::host_op_3(a, b, c, op)
        }
        4 => {
            let [a, b, c, d] = <[_; 4]>::try_from(x).expect("four");
            <D as HostOps>::host_op_4(a, b, c, d, op)
        }
        5 => {
            let [a, b, c, d, e] = <[_; 5]>::try_from(x).expect("five");
            <D as HostOps>::host_op_5(a, b, c, d, e, op)
        }
        n => panic!("a host operation takes one to five inputs, not {n}"),
    };
    Tensor::from_dispatch(out)
}

/// The host operations on a backend.
#[backend_extension(
    NdArray: cfg(feature = "ndarray"),
    Flex: cfg(feature = "flex"),
    Autodiff
)]
pub trait HostOps: Backend {
    /// `op` of one input.
    fn host_op_1(x: FloatTensor<Self>, op: OpRef) -> FloatTensor<Self> {
        untracked::<Self, 1>(&op, [x])
    }

    /// `op` of two inputs.
    fn host_op_2(x: FloatTensor<Self>, y: FloatTensor<Self>, op: OpRef) -> FloatTensor<Self> {
        untracked::<Self, 2>(&op, [x, y])
    }

    /// `op` of three inputs.
    fn host_op_3(
        x: FloatTensor<Self>,
        y: FloatTensor<Self>,
        z: FloatTensor<Self>,
        op: OpRef,
    ) -> FloatTensor<Self> {
        untracked::<Self, 3>(&op, [x, y, z])
    }

    /// `op` of four inputs.
    fn host_op_4(
        x: FloatTensor<Self>,
        y: FloatTensor<Self>,
        z: FloatTensor<Self>,
        w: FloatTensor<Self>,
        op: OpRef,
    ) -> FloatTensor<Self> {
        untracked::<Self, 4>(&op, [x, y, z, w])
    }

    /// `op` of five inputs.
    fn host_op_5(
        x: FloatTensor<Self>,
        y: FloatTensor<Self>,
        z: FloatTensor<Self>,
        w: FloatTensor<Self>,
        v: FloatTensor<Self>,
        op: OpRef,
    ) -> FloatTensor<Self> {
        untracked::<Self, 5>(&op, [x, y, z, w, v])
    }
}

#[cfg(feature = "ndarray")]
impl HostOps for burn::backend::NdArray {}

#[cfg(feature = "flex")]
impl HostOps for burn::backend::Flex {}

impl<B: Backend + HostOps, C: CheckpointStrategy> HostOps for Autodiff<B, C> {
    fn host_op_1(x: FloatTensor<Self>, op: OpRef) -> FloatTensor<Self> {
        tracked::<B, C, 1>(op, [x])
    }

    fn host_op_2(x: FloatTensor<Self>, y: FloatTensor<Self>, op: OpRef) -> FloatTensor<Self> {
        tracked::<B, C, 2>(op, [x, y])
    }

    fn host_op_3(
        x: FloatTensor<Self>,
        y: FloatTensor<Self>,
        z: FloatTensor<Self>,
        op: OpRef,
    ) -> FloatTensor<Self> {
        tracked::<B, C, 3>(op, [x, y, z])
    }

    fn host_op_4(
        x: FloatTensor<Self>,
        y: FloatTensor<Self>,
        z: FloatTensor<Self>,
        w: FloatTensor<Self>,
        op: OpRef,
    ) -> FloatTensor<Self> {
        tracked::<B, C, 4>(op, [x, y, z, w])
    }

    fn host_op_5(
        x: FloatTensor<Self>,
        y: FloatTensor<Self>,
        z: FloatTensor<Self>,
        w: FloatTensor<Self>,
        v: FloatTensor<Self>,
        op: OpRef,
    ) -> FloatTensor<Self> {
        tracked::<B, C, 5>(op, [x, y, z, w, v])
    }
}

/// Input `i` of `op` on the host: its values where the operation reads them.
fn read<B: Backend>(op: &dyn HostOp, i: usize, x: FloatTensor<B>) -> HostTensor {
    let shape = x.shape().to_vec();
    let values = if op.reads(i) {
        host_values::<B>(x)
    } else {
        Vec::new()
    };
    HostTensor { values, shape }
}

fn to_backend<B: Backend>(out: HostTensor, device: &B::Device) -> FloatTensor<B> {
    B::float_from_data(TensorData::new(out.values, out.shape), device)
}

/// The forward pass with nothing to record (the backends without autodiff).
fn untracked<B: Backend, const N: usize>(
    op: &OpRef,
    inputs: [FloatTensor<B>; N],
) -> FloatTensor<B> {
    let device = inputs[0].device();
    let host: Vec<HostTensor> = inputs
        .into_iter()
        .enumerate()
        .map(|(i, x)| read::<B>(op.0.as_ref(), i, x))
        .collect();
    to_backend::<B>(op.0.forward(host, false).0, &device)
}

/// The forward pass under autodiff: recorded, with a backward node, when an input is tracked.
fn tracked<B: Backend, C: CheckpointStrategy, const N: usize>(
    op: OpRef,
    inputs: [FloatTensor<Autodiff<B, C>>; N],
) -> FloatTensor<Autodiff<B, C>> {
    let device = inputs[0].primitive().device();
    let host: Vec<HostTensor> = inputs
        .iter()
        .enumerate()
        .map(|(i, x)| read::<B>(op.0.as_ref(), i, x.primitive().clone()))
        .collect();
    let nodes = inputs.each_ref().map(|x| x.node());
    match HostBackward::<N>
        .prepare::<C>(nodes)
        .compute_bound()
        .stateful()
    {
        OpsKind::Tracked(prep) => {
            let (out, saved) = op.0.forward(host, true);
            let state = HostState::<B> {
                op,
                saved,
                device: device.clone(),
            };
            prep.finish(state, to_backend::<B>(out, &device))
        }
        OpsKind::UnTracked(prep) => {
            prep.finish(to_backend::<B>(op.0.forward(host, false).0, &device))
        }
    }
}

/// What the backward node keeps: the operation, what its forward pass saved, the device.
#[derive(Debug, Clone)]
struct HostState<B: Backend> {
    op: OpRef,
    saved: Option<Saved>,
    device: B::Device,
}

#[derive(Debug)]
struct HostBackward<const N: usize>;

impl<B: Backend, const N: usize> Backward<B, N> for HostBackward<N> {
    type State = HostState<B>;

    fn backward(self, ops: Ops<Self::State, N>, grads: &mut Gradients, _: &mut Checkpointer) {
        let upstream = grads.consume::<B>(&ops.node);
        let read = || HostTensor {
            values: host_values::<B>(upstream.clone()),
            shape: upstream.shape().to_vec(),
        };
        let output_bar = OutputBar {
            read: &read,
            host: OnceCell::new(),
        };
        let HostState { op, saved, device } = ops.state;
        let saved = saved.expect("a tracked forward pass saves what its reverse pass needs");
        let wanted = ops.parents.each_ref().map(|p| p.is_some());
        let bars = op.0.backward(&saved, &output_bar, &wanted);
        for (parent, bar) in ops.parents.into_iter().zip(bars) {
            let (Some(node), Some(bar)) = (parent, bar) else {
                continue;
            };
            let bar = match bar {
                InputBar::Host(bar) => to_backend::<B>(bar, &device),
                InputBar::Scaled(1.0) => upstream.clone(),
                InputBar::Scaled(w) => B::float_mul_scalar(upstream.clone(), w.into()),
            };
            grads.register::<B>(node.id, bar);
        }
    }
}

/// Waits for a future that a CPU backend has already resolved.
fn ready<F: Future>(future: F) -> F::Output {
    let mut future = pin!(future);
    let mut cx = Context::from_waker(Waker::noop());
    loop {
        if let Poll::Ready(v) = future.as_mut().poll(&mut cx) {
            return v;
        }
        std::thread::yield_now();
    }
}

/// The values of a float tensor of a CPU backend, row-major.
pub(crate) fn host_values<B: Backend>(tensor: FloatTensor<B>) -> Vec<f32> {
    // x·1 (exact) is a fresh buffer that nothing else shares, which the ndarray backend hands
    // over as it is; a shared one it would copy element by element through a generic iterator,
    // which for small states took longer than the whole kernel.
    let tensor = B::float_mul_scalar(tensor, 1.0.into());
    ready(B::float_into_data(tensor))
        .expect("a CPU backend reads its float tensors back")
        .try_into_vec_as::<f32>()
        .expect("a float tensor converts to f32")
}
