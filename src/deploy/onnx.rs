//! Φ, ∇ₛΦ and u* as an ONNX graph.
//!
//! Inputs `t` `[n, 1]` and `x` `[n, d]` (float32, n dynamic); outputs, as requested, `control`
//! u* `[n, c]`, `value` Φ `[n, 1]` and `gradient` ∇ₛΦ = (∇ₓΦ, ∂ₜΦ) `[n, d+1]`. The graph is
//! SPEC §1 written with rows of samples and weights stored `[in, out]` (each weight once; the
//! products by Kᵀ and A are `Gemm` with `transB`):
//!
//! ```text
//! s = [x, t]
//! u₀ = s K₀ + b₀,  a₀ = σ(u₀);   u_i = a_{i−1} K_i + b_i,  a_i = a_{i−1} + h σ(u_i)
//! z = w;  z ← z + h (tanh(u_i) ⊙ z) K_iᵀ   for i = n_th−1 … 1
//! ∇ₛΦ = (tanh(u₀) ⊙ z) K₀ᵀ + b + (s Aᵀ) A
//! Φ = a_{n_th−1} wᵀ + ½ |s Aᵀ|² + s bᵀ + c
//! u* = −R⁻¹ Bᵀ(t, x) ∇ₓΦ
//! ```
//!
//! with σ(u) = |u| + log(1 + e^{−2|u|}) (stable for every u). Bᵀp comes from the problem's
//! system ([`crate::problem::dynamics::ControlAffine::lower_input_transpose`]); no problem has
//! control bounds, so u* is not clipped, as in the Controller.

use std::path::{Path, PathBuf};

use burn::tensor::Device;
use prost::Message;

use super::graph::Graph;
use super::proto::{IR_VERSION, ModelProto, OperatorSetIdProto, StringStringEntryProto};
use crate::error::{Error, Result};
use crate::problem::Problem;
use crate::problem::dynamics::{GraphOps, Node};
use crate::tensor_io::values;
use crate::train::RunDir;
use crate::train::checkpoint::write_atomic;
use crate::value_fn::ValueFn;

/// The ONNX operator set the graph is written for.
pub const OPSET: i64 = 17;

/// An output of the exported model.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OnnxOutput {
    /// u*, `[n, c]`.
    Control,
    /// Φ, `[n, 1]`.
    Value,
    /// ∇ₛΦ = (∇ₓΦ, ∂ₜΦ), `[n, d+1]`.
    Gradient,
}

impl OnnxOutput {
    /// Every output, in the order of the graph's outputs.
    pub const ALL: [OnnxOutput; 3] = [OnnxOutput::Control, OnnxOutput::Value, OnnxOutput::Gradient];

    /// The output's name in the graph (and on the command line).
    pub fn name(self) -> &'static str {
        match self {
            OnnxOutput::Control => "control",
            OnnxOutput::Value => "value",
            OnnxOutput::Gradient => "gradient",
        }
    }
}

/// The outputs named in a comma-separated list such as `control,value`, in the graph's order.
///
/// # Errors
/// [`Error::Invalid`] for an empty list or an unknown name (the message lists the allowed ones).
pub fn parse_outputs(text: &str) -> Result<Vec<OnnxOutput>> {
    let allowed = || {
        OnnxOutput::ALL
            .iter()
            .map(|o| o.name())
            .collect::<Vec<_>>()
            .join(", ")
    };
    let mut wanted = Vec::new();
    for name in text.split(',').map(str::trim) {
        let output = OnnxOutput::ALL
            .into_iter()
            .find(|o| o.name() == name)
            .ok_or_else(|| {
                Error::Invalid(format!(
                    "unknown ONNX output `{name}` in `{text}`; allowed: {}",
                    allowed()
                ))
            })?;
        wanted.push(output);
    }
    Ok(OnnxOutput::ALL
        .into_iter()
        .filter(|o| wanted.contains(o))
        .collect())
}

/// What [`export_onnx`] wrote.
#[derive(Debug, Clone)]
pub struct OnnxExport {
    pub path: PathBuf,
    pub bytes: usize,
    pub problem: String,
    pub outputs: Vec<OnnxOutput>,
}

