//! The value function Φ(s; θ) of SPEC §1 (paper eq. (9)–(11)) and its hand-coded gradient.
//!
//! ```text
//! Φ(s) = wᵀ N(s) + ½ sᵀ(AᵀA)s + bᵀs + c,   s = (x, t) ∈ R^{d+1}
//! ```
//!
//! N is a ResNet of depth `n_th` and width m with the activation σ(x) = log(eˣ + e⁻ˣ).
//! burn's autodiff is first order only, and the training loss contains ∇Φ, so
//! [`ValueFn::gradient`] builds ∇ₛΦ from tensor operations that autodiff can differentiate with
//! respect to θ.

mod activation;
mod fused;
pub mod host_gradient;
mod init;
mod layout;

pub use activation::{sigma, sigma_prime};
pub use init::ValueFnConfig;
#[cfg(test)]
pub(crate) use init::perturbed;
pub use layout::{Layout, PackedTheta};

use std::sync::Arc;

use burn::module::{Module, Param};
use burn::tensor::Tensor;
use neural_oc_kernels::Parallelism;

/// Φ(s; θ) as a burn module.
///
/// Matrices multiply rows of samples from the right, so a layer's weight is stored `[in, out]`
/// (burn's `Linear` layout; the reference stores the transpose).
#[derive(Module, Debug)]
pub struct ValueFn {
    /// K₀ `[d+1, m]`, then K_i `[m, m]` for i = 1 … n_th−1.
    pub k: Vec<Param<Tensor<2>>>,
    /// b₀ … b_{n_th−1}, each `[1, m]`.
    pub k_bias: Vec<Param<Tensor<2>>>,
    /// w `[1, m]`.
    pub w: Param<Tensor<2>>,
    /// A stored as Aᵀ `[d+1, r]`.
    pub a: Param<Tensor<2>>,
    /// b `[1, d+1]`.
    pub b: Param<Tensor<2>>,
    /// c `[1, 1]`.
    pub c: Param<Tensor<2>>,
    /// The state dimension d.
    #[module(skip)]
    pub d: usize,
    /// The width m.
    #[module(skip)]
    pub m: usize,
    /// The ResNet depth n_th.
    #[module(skip)]
    pub n_th: usize,
}

/// The ResNet's pre-activations u_i = K_i a_{i−1} + b_i and last state, kept from a forward pass
/// so that Φ and ∇Φ at the same points share it.
pub struct ForwardPass {
    /// u₀ … u_{n_th−1}, each `[n, m]`.
    pre: Vec<Tensor<2>>,
    /// a_{n_th−1} `[n, m]`.
    last: Tensor<2>,
    /// sA, `[n, r]`.
    quad: Tensor<2>,
}

impl ValueFn {
    /// This Φ with the linear term b (`[d+1]`: ∂/∂x then ∂/∂t) replaced, on b's device.
    pub fn with_linear_term(mut self, b: &[f32]) -> Self {
        assert_eq!(b.len(), self.d + 1, "b has d + 1 entries");
        let device = self.b.val().device();
        self.b = Param::from_tensor(crate::tensor_io::matrix(b.to_vec(), 1, self.d + 1, &device));
        self
    }

    /// The ResNet step size h = 1/(n_th − 1).
    pub fn step(&self) -> f32 {
        1.0 / (self.n_th as f32 - 1.0)
    }

    /// The rank r of the quadratic term.
    pub fn rank(&self) -> usize {
        self.a.dims()[1]
    }

    /// Runs the ResNet forward.
    ///
    /// # Shapes
    /// - `s`: `[n, d+1]`
    pub fn forward_pass(&self, s: Tensor<2>) -> ForwardPass {
        self.forward_pass_with(s, sigma)
    }

