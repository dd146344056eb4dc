//! The expressions' host form and tensor form against a direct f64 evaluation of the parsed
//! tree at random inputs, and parse errors with their columns.

use burn::tensor::Device;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::parse::BinOp;
use super::*;
use crate::tensor_io::{matrix, values};

fn device() -> Device {
    #[allow(deprecated)]
    Device::ndarray()
}

/// The value of a parsed expression in f64, straight from the tree: the tests' truth.
/// `Err` names an unknown name or function.
fn eval_tree(e: &Expr, scope: &Scope, t: f64, x: &[f64]) -> Result<f64, String> {
    Ok(match e {
        Expr::Number(v) => *v,
        Expr::Name { name, .. } => {
            if let Some(k) = scope.state.iter().position(|s| s == name) {
                x[k]
            } else if let Some((_, v)) = scope.parameters.iter().find(|(p, _)| p == name) {
                *v
            } else if name == TIME {
                t
            } else {
                return Err(format!("unknown name {name}"));
            }
        }
        Expr::Neg(a) => -eval_tree(a, scope, t, x)?,
        Expr::Binary(op, a, b) => {
            let (a, b) = (eval_tree(a, scope, t, x)?, eval_tree(b, scope, t, x)?);
            match op {
                BinOp::Add => a + b,
                BinOp::Sub => a - b,
                BinOp::Mul => a * b,
                BinOp::Div => a / b,
                BinOp::Pow => a.powf(b),
            }
        }
        Expr::Call { name, args, .. } => {
            let v = args
                .iter()
                .map(|a| eval_tree(a, scope, t, x))
                .collect::<Result<Vec<_>, _>>()?;
            match name.as_str() {
                "sin" => v[0].sin(),
                "cos" => v[0].cos(),
                "tan" => v[0].tan(),
                "exp" => v[0].exp(),
                "log" => v[0].ln(),
                "sqrt" => v[0].sqrt(),
                "tanh" => v[0].tanh(),
                "abs" => v[0].abs(),
                "min" => v[0].min(v[1]),
                "max" => v[0].max(v[1]),
                other => return Err(format!("unknown function {other}")),
            }
        }
    })
}

fn scope() -> Scope {
    Scope {
        state: ["px", "py", "theta", "v"].map(String::from).to_vec(),
        parameters: vec![("drag".to_string(), 0.1), ("m".to_string(), 2.0)],
    }
}

/// Expressions covering every operator and function, each finite on the sampled box.
const TEXTS: [&str; 14] = [
    "v*cos(theta)",
    "v*sin(theta) - drag*v",
    "-drag*v^2 + 3",
    "-px^2 + py^3 - 2^-v",
    "exp(-px*py) / (1 + v*v)",
    "log(1 + px^2) + sqrt(2 + py)",
    "tanh(theta) * abs(px - py)",
    "min(px, py) + max(v, 0.5) * min(1, theta)",
    "tan(theta / 3) + t * px",
    "(px + py) ^ 2 / m",
    "2 ^ v + px ^ v",
    "0 * px + 1 * py - 0 + 4 / 2",
    "sin(theta)*cos(theta) + cos(theta)*sin(theta)",
    "1.5e-1 * .5 + 3E2 / 1e3",
];

fn inputs(rng: &mut ChaCha8Rng) -> [f32; 4] {
    [
        rng.random_range(0.1..1.5f32),
        rng.random_range(-1.5..1.5f32),
        rng.random_range(-1.5..1.5f32),
        rng.random_range(0.1..2.0f32),
    ]
}

#[test]
fn host_and_tensor_forms_match_the_tree_in_f64() {
    let sc = scope();
    let exprs: Vec<Expr> = TEXTS.iter().map(|s| parse(s).expect(s)).collect();
    let program = Program::compile(&exprs, &sc).expect("compiles");
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let n = 16;
    let states: Vec<[f32; 4]> = (0..n).map(|_| inputs(&mut rng)).collect();
    let t = 0.37f32;
    let flat: Vec<f32> = states.iter().flatten().copied().collect();
    let dev = device();
    let outputs = program.eval_tensor(t, &matrix(flat, n, 4, &dev));
    let columns: Vec<Vec<f32>> = outputs
        .into_iter()
        .map(|v| values(v.column(n, &dev)))
        .collect();
    for (i, x) in states.iter().enumerate() {
        let x64: Vec<f64> = x.iter().map(|&v| v as f64).collect();
        let host: Vec<f32> =
            program.eval_host(t, x, |r| program.outputs().iter().map(|&o| r[o]).collect());
        for (k, e) in exprs.iter().enumerate() {
            let want = eval_tree(e, &sc, t as f64, &x64).expect("known names");
            let tol = 1e-5 * want.abs().max(1.0);
            assert!(
                (host[k] as f64 - want).abs() <= tol,
                "{}: host {} vs f64 {want} at {x:?}",
                TEXTS[k],
                host[k]
            );
            assert!(
                (columns[k][i] as f64 - want).abs() <= tol,
                "{}: tensor {} vs f64 {want} at {x:?}",
                TEXTS[k],
                columns[k][i]
            );
        }
    }
}

