//! The real-time feedback controller: u(t, x) = u*(t, x, ∇ₓΦ(x, t)) for one state at a time
//! (paper Sec. III, "the value function gives the feedback control").
//!
//! Built once from a trained Φ and its problem (or from a run directory), the controller copies
//! the weights into one flat vector and evaluates the gradient layer of SPEC §1 with plain `f32`
//! loops over preallocated buffers: no tensor, no allocation per call. Many states at one time
//! ([`Controller::control_batch`], [`Controller::gradient_batch`], [`Controller::step_batch`])
//! go through the batched host kernel [`crate::value_fn::host_gradient`] instead (the whole
//! block of rows as matrix products, spread over the cores), with the same θ. It serves every
//! control-affine problem: u = −R⁻¹B(t, x)ᵀ∇ₓΦ and the closed loop ż = a + Bu come from the
//! system's host form ([`crate::problem::dynamics`]); for the ż = u problems that is u = −∇ₓΦ.
//! Its numbers are pinned to the tensor path ([`crate::rollout::feedback_control`]) by the tests.
//!
//! ```
//! use neural_oc::{controller::Controller, device::device_by_name};
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let device = device_by_name("ndarray")?;
//! let mut ctl = Controller::from_checkpoint(std::path::Path::new("checkpoints/corridor"), &device)?;
//! let (mut x, mut u) = (vec![-2.0, -2.0, 2.0, -2.0], vec![0.0; 4]);
//! ctl.control(0.0, &x, &mut u); // u = −∇ₓΦ(x, 0)
//! ctl.step(0.0, &mut x, 0.02); // one RK4 step of the closed loop, in place
//! assert!(u.iter().chain(&x).all(|v| v.is_finite()));
//! # Ok(())
//! # }
//! ```

use std::path::Path;
use std::sync::Arc;

use burn::tensor::Device;
use neural_oc_kernels::math::{MulAdd, tanh, tanh_sigma};
use neural_oc_kernels::simd::{Isa, Vectorised, dispatch_up_to};

use crate::error::{Error, Result};
use crate::problem::dynamics::HostClosedLoop;
use crate::problem::{ControlAffine, Problem};
use crate::safety::{FilterStats, SafetyFilter};
use crate::tensor_io::values;
use crate::train::RunDir;
use crate::value_fn::host_gradient;
use crate::value_fn::{Layout, PackedTheta, ValueFn};

/// Feedback control and closed-loop RK4 steps of one state, from a trained Φ.
#[derive(Debug, Clone)]
pub struct Controller {
    /// The problem's control-affine system (u* and f come from it).
    system: Arc<dyn ControlAffine>,
    closed_loop: HostClosedLoop,
    layout: Layout,
    /// θ packed as [`Layout`] orders it: its values for one state's loops, its weight matrices
    /// for the batched kernel (shared by the controller's clones).
    theta: Arc<PackedTheta>,
    work: Workspace,
    /// The safety filter on u*, and what it did since the last reset.
    safety: Option<(SafetyFilter, FilterStats)>,
}

/// The buffers one evaluation of ∇ₛΦ and one RK4 step need, allocated once.
#[derive(Debug, Clone)]
struct Workspace {
    /// s = (x, t), `[d+1]`.
    s: Vec<f32>,
    /// tanh(u_i) for each layer, `[n_th][m]`.
    tanh: Vec<Vec<f32>>,
    /// The ResNet states a_0 … a_{n_th−2}, `[n_th−1][m]`.
    act: Vec<Vec<f32>>,
    /// The backward sweep z_i, `[m]`, and a scratch row `[m]`.
    z: Vec<f32>,
    y: Vec<f32>,
    /// ∇ₛΦ, `[d+1]`.
    grad: Vec<f32>,
    /// The RK4 stage velocities k₁ … k₄ and the stage state, each `[d]`.
    k: [Vec<f32>; 4],
    stage: Vec<f32>,
    /// The control at a stage, `[control_dim]`.
    u: Vec<f32>,
    /// The four stage times, states `[4, d]` and controls `[4, control_dim]` of the last step,
    /// and the state before a step that may be done again, `[d]`.
    stage_t: [f32; 4],
    stage_z: Vec<f32>,
    stage_u: Vec<f32>,
    before: Vec<f32>,
    /// A point of a step's dense output, `[d]`.
    dense: Vec<f32>,
    /// [`SafetyFilter::least_h`] at the last step's start (its first stage's filter call).
    least_h: f64,
}

