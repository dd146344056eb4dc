//! Compiling parsed expressions once into a [`Program`]: flat register code in which every
//! register is computed once from earlier ones. Names are resolved (state entries to variables,
//! parameters to constants, `t` to the time), constants are folded, identical subexpressions of
//! all the program's outputs are shared (the quadcopter's sin ψ is computed once for its three
//! thrust-axis entries), and what no output needs is dropped.

use std::collections::HashMap;

use super::parse::{BinOp, Expr, ExprError};

/// The float types a program is evaluated in (f64 when folding constants, f32 in the host
/// form), so that each operation is written once ([`Func::apply`], [`Binary::apply`]): the
/// inherent methods of f32 and f64, nothing more.
pub trait Real:
    Copy
    + std::ops::Add<Output = Self>
    + std::ops::Sub<Output = Self>
    + std::ops::Mul<Output = Self>
    + std::ops::Div<Output = Self>
{
    fn sin(self) -> Self;
    fn cos(self) -> Self;
    fn tan(self) -> Self;
    fn exp(self) -> Self;
    fn ln(self) -> Self;
    fn sqrt(self) -> Self;
    fn tanh(self) -> Self;
    fn abs(self) -> Self;
    fn powf(self, b: Self) -> Self;
    fn min(self, b: Self) -> Self;
    fn max(self, b: Self) -> Self;
}

macro_rules! real {
    ($t:ty) => {
        impl Real for $t {
            #[inline(always)]
            fn sin(self) -> Self {
                <$t>::sin(self)
            }
            #[inline(always)]
            fn cos(self) -> Self {
                <$t>::cos(self)
            }
            #[inline(always)]
            fn tan(self) -> Self {
                <$t>::tan(self)
            }
            #[inline(always)]
            fn exp(self) -> Self {
                <$t>::exp(self)
            }
            #[inline(always)]
            fn ln(self) -> Self {
                <$t>::ln(self)
            }
            #[inline(always)]
            fn sqrt(self) -> Self {
                <$t>::sqrt(self)
            }
            #[inline(always)]
            fn tanh(self) -> Self {
                <$t>::tanh(self)
            }
            #[inline(always)]
            fn abs(self) -> Self {
                <$t>::abs(self)
            }
            #[inline(always)]
            fn powf(self, b: Self) -> Self {
                <$t>::powf(self, b)
            }
            #[inline(always)]
            fn min(self, b: Self) -> Self {
                <$t>::min(self, b)
            }
            #[inline(always)]
            fn max(self, b: Self) -> Self {
                <$t>::max(self, b)
            }
        }
    };
}

real!(f32);
real!(f64);

/// A function of the grammar.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Func {
    Sin,
    Cos,
    Tan,
    Exp,
    Log,
    Sqrt,
    Tanh,
    Abs,
}

/// The functions' names, as the grammar spells them (`min` and `max` take two arguments).
pub const FUNCTIONS: [&str; 10] = [
    "sin", "cos", "tan", "exp", "log", "sqrt", "tanh", "abs", "min", "max",
];

impl Func {
    fn named(name: &str) -> Option<Func> {
        Some(match name {
            "sin" => Func::Sin,
            "cos" => Func::Cos,
            "tan" => Func::Tan,
            "exp" => Func::Exp,
            "log" => Func::Log,
            "sqrt" => Func::Sqrt,
            "tanh" => Func::Tanh,
            "abs" => Func::Abs,
            _ => return None,
        })
    }

    /// The function in `F`: f64 when folding constants, f32 in the host form.
    pub fn apply<F: Real>(self, v: F) -> F {
        match self {
            Func::Sin => v.sin(),
            Func::Cos => v.cos(),
            Func::Tan => v.tan(),
            Func::Exp => v.exp(),
            Func::Log => v.ln(),
            Func::Sqrt => v.sqrt(),
            Func::Tanh => v.tanh(),
            Func::Abs => v.abs(),
        }
    }
}

/// A binary operation of the program (`^` with a constant whole exponent becomes [`Op::PowI`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Binary {
    Add,
    Sub,
    Mul,
    Div,
    Pow,
    Min,
    Max,
}

impl Binary {
    /// The operation in `F`: f64 when folding constants, f32 in the host form.
    pub fn apply<F: Real>(self, a: F, b: F) -> F {
        match self {
            Binary::Add => a + b,
            Binary::Sub => a - b,
            Binary::Mul => a * b,
            Binary::Div => a / b,
            Binary::Pow => a.powf(b),
            Binary::Min => a.min(b),
            Binary::Max => a.max(b),
        }
    }
}