/// Writes the best validated Φ of `run` with `outputs` as an ONNX model to `path`, atomically
/// (a temporary file in the same folder, renamed).
///
/// # Errors
/// A missing folder for `path`, an empty `outputs`, a problem whose dynamics have no ONNX form,
/// or the checkpoint's own errors; nothing is written then.
pub fn export_onnx(
    run: &RunDir,
    path: &Path,
    outputs: &[OnnxOutput],
    device: &Device,
) -> Result<OnnxExport> {
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    if !dir.is_dir() {
        return Err(Error::Invalid(format!(
            "{}: the folder {} does not exist; create it first",
            path.display(),
            dir.display()
        )));
    }
    let problem = run.problem()?;
    let value_fn = run.best_model(device)?;
    let bytes = onnx_model(&value_fn, problem.as_ref(), outputs)?;
    write_atomic(path, &bytes)?;
    Ok(OnnxExport {
        path: path.to_path_buf(),
        bytes: bytes.len(),
        problem: problem.name().to_string(),
        outputs: outputs.to_vec(),
    })
}

/// The ONNX model (serialised `ModelProto`) of `value_fn` on `problem` with `outputs`.
///
/// # Errors
/// [`Error::Dimension`] when Φ's d is not the problem's, [`Error::Invalid`] for no outputs or a
/// system without a lowering of Bᵀp.
pub fn onnx_model(
    value_fn: &ValueFn,
    problem: &dyn Problem,
    outputs: &[OnnxOutput],
) -> Result<Vec<u8>> {
    let (d, c) = (problem.state_dim(), problem.control_dim());
    if value_fn.d != d {
        return Err(Error::Dimension {
            what: format!("Φ for problem `{}`", problem.name()),
            expected: d,
            found: value_fn.d,
        });
    }
    if outputs.is_empty() {
        return Err(Error::Invalid(
            "an ONNX model needs at least one output (control, value or gradient)".into(),
        ));
    }
    let mut g = Graph::default();
    let t = g.input("t", 1, "time, in [0, 1]");
    let x = g.input("x", d, "state");
    let s = g.concat(&[x, t]); // [n, d+1]
    let wants_grad = outputs
        .iter()
        .any(|o| matches!(o, OnnxOutput::Control | OnnxOutput::Gradient));
    let wants_value = outputs.contains(&OnnxOutput::Value);
    let phi = PhiGraph::build(&mut g, value_fn, s, wants_value, wants_grad);
    let grad = wants_grad.then(|| phi.gradient(&mut g));
    for &output in outputs {
        match output {
            OnnxOutput::Control => {
                let grad = grad.expect("built for the control");
                let p = g.slice_columns(grad, 0, d); // ∇ₓΦ, [n, d]
                let u = lower_control(&mut g, problem, t, x, p)?;
                g.output(u, "control", c, "u* = −R⁻¹Bᵀ∇ₓΦ");
            }
            OnnxOutput::Value => {
                let v = phi.value(&mut g).expect("built for the value");
                g.output(v, "value", 1, "Φ(x, t)");
            }
            OnnxOutput::Gradient => {
                let grad = grad.expect("built for the gradient");
                g.output(grad, "gradient", d + 1, "(∇ₓΦ, ∂ₜΦ)");
            }
        }
    }
    let names: Vec<&str> = outputs.iter().map(|o| o.name()).collect();
    let mut meta = vec![
        ("problem", problem.name().to_string()),
        ("state_dim", d.to_string()),
        ("control_dim", c.to_string()),
        ("inputs", "t [n, 1], x [n, d]".to_string()),
        ("outputs", names.join(",")),
        ("width", value_fn.m.to_string()),
        ("depth", value_fn.n_th.to_string()),
        ("neural_oc_version", env!("CARGO_PKG_VERSION").to_string()),
    ];
    if let Some((states, controls)) = entry_names(problem) {
        meta.push(("state_names", states.join(",")));
        meta.push(("control_names", controls.join(",")));
    }
    let doc = format!(
        "The feedback law of neural-oc for problem `{}` (d = {d}, c = {c}): Φ(x, t), its \
         gradient and u* = −R⁻¹Bᵀ∇ₓΦ (Onken et al., ECC 2021).",
        problem.name()
    );
    let model = ModelProto {
        ir_version: IR_VERSION,
        opset_import: vec![OperatorSetIdProto {
            domain: String::new(),
            version: OPSET,
        }],
        producer_name: "neural-oc".into(),
        producer_version: env!("CARGO_PKG_VERSION").into(),
        domain: String::new(),
        model_version: 1,
        doc_string: doc.clone(),
        graph: Some(g.finish(&format!("neural_oc_{}", problem.name()), &doc)),
        metadata_props: meta
            .into_iter()
            .map(|(key, value)| StringStringEntryProto {
                key: key.into(),
                value,
            })
            .collect(),
    };
    Ok(model.encode_to_vec())
}