/// One RK4 stage of a closed-loop step ([`Controller::step_recorded`]).
#[derive(Debug, Clone, Copy)]
pub struct Stage<'a> {
    pub t: f32,
    /// Its place in the step: 0 … 3.
    pub index: usize,
    /// The length of the step (a half step's where a step was split).
    pub dt: f32,
    /// The stage state, `[d]`.
    pub z: &'a [f32],
    /// Its control (filtered, where the controller has a filter), `[control_dim]`.
    pub u: &'a [f32],
    /// The velocity f(t, z, u), `[d]`.
    pub velocity: &'a [f32],
}

impl Stage<'_> {
    /// The stage's weight in RK4's quadrature of a running cost: dt/6 · (1, 2, 2, 1).
    pub fn weight(&self) -> f64 {
        [1.0, 2.0, 2.0, 1.0][self.index] * self.dt as f64 / 6.0
    }
}

impl Workspace {
    fn new(lay: &Layout, control_dim: usize) -> Self {
        let (d, d1, m) = (lay.d, lay.d1(), lay.m);
        Workspace {
            s: vec![0.0; d1],
            tanh: vec![vec![0.0; m]; lay.n_th],
            act: vec![vec![0.0; m]; lay.n_th - 1],
            z: vec![0.0; m],
            y: vec![0.0; m],
            grad: vec![0.0; d1],
            k: std::array::from_fn(|_| vec![0.0; d]),
            stage: vec![0.0; d],
            u: vec![0.0; control_dim],
            stage_t: [0.0; 4],
            stage_z: vec![0.0; 4 * d],
            stage_u: vec![0.0; 4 * control_dim],
            before: vec![0.0; d],
            dense: vec![0.0; d],
            least_h: f64::INFINITY,
        }
    }
}

impl Controller {
    /// A controller for `value_fn` on `problem`.
    ///
    /// # Errors
    /// [`Error::Dimension`] when Φ's state dimension is not the problem's.
    pub fn new(value_fn: &ValueFn, problem: &dyn Problem) -> Result<Self> {
        let d = problem.state_dim();
        if value_fn.d != d {
            return Err(Error::Dimension {
                what: format!("Φ for problem `{}`", problem.name()),
                expected: d,
                found: value_fn.d,
            });
        }
        let layout = value_fn.layout();
        let theta = Arc::new(PackedTheta::new(layout, values(value_fn.packed().detach())));
        let system: Arc<dyn ControlAffine> = Arc::from(problem.system().clone_box());
        Ok(Controller {
            work: Workspace::new(&layout, system.control_dim()),
            closed_loop: HostClosedLoop::new(system.as_ref()),
            system,
            layout,
            theta,
            safety: None,
        })
    }

    /// A controller for the best validated Φ of the run in `dir`, on its problem.
    pub fn from_checkpoint(dir: &Path, device: &Device) -> Result<Self> {
        let run = RunDir::open(dir)?;
        let problem = run.problem()?;
        let value_fn = run.best_model(device)?;
        Self::new(&value_fn, problem.as_ref())
    }

    /// The state dimension d.
    pub fn state_dim(&self) -> usize {
        self.layout.d
    }

    /// The control dimension.
    pub fn control_dim(&self) -> usize {
        self.system.control_dim()
    }

