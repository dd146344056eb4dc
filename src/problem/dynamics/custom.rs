//! A control-affine system written in the config (`[problem.dynamics]`): one agent's state and
//! control names, a(t, x) and B(t, x) as expressions of the state, the parameters and t, the
//! diagonal of R and ℓ(t, x). Several agents stack their states and controls, each moving on its
//! own, as the quadcopters do. u* and H come from the generic code of [`super`], as for every
//! system; the expressions are compiled once ([`super::expression`]).

use std::collections::BTreeMap;

use burn::tensor::Tensor;
use serde::{Deserialize, Serialize};

use super::expression::{
    Binary, Expr, ExprError, FUNCTIONS, Func, Op, Program, Scope, TIME, Value, parse,
};
use super::{ControlAffine, GraphOps, Node};

/// A key relative to `problem.dynamics` and what is wrong with it.
pub type KeyError = (String, String);

/// An entry of `drift`, `input` or `state_cost`: a number or an expression.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Entry {
    Number(f64),
    Text(String),
}

impl Entry {
    fn expr(&self) -> Result<Expr, ExprError> {
        match self {
            Entry::Number(v) => Ok(Expr::Number(*v)),
            Entry::Text(s) => parse(s),
        }
    }
}

/// `[problem.dynamics]`: the dynamics of one agent (README, "Your own dynamics").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DynamicsSpec {
    /// The names of one agent's state entries; the first `agent_dim` are its position.
    pub state: Vec<String>,
    /// The names of one agent's controls.
    pub control: Vec<String>,
    /// Named constants the expressions may use.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub parameters: BTreeMap<String, f64>,
    /// a(t, x): one expression per state entry.
    pub drift: Vec<Entry>,
    /// B(t, x): one row per state entry, one entry per control.
    pub input: Vec<Vec<Entry>>,
    /// The diagonal of R, one weight > 0 per control.
    pub control_weight: Vec<f32>,
    /// ℓ(t, x) of one agent (default 0).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub state_cost: Option<Entry>,
    /// `[lo, hi]` per control, lo < hi (±inf allowed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub control_bounds: Option<Vec<[f32; 2]>>,
}

fn err<T>(key: &str, message: impl Into<String>) -> Result<T, KeyError> {
    Err((key.to_string(), message.into()))
}

/// Checks a list of names: non-empty, identifiers, distinct, none reserved.
fn check_names(key: &str, names: &[String]) -> Result<(), KeyError> {
    if names.is_empty() {
        return err(key, "must name at least one entry");
    }
    for (i, n) in names.iter().enumerate() {
        let ident = n
            .chars()
            .next()
            .is_some_and(|c| c.is_alphabetic() || c == '_')
            && n.chars().all(|c| c.is_alphanumeric() || c == '_');
        if !ident {
            return err(
                &format!("{key}[{i}]"),
                format!("`{n}` is not a name (letters, digits and _, not starting with a digit)"),
            );
        }
        if n == TIME || FUNCTIONS.contains(&n.as_str()) {
            return err(
                &format!("{key}[{i}]"),
                format!(
                    "`{n}` is reserved (the time `t` and the functions {})",
                    FUNCTIONS.join(", ")
                ),
            );
        }
        if names[..i].contains(n) {
            return err(&format!("{key}[{i}]"), format!("`{n}` is named twice"));
        }
    }
    Ok(())
}

/// One compiled output list and where its outputs came from, for errors.
fn compile(
    key: impl Fn(usize) -> String,
    entries: &[&Entry],
    scope: &Scope,
) -> Result<Program, KeyError> {
    let mut exprs = Vec::with_capacity(entries.len());
    for (k, e) in entries.iter().enumerate() {
        let expr = e.expr().map_err(|e| (key(k), e.to_string()))?;
        Program::compile(std::slice::from_ref(&expr), scope)
            .map_err(|e| (key(k), e.to_string()))?;
        exprs.push(expr);
    }
    Program::compile(&exprs, scope).map_err(|e| (key(0), e.to_string()))
}