/// u* = clip(−R⁻¹ Bᵀ p, lo, hi) from the problem's system, as
/// [`crate::problem::dynamics::HostClosedLoop`] forms it (R = I skips the product; no clip
/// without bounds).
fn lower_control(g: &mut Graph, problem: &dyn Problem, t: Node, x: Node, p: Node) -> Result<Node> {
    let system = problem.system();
    let btp = system.lower_input_transpose(g, t, x, p).ok_or_else(|| {
        Error::Invalid(format!(
            "problem `{}`: its dynamics have no ONNX form, so its control cannot be exported \
             (export --outputs value,gradient instead)",
            problem.name()
        ))
    })?;
    let weights = system.control_weights();
    let u = if weights.iter().all(|&r| r == 1.0) {
        g.neg(btp)
    } else {
        let inv: Vec<f32> = weights.iter().map(|r| 1.0 / r).collect();
        let inv = g.constant(&inv);
        let scaled = g.mul(btp, inv);
        g.neg(scaled)
    };
    let Some(bounds) = system.control_bounds() else {
        return Ok(u);
    };
    // The clip of u* to the box, per control: ONNX's Clip takes one scalar pair, so Max and Min
    // with a row of bounds (±inf as ±f32::MAX, as in the tensor form).
    let (lo, hi): (Vec<f32>, Vec<f32>) = bounds
        .iter()
        .map(|[lo, hi]| (lo.max(-f32::MAX), hi.min(f32::MAX)))
        .unzip();
    let (lo, hi) = (g.constant(&lo), g.constant(&hi));
    let above = g.op("Max", &[u, lo], &[]);
    Ok(g.op("Min", &[above, hi], &[]))
}

/// The names of x's and u's entries: the system's own (the quadcopter's), else the agents'
/// coordinates of a problem of point agents; `None` when neither is known.
fn entry_names(problem: &dyn Problem) -> Option<(Vec<String>, Vec<String>)> {
    if let Some(names) = problem.system().entry_names() {
        return Some(names);
    }
    let layout = problem.geometry()?.layout;
    if layout.stride != layout.dim || layout.state_dim() != problem.control_dim() {
        return None;
    }
    let axes = ["x", "y", "z"];
    let names = |prefix: &str| -> Vec<String> {
        (1..=layout.count)
            .flat_map(|i| {
                axes[..layout.dim]
                    .iter()
                    .map(move |a| format!("agent{i}.{prefix}{a}"))
            })
            .collect()
    };
    Some((names(""), names("v")))
}

/// The forward pass of Φ in the graph, kept for its value and its gradient.
struct PhiGraph {
    s: Node,
    h: f32,
    /// K_i `[fan_in, m]` as initializers.
    k: Vec<Node>,
    /// tanh(u_i), `[n, m]` each, when the gradient is wanted.
    tanh: Vec<Node>,
    /// a_{n_th−1}, `[n, m]`, when the value is wanted.
    last: Option<Node>,
    /// w `[1, m]`, Aᵀ `[d+1, r]`, b `[1, d+1]`.
    w: Node,
    a_t: Node,
    b: Node,
    /// c, added to the graph with the value only (an unused initializer draws warnings).
    c: f32,
    r: usize,
}