    /// ∇ₛΦ(x, t) into `grad` `[d+1]` (∇ₓΦ then ∂ₜΦ).
    ///
    /// # Panics
    /// If `x.len()` is not d or `grad.len()` is not d + 1.
    pub fn gradient(&mut self, t: f32, x: &[f32], grad: &mut [f32]) {
        self.eval_gradient(t, x);
        grad.copy_from_slice(&self.work.grad);
    }

    /// ∇ₛΦ(x, t) of `n` states at one time, `[n, d+1]` (∇ₓΦ then ∂ₜΦ in each row): the whole
    /// block of rows through the batched host kernel's matrix products
    /// ([`host_gradient::gradient`]), spread over the cores as [`crate::ops::parallelism`] says
    /// on this thread. [`Controller::gradient`] row by row, to float rounding.
    ///
    /// # Shapes
    /// - `x`: `[n, d]`, row-major; returns `[n, d+1]`
    ///
    /// # Panics
    /// If `x.len()` is not a multiple of d.
    pub fn gradient_batch(&self, t: f32, x: &[f32]) -> Vec<f32> {
        assert_eq!(
            x.len() % self.layout.d,
            0,
            "gradient_batch: x must be [n, d]"
        );
        let z = Arc::new(x.to_vec());
        let par = crate::ops::parallelism();
        host_gradient::gradient(Arc::clone(&self.theta), z, t, false, par).0
    }

    /// The feedback control u = u*(t, x, ∇ₓΦ(x, t)) = −R⁻¹B(t, x)ᵀ∇ₓΦ into `u` (control
    /// dimension).
    ///
    /// # Panics
    /// If `x.len()` is not d or `u.len()` is not the control dimension.
    pub fn control(&mut self, t: f32, x: &[f32], u: &mut [f32]) {
        self.eval_gradient(t, x);
        let grad = std::mem::take(&mut self.work.grad);
        self.control_from_gradient(t, x, &grad[..self.layout.d], u);
        self.work.grad = grad;
    }

    /// [`Controller::control`] of `n` states at one time, `[n, c]`: ∇ₓΦ of every row from
    /// [`Controller::gradient_batch`], then u* (and the safety filter) row by row.
    ///
    /// # Shapes
    /// - `x`: `[n, d]`, row-major; returns `[n, control_dim]`
    ///
    /// # Panics
    /// If `x.len()` is not a multiple of d.
    pub fn control_batch(&mut self, t: f32, x: &[f32]) -> Vec<f32> {
        let (d, d1, c) = (self.layout.d, self.layout.d1(), self.control_dim());
        let grad = self.gradient_batch(t, x);
        let mut u = vec![0.0f32; x.len() / d * c];
        let rows = x.chunks_exact(d).zip(grad.chunks_exact(d1));
        for ((xi, gi), ui) in rows.zip(u.chunks_exact_mut(c)) {
            self.control_from_gradient(t, xi, &gi[..d], ui);
        }
        u
    }

    /// u*(t, x, p) into `u` for p = ∇ₓΦ(x, t) `[d]`, through the safety filter when one is set.
    fn control_from_gradient(&mut self, t: f32, x: &[f32], p: &[f32], u: &mut [f32]) {
        assert_eq!(
            u.len(),
            self.control_dim(),
            "control: u must have control_dim entries"
        );
        self.closed_loop.control(self.system.as_ref(), t, x, p, u);
        if let Some((filter, stats)) = &mut self.safety {
            let nominal = u.iter().map(|v| (*v as f64).powi(2)).sum::<f64>().sqrt();
            let intervention = filter.filter(t, x, u);
            stats.record(&intervention, nominal);
        }
    }

    /// Puts `filter` on the feedback law (or takes it off with `None`): from then on
    /// [`Controller::control`], and so every step and rollout, returns the filtered control
    /// ([`crate::safety`]).
    pub fn set_safety_filter(&mut self, filter: Option<SafetyFilter>) {
        self.safety = filter.map(|f| (f, FilterStats::default()));
    }