impl DynamicsSpec {
    /// The system of `count` agents with these dynamics, after checking every key.
    pub fn build(&self, count: usize) -> Result<Custom, KeyError> {
        check_names("state", &self.state)?;
        check_names("control", &self.control)?;
        let (s, c) = (self.state.len(), self.control.len());
        for (name, v) in &self.parameters {
            if self.state.contains(name) {
                return err(
                    &format!("parameters.{name}"),
                    format!("`{name}` is both a state entry and a parameter"),
                );
            }
            if self.control.contains(name) {
                return err(
                    &format!("parameters.{name}"),
                    format!("`{name}` is both a control and a parameter"),
                );
            }
            if !v.is_finite() {
                return err(
                    &format!("parameters.{name}"),
                    format!("must be finite, got {v}"),
                );
            }
        }
        // Parameters are optional: only names that are given are checked.
        if !self.parameters.is_empty() {
            check_names(
                "parameters",
                &self.parameters.keys().cloned().collect::<Vec<_>>(),
            )?;
        }
        if let Some(i) = self.control.iter().position(|n| self.state.contains(n)) {
            return err(
                &format!("control[{i}]"),
                format!("`{}` is both a state entry and a control", self.control[i]),
            );
        }
        if self.drift.len() != s {
            return err(
                "drift",
                format!(
                    "has {} expressions; the state has {s} entries ({}): give one per entry",
                    self.drift.len(),
                    self.state.join(", ")
                ),
            );
        }
        if self.input.len() != s {
            return err(
                "input",
                format!(
                    "has {} rows; give one row per state entry ({s})",
                    self.input.len()
                ),
            );
        }
        for (i, r) in self.input.iter().enumerate() {
            if r.len() != c {
                return err(
                    &format!("input[{i}]"),
                    format!(
                        "has {} entries; give one per control ({c}: {})",
                        r.len(),
                        self.control.join(", ")
                    ),
                );
            }
        }
        if self.control_weight.len() != c {
            return err(
                "control_weight",
                format!(
                    "has {} weights; give one per control ({c})",
                    self.control_weight.len()
                ),
            );
        }
        if let Some(i) = self
            .control_weight
            .iter()
            .position(|r| !(r.is_finite() && *r > 0.0))
        {
            return err(
                &format!("control_weight[{i}]"),
                format!("must be finite and > 0, got {}", self.control_weight[i]),
            );
        }
        if let Some(b) = &self.control_bounds {
            if b.len() != c {
                return err(
                    "control_bounds",
                    format!("has {} pairs; give one [lo, hi] per control ({c})", b.len()),
                );
            }
            for (j, [lo, hi]) in b.iter().enumerate() {
                if lo.is_nan() || hi.is_nan() || lo >= hi {
                    return err(
                        &format!("control_bounds[{j}]"),
                        format!("needs lo < hi, got [{lo}, {hi}]"),
                    );
                }
            }
        }
        let scope = Scope {
            state: self.state.clone(),
            parameters: self
                .parameters
                .iter()
                .map(|(k, v)| (k.clone(), *v))
                .collect(),
        };
        let drift = compile(
            |k| format!("drift[{k}]"),
            &self.drift.iter().collect::<Vec<_>>(),
            &scope,
        )?;
        let flat: Vec<&Entry> = self.input.iter().flatten().collect();
        let input = compile(|k| format!("input[{}][{}]", k / c, k % c), &flat, &scope)?;
        let zero = Entry::Number(0.0);
        let state_cost = compile(
            |_| "state_cost".to_string(),
            &[self.state_cost.as_ref().unwrap_or(&zero)],
            &scope,
        )?;
        let entries = (0..s * c)
            .filter(|&k| input.constant(k) != Some(0.0))
            .map(|k| BEntry {
                row: k / c,
                col: k % c,
                output: k,
                constant: input.constant(k),
            })
            .collect();
        let autonomous = !(drift.uses_time() || input.uses_time() || state_cost.uses_time());
        Ok(Custom {
            count,
            state_names: self.state.clone(),
            control_names: self.control.clone(),
            drift_is_zero: (0..s).all(|k| drift.constant(k) == Some(0.0)),
            drift,
            input,
            entries,
            state_cost: (state_cost.constant(0) != Some(0.0)).then_some(state_cost),
            weights: self.control_weight.repeat(count),
            bounds: self.control_bounds.as_ref().map(|b| b.repeat(count)),
            autonomous,
        })
    }
}

