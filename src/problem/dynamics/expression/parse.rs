//! The expression grammar of the custom dynamics, parsed by precedence climbing (Pratt):
//!
//! ```text
//! expr    := sum
//! sum     := product (("+" | "-") product)*
//! product := unary (("*" | "/") unary)*
//! unary   := "-" unary | power
//! power   := atom ("^" unary)?            right-associative, above unary minus: -x^2 = -(x^2)
//! atom    := number | name | name "(" expr ("," expr)* ")" | "(" expr ")"
//! ```
//!
//! Every node keeps the column where it starts, so a later error (an unknown name, a wrong
//! number of arguments) points into the text the user wrote.

use std::fmt;

/// A binary operator.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum BinOp {
    Add,
    Sub,
    Mul,
    Div,
    Pow,
}

/// An expression as written; `at` is the 1-based column (in characters) where it starts.
#[derive(Debug, Clone, PartialEq)]
pub enum Expr {
    Number(f64),
    Name {
        name: String,
        at: usize,
    },
    Neg(Box<Expr>),
    Binary(BinOp, Box<Expr>, Box<Expr>),
    Call {
        name: String,
        args: Vec<Expr>,
        at: usize,
    },
}

/// What is wrong with an expression, and the 1-based column where.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ExprError {
    pub column: usize,
    pub message: String,
}

impl fmt::Display for ExprError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "at column {}: {}", self.column, self.message)
    }
}

impl std::error::Error for ExprError {}

#[derive(Debug, Clone, PartialEq)]
enum Token {
    Number(f64),
    Name(String),
    Op(char),
    End,
}

/// The text as tokens, each with its 1-based column.
fn tokens(text: &str) -> Result<Vec<(Token, usize)>, ExprError> {
    let chars: Vec<char> = text.chars().collect();
    let mut out = Vec::new();
    let mut i = 0;
    while i < chars.len() {
        let c = chars[i];
        let column = i + 1;
        if c.is_whitespace() {
            i += 1;
        } else if c.is_ascii_digit() || c == '.' {
            let start = i;
            while i < chars.len() && (chars[i].is_ascii_digit() || chars[i] == '.') {
                i += 1;
            }
            if i < chars.len() && (chars[i] == 'e' || chars[i] == 'E') {
                let mut j = i + 1;
                if j < chars.len() && (chars[j] == '+' || chars[j] == '-') {
                    j += 1;
                }
                if j < chars.len() && chars[j].is_ascii_digit() {
                    i = j;
                    while i < chars.len() && chars[i].is_ascii_digit() {
                        i += 1;
                    }
                }
            }
            let s: String = chars[start..i].iter().collect();
            let v: f64 = s.parse().map_err(|_| ExprError {
                column,
                message: format!("`{s}` is not a number"),
            })?;
            out.push((Token::Number(v), column));
        } else if c.is_alphabetic() || c == '_' {
            let start = i;
            while i < chars.len() && (chars[i].is_alphanumeric() || chars[i] == '_') {
                i += 1;
            }
            out.push((Token::Name(chars[start..i].iter().collect()), column));
        } else if "+-*/^(),".contains(c) {
            out.push((Token::Op(c), column));
            i += 1;
        } else {
            return Err(ExprError {
                column,
                message: format!(
                    "unexpected character `{c}` (expressions use numbers, names, + - * / ^, \
                     parentheses and function calls)"
                ),
            });
        }
    }
    out.push((Token::End, chars.len() + 1));
    Ok(out)
}

struct Parser {
    tokens: Vec<(Token, usize)>,
    next: usize,
}

impl Parser {
    fn peek(&self) -> &(Token, usize) {
        &self.tokens[self.next]
    }

    fn bump(&mut self) -> (Token, usize) {
        let t = self.tokens[self.next].clone();
        if t.0 != Token::End {
            self.next += 1;
        }
        t
    }

    fn describe(t: &Token) -> String {
        match t {
            Token::Number(v) => format!("the number {v}"),
            Token::Name(n) => format!("`{n}`"),
            Token::Op(c) => format!("`{c}`"),
            Token::End => "the end of the expression".to_string(),
        }
    }

    fn expect(&mut self, c: char) -> Result<(), ExprError> {
        let (t, column) = self.bump();
        if t == Token::Op(c) {
            Ok(())
        } else {
            Err(ExprError {
                column,
                message: format!("expected `{c}`, found {}", Self::describe(&t)),
            })
        }
    }

    /// Binding powers (left, right) of a binary operator.
    fn binding(c: char) -> Option<(u8, u8, BinOp)> {
        match c {
            '+' => Some((1, 2, BinOp::Add)),
            '-' => Some((1, 2, BinOp::Sub)),
            '*' => Some((3, 4, BinOp::Mul)),
            '/' => Some((3, 4, BinOp::Div)),
            '^' => Some((7, 6, BinOp::Pow)),
            _ => None,
        }
    }

    /// The binding power of unary minus: below `^`, above `*`.
    const NEG: u8 = 5;

    fn expr(&mut self, min: u8) -> Result<Expr, ExprError> {
        let mut lhs = self.prefix()?;
        while let Token::Op(c) = self.peek().0 {
            let Some((left, right, op)) = Self::binding(c) else {
                break;
            };
            if left < min {
                break;
            }
            self.bump();
            let rhs = self.expr(right)?;
            lhs = Expr::Binary(op, Box::new(lhs), Box::new(rhs));
        }
        Ok(lhs)
    }

    fn prefix(&mut self) -> Result<Expr, ExprError> {
        let (t, column) = self.bump();
        match t {
            Token::Number(v) => Ok(Expr::Number(v)),
            Token::Op('-') => Ok(Expr::Neg(Box::new(self.expr(Self::NEG)?))),
            Token::Op('(') => {
                let e = self.expr(0)?;
                self.expect(')')?;
                Ok(e)
            }
            Token::Name(name) => {
                if self.peek().0 != Token::Op('(') {
                    return Ok(Expr::Name { name, at: column });
                }
                self.bump();
                let mut args = vec![self.expr(0)?];
                while self.peek().0 == Token::Op(',') {
                    self.bump();
                    args.push(self.expr(0)?);
                }
                self.expect(')')?;
                Ok(Expr::Call {
                    name,
                    args,
                    at: column,
                })
            }
            other => Err(ExprError {
                column,
                message: format!(
                    "expected a number, a name, `-` or `(`, found {}",
                    Self::describe(&other)
                ),
            }),
        }
    }
}

/// Parses one expression.
pub fn parse(text: &str) -> Result<Expr, ExprError> {
    let mut p = Parser {
        tokens: tokens(text)?,
        next: 0,
    };
    let e = p.expr(0)?;
    let (t, column) = p.bump();
    if t != Token::End {
        return Err(ExprError {
            column,
            message: format!(
                "expected an operator or the end of the expression, found {}",
                Parser::describe(&t)
            ),
        });
    }
    Ok(e)
}