    /// What the safety filter did since it was set or [`Controller::reset_safety_stats`];
    /// `None` without a filter.
    pub fn safety_stats(&self) -> Option<FilterStats> {
        self.safety.as_ref().map(|(_, stats)| *stats)
    }

    /// Starts the safety filter's counts again.
    pub fn reset_safety_stats(&mut self) {
        if let Some((_, stats)) = &mut self.safety {
            *stats = FilterStats::default();
        }
    }

    /// One classical RK4 step of the closed loop ż = f(t, z, u*(t, z, ∇ₓΦ(z, t))) from (t, x)
    /// to t + dt, in place. With a safety filter, a step that breaks a barrier
    /// ([`SafetyFilter::keeps_barriers`]) is done again as two half steps, each of them so too,
    /// up to [`crate::safety::FilterOptions::max_splits`] halvings (the filtered control has
    /// kinks where a barrier becomes active, and one coarse step of filtered stages can step
    /// over a boundary that the continuous path keeps); a part that still breaks one after
    /// them is kept, and counted ([`crate::safety::FilterStats::broken_steps`]).
    ///
    /// # Panics
    /// If `x.len()` is not d.
    pub fn step(&mut self, t: f32, x: &mut [f32], dt: f32) {
        self.step_recorded(t, x, dt, |_| {});
    }

