//! The activation σ(x) = log(eˣ + e⁻ˣ) and its derivative.

use burn::tensor::Tensor;

/// σ(x) = log(eˣ + e⁻ˣ), evaluated stably as |x| + log(1 + e^{−2|x|}) (finite for any |x|).
pub fn sigma<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    let abs = x.abs();
    abs.clone() + abs.mul_scalar(-2.0).exp().log1p()
}

/// σ′(x) = tanh(x).
pub fn sigma_prime<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    x.tanh()
}

/// σ(x) as one operation on the CPU devices (the host kernel's σ, and tanh kept for the
/// reverse pass x̄ = ȳ ⊙ tanh x), the formula [`sigma`] elsewhere. For Φ's value where nothing
/// needs the formula's own autodiff graph: the final time of a rollout, whose ∇Φ already
/// comes from the host kernel.
pub fn sigma_fused(x: Tensor<2>) -> Tensor<2> {
    if !crate::host::supports_host_kernels(&x.device()) {
        return sigma(x);
    }
    let out = <burn::backend::Dispatch as host_sigma::SigmaOps>::sigma_op(x.into_dispatch());
    Tensor::from_dispatch(out)
}

mod host_sigma {
    // burn-ndarray is deprecated upstream, but it is this crate's default device.
    #![allow(deprecated)]

    use burn::backend::autodiff::checkpoint::base::Checkpointer;
    use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
    use burn::backend::autodiff::grads::Gradients;
    use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
    use burn::backend::tensor::FloatTensor;
    use burn::backend::{Autodiff, Backend, TensorMetadata, backend_extension};
    use burn::tensor::TensorData;

    use crate::fast_math::{MulAdd, by_target_features, tanh_sigma_with};
    use crate::host::host_values;

    by_target_features! {
        /// (σ(x), tanh x) of every value.
        fn sigma_tanh(x: &[f32]) -> (Vec<f32>, Vec<f32>) = sigma_tanh_body::<MulAdd>
    }

    #[inline(always)]
    fn sigma_tanh_body<M: MulAdd>(x: &[f32]) -> (Vec<f32>, Vec<f32>) {
        let (mut s, mut t) = (vec![0.0f32; x.len()], vec![0.0f32; x.len()]);
        for ((sv, tv), &xv) in s.iter_mut().zip(t.iter_mut()).zip(x) {
            let (th, sg) = tanh_sigma_with::<M>(xv);
            *sv = sg;
            *tv = th;
        }
        (s, t)
    }

    by_target_features! {
        /// ȳ ⊙ t.
        fn times(y_bar: &[f32], t: &[f32]) -> Vec<f32> = times_body
    }

    #[inline(always)]
    fn times_body(y_bar: &[f32], t: &[f32]) -> Vec<f32> {
        y_bar.iter().zip(t).map(|(y, t)| y * t).collect()
    }

    /// σ as one operation on a backend.
    #[backend_extension(
        NdArray: cfg(feature = "ndarray"),
        Flex: cfg(feature = "flex"),
        Autodiff
    )]
    pub trait SigmaOps: Backend {
        /// σ(x) of `x` `[n, k]`.
        fn sigma_op(x: FloatTensor<Self>) -> FloatTensor<Self> {
            let shape = x.shape();
            let device = x.device();
            let (s, _) = sigma_tanh(&host_values::<Self>(x));
            Self::float_from_data(TensorData::new(s, shape), &device)
        }
    }

    #[cfg(feature = "ndarray")]
    impl SigmaOps for burn::backend::NdArray {}

    #[cfg(feature = "flex")]
    impl SigmaOps for burn::backend::Flex {}

    /// What the reverse pass needs: tanh of the input, its shape and device.
    #[derive(Debug, Clone)]
    struct SigmaState<B: Backend> {
        tanh: Vec<f32>,
        shape: burn::tensor::Shape,
        device: B::Device,
    }

    #[derive(Debug)]
    struct SigmaBackward;

    impl<B: Backend> Backward<B, 1> for SigmaBackward {
        type State = SigmaState<B>;

        fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
            let [node] = ops.parents;
            let upstream = host_values::<B>(grads.consume::<B>(&ops.node));
            let SigmaState {
                tanh,
                shape,
                device,
            } = ops.state;
            if let Some(node) = node {
                let data = TensorData::new(times(&upstream, &tanh), shape);
                grads.register::<B>(node.id, B::float_from_data(data, &device));
            }
        }
    }

    impl<B: Backend + SigmaOps, C: CheckpointStrategy> SigmaOps for Autodiff<B, C> {
        fn sigma_op(x: FloatTensor<Self>) -> FloatTensor<Self> {
            let shape = x.primitive().shape();
            let device = x.primitive().device();
            let (s, tanh) = sigma_tanh(&host_values::<B>(x.primitive().clone()));
            let output = B::float_from_data(TensorData::new(s, shape.clone()), &device);
            match SigmaBackward
                .prepare::<C>([x.node()])
                .compute_bound()
                .stateful()
            {
                OpsKind::Tracked(prep) => {
                    let state = SigmaState {
                        tanh,
                        shape,
                        device: device.clone(),
                    };
                    prep.finish(state, output)
                }
                OpsKind::UnTracked(prep) => prep.finish(output),
            }
        }
    }
}