/// A nonzero entry B_ij of one agent and its output in the input program.
#[derive(Debug, Clone, Copy)]
struct BEntry {
    row: usize,
    col: usize,
    output: usize,
    constant: Option<f32>,
}

/// `count` agents whose dynamics are the expressions of a [`DynamicsSpec`].
#[derive(Debug, Clone)]
pub struct Custom {
    count: usize,
    state_names: Vec<String>,
    control_names: Vec<String>,
    /// a of one agent: one output per state entry.
    drift: Program,
    drift_is_zero: bool,
    /// B of one agent, row-major: output i c + j is B_ij.
    input: Program,
    entries: Vec<BEntry>,
    /// ℓ of one agent, `None` when it is 0.
    state_cost: Option<Program>,
    weights: Vec<f32>,
    bounds: Option<Vec<[f32; 2]>>,
    autonomous: bool,
}

impl Custom {
    fn s(&self) -> usize {
        self.state_names.len()
    }

    fn c(&self) -> usize {
        self.control_names.len()
    }

    /// One agent's B(t, x)ᵀ p: `xi`, `pi` `[s]` → `oi` `[c]`.
    fn agent_input_transpose(&self, t: f32, xi: &[f32], pi: &[f32], oi: &mut [f32]) {
        oi.fill(0.0);
        self.input.eval_host(t, xi, |r| {
            for e in &self.entries {
                oi[e.col] += r[self.input.outputs()[e.output]] * pi[e.row];
            }
        });
    }

    /// The rows of a batch as one row per agent.
    ///
    /// # Shapes
    /// - `v`: `[n, count k]`; returns `[n count, k]`
    fn per_agent(&self, v: Tensor<2>, k: usize) -> Tensor<2> {
        let n = v.dims()[0];
        v.reshape([n * self.count, k])
    }

    /// The first of a, B and ℓ that is not finite for one agent's state `x` (`[s]`) at `t`:
    /// its key under `problem.dynamics` and its value.
    pub fn first_non_finite(&self, t: f32, x: &[f32]) -> Option<(String, f32)> {
        let c = self.c();
        let find = |p: &Program, key: &dyn Fn(usize) -> String| {
            p.eval_host(t, x, |r| {
                p.outputs()
                    .iter()
                    .position(|&o| !r[o].is_finite())
                    .map(|k| (key(k), r[p.outputs()[k]]))
            })
        };
        find(&self.drift, &|k| format!("drift[{k}]"))
            .or_else(|| find(&self.input, &|k| format!("input[{}][{}]", k / c, k % c)))
            .or_else(|| {
                self.state_cost
                    .as_ref()
                    .and_then(|p| find(p, &|_| "state_cost".to_string()))
            })
    }
}

impl ControlAffine for Custom {
    fn state_dim(&self) -> usize {
        self.count * self.s()
    }
    fn control_dim(&self) -> usize {
        self.count * self.c()
    }
    fn clone_box(&self) -> Box<dyn ControlAffine> {
        Box::new(self.clone())
    }
    fn control_weights(&self) -> &[f32] {
        &self.weights
    }
    fn is_autonomous(&self) -> bool {
        self.autonomous
    }
    fn control_bounds(&self) -> Option<&[[f32; 2]]> {
        self.bounds.as_deref()
    }

    fn drift(&self, t: f32, x: Tensor<2>) -> Option<Tensor<2>> {
        if self.drift_is_zero {
            return None;
        }
        let [n, d] = x.dims();
        let xa = self.per_agent(x, self.s()); // [n count, s]
        let m = n * self.count;
        let device = xa.device();
        let columns: Vec<Tensor<2>> = self
            .drift
            .eval_tensor(t, &xa)
            .into_iter()
            .map(|v| v.column(m, &device))
            .collect();
        Some(Tensor::cat(columns, 1).reshape([n, d]))
    }

