//! The quadcopter of the reference's journal follow-up (SPEC §5.3, `singlequad`), as a
//! control-affine system, for one quadcopter or several stacked.
//!
//! State of one quadcopter, 12 entries: position (x, y, z), Euler angles (ψ, θ, φ), linear
//! velocity v, angular velocity ω. Controls, 4 entries: the thrust u and the torques τ ∈ R³.
//! With mass m and gravity g,
//!
//! ```text
//! ṗ = v,   (ψ̇, θ̇, φ̇) = ω,   v̇ = (u/m) (f₇, f₈, f₉) − g e_z,   ω̇ = τ,
//! f₇ = sinψ sinφ + cosψ sinθ cosφ,  f₈ = −cosψ sinφ + sinψ sinθ cosφ,  f₉ = cosθ cosφ,
//! ```
//!
//! so a(x) = (v, ω, −g e_z, 0) holds the kinematics and gravity, and B(x) maps the thrust along
//! the body's thrust axis (f₇, f₈, f₉)/m into v̇ and the torques one to one into ω̇. The running
//! cost is L = 2 + u² + |τ|² per quadcopter: R = 2I and ℓ = 2. The optimal control
//! u = −(f·p_v)/(2m), τ = −p_ω/2 follows from the generic u* = −R⁻¹Bᵀp ([`super`]).
//!
//! Several quadcopters stack their states (12 entries each) and controls (4 each); each moves on
//! its own, and they interact only through the problem's W on their positions.

use burn::tensor::Tensor;

use super::{ControlAffine, GraphOps, Node};
use crate::tensor_io::row;

/// The state entries of one quadcopter.
pub const QUAD_STATE_DIM: usize = 12;
/// The controls of one quadcopter: thrust and three torques.
pub const QUAD_CONTROL_DIM: usize = 4;
/// The mass of the reference's quadcopter.
pub const MASS: f32 = 1.0;
/// The gravity acceleration of the reference.
pub const GRAVITY: f32 = 9.81;
/// The weight of u² and |τ|² in L (R = 2I).
const CONTROL_WEIGHT: f32 = 2.0;
/// ℓ, the control-independent running cost of one quadcopter.
const STATE_COST: f32 = 2.0;

/// `count` quadcopters of mass [`MASS`] under gravity [`GRAVITY`].
#[derive(Debug, Clone)]
pub struct Quadcopter {
    count: usize,
    mass: f32,
    gravity: f32,
    weights: Vec<f32>,
}

impl Quadcopter {
    /// `count` (≥ 1) quadcopters with the reference's mass and gravity.
    pub fn new(count: usize) -> Self {
        Quadcopter {
            count,
            mass: MASS,
            gravity: GRAVITY,
            weights: vec![CONTROL_WEIGHT; count * QUAD_CONTROL_DIM],
        }
    }

    /// The number of quadcopters.
    pub fn count(&self) -> usize {
        self.count
    }

    /// The thrust axis (f₇, f₈, f₉) of one quadcopter's Euler angles (ψ, θ, φ).
    pub fn thrust_axis(angles: &[f32]) -> [f32; 3] {
        let (sp, cp) = angles[0].sin_cos();
        let (st, ct) = angles[1].sin_cos();
        let (sf, cf) = angles[2].sin_cos();
        [sp * sf + cp * st * cf, -cp * sf + sp * st * cf, ct * cf]
    }

    /// One quadcopter's B(x)ᵀ p: `xi`, `pi` `[12]` → `oi` `[4]`.
    fn agent_input_transpose(&self, xi: &[f32], pi: &[f32], oi: &mut [f32]) {
        let axis = Self::thrust_axis(&xi[3..6]);
        oi[0] = (axis[0] * pi[6] + axis[1] * pi[7] + axis[2] * pi[8]) / self.mass;
        oi[1..].copy_from_slice(&pi[9..12]);
    }