impl PhiGraph {
    /// The ResNet forward from `s` `[n, d+1]`: σ of the last layer only for the `value`, the
    /// tanh of each layer only for the `gradient`.
    fn build(g: &mut Graph, value_fn: &ValueFn, s: Node, value: bool, gradient: bool) -> Self {
        let lay = value_fn.layout();
        let (d1, m, l) = (lay.d1(), lay.m, lay.n_th - 1);
        let h = lay.h();
        let theta = values(value_fn.packed().detach());
        let mut k = Vec::with_capacity(l + 1);
        let mut tanh = Vec::with_capacity(l + 1);
        let mut act = s;
        let mut last = None;
        for i in 0..=l {
            let fan_in = if i == 0 { d1 } else { m };
            let ki = g.weight(&format!("K{i}"), &[fan_in, m], &theta[lay.k(i)]);
            let bi = g.weight(&format!("b{i}"), &[1, m], &theta[lay.bias(i)]);
            let u = g.op("Gemm", &[act, ki, bi], &[]); // [n, m]
            k.push(ki);
            if gradient {
                tanh.push(g.op("Tanh", &[u], &[]));
            }
            if i < l || value {
                let sig = sigma(g, u);
                act = if i == 0 {
                    sig
                } else if h == 1.0 {
                    g.add(act, sig)
                } else {
                    let hc = g.constant(&[h]);
                    let step = g.mul(sig, hc);
                    g.add(act, step)
                };
                if i == l {
                    last = Some(act);
                }
            }
        }
        let w = g.weight("w", &[1, m], &theta[lay.w()]);
        let a_t = g.weight("A_t", &[d1, lay.r], &theta[lay.a()]);
        let b = g.weight("b", &[1, d1], &theta[lay.b()]);
        let c = values(value_fn.c.val())[0];
        PhiGraph {
            s,
            h,
            k,
            tanh,
            last,
            w,
            a_t,
            b,
            c,
            r: lay.r,
        }
    }

    /// ∇ₛΦ `[n, d+1]`, backwards through the ResNet.
    fn gradient(&self, g: &mut Graph) -> Node {
        let l = self.k.len() - 1;
        let mut z = self.w; // [1, m], broadcast over the batch by the first Gemm
        for i in (1..=l).rev() {
            let y = g.mul(self.tanh[i], z);
            z = g.gemm_bt(y, self.k[i], z, self.h); // z + h y K_iᵀ, [n, m]
        }
        let y = g.mul(self.tanh[0], z);
        let net = g.gemm_bt(y, self.k[0], self.b, 1.0); // y K₀ᵀ + b, [n, d+1]
        let sa = g.op("MatMul", &[self.s, self.a_t], &[]); // s Aᵀ, [n, r]
        g.gemm_bt(sa, self.a_t, net, 1.0) // + (s Aᵀ) A
    }

    /// Φ `[n, 1]`, when the forward pass kept its last state.
    fn value(&self, g: &mut Graph) -> Option<Node> {
        let last = self.last?;
        let c = g.weight("c", &[1, 1], &[self.c]);
        let lin = g.gemm_bt(self.s, self.b, c, 1.0); // s bᵀ + c, [n, 1]
        let net = g.gemm_bt(last, self.w, lin, 1.0); // + a wᵀ
        let sa = g.op("MatMul", &[self.s, self.a_t], &[]); // [n, r]
        let sq = g.mul(sa, sa);
        let half = g.weight("half", &[self.r, 1], &vec![0.5; self.r]);
        Some(g.op("Gemm", &[sq, half, net], &[])) // + ½ |s Aᵀ|²
    }
}

/// σ(u) = |u| + log(1 + e^{−2|u|}), elementwise.
fn sigma(g: &mut Graph, u: Node) -> Node {
    let abs = g.op("Abs", &[u], &[]);
    let minus_two = g.constant(&[-2.0]);
    let e = g.mul(abs, minus_two);
    let e = g.op("Exp", &[e], &[]);
    let one = g.constant(&[1.0]);
    let e = g.add(e, one);
    let log = g.op("Log", &[e], &[]);
    g.add(abs, log)
}

#[cfg(test)]
mod tests;