    fn input(&self, t: f32, x: Tensor<2>, u: Tensor<2>) -> Tensor<2> {
        let [n, d] = x.dims();
        let (s, c) = (self.s(), self.c());
        let xa = self.per_agent(x, s); // [n count, s]
        let ua = self.per_agent(u, c); // [n count, c]
        let b = self.input.eval_tensor(t, &xa);
        let mut rows: Vec<Option<Tensor<2>>> = vec![None; s];
        for e in &self.entries {
            let uj = ua.clone().narrow(1, e.col, 1); // [n count, 1]
            let term = match (e.constant, &b[e.output]) {
                (Some(k), _) => uj.mul_scalar(k),
                (None, Value::Column(bij)) => bij.clone() * uj,
                (None, Value::Const(k)) => uj.mul_scalar(*k),
            };
            rows[e.row] = Some(match rows[e.row].take() {
                Some(acc) => acc + term,
                None => term,
            });
        }
        let zeros = ua.clone().narrow(1, 0, 1).zeros_like(); // [n count, 1]
        let rows: Vec<Tensor<2>> = rows
            .into_iter()
            .map(|r| r.unwrap_or_else(|| zeros.clone()))
            .collect();
        Tensor::cat(rows, 1).reshape([n, d])
    }

    fn input_transpose(&self, t: f32, x: Tensor<2>, p: Tensor<2>) -> Tensor<2> {
        let n = x.dims()[0];
        let (s, c) = (self.s(), self.c());
        let xa = self.per_agent(x, s); // [n count, s]
        let pa = self.per_agent(p, s); // [n count, s]
        let b = self.input.eval_tensor(t, &xa);
        let mut cols: Vec<Option<Tensor<2>>> = vec![None; c];
        for e in &self.entries {
            let pi = pa.clone().narrow(1, e.row, 1); // [n count, 1]
            let term = match (e.constant, &b[e.output]) {
                (Some(k), _) => pi.mul_scalar(k),
                (None, Value::Column(bij)) => bij.clone() * pi,
                (None, Value::Const(k)) => pi.mul_scalar(*k),
            };
            cols[e.col] = Some(match cols[e.col].take() {
                Some(acc) => acc + term,
                None => term,
            });
        }
        let zeros = pa.narrow(1, 0, 1).zeros_like(); // [n count, 1]
        let cols: Vec<Tensor<2>> = cols
            .into_iter()
            .map(|r| r.unwrap_or_else(|| zeros.clone()))
            .collect();
        Tensor::cat(cols, 1).reshape([n, self.control_dim()])
    }

    fn state_cost(&self, t: f32, x: Tensor<2>) -> Option<Tensor<2>> {
        let program = self.state_cost.as_ref()?;
        let n = x.dims()[0];
        let xa = self.per_agent(x, self.s());
        Some(match program.eval_tensor(t, &xa).remove(0) {
            Value::Const(k) => Tensor::full([n, 1], k * self.count as f32, &xa.device()),
            Value::Column(l) => l.reshape([n, self.count]).sum_dim(1), // [n, 1]
        })
    }

    fn drift_host(&self, t: f32, x: &[f32], out: &mut [f32]) {
        let s = self.s();
        for (xi, oi) in x.chunks_exact(s).zip(out.chunks_exact_mut(s)) {
            self.drift.eval_host(t, xi, |r| {
                for (o, &k) in oi.iter_mut().zip(self.drift.outputs()) {
                    *o = r[k];
                }
            });
        }
    }

    fn add_input_host(&self, t: f32, x: &[f32], u: &[f32], out: &mut [f32]) {
        let (s, c) = (self.s(), self.c());
        for ((xi, ui), oi) in x
            .chunks_exact(s)
            .zip(u.chunks_exact(c))
            .zip(out.chunks_exact_mut(s))
        {
            self.input.eval_host(t, xi, |r| {
                for e in &self.entries {
                    oi[e.row] += r[self.input.outputs()[e.output]] * ui[e.col];
                }
            });
        }
    }