    /// The thrust axes of a batch.
    ///
    /// # Shapes
    /// - `x`: `[n, 12 count]`; returns `[n, count, 3]`
    fn thrust_axes(&self, x: Tensor<2>) -> Tensor<3> {
        let n = x.dims()[0];
        let angles = x.reshape([n, self.count, QUAD_STATE_DIM]).narrow(2, 3, 3); // [n, count, 3] = (ψ, θ, φ)
        let (s, c) = (angles.clone().sin(), angles.cos());
        let part = |t: &Tensor<3>, k: usize| t.clone().narrow(2, k, 1); // [n, count, 1]
        let (sp, st, sf) = (part(&s, 0), part(&s, 1), part(&s, 2));
        let (cp, ct, cf) = (part(&c, 0), part(&c, 1), part(&c, 2));
        let f7 = sp.clone() * sf.clone() + cp.clone() * st.clone() * cf.clone();
        let f8 = sp * st * cf.clone() - cp * sf;
        let f9 = ct * cf;
        Tensor::cat(vec![f7, f8, f9], 2)
    }
}

impl ControlAffine for Quadcopter {
    fn state_dim(&self) -> usize {
        self.count * QUAD_STATE_DIM
    }
    fn control_dim(&self) -> usize {
        self.count * QUAD_CONTROL_DIM
    }
    fn clone_box(&self) -> Box<dyn ControlAffine> {
        Box::new(self.clone())
    }
    fn control_weights(&self) -> &[f32] {
        &self.weights
    }

    /// a(x) = (v, ω, −g e_z, 0) per quadcopter.
    fn drift(&self, _t: f32, x: Tensor<2>) -> Option<Tensor<2>> {
        let [n, d] = x.dims();
        let rates = x.reshape([n, self.count, QUAD_STATE_DIM]).narrow(2, 6, 6); // [n, count, 6] = (v, ω)
        let gravity =
            row(&[0.0, 0.0, -self.gravity, 0.0, 0.0, 0.0], &rates.device()).reshape([1, 1, 6]);
        let accel = rates.zeros_like() + gravity; // [n, count, 6]
        Some(Tensor::cat(vec![rates, accel], 2).reshape([n, d]))
    }

    /// B(x) u = (0, 0, (u/m)(f₇, f₈, f₉), τ) per quadcopter.
    fn input(&self, _t: f32, x: Tensor<2>, u: Tensor<2>) -> Tensor<2> {
        let [n, d] = x.dims();
        let axes = self.thrust_axes(x); // [n, count, 3]
        let u = u.reshape([n, self.count, QUAD_CONTROL_DIM]);
        let thrust = u.clone().narrow(2, 0, 1).div_scalar(self.mass); // [n, count, 1]
        let torque = u.narrow(2, 1, 3); // [n, count, 3]
        let still = torque.zeros_like(); // [n, count, 3]
        Tensor::cat(vec![still.clone(), still, axes * thrust, torque], 2).reshape([n, d])
    }

    /// Bᵀp = ((f₇, f₈, f₉)·p_v / m, p_ω) per quadcopter.
    fn input_transpose(&self, _t: f32, x: Tensor<2>, p: Tensor<2>) -> Tensor<2> {
        let n = x.dims()[0];
        let axes = self.thrust_axes(x); // [n, count, 3]
        let p = p.reshape([n, self.count, QUAD_STATE_DIM]);
        let thrust = (axes * p.clone().narrow(2, 6, 3))
            .sum_dim(2)
            .div_scalar(self.mass); // [n, count, 1]
        let torque = p.narrow(2, 9, 3); // [n, count, 3]
        Tensor::cat(vec![thrust, torque], 2).reshape([n, self.control_dim()])
    }

    /// ℓ = 2 per quadcopter.
    fn state_cost(&self, _t: f32, x: Tensor<2>) -> Option<Tensor<2>> {
        let n = x.dims()[0];
        Some(Tensor::full(
            [n, 1],
            STATE_COST * self.count as f32,
            &x.device(),
        ))
    }

    fn drift_host(&self, _t: f32, x: &[f32], out: &mut [f32]) {
        for (xi, oi) in x
            .chunks_exact(QUAD_STATE_DIM)
            .zip(out.chunks_exact_mut(QUAD_STATE_DIM))
        {
            oi[..6].copy_from_slice(&xi[6..]);
            oi[6..].fill(0.0);
            oi[8] = -self.gravity;
        }
    }