/// One instruction; its operands are earlier registers.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Op {
    Const(f32),
    /// Entry k of the (one agent's) state.
    Var(usize),
    Time,
    Neg(usize),
    Unary(Func, usize),
    Binary(Binary, usize, usize),
    /// r^n for a whole n.
    PowI(usize, i32),
}

/// The names an expression may use: the state entries (variables), the parameters (constants)
/// and `t`.
#[derive(Debug, Clone, Default)]
pub struct Scope {
    pub state: Vec<String>,
    pub parameters: Vec<(String, f64)>,
}

/// The name of the time.
pub const TIME: &str = "t";

impl Scope {
    /// Every name an expression may use, for error messages.
    pub fn known(&self) -> Vec<String> {
        let mut names: Vec<String> = self.state.clone();
        names.extend(self.parameters.iter().map(|(n, _)| n.clone()));
        names.push(TIME.to_string());
        names
    }
}

/// The compiled form of several expressions over one scope.
#[derive(Debug, Clone, PartialEq)]
pub struct Program {
    ops: Vec<Op>,
    outputs: Vec<usize>,
}

/// An operation as a hash key (constants by their bits).
#[derive(PartialEq, Eq, Hash)]
enum Key {
    Const(u32),
    Var(usize),
    Time,
    Neg(usize),
    Unary(Func, usize),
    Binary(Binary, usize, usize),
    PowI(usize, i32),
}

fn key(op: &Op) -> Key {
    match *op {
        Op::Const(c) => Key::Const(c.to_bits()),
        Op::Var(k) => Key::Var(k),
        Op::Time => Key::Time,
        Op::Neg(a) => Key::Neg(a),
        Op::Unary(f, a) => Key::Unary(f, a),
        Op::Binary(b, x, y) => Key::Binary(b, x, y),
        Op::PowI(a, n) => Key::PowI(a, n),
    }
}

struct Builder<'a> {
    scope: &'a Scope,
    ops: Vec<Op>,
    seen: HashMap<Key, usize>,
}

impl Builder<'_> {
    fn push(&mut self, op: Op) -> usize {
        let k = key(&op);
        if let Some(&r) = self.seen.get(&k) {
            return r;
        }
        self.ops.push(op);
        self.seen.insert(k, self.ops.len() - 1);
        self.ops.len() - 1
    }

    fn constant_of(&self, r: usize) -> Option<f32> {
        match self.ops[r] {
            Op::Const(c) => Some(c),
            _ => None,
        }
    }

    /// A binary operation, folded when both sides are constant and simplified when one is the
    /// neutral element.
    fn binary(&mut self, op: Binary, a: usize, b: usize) -> usize {
        let (ca, cb) = (self.constant_of(a), self.constant_of(b));
        if let (Some(x), Some(y)) = (ca, cb) {
            return self.push(Op::Const(op.apply(x as f64, y as f64) as f32));
        }
        match (op, ca, cb) {
            (Binary::Add, Some(0.0), _) => return b,
            (Binary::Add | Binary::Sub, _, Some(0.0)) => return a,
            (Binary::Sub, Some(0.0), _) => return self.push(Op::Neg(b)),
            (Binary::Mul, Some(0.0), _) | (Binary::Mul, _, Some(0.0)) => {
                return self.push(Op::Const(0.0));
            }
            (Binary::Mul, Some(1.0), _) => return b,
            (Binary::Mul | Binary::Div, _, Some(1.0)) => return a,
            (Binary::Pow, _, Some(n)) if n.fract() == 0.0 && n.abs() <= 64.0 => {
                return match n as i32 {
                    0 => self.push(Op::Const(1.0)),
                    1 => a,
                    n => self.push(Op::PowI(a, n)),
                };
            }
            _ => {}
        }
        let (a, b) = match op {
            // Commutative: one order, so that x*y and y*x share a register.
            Binary::Add | Binary::Mul | Binary::Min | Binary::Max if a > b => (b, a),
            _ => (a, b),
        };
        self.push(Op::Binary(op, a, b))
    }

    fn unary(&mut self, f: Func, a: usize) -> usize {
        match self.constant_of(a) {
            Some(c) => self.push(Op::Const(f.apply(c as f64) as f32)),
            None => self.push(Op::Unary(f, a)),
        }
    }

    fn expr(&mut self, e: &Expr) -> Result<usize, ExprError> {
        Ok(match e {
            Expr::Number(v) => self.push(Op::Const(*v as f32)),
            Expr::Name { name, at } => {
                if let Some(k) = self.scope.state.iter().position(|s| s == name) {
                    self.push(Op::Var(k))
                } else if let Some((_, v)) = self.scope.parameters.iter().find(|(p, _)| p == name) {
                    self.push(Op::Const(*v as f32))
                } else if name == TIME {
                    self.push(Op::Time)
                } else {
                    let hint = if FUNCTIONS.contains(&name.as_str()) {
                        format!("; `{name}` is a function: write {name}(…)")
                    } else {
                        String::new()
                    };
                    return Err(ExprError {
                        column: *at,
                        message: format!(
                            "unknown name `{name}` (known: {}){hint}",
                            self.scope.known().join(", ")
                        ),
                    });
                }
            }
            Expr::Neg(a) => {
                let a = self.expr(a)?;
                match self.constant_of(a) {
                    Some(c) => self.push(Op::Const(-c)),
                    None => self.push(Op::Neg(a)),
                }
            }
            Expr::Binary(op, a, b) => {
                let (a, b) = (self.expr(a)?, self.expr(b)?);
                let op = match op {
                    BinOp::Add => Binary::Add,
                    BinOp::Sub => Binary::Sub,
                    BinOp::Mul => Binary::Mul,
                    BinOp::Div => Binary::Div,
                    BinOp::Pow => Binary::Pow,
                };
                self.binary(op, a, b)
            }
            Expr::Call { name, args, at } => {
                let arity = match name.as_str() {
                    "min" | "max" => 2,
                    _ if Func::named(name).is_some() => 1,
                    _ => {
                        return Err(ExprError {
                            column: *at,
                            message: format!(
                                "unknown function `{name}` (known: {})",
                                FUNCTIONS.join(", ")
                            ),
                        });
                    }
                };
                if args.len() != arity {
                    return Err(ExprError {
                        column: *at,
                        message: format!(
                            "`{name}` takes {arity} argument{}, got {}",
                            if arity == 1 { "" } else { "s" },
                            args.len()
                        ),
                    });
                }
                let regs = args
                    .iter()
                    .map(|a| self.expr(a))
                    .collect::<Result<Vec<_>, _>>()?;
                match (name.as_str(), Func::named(name)) {
                    ("min", _) => self.binary(Binary::Min, regs[0], regs[1]),
                    ("max", _) => self.binary(Binary::Max, regs[0], regs[1]),
                    (_, Some(f)) => self.unary(f, regs[0]),
                    _ => unreachable!("the arity check named every function"),
                }
            }
        })
    }
}