    /// [`Controller::step`], passing each RK4 stage of the steps it keeps (four per step, and
    /// those of both halves where a step was split) to `record`, in time order.
    ///
    /// # Panics
    /// If `x.len()` is not d.
    pub fn step_recorded(
        &mut self,
        t: f32,
        x: &mut [f32],
        dt: f32,
        mut record: impl FnMut(Stage<'_>),
    ) {
        assert_eq!(x.len(), self.layout.d, "step: x must have d entries");
        let max_splits = match &self.safety {
            Some((filter, _)) => filter.max_splits(),
            None => {
                self.rk4_attempt(t, x, dt);
                self.replay_stages(dt, &mut record);
                return;
            }
        };
        let mut before = std::mem::take(&mut self.work.before);
        // The parts of [t, t + dt] still to do, the next one last: (start, length, halvings).
        let mut parts = vec![(t, dt, 0u32)];
        while let Some((ts, h, splits)) = parts.pop() {
            before.clear();
            before.extend_from_slice(x);
            self.rk4_attempt(ts, x, h);
            if !self.attempt_keeps_barriers(&before, h)
                && let Some((_, stats)) = &mut self.safety
            {
                if splits < max_splits {
                    stats.split_steps += 1;
                    x.copy_from_slice(&before);
                    parts.push((ts + 0.5 * h, 0.5 * h, splits + 1));
                    parts.push((ts, 0.5 * h, splits + 1));
                    continue;
                }
                stats.broken_steps += 1;
            }
            self.replay_stages(h, &mut record);
        }
        self.work.before = before;
    }

    /// Whether the last [`Controller::rk4_attempt`], from `before` over a step of length `dt`,
    /// keeps the safety filter's barriers ([`SafetyFilter::keeps_barriers`]) at the
    /// [`DENSE_POINTS`] points of its dense output ([`rk4_dense_output`]), its end included.
    /// A point to which no agent moved far enough to break a barrier
    /// ([`SafetyFilter::cannot_break`], from h at the step's start) is not searched.
    fn attempt_keeps_barriers(&mut self, before: &[f32], dt: f32) -> bool {
        let Some((filter, _)) = &mut self.safety else {
            return true;
        };
        let mut z = std::mem::take(&mut self.work.dense);
        z.resize(before.len(), 0.0);
        let (k, least_h) = (&self.work.k, self.work.least_h);
        let keeps = (1..=DENSE_POINTS).all(|j| {
            let theta = j as f32 / DENSE_POINTS as f32;
            rk4_dense_output(before, [&k[0], &k[1], &k[2], &k[3]], dt, theta, &mut z);
            filter.cannot_break(before, &z, least_h) || filter.keeps_barriers(before, &z)
        });
        self.work.dense = z;
        keeps
    }

    /// One RK4 step from (t, x) to t + dt, in place, keeping each stage's state and control in
    /// the workspace.
    fn rk4_attempt(&mut self, t: f32, x: &mut [f32], dt: f32) {
        let (d, c) = (self.layout.d, self.control_dim());
        let mut k = std::mem::take(&mut self.work.k);
        let mut stage = std::mem::take(&mut self.work.stage);
        let mut u = std::mem::take(&mut self.work.u);
        let mut stage_z = std::mem::take(&mut self.work.stage_z);
        let mut stage_u = std::mem::take(&mut self.work.stage_u);
        stage_z.resize(4 * d, 0.0);
        stage_u.resize(4 * c, 0.0);
        let mut j = 0;
        rk4_step(x, t, dt, &mut k, &mut stage, |ts, z, kz| {
            self.control(ts, z, &mut u);
            if j == 0
                && let Some((filter, _)) = &self.safety
            {
                self.work.least_h = filter.least_h();
            }
            HostClosedLoop::velocity(self.system.as_ref(), ts, z, &u, kz);
            self.work.stage_t[j] = ts;
            stage_z[j * d..(j + 1) * d].copy_from_slice(z);
            stage_u[j * c..(j + 1) * c].copy_from_slice(&u);
            j += 1;
        });
        self.work.k = k;
        self.work.stage = stage;
        self.work.u = u;
        self.work.stage_z = stage_z;
        self.work.stage_u = stage_u;
    }

    /// Passes the stages of the last [`Controller::rk4_attempt`] (of length dt) to `record`.
    fn replay_stages(&self, dt: f32, record: &mut impl FnMut(Stage<'_>)) {
        let (d, c) = (self.layout.d, self.control_dim());
        for (j, &t) in self.work.stage_t.iter().enumerate() {
            record(Stage {
                t,
                index: j,
                dt,
                z: &self.work.stage_z[j * d..(j + 1) * d],
                u: &self.work.stage_u[j * c..(j + 1) * c],
                velocity: &self.work.k[j],
            });
        }
    }

    /// [`Controller::step`] of `n` states at once, in place: each RK4 stage's controls from
    /// [`Controller::control_batch`]; with a safety filter, [`Controller::step`] row by row
    /// (each row's step is split where it breaks a barrier).
    ///
    /// # Shapes
    /// - `x`: `[n, d]`, row-major
    ///
    /// # Panics
    /// If `x.len()` is not a multiple of d.
    pub fn step_batch(&mut self, t: f32, x: &mut [f32], dt: f32) {
        let (d, c) = (self.layout.d, self.control_dim());
        assert_eq!(x.len() % d, 0, "step_batch: x must be [n, d]");
        if self.safety.is_some() {
            // Each row's step may be split where it breaks a barrier (Controller::step).
            for row in x.chunks_exact_mut(d) {
                self.step(t, row, dt);
            }
            return;
        }
        let (mut k, mut stage) = (std::array::from_fn(|_| Vec::new()), Vec::new());
        rk4_step(x, t, dt, &mut k, &mut stage, |ts, z, kz| {
            let u = self.control_batch(ts, z);
            let rows = z.chunks_exact(d).zip(u.chunks_exact(c));
            for ((zi, ui), ki) in rows.zip(kz.chunks_exact_mut(d)) {
                HostClosedLoop::velocity(self.system.as_ref(), ts, zi, ui, ki);
            }
        });
    }

    /// `nt` RK4 steps of the closed loop over [t0, t1] from `x`, in place (the grid of
    /// [`crate::rollout::rollout`]: t_k = t0 + k (t1 − t0)/nt).
    pub fn rollout(&mut self, x: &mut [f32], t0: f32, t1: f32, nt: usize) {
        let h = (t1 - t0) / nt as f32;
        for k in 0..nt {
            self.step(t0 + k as f32 * h, x, h);
        }
    }

    /// ∇ₛΦ(x, t) into the workspace, its loops compiled for AVX2 where the CPU has it: one
    /// state's loops are short, and the AVX-512 copy ran them slower (docs/performance.md,
    /// the workspace round).
    fn eval_gradient(&mut self, t: f32, x: &[f32]) {
        let work = EvalGradient {
            controller: self,
            t,
            x,
        };
        dispatch_up_to(Isa::Avx2, work)
    }

    /// ∇ₛΦ(x, t) into the workspace: SPEC §1 with loops, weights stored `[in, out]`.
    #[inline(always)]
    fn eval_gradient_body(&mut self, t: f32, x: &[f32]) {
        let lay = self.layout;
        let (d, d1, m, l) = (lay.d, lay.d1(), lay.m, lay.n_th - 1);
        let h = lay.h();
        assert_eq!(x.len(), d, "x must have d entries");
        let theta = self.theta.values();
        let w = &mut self.work;
        w.s[..d].copy_from_slice(x);
        w.s[d] = t;

        // Forward: u_i = K_iᵀ a_{i−1} + b_i (rows of K_i are inputs), keeping tanh(u_i).
        for i in 0..=l {
            let k = &theta[lay.k(i)];
            let u = &mut w.y;
            u.copy_from_slice(&theta[lay.bias(i)]);
            let input: &[f32] = if i == 0 { &w.s } else { &w.act[i - 1] };
            for (xi, krow) in input.iter().zip(k.chunks_exact(m)) {
                for (uj, kij) in u.iter_mut().zip(krow) {
                    *uj += xi * kij;
                }
            }
            if i < l {
                let (before, rest) = w.act.split_at_mut(i);
                let a = &mut rest[0];
                for (j, (&uj, tj)) in u.iter().zip(w.tanh[i].iter_mut()).enumerate() {
                    let (tv, sv) = tanh_sigma(uj);
                    *tj = tv;
                    a[j] = if i == 0 {
                        sv
                    } else {
                        before[i - 1][j] + h * sv
                    };
                }
            } else {
                for (&uj, tj) in u.iter().zip(w.tanh[i].iter_mut()) {
                    *tj = tanh(uj);
                }
            }
        }

        // Backward: z_L = w, z_{i−1} = z_i + h K_i (tanh(u_i) ⊙ z_i).
        w.z.copy_from_slice(&theta[lay.w()]);
        for i in (1..=l).rev() {
            let k = &theta[lay.k(i)];
            for ((yj, tj), zj) in w.y.iter_mut().zip(&w.tanh[i]).zip(&w.z) {
                *yj = tj * zj;
            }
            for (zi, krow) in w.z.iter_mut().zip(k.chunks_exact(m)) {
                *zi += h * dot(krow, &w.y);
            }
        }
        for ((yj, tj), zj) in w.y.iter_mut().zip(&w.tanh[0]).zip(&w.z) {
            *yj = tj * zj;
        }

        // ∇ₛΦ = K₀ (tanh(u₀) ⊙ z₀) + AᵀA s + b.
        let k0 = &theta[lay.k(0)];
        let a_t = &theta[lay.a()];
        let r = lay.r;
        w.grad.copy_from_slice(&theta[lay.b()]);
        for (gi, krow) in w.grad.iter_mut().zip(k0.chunks_exact(m)) {
            *gi += dot(krow, &w.y);
        }
        // (A s)_q = Σ_i Aᵀ[i][q] s_i, then ∇ += Aᵀ (A s).
        for q in 0..r {
            let sa: f32 = (0..d1).map(|i| a_t[i * r + q] * w.s[i]).sum();
            for (i, gi) in w.grad.iter_mut().enumerate() {
                *gi += a_t[i * r + q] * sa;
            }
        }
    }
}

/// One classical RK4 step of ż = v(t, z) from (t, x) to t + dt, in place, for one state or a
/// block of rows: `velocity(t, z, k)` writes v at the stage states z into k (both shaped as
/// x). `k` and `stage` are buffers, resized to x.
/// The points per step at which a filtered step's dense output is checked
/// ([`Controller::step`]): the certificate's fine grid has as many
/// ([`crate::experiments::certificate::POINTS_PER_STEP`]).
pub const DENSE_POINTS: usize = 10;

/// The dense output of a classical RK4 step (its continuous extension, third order): the state
/// at t + θ dt from the start `z0` and the stage velocities k₁ … k₄,
/// z0 + dt (b₁(θ) k₁ + b₂(θ) (k₂ + k₃) + b₄(θ) k₄) with b₁ = θ − 3θ²/2 + 2θ³/3,
/// b₂ = θ² − 2θ³/3, b₄ = −θ²/2 + 2θ³/3 (θ = 1 gives the step's end).
///
/// # Shapes
/// - `z0`, each `k[i]`, `out`: `[d]`
pub fn rk4_dense_output(z0: &[f32], k: [&[f32]; 4], dt: f32, theta: f32, out: &mut [f32]) {
    let (t2, t3) = (theta * theta, theta * theta * theta);
    let b1 = theta - 1.5 * t2 + 2.0 / 3.0 * t3;
    let b2 = t2 - 2.0 / 3.0 * t3;
    let b4 = -0.5 * t2 + 2.0 / 3.0 * t3;
    for (q, o) in out.iter_mut().enumerate() {
        *o = z0[q] + dt * (b1 * k[0][q] + b2 * (k[1][q] + k[2][q]) + b4 * k[3][q]);
    }
}

fn rk4_step(
    x: &mut [f32],
    t: f32,
    dt: f32,
    k: &mut [Vec<f32>; 4],
    stage: &mut Vec<f32>,
    mut velocity: impl FnMut(f32, &[f32], &mut [f32]),
) {
    let half = 0.5 * dt;
    let stage_times = [t, t + half, t + half, t + dt];
    let stage_weights = [half, half, dt];
    stage.resize(x.len(), 0.0);
    for kj in k.iter_mut() {
        kj.resize(x.len(), 0.0);
    }
    for j in 0..4 {
        if j == 0 {
            stage.copy_from_slice(x);
        } else {
            let prev = &k[j - 1];
            for ((s, xi), kv) in stage.iter_mut().zip(x.iter()).zip(prev) {
                *s = xi + stage_weights[j - 1] * kv;
            }
        }
        velocity(stage_times[j], stage, &mut k[j]);
    }
    let sixth = dt / 6.0;
    let [k1, k2, k3, k4] = &*k;
    for (i, xi) in x.iter_mut().enumerate() {
        *xi += (k1[i] + (k2[i] + k3[i]) * 2.0 + k4[i]) * sixth;
    }
}

/// a·b with eight partial sums, so that the loop vectorises.
#[inline(always)]
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let (a8, b8) = (a.chunks_exact(8), b.chunks_exact(8));
    let tail: f32 = a8
        .remainder()
        .iter()
        .zip(b8.remainder())
        .map(|(x, y)| x * y)
        .sum();
    for (x, y) in a8.zip(b8) {
        for l in 0..8 {
            acc[l] += x[l] * y[l];
        }
    }
    acc.iter().sum::<f32>() + tail
}

/// [`Controller::eval_gradient_body`] as a computation compiled per instruction set.
struct EvalGradient<'a> {
    controller: &'a mut Controller,
    t: f32,
    x: &'a [f32],
}

impl Vectorised for EvalGradient<'_> {
    type Output = ();

    #[inline(always)]
    fn run<M: MulAdd>(self) {
        self.controller.eval_gradient_body(self.t, self.x)
    }
}

#[cfg(test)]
mod tests;
