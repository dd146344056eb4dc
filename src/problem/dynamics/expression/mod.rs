//! Expressions of (t, x) written in a config (the custom dynamics' a, B and ℓ): parsed once
//! ([`parse`]), compiled once into register code ([`compile`]), then evaluated either on the
//! host for one state (the real-time controller: no allocation for up to
//! [`STACK_REGISTERS`] registers) or on burn tensors for a batch (the rollout, differentiated by
//! burn's autodiff). Tests pin the two forms to each other and to a direct f64 evaluation of the
//! parsed tree.
//!
//! The parser is our own, not a crate: we need our own tree anyway to evaluate it on tensors and
//! on host f32, errors must carry the column in the user's text, the grammar is a dozen rules,
//! and the expression crates we know (`meval`, `evalexpr`, `fasteval`) evaluate only to their
//! own f64 values (no tensors), and are unmaintained or bring far more than this needs.

pub mod compile;
pub mod parse;

use burn::tensor::Tensor;

pub use compile::{Binary, FUNCTIONS, Func, Op, Program, Scope, TIME};
pub use parse::{Expr, ExprError, parse};

/// The registers a host evaluation keeps on the stack; a larger program allocates.
pub const STACK_REGISTERS: usize = 256;

/// A value of the tensor evaluation: a constant, kept as a scalar so that it folds into the
/// operations that use it, or a column of the batch.
#[derive(Debug, Clone)]
// A `Tensor` is 640 bytes in a build with every device (burn's dispatch tensor can hold any
// backend's primitive; clippy reports it with --features flex,wgpu,mpi); the values sit in one
// short register file per evaluation, so a box per column would only add allocations.
#[allow(clippy::large_enum_variant)]
pub enum Value {
    Const(f32),
    /// `[m, 1]`
    Column(Tensor<2>),
}

impl Value {
    /// The value as a column of `m` rows.
    ///
    /// # Shapes
    /// - returns `[m, 1]`
    pub fn column(self, m: usize, device: &burn::tensor::Device) -> Tensor<2> {
        match self {
            Value::Const(c) => Tensor::full([m, 1], c, device),
            Value::Column(t) => t,
        }
    }
}

fn unary_tensor(f: Func, a: Tensor<2>) -> Tensor<2> {
    match f {
        Func::Sin => a.sin(),
        Func::Cos => a.cos(),
        Func::Tan => a.tan(),
        Func::Exp => a.exp(),
        Func::Log => a.log(),
        Func::Sqrt => a.sqrt(),
        Func::Tanh => a.tanh(),
        Func::Abs => a.abs(),
    }
}

fn binary_tensor(op: Binary, a: Value, b: Value) -> Value {
    use Value::{Column, Const};
    Value::Column(match (a, b) {
        (Const(x), Const(y)) => return Const(op.apply(x, y)),
        (Column(a), Const(c)) => match op {
            Binary::Add => a.add_scalar(c),
            Binary::Sub => a.sub_scalar(c),
            Binary::Mul => a.mul_scalar(c),
            Binary::Div => a.div_scalar(c),
            Binary::Pow => a.powf_scalar(c),
            Binary::Min => a.clamp_max(c),
            Binary::Max => a.clamp_min(c),
        },
        (Const(c), Column(b)) => match op {
            Binary::Add => b.add_scalar(c),
            Binary::Sub => b.neg().add_scalar(c),
            Binary::Mul => b.mul_scalar(c),
            Binary::Div => b.recip().mul_scalar(c),
            Binary::Pow => b.full_like(c).powf(b),
            Binary::Min => b.clamp_max(c),
            Binary::Max => b.clamp_min(c),
        },
        (Column(a), Column(b)) => match op {
            Binary::Add => a + b,
            Binary::Sub => a - b,
            Binary::Mul => a * b,
            Binary::Div => a / b,
            Binary::Pow => a.powf(b),
            Binary::Min => a.min_pair(b),
            Binary::Max => a.max_pair(b),
        },
    })
}

impl Program {
    /// Every register for the state `x` at time `t`, into `regs` (`[registers]`); output k is
    /// then `regs[outputs()[k]]`.
    ///
    /// # Panics
    /// If `regs` is shorter than [`Program::registers`].
    pub fn eval_into(&self, t: f32, x: &[f32], regs: &mut [f32]) {
        for (r, op) in self.ops().iter().enumerate() {
            regs[r] = match *op {
                Op::Const(c) => c,
                Op::Var(k) => x[k],
                Op::Time => t,
                Op::Neg(a) => -regs[a],
                Op::Unary(f, a) => f.apply(regs[a]),
                Op::Binary(b, p, q) => b.apply(regs[p], regs[q]),
                Op::PowI(a, n) => regs[a].powi(n),
            };
        }
    }

    /// Evaluates the program for the state `x` at time `t` and hands the registers to `then`
    /// (output k is `regs[outputs()[k]]`), on the stack when they fit.
    pub fn eval_host<R>(&self, t: f32, x: &[f32], then: impl FnOnce(&[f32]) -> R) -> R {
        let n = self.registers();
        if n <= STACK_REGISTERS {
            let mut regs = [0.0f32; STACK_REGISTERS];
            self.eval_into(t, x, &mut regs[..n]);
            then(&regs[..n])
        } else {
            let mut regs = vec![0.0f32; n];
            self.eval_into(t, x, &mut regs);
            then(&regs)
        }
    }

    /// The outputs for a batch of states at time `t`, each a constant or a column.
    ///
    /// # Shapes
    /// - `x`: `[m, s]` (s the scope's state entries); each column output `[m, 1]`
    pub fn eval_tensor(&self, t: f32, x: &Tensor<2>) -> Vec<Value> {
        let mut regs: Vec<Value> = Vec::with_capacity(self.registers());
        for op in self.ops() {
            let v = match *op {
                Op::Const(c) => Value::Const(c),
                Op::Var(k) => Value::Column(x.clone().narrow(1, k, 1)), // [m, 1]
                Op::Time => Value::Const(t),
                Op::Neg(a) => match regs[a].clone() {
                    Value::Const(c) => Value::Const(-c),
                    Value::Column(a) => Value::Column(a.neg()),
                },
                Op::Unary(f, a) => match regs[a].clone() {
                    Value::Const(c) => Value::Const(f.apply(c)),
                    Value::Column(a) => Value::Column(unary_tensor(f, a)),
                },
                Op::Binary(b, p, q) => binary_tensor(b, regs[p].clone(), regs[q].clone()),
                Op::PowI(a, n) => match regs[a].clone() {
                    Value::Const(c) => Value::Const(c.powi(n)),
                    Value::Column(a) if n == 2 => Value::Column(a.clone() * a),
                    Value::Column(a) => Value::Column(a.powi_scalar(n)),
                },
            };
            regs.push(v);
        }
        self.outputs().iter().map(|&o| regs[o].clone()).collect()
    }
}

/// Parses and compiles `texts` over `scope`; an error names the index of the text that failed.
pub fn compile_all(texts: &[&str], scope: &Scope) -> Result<Program, (usize, ExprError)> {
    let exprs = texts
        .iter()
        .enumerate()
        .map(|(k, s)| parse(s).map_err(|e| (k, e)))
        .collect::<Result<Vec<_>, _>>()?;
    // Compile one at a time first, so that an error names its expression.
    for (k, e) in exprs.iter().enumerate() {
        Program::compile(std::slice::from_ref(e), scope).map_err(|err| (k, err))?;
    }
    Program::compile(&exprs, scope).map_err(|e| (0, e))
}

#[cfg(test)]
mod tests;