impl Program {
    /// Compiles `exprs` over `scope`; output k is `exprs[k]`.
    pub fn compile(exprs: &[Expr], scope: &Scope) -> Result<Program, ExprError> {
        let mut b = Builder {
            scope,
            ops: Vec::new(),
            seen: HashMap::new(),
        };
        let outputs = exprs
            .iter()
            .map(|e| b.expr(e))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Program::pruned(b.ops, outputs))
    }

    /// The registers the outputs need, renumbered in order.
    fn pruned(ops: Vec<Op>, outputs: Vec<usize>) -> Program {
        let mut live = vec![false; ops.len()];
        for &o in &outputs {
            live[o] = true;
        }
        for r in (0..ops.len()).rev() {
            if !live[r] {
                continue;
            }
            match ops[r] {
                Op::Neg(a) | Op::Unary(_, a) | Op::PowI(a, _) => live[a] = true,
                Op::Binary(_, a, b) => {
                    live[a] = true;
                    live[b] = true;
                }
                Op::Const(_) | Op::Var(_) | Op::Time => {}
            }
        }
        let mut index = vec![usize::MAX; ops.len()];
        let mut kept = Vec::new();
        for (r, op) in ops.into_iter().enumerate() {
            if !live[r] {
                continue;
            }
            let m = |a: usize| index[a];
            kept.push(match op {
                Op::Neg(a) => Op::Neg(m(a)),
                Op::Unary(f, a) => Op::Unary(f, m(a)),
                Op::PowI(a, n) => Op::PowI(m(a), n),
                Op::Binary(op, a, b) => Op::Binary(op, m(a), m(b)),
                other => other,
            });
            index[r] = kept.len() - 1;
        }
        Program {
            ops: kept,
            outputs: outputs.iter().map(|&o| index[o]).collect(),
        }
    }

    /// The instructions, in order.
    pub fn ops(&self) -> &[Op] {
        &self.ops
    }

    /// The register of each output.
    pub fn outputs(&self) -> &[usize] {
        &self.outputs
    }

    /// The number of registers an evaluation needs.
    pub fn registers(&self) -> usize {
        self.ops.len()
    }

    /// Output `k`'s value when it is a constant.
    pub fn constant(&self, k: usize) -> Option<f32> {
        match self.ops[self.outputs[k]] {
            Op::Const(c) => Some(c),
            _ => None,
        }
    }

    /// Whether any output depends on the time.
    pub fn uses_time(&self) -> bool {
        self.ops.contains(&Op::Time)
    }
}