    /// [`ValueFn::forward_pass`] with σ computed by `activation` (the formula [`sigma`], or
    /// [`activation::sigma_fused`]).
    fn forward_pass_with(
        &self,
        s: Tensor<2>,
        activation: fn(Tensor<2>) -> Tensor<2>,
    ) -> ForwardPass {
        let h = self.step();
        let u0 = s.clone().matmul(self.k[0].val()) + self.k_bias[0].val(); // [n, m]
        let mut a = activation(u0.clone());
        let mut pre = Vec::with_capacity(self.n_th);
        pre.push(u0);
        for i in 1..self.n_th {
            let u = a.clone().matmul(self.k[i].val()) + self.k_bias[i].val();
            a = a + activation(u.clone()).mul_scalar(h);
            pre.push(u);
        }
        let quad = s.matmul(self.a.val()); // [n, r]
        ForwardPass { pre, last: a, quad }
    }

    /// Φ(s) from a forward pass at `s`.
    ///
    /// # Shapes
    /// - `s`: `[n, d+1]`, the points of `pass`
    /// - returns `[n, 1]`
    pub fn value_from(&self, pass: &ForwardPass, s: Tensor<2>) -> Tensor<2> {
        let net = (pass.last.clone() * self.w.val()).sum_dim(1); // [n, 1]
        let quad = (pass.quad.clone() * pass.quad.clone())
            .sum_dim(1)
            .mul_scalar(0.5);
        let lin = (s * self.b.val()).sum_dim(1);
        net + quad + lin + self.c.val()
    }

    /// ∇ₛΦ(s) from a forward pass at `s` (SPEC §1, backwards through the ResNet).
    ///
    /// # Shapes
    /// - `s`: `[n, d+1]`, the points of `pass`
    /// - returns `[n, d+1]`: ∇ₓΦ in the first d columns, ∂ₜΦ in the last
    pub fn gradient_from(&self, pass: &ForwardPass) -> Tensor<2> {
        let h = self.step();
        let mut z = self.w.val(); // [1, m], broadcast over the batch
        for i in (1..self.n_th).rev() {
            let back = (pass.pre[i].clone().tanh() * z.clone()).matmul(self.k[i].val().transpose());
            z = z + back.mul_scalar(h); // [n, m]
        }
        let net = (pass.pre[0].clone().tanh() * z).matmul(self.k[0].val().transpose()); // [n, d+1]
        let quad = pass.quad.clone().matmul(self.a.val().transpose()); // [n, d+1]
        net + quad + self.b.val()
    }

    /// Φ(s), `[n, d+1]` → `[n, 1]`.
    pub fn value(&self, s: Tensor<2>) -> Tensor<2> {
        let pass = self.forward_pass(s.clone());
        self.value_from(&pass, s)
    }

    /// Φ(s) as [`ValueFn::value`], with σ as one host operation on the CPU devices
    /// ([`activation::sigma_fused`]): the same numbers to float rounding, a fraction of the
    /// operations. For Φ alone, where ∇Φ comes from elsewhere (the final time of a rollout).
    pub fn value_fused(&self, s: Tensor<2>) -> Tensor<2> {
        let pass = self.forward_pass_with(s.clone(), activation::sigma_fused);
        self.value_from(&pass, s)
    }

    /// ∇ₛΦ(s), `[n, d+1]` → `[n, d+1]`.
    pub fn gradient(&self, s: Tensor<2>) -> Tensor<2> {
        let pass = self.forward_pass(s);
        self.gradient_from(&pass)
    }

    /// Φ(s) and ∇ₛΦ(s) sharing one forward pass: `[n, d+1]` → (`[n, 1]`, `[n, d+1]`).
    pub fn value_and_gradient(&self, s: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        let pass = self.forward_pass(s.clone());
        let grad = self.gradient_from(&pass);
        (self.value_from(&pass, s), grad)
    }

    /// Where each parameter sits in [`ValueFn::packed`].
    pub fn layout(&self) -> Layout {
        Layout {
            d: self.d,
            m: self.m,
            n_th: self.n_th,
            r: self.rank(),
        }
    }

    /// θ without c in one vector, `[layout().len()]`, in the order of [`Layout`]. Built from
    /// the parameters with tensor operations, so gradients flow back to them.
    pub fn packed(&self) -> Tensor<1> {
        let flat = |t: Tensor<2>| {
            let [rows, cols] = t.dims();
            t.reshape([rows * cols])
        };
        let mut parts = Vec::with_capacity(2 * self.n_th + 3);
        for (k, b) in self.k.iter().zip(&self.k_bias) {
            parts.push(flat(k.val()));
            parts.push(flat(b.val()));
        }
        parts.push(flat(self.w.val()));
        parts.push(flat(self.a.val()));
        parts.push(flat(self.b.val()));
        Tensor::cat(parts, 0)
    }