    fn input_transpose_host(&self, t: f32, x: &[f32], p: &[f32], out: &mut [f32]) {
        let (s, c) = (self.s(), self.c());
        for ((xi, pi), oi) in x
            .chunks_exact(s)
            .zip(p.chunks_exact(s))
            .zip(out.chunks_exact_mut(c))
        {
            self.agent_input_transpose(t, xi, pi, oi);
        }
    }

    fn input_transpose_host_sparse(
        &self,
        t: f32,
        x: &[f32],
        p: &[f32],
        support: &[usize],
        out: &mut [f32],
        written: &mut Vec<usize>,
    ) {
        let sizes = (self.s(), self.c());
        super::for_touched_blocks(support, sizes, (x, p), out, written, |xi, pi, oi| {
            self.agent_input_transpose(t, xi, pi, oi)
        });
    }

    /// Bᵀp as the host form computes it, each register of B's program one node of `[n, count]`
    /// (the entry of every agent at once); `None` when B uses an operation the lowering lacks
    /// (tan, exp, log, sqrt, tanh, abs, min, max, a power that is not a whole number ≥ 1).
    fn lower_input_transpose(
        &self,
        g: &mut dyn GraphOps,
        t: Node,
        x: Node,
        p: Node,
    ) -> Option<Node> {
        let (s, c, q) = (self.s(), self.c(), self.count);
        let entry = |k: usize| -> Vec<usize> { (0..q).map(|i| i * s + k).collect() };
        let mut regs: Vec<Node> = Vec::with_capacity(self.input.registers());
        for op in self.input.ops() {
            let node = match *op {
                Op::Const(v) => g.constant(&[v]), // [1, 1], broadcast
                Op::Var(k) => g.columns(x, &entry(k)),
                Op::Time => t, // [n, 1], broadcast
                Op::Neg(a) => g.neg(regs[a]),
                Op::Unary(Func::Sin, a) => g.sin(regs[a]),
                Op::Unary(Func::Cos, a) => g.cos(regs[a]),
                Op::Binary(Binary::Add, a, b) => g.add(regs[a], regs[b]),
                Op::Binary(Binary::Sub, a, b) => g.sub(regs[a], regs[b]),
                Op::Binary(Binary::Mul, a, b) => g.mul(regs[a], regs[b]),
                Op::Binary(Binary::Div, a, b) => g.div(regs[a], regs[b]),
                Op::PowI(a, n) if n >= 1 => {
                    let mut v = regs[a];
                    for _ in 1..n {
                        v = g.mul(v, regs[a]);
                    }
                    v
                }
                _ => return None,
            };
            regs.push(node);
        }
        let mut columns: Vec<Option<Node>> = vec![None; c];
        for e in &self.entries {
            let pi = g.columns(p, &entry(e.row)); // [n, q]
            let term = g.mul(regs[self.input.outputs()[e.output]], pi);
            columns[e.col] = Some(match columns[e.col] {
                Some(acc) => g.add(acc, term),
                None => term,
            });
        }
        let p0 = g.columns(p, &entry(0));
        let zero = g.constant(&[0.0]);
        let zeros = g.mul(p0, zero); // [n, q]
        let parts: Vec<Node> = columns.into_iter().map(|v| v.unwrap_or(zeros)).collect();
        let both = g.concat(&parts); // [n, c q]: control j of every agent, then j + 1
        let order: Vec<usize> = (0..q)
            .flat_map(|i| (0..c).map(move |j| j * q + i))
            .collect();
        Some(g.columns(both, &order))
    }

    fn entry_names(&self) -> Option<(Vec<String>, Vec<String>)> {
        let names = |parts: &[String]| -> Vec<String> {
            (1..=self.count)
                .flat_map(|i| parts.iter().map(move |p| format!("agent{i}.{p}")))
                .collect()
        };
        Some((names(&self.state_names), names(&self.control_names)))
    }
}

#[cfg(test)]
mod tests;