    fn add_input_host(&self, _t: f32, x: &[f32], u: &[f32], out: &mut [f32]) {
        for ((xi, ui), oi) in x
            .chunks_exact(QUAD_STATE_DIM)
            .zip(u.chunks_exact(QUAD_CONTROL_DIM))
            .zip(out.chunks_exact_mut(QUAD_STATE_DIM))
        {
            let axis = Self::thrust_axis(&xi[3..6]);
            let thrust = ui[0] / self.mass;
            for k in 0..3 {
                oi[6 + k] += thrust * axis[k];
                oi[9 + k] += ui[1 + k];
            }
        }
    }

    fn input_transpose_host(&self, _t: f32, x: &[f32], p: &[f32], out: &mut [f32]) {
        for ((xi, pi), oi) in x
            .chunks_exact(QUAD_STATE_DIM)
            .zip(p.chunks_exact(QUAD_STATE_DIM))
            .zip(out.chunks_exact_mut(QUAD_CONTROL_DIM))
        {
            self.agent_input_transpose(xi, pi, oi);
        }
    }

    fn input_transpose_host_sparse(
        &self,
        _t: f32,
        x: &[f32],
        p: &[f32],
        support: &[usize],
        out: &mut [f32],
        written: &mut Vec<usize>,
    ) {
        let sizes = (QUAD_STATE_DIM, QUAD_CONTROL_DIM);
        super::for_touched_blocks(support, sizes, (x, p), out, written, |xi, pi, oi| {
            self.agent_input_transpose(xi, pi, oi)
        });
    }

    /// Bᵀp as [`Self::input_transpose_host`] computes it, on the columns of all quadcopters at
    /// once, then each quadcopter's (u, τ) put together.
    fn lower_input_transpose(
        &self,
        g: &mut dyn GraphOps,
        _t: Node,
        x: Node,
        p: Node,
    ) -> Option<Node> {
        let q = self.count;
        let entry = |k: usize| -> Vec<usize> { (0..q).map(|i| i * QUAD_STATE_DIM + k).collect() };
        let [(sp, cp), (st, ct), (sf, cf)] = [3, 4, 5].map(|k| {
            let angle = g.columns(x, &entry(k)); // [n, q]
            (g.sin(angle), g.cos(angle))
        });
        let (spsf, cpst) = (g.mul(sp, sf), g.mul(cp, st));
        let cpstcf = g.mul(cpst, cf);
        let f7 = g.add(spsf, cpstcf);
        let (spst, cpsf) = (g.mul(sp, st), g.mul(cp, sf));
        let spstcf = g.mul(spst, cf);
        let f8 = g.sub(spstcf, cpsf);
        let f9 = g.mul(ct, cf);
        let [pv0, pv1, pv2] = [6, 7, 8].map(|k| g.columns(p, &entry(k)));
        let (a, b, c) = (g.mul(f7, pv0), g.mul(f8, pv1), g.mul(f9, pv2));
        let ab = g.add(a, b);
        let sum = g.add(ab, c);
        let mass = g.constant(&[self.mass]);
        let thrust = g.div(sum, mass); // [n, q]
        let torque_columns: Vec<usize> = (0..q)
            .flat_map(|i| (9..12).map(move |k| i * QUAD_STATE_DIM + k))
            .collect();
        let torque = g.columns(p, &torque_columns); // [n, 3q], quadcopter by quadcopter
        let both = g.concat(&[thrust, torque]); // [n, 4q]: every thrust, then every τ
        let order: Vec<usize> = (0..q)
            .flat_map(|i| [i, q + 3 * i, q + 3 * i + 1, q + 3 * i + 2])
            .collect();
        Some(g.columns(both, &order))
    }

    fn entry_names(&self) -> Option<(Vec<String>, Vec<String>)> {
        const STATE: [&str; QUAD_STATE_DIM] = [
            "x", "y", "z", "psi", "theta", "phi", "vx", "vy", "vz", "wx", "wy", "wz",
        ];
        const CONTROL: [&str; QUAD_CONTROL_DIM] = ["thrust", "tau_x", "tau_y", "tau_z"];
        let names = |parts: &[&str]| -> Vec<String> {
            (1..=self.count)
                .flat_map(|i| parts.iter().map(move |p| format!("quad{i}.{p}")))
                .collect()
        };
        Some((names(&STATE), names(&CONTROL)))
    }
}

#[cfg(test)]
mod tests;