    /// A copy whose parameters are fresh autodiff leaves with the same
    /// [`ParamId`](burn::module::ParamId)s: a graph built on it shares no node with one built
    /// on `self`, so two threads can each run a rollout and its backward pass (the shards of a
    /// data-parallel training step) and their gradients still belong to `self`'s parameters.
    pub fn leaf_copy(&self) -> ValueFn {
        let leaf = |p: &Param<Tensor<2>>| Param::initialized(p.id, p.val().detach().require_grad());
        ValueFn {
            k: self.k.iter().map(leaf).collect(),
            k_bias: self.k_bias.iter().map(leaf).collect(),
            w: leaf(&self.w),
            a: leaf(&self.a),
            b: leaf(&self.b),
            c: leaf(&self.c),
            d: self.d,
            m: self.m,
            n_th: self.n_th,
        }
    }

    /// Every parameter, in the order of the fields.
    pub fn params(&self) -> impl Iterator<Item = &Param<Tensor<2>>> {
        self.k
            .iter()
            .chain(&self.k_bias)
            .chain([&self.w, &self.a, &self.b, &self.c])
    }

    /// ∇ₛΦ at the points (z, t) of one time through the path [`GradientAt`] picks.
    ///
    /// # Shapes
    /// - `z`: `[n, d]`; returns `[n, d+1]`
    pub fn gradient_at(&self, z: Tensor<2>, t: f32) -> Tensor<2> {
        GradientAt::new(self, &z.device()).eval(z, t)
    }
}

/// ∇ₛΦ(z, t) at many times for the same parameters, as a rollout needs it: on the CPU devices
/// one fused operation per call on θ packed once (see [`host_gradient`]); elsewhere, or with
/// `NEURAL_OC_TENSOR_PATH=1`, the tensor formula [`ValueFn::gradient`].
pub struct GradientAt<'a> {
    value_fn: &'a ValueFn,
    /// θ packed as a tensor `[1, len]` (the input gradients flow to), its values packed for the host
    /// kernel, and how the kernel spreads its work.
    fused: Option<(Tensor<2>, Arc<PackedTheta>, Parallelism)>,
}

impl<'a> GradientAt<'a> {
    /// Prepares ∇Φ of `value_fn` for states on `device`; the host kernel spreads its work as
    /// [`crate::ops::parallelism`] says on this thread now.
    pub fn new(value_fn: &'a ValueFn, device: &burn::tensor::Device) -> Self {
        let fused = crate::ops::supports_host_kernels(device).then(|| {
            let theta = value_fn.packed();
            let host = crate::tensor_io::values(theta.clone().detach());
            let theta = theta.reshape([1, host.len()]); // [1, len]: the operation's inputs are matrices
            let packed = Arc::new(PackedTheta::new(value_fn.layout(), host));
            (theta, packed, crate::ops::parallelism())
        });
        GradientAt { value_fn, fused }
    }

    /// Whether the fused operation is used.
    pub fn is_fused(&self) -> bool {
        self.fused.is_some()
    }

    /// ∇ₛΦ(z, t).
    ///
    /// # Shapes
    /// - `z`: `[n, d]`; returns `[n, d+1]`: ∇ₓΦ in the first d columns, ∂ₜΦ in the last
    pub fn eval(&self, z: Tensor<2>, t: f32) -> Tensor<2> {
        match &self.fused {
            Some((theta, packed, par)) => {
                fused::value_fn_gradient(theta.clone(), packed.clone(), z, t, *par)
            }
            None => {
                let n = z.dims()[0];
                let tcol = Tensor::full([n, 1], t, &z.device());
                self.value_fn.gradient(Tensor::cat(vec![z, tcol], 1))
            }
        }
    }
}

#[cfg(test)]
mod tests;