#[test]
fn the_tensor_form_differentiates_like_central_differences() {
    let sc = scope();
    let exprs: Vec<Expr> = TEXTS.iter().map(|s| parse(s).expect(s)).collect();
    let program = Program::compile(&exprs, &sc).expect("compiles");
    let ad = device().autodiff();
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let x = inputs(&mut rng);
    let xt = matrix(x.to_vec(), 1, 4, &ad).require_grad();
    for (k, text) in TEXTS.iter().enumerate() {
        let Value::Column(out) = program.eval_tensor(0.2, &xt)[k].clone() else {
            continue; // a constant: nothing to differentiate
        };
        let grads = out.sum().backward();
        let g = values(xt.grad(&grads).expect("a gradient"));
        let x64: Vec<f64> = x.iter().map(|&v| v as f64).collect();
        for j in 0..4 {
            let h = 1e-5;
            let (mut a, mut b) = (x64.clone(), x64.clone());
            a[j] += h;
            b[j] -= h;
            let fd = (eval_tree(&exprs[k], &sc, 0.2, &a).unwrap()
                - eval_tree(&exprs[k], &sc, 0.2, &b).unwrap())
                / (2.0 * h);
            assert!(
                (g[j] as f64 - fd).abs() <= 1e-3 * fd.abs().max(1.0),
                "{text}: ∂/∂x{j} autodiff {} vs central differences {fd}",
                g[j]
            );
        }
    }
}

#[test]
fn compiling_folds_constants_and_shares_subexpressions() {
    let sc = scope();
    let p = compile_all(&["0 * px + 4 / 2", "m * drag"], &sc).expect("compiles");
    assert_eq!(p.constant(0), Some(2.0));
    assert_eq!(p.constant(1), Some(0.2));
    let shared = compile_all(&["sin(theta) * v", "v * sin(theta) + sin(theta)"], &sc).unwrap();
    // theta, v, sin θ, v sin θ, v sin θ + sin θ: the product is computed once.
    assert_eq!(shared.registers(), 5, "{shared:?}");
    assert!(!shared.uses_time());
    assert!(compile_all(&["t * v"], &sc).unwrap().uses_time());
}

#[test]
fn parse_errors_give_the_column() {
    let cases = [
        ("v * ", 5, "expected a number"),
        ("v * (px + 1", 12, "expected `)`"),
        ("v $ 2", 3, "unexpected character `$`"),
        ("v cos(theta)", 3, "expected an operator"),
        ("1.2.3 * v", 1, "not a number"),
        (")", 1, "expected a number"),
    ];
    for (text, column, words) in cases {
        let e = parse(text).expect_err(text);
        assert_eq!(e.column, column, "{text}: {e}");
        assert!(e.message.contains(words), "{text}: {e}");
    }
}

#[test]
fn name_errors_give_the_column_and_the_known_names() {
    let sc = scope();
    let e = compile_all(&["v", "v*cos(thetta)"], &sc).expect_err("unknown name");
    assert_eq!(e.0, 1);
    assert_eq!(e.1.column, 7, "{}", e.1);
    for word in ["thetta", "px, py, theta, v, drag, m, t"] {
        assert!(e.1.message.contains(word), "{}", e.1);
    }
    let e = compile_all(&["sinh(v)"], &sc).expect_err("unknown function");
    assert!(e.1.message.contains("unknown function `sinh`"), "{}", e.1);
    assert!(e.1.message.contains("tanh"), "{}", e.1);
    let e = compile_all(&["1 + max(v)"], &sc).expect_err("arity");
    assert_eq!(e.1.column, 5);
    assert!(e.1.message.contains("takes 2 arguments, got 1"), "{}", e.1);
    let e = compile_all(&["2*sin"], &sc).expect_err("a function as a name");
    assert!(e.1.message.contains("write sin(…)"), "{}", e.1);
}

#[test]
fn precedence_is_the_usual_one() {
    let sc = Scope::default();
    for (text, want) in [
        ("-2^2", -4.0),
        ("2^3^2", 512.0),
        ("1 - 2 - 3", -4.0),
        ("8 / 4 / 2", 1.0),
        ("2 * -3 + 1", -5.0),
        ("2^-1", 0.5),
        ("(1 + 2) * 3", 9.0),
    ] {
        let e = parse(text).expect(text);
        assert_eq!(eval_tree(&e, &sc, 0.0, &[]).unwrap(), want, "{text}");
        let p = Program::compile(&[e], &sc).unwrap();
        assert_eq!(p.constant(0), Some(want as f32), "{text}");
    }
}
