//! A compact L-BFGS with a strong-Wolfe line search (Nocedal & Wright, *Numerical
//! Optimization*, 2nd ed.: Alg. 7.4/7.5 for the two-loop recursion, Alg. 3.5/3.6 for the
//! bracketing and zoom line search with safeguarded cubic interpolation), and its projected form
//! for bound constraints ([`minimize_in_box`], the bounded controls of a custom system).
//!
//! It works on a flat `f64` vector of unknowns and asks a closure for the value and the
//! gradient. burn 0.22 has an `LBFGS` optimizer, but it steps a `Module`, keeps its state in
//! tensors and reports neither the iteration count nor why it stopped; the baseline needs a
//! plain vector of controls, warm starts and an exit status, so this small solver is used
//! instead.

use crate::error::Result;

/// The solver settings. `Default` gives memory 10, c₁ = 1e-4, c₂ = 0.9, up to 10 walls.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LbfgsSettings {
    /// The most iterations (accepted steps).
    pub max_iterations: usize,
    /// Stop when ‖∇f‖∞ ≤ this.
    pub gradient_tolerance: f64,
    /// Stop when the last `function_window` steps together lowered f by at most this ·
    /// max(|f|, 1).
    pub function_tolerance: f64,
    /// The number of steps the function tolerance looks back over.
    pub function_window: usize,
    /// The number of (s, y) pairs kept.
    pub memory: usize,
    /// Sufficient-decrease constant c₁ of the Wolfe conditions.
    pub c1: f64,
    /// Curvature constant c₂ of the strong Wolfe conditions.
    pub c2: f64,
    /// The most function evaluations in one line search.
    pub max_line_search_evaluations: usize,
    /// The most walls (gradients of jumps of f, see [`minimize`]) kept for the direction
    /// (0: plain L-BFGS).
    pub bundle_size: usize,
    /// Iterations a wall is kept.
    pub bundle_age: usize,
    /// The rounding of f relative to max(|f|, 1) (the baseline evaluates in f32): rises
    /// below it are not jumps.
    pub relative_noise: f64,
}

impl Default for LbfgsSettings {
    fn default() -> Self {
        LbfgsSettings {
            max_iterations: 500,
            gradient_tolerance: 1e-5,
            function_tolerance: 1e-9,
            function_window: 1,
            memory: 10,
            c1: 1e-4,
            c2: 0.9,
            max_line_search_evaluations: 30,
            bundle_size: 10,
            bundle_age: 10,
            relative_noise: 1e-6,
        }
    }
}

/// Why the solver stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Termination {
    /// ‖∇f‖∞ reached the gradient tolerance.
    Gradient,
    /// The last steps lowered f by less than the function tolerance (relative).
    Function,
    /// The iteration limit was reached.
    IterationLimit,
    /// No lower point along the search direction, not even along −∇f (a kink or a jump of f,
    /// or rounding).
    LineSearch,
}

/// The result of [`minimize`].
#[derive(Debug, Clone)]
pub struct LbfgsOutcome {
    /// The best point found.
    pub x: Vec<f64>,
    /// f(x).
    pub f: f64,
    /// ∇f(x).
    pub gradient: Vec<f64>,
    /// Accepted steps.
    pub iterations: usize,
    /// Evaluations of f and ∇f.
    pub evaluations: usize,
    pub termination: Termination,
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn norm_inf(a: &[f64]) -> f64 {
    a.iter().fold(0.0, |m, x| m.max(x.abs()))
}

/// x + a·d.
fn axpy(x: &[f64], a: f64, d: &[f64]) -> Vec<f64> {
    x.iter().zip(d).map(|(xi, di)| xi + a * di).collect()
}

/// The (s, y) memory and the two-loop recursion.
struct Memory {
    s: Vec<Vec<f64>>,
    y: Vec<Vec<f64>>,
    rho: Vec<f64>,
    capacity: usize,
}

impl Memory {
    fn new(capacity: usize) -> Self {
        Memory {
            s: Vec::new(),
            y: Vec::new(),
            rho: Vec::new(),
            capacity,
        }
    }

    fn clear(&mut self) {
        self.s.clear();
        self.y.clear();
        self.rho.clear();
    }

    /// Keeps the pair when the curvature sᵀy is safely positive (always so after a strong-Wolfe
    /// step; a fallback step may not satisfy it).
    fn push(&mut self, s: Vec<f64>, y: Vec<f64>) {
        let sy = dot(&s, &y);
        let scale = (dot(&s, &s) * dot(&y, &y)).sqrt();
        if sy.is_nan() || sy <= 1e-12 * scale || self.capacity == 0 {
            return;
        }
        if self.s.len() == self.capacity {
            self.s.remove(0);
            self.y.remove(0);
            self.rho.remove(0);
        }
        self.s.push(s);
        self.y.push(y);
        self.rho.push(1.0 / sy);
    }

    /// H g, H the L-BFGS inverse-Hessian approximation with H₀ = (sᵀy / yᵀy) I from the
    /// newest pair (N&W Alg. 7.4); H = I without pairs.
    fn apply(&self, g: &[f64]) -> Vec<f64> {
        let mut q = g.to_vec();
        let k = self.s.len();
        let mut alpha = vec![0.0; k];
        for i in (0..k).rev() {
            alpha[i] = self.rho[i] * dot(&self.s[i], &q);
            q = axpy(&q, -alpha[i], &self.y[i]);
        }
        if k > 0 {
            let gamma = 1.0 / (self.rho[k - 1] * dot(&self.y[k - 1], &self.y[k - 1]));
            q.iter_mut().for_each(|v| *v *= gamma);
        }
        for (i, a) in alpha.iter().enumerate() {
            let beta = self.rho[i] * dot(&self.y[i], &q);
            q = axpy(&q, a - beta, &self.s[i]);
        }
        q
    }
}

/// One evaluated trial point of the line search: step a, f, ∇f and φ′(a) = ∇f·d.
#[derive(Clone)]
struct Sample {
    a: f64,
    f: f64,
    g: Vec<f64>,
    slope: f64,
}

/// What the line search found, and, when it ran into a jump of f, the jump's gradient
/// (`wall`: ∇f just across the jump minus ∇f just before it).
struct Search {
    step: Step,
    wall: Option<Vec<f64>>,
}

/// The accepted point of a line search.
enum Step {
    /// A point satisfying the strong Wolfe conditions.
    Wolfe(Sample),
    /// Only sufficient decrease (the curvature condition failed within the budget).
    Decrease(Sample),
    /// No point of sufficient decrease.
    Failed,
}

/// The minimiser of the cubic interpolating f and f′ at a and b (N&W eq. (3.59)), or `None`
/// when it does not exist.
fn cubic_minimizer(a: &Sample, b: &Sample) -> Option<f64> {
    let d1 = a.slope + b.slope - 3.0 * (a.f - b.f) / (a.a - b.a);
    let disc = d1 * d1 - a.slope * b.slope;
    if disc.is_nan() || disc < 0.0 {
        return None;
    }
    let d2 = (b.a - a.a).signum() * disc.sqrt();
    let t = b.a - (b.a - a.a) * (b.slope + d2 - d1) / (b.slope - a.slope + 2.0 * d2);
    t.is_finite().then_some(t)
}

/// The zoom stops at a jump once its bracket is this small relative to the step: a trade of
/// line-search evaluations against the accuracy of the jump's gradient (on the corridor 1 is
/// fastest, 0.2 costs 1.5 times the evaluations and keeps the normals sharp enough for the
/// solver to stop at the true constrained minimum of the wall test below).
const WALL_BRACKET: f64 = 0.2;

/// The search line x + a·d, with f = `f0`, ∇f = `g0` and slope ∇f·d = `slope0` < 0 at a = 0.
struct Ray<'a> {
    x: &'a [f64],
    d: &'a [f64],
    f0: f64,
    g0: &'a [f64],
    slope0: f64,
}

/// The line search of N&W Alg. 3.5 with the zoom of Alg. 3.6 along `ray`, first trial step
/// `a1`. A trial with a non-finite f counts as too long a step.
fn line_search<F>(
    eval: &mut F,
    evaluations: &mut usize,
    ray: &Ray,
    a1: f64,
    settings: &LbfgsSettings,
) -> Result<Search>
where
    F: FnMut(&[f64]) -> Result<(f64, Vec<f64>)>,
{
    let Ray {
        x,
        d,
        f0,
        g0,
        slope0,
    } = *ray;
    let (c1, c2) = (settings.c1, settings.c2);
    let budget = settings.max_line_search_evaluations.max(2);
    let mut used = 0;
    let mut sample = |a: f64, used: &mut usize| -> Result<Sample> {
        *used += 1;
        *evaluations += 1;
        let (f, g) = eval(&axpy(x, a, d))?;
        let f = if f.is_finite() { f } else { f64::INFINITY };
        let slope = if f.is_finite() { dot(&g, d) } else { f64::NAN };
        Ok(Sample { a, f, g, slope })
    };
    let armijo = |s: &Sample| s.f <= f0 + c1 * s.a * slope0;
    let curvature = |s: &Sample| s.slope.abs() <= -c2 * slope0;
    // A rejected trial lies across a jump of f from `lo` when f rose by more than the slopes
    // at both ends allow over the distance (twice their larger size, as a smooth f could not
    // by the mean value theorem up to its curvature) plus the evaluation noise.
    let noise = settings.relative_noise * f0.abs().max(1.0);
    let across_jump = |lo: &Sample, s: &Sample| {
        let bound = 2.0 * lo.slope.abs().max(s.slope.abs()) * (s.a - lo.a).abs();
        s.f.is_finite() && !s.g.is_empty() && s.f - lo.f > bound + noise
    };
    // The jump's own gradient: ∇f across it minus ∇f on the near side.
    let mut wall: Option<Vec<f64>> = None;
    let jump_gradient = |lo: &Sample, s: &Sample| -> Vec<f64> {
        let near = if lo.g.is_empty() { g0 } else { &lo.g };
        s.g.iter().zip(near).map(|(a, b)| a - b).collect()
    };

    let origin = Sample {
        a: 0.0,
        f: f0,
        g: Vec::new(),
        slope: slope0,
    };
    let mut prev = origin.clone();
    let mut a = a1;
    // Bracketing (Alg. 3.5): find [lo, hi] that holds a strong-Wolfe point, lo with sufficient
    // decrease and the lowest f so far.
    let (mut lo, mut hi) = loop {
        let cur = sample(a, &mut used)?;
        if !armijo(&cur) || (prev.a > 0.0 && cur.f >= prev.f) {
            if across_jump(&prev, &cur) {
                wall = Some(jump_gradient(&prev, &cur));
            }
            break (prev, cur);
        }
        if curvature(&cur) {
            return Ok(wolfe(cur));
        }
        if cur.slope >= 0.0 {
            break (cur, prev);
        }
        if used >= budget {
            return Ok(Search {
                step: Step::Decrease(cur),
                wall: None,
            });
        }
        prev = cur;
        a *= 2.0;
    };
    // Zoom (Alg. 3.6).
    while used < budget {
        let (left, right) = (lo.a.min(hi.a), lo.a.max(hi.a));
        let width = right - left;
        // With a jump ahead, a point of sufficient decrease close to it will do: the next
        // direction runs along the jump (see `minimize`). Close, so that the jump's gradient,
        // taken across [lo, hi], is not blurred much by the curvature of f.
        let near_wall = wall.is_some() && lo.a > 0.0 && width <= WALL_BRACKET * right;
        if near_wall || width <= 1e-14 * right.max(1e-300) {
            break;
        }
        // Cubic interpolation when both ends are finite, kept 10 % inside the interval;
        // bisection otherwise.
        let mid = 0.5 * (lo.a + hi.a);
        let trial = if hi.f.is_finite() {
            cubic_minimizer(&lo, &hi)
                .filter(|t| *t > left + 0.1 * width && *t < right - 0.1 * width)
                .unwrap_or(mid)
        } else {
            mid
        };
        let cur = sample(trial, &mut used)?;
        if !armijo(&cur) || cur.f >= lo.f {
            if across_jump(&lo, &cur) {
                wall = Some(jump_gradient(&lo, &cur));
            }
            hi = cur;
        } else {
            if curvature(&cur) {
                return Ok(wolfe(cur));
            }
            if cur.slope * (hi.a - lo.a) >= 0.0 {
                hi = lo;
            }
            lo = cur;
        }
    }
    let step = if lo.a > 0.0 {
        Step::Decrease(lo)
    } else {
        Step::Failed
    };
    Ok(Search { step, wall })
}

fn wolfe(s: Sample) -> Search {
    Search {
        step: Step::Wolfe(s),
        wall: None,
    }
}

/// The multipliers μ ≥ 0 minimising |g + Σ_i μ_i r_i|²_H, given A_ij = r_iᵀ H r_j and
/// b_i = r_iᵀ H g: a non-negative least-squares problem of a handful of unknowns, solved by
/// accelerated projected gradient (FISTA).
fn wall_multipliers(a: &[Vec<f64>], b: &[f64]) -> Vec<f64> {
    let n = b.len();
    let mut mu = vec![0.0; n];
    // Gershgorin: λ_max(A) ≤ max row sum of |A|, so 1/L is a safe step for ½μᵀAμ + bᵀμ.
    let l = a
        .iter()
        .map(|r| r.iter().map(|v| v.abs()).sum::<f64>())
        .fold(0.0, f64::max);
    if n == 0 || !l.is_finite() || l <= 0.0 {
        return mu;
    }
    let mut y = mu.clone();
    let mut t = 1.0f64;
    for _ in 0..3000 {
        let next: Vec<f64> = (0..n)
            .map(|i| (y[i] - (dot(&a[i], &y) + b[i]) / l).max(0.0))
            .collect();
        let t_next = 0.5 * (1.0 + (1.0 + 4.0 * t * t).sqrt());
        let momentum = (t - 1.0) / t_next;
        y = next
            .iter()
            .zip(&mu)
            .map(|(p, q)| p + momentum * (p - q))
            .collect();
        mu = next;
        t = t_next;
    }
    mu
}

/// The gradient of a jump of f (∇f across it minus ∇f before it), kept for the next
/// directions.
struct WallGradient {
    iteration: usize,
    jump: Vec<f64>,
}

/// Minimises f from `x0` with L-BFGS; `eval` returns f(x) and ∇f(x).
///
/// The objective may jump upwards across a surface (the baseline's L has the evaluation-mode
/// mask of W: W switches on, at e⁻² of its peak, when two agents come closer than 2r). A plain
/// line search then stops just before the jump, and every later direction runs into it. So
/// when a line search detects a jump (f rises over a tiny interval by more than its slopes
/// allow), the jump's gradient r (∇f across it minus ∇f before it) is kept for a few
/// iterations as the normal of a wall, and the direction becomes d = −Hv with
/// v = ∇f + Σ μ_i r_i, μ ≥ 0 of least H-norm: the quasi-Newton step projected onto the
/// directions that enter none of the walls to first order (a gradient projection for the
/// linearised constraints "stay outside"). |v|∞ is the stationarity measure. Without jumps
/// there are no walls and this is plain L-BFGS. A jump whose two sides have the same gradient
/// (a constant step) gives no normal; the jump of W does, since W grows inwards.
///
/// An error of the closure is returned as is (the baseline returns `Err(NotFinite)` for a
/// non-finite value at the initial guess); inside the line search a non-finite value only
/// shortens the step.
pub fn minimize<F>(mut eval: F, x0: Vec<f64>, settings: &LbfgsSettings) -> Result<LbfgsOutcome>
where
    F: FnMut(&[f64]) -> Result<(f64, Vec<f64>)>,
{
    let mut x = x0;
    let (mut f, mut g) = eval(&x)?;
    let mut evaluations = 1;
    let mut memory = Memory::new(settings.memory);
    let mut bundle: Vec<WallGradient> = Vec::new();
    let mut iterations = 0;
    let mut failures = 0;
    let mut at_wall = false;
    // f before each of the last `function_window` steps.
    let mut recent = FunctionWindow::new(settings);
    let termination = loop {
        bundle.retain(|w| iterations <= w.iteration + settings.bundle_age);
        // Each jump seen recently acts as a wall with normal r_i (its gradient, pointing into
        // it). v = ∇f + Σ μ_i r_i with μ ≥ 0 of least H-norm, and d = −Hv: then r_iᵀd ≤ 0 (no
        // step into a wall, to first order) and ∇fᵀd = −|v|²_H < 0; |v| is the stationarity
        // measure of the problem with the walls as constraints.
        let walls: Vec<&[f64]> = bundle.iter().map(|w| w.jump.as_slice()).collect();
        let hg = memory.apply(&g);
        let hr: Vec<Vec<f64>> = walls.iter().map(|r| memory.apply(r)).collect();
        let gram: Vec<Vec<f64>> = walls
            .iter()
            .map(|ri| hr.iter().map(|hj| dot(ri, hj)).collect())
            .collect();
        let rhs: Vec<f64> = walls.iter().map(|ri| dot(ri, &hg)).collect();
        let mu = wall_multipliers(&gram, &rhs);
        let mut v = g.clone();
        let mut hv = hg;
        for ((m, r), h) in mu.iter().zip(&walls).zip(&hr) {
            v = axpy(&v, *m, r);
            hv = axpy(&hv, *m, h);
        }
        let mut d: Vec<f64> = hv.iter().map(|x| -x).collect();
        if norm_inf(&v) <= settings.gradient_tolerance {
            // Stationary against the walls counts only at a wall: the last line search ran
            // into one. Otherwise forget the walls and look again.
            if bundle.is_empty() || at_wall {
                break Termination::Gradient;
            }
            bundle.clear();
            continue;
        }
        if iterations >= settings.max_iterations {
            break Termination::IterationLimit;
        }
        let mut slope = dot(&g, &d);
        if slope.is_nan() || slope >= 0.0 {
            memory.clear();
            bundle.clear();
            d = g.iter().map(|v| -v).collect();
            slope = dot(&g, &d);
        }
        // Without curvature information the first step has length ≤ 1 in the unknowns.
        let a1 = if memory.s.is_empty() {
            (1.0 / norm_inf(&d)).min(1.0)
        } else {
            1.0
        };
        let ray = Ray {
            x: &x,
            d: &d,
            f0: f,
            g0: &g,
            slope0: slope,
        };
        let search = line_search(&mut eval, &mut evaluations, &ray, a1, settings)?;
        at_wall = search.wall.is_some();
        if let Some(wall) = search.wall
            && settings.bundle_size > 0
        {
            if bundle.len() == settings.bundle_size {
                bundle.remove(0);
            }
            bundle.push(WallGradient {
                iteration: iterations,
                jump: wall,
            });
        }
        let accepted = match search.step {
            Step::Wolfe(s) | Step::Decrease(s) => s,
            Step::Failed => {
                // Retry from the same point with the new wall gradient, then with the
                // curvature pairs forgotten; give up after three failures in a row.
                failures += 1;
                if failures >= 3 {
                    break Termination::LineSearch;
                }
                if failures == 2 {
                    memory.clear();
                }
                continue;
            }
        };
        failures = 0;
        iterations += 1;
        let x_new = axpy(&x, accepted.a, &d);
        let s: Vec<f64> = x_new.iter().zip(&x).map(|(a, b)| a - b).collect();
        let y: Vec<f64> = accepted.g.iter().zip(&g).map(|(a, b)| a - b).collect();
        memory.push(s, y);
        recent.push(f);
        x = x_new;
        f = accepted.f;
        g = accepted.g;
        if recent.stalled(f) {
            break Termination::Function;
        }
    };
    Ok(LbfgsOutcome {
        x,
        f,
        gradient: g,
        iterations,
        evaluations,
        termination,
    })
}

/// Minimises f over the box lo ≤ x ≤ hi (±inf allowed) by projected L-BFGS: the coordinates
/// at a bound whose gradient points out of the box are held fixed (the active set), the
/// others take the L-BFGS direction, and the step backtracks along the projected path
/// P(x + a d) until f decreases sufficiently (Armijo, relative to the projected step). It stops
/// when the projected gradient x − P(x − ∇f) is below the gradient tolerance, as
/// [`minimize`] stops on ∇f. Bounds are kept exactly, never approached by a penalty.
///
/// # Panics
/// If `lo` and `hi` are not as long as `x0` (a programming error).
pub fn minimize_in_box<F>(
    mut eval: F,
    x0: Vec<f64>,
    lo: &[f64],
    hi: &[f64],
    settings: &LbfgsSettings,
) -> Result<LbfgsOutcome>
where
    F: FnMut(&[f64]) -> Result<(f64, Vec<f64>)>,
{
    assert!(
        lo.len() == x0.len() && hi.len() == x0.len(),
        "one bound per unknown"
    );
    let project = |x: &[f64]| -> Vec<f64> {
        x.iter()
            .zip(lo.iter().zip(hi))
            .map(|(&v, (&l, &h))| v.clamp(l, h))
            .collect()
    };
    let mut x = project(&x0);
    let (mut f, mut g) = eval(&x)?;
    let mut evaluations = 1;
    let mut memory = Memory::new(settings.memory);
    let mut iterations = 0;
    let mut failures = 0;
    let mut recent = FunctionWindow::new(settings);
    let termination = loop {
        let stepped: Vec<f64> = x.iter().zip(&g).map(|(a, b)| a - b).collect();
        let projected_gradient: Vec<f64> = x
            .iter()
            .zip(project(&stepped))
            .map(|(a, b)| a - b)
            .collect();
        if norm_inf(&projected_gradient) <= settings.gradient_tolerance {
            break Termination::Gradient;
        }
        if iterations >= settings.max_iterations {
            break Termination::IterationLimit;
        }
        let active: Vec<bool> = (0..x.len())
            .map(|i| (x[i] <= lo[i] && g[i] > 0.0) || (x[i] >= hi[i] && g[i] < 0.0))
            .collect();
        let free = |v: &mut Vec<f64>| {
            v.iter_mut()
                .zip(&active)
                .filter(|(_, a)| **a)
                .for_each(|(v, _)| *v = 0.0)
        };
        let mut gf = g.clone();
        free(&mut gf);
        let mut d: Vec<f64> = memory.apply(&gf).iter().map(|v| -v).collect();
        free(&mut d);
        let slope = dot(&gf, &d);
        if slope.is_nan() || slope >= 0.0 {
            memory.clear();
            d = gf.iter().map(|v| -v).collect();
        }
        let mut a = if memory.s.is_empty() {
            (1.0 / norm_inf(&d)).min(1.0)
        } else {
            1.0
        };
        let mut accepted = None;
        for _ in 0..settings.max_line_search_evaluations {
            let trial = project(&axpy(&x, a, &d));
            let (ft, gt) = eval(&trial)?;
            evaluations += 1;
            let step: Vec<f64> = trial.iter().zip(&x).map(|(p, q)| p - q).collect();
            if ft.is_finite() && ft <= f + settings.c1 * dot(&g, &step) {
                accepted = Some((trial, ft, gt));
                break;
            }
            a *= 0.5;
        }
        let Some((x_new, f_new, g_new)) = accepted else {
            failures += 1;
            if failures >= 2 || memory.s.is_empty() {
                break Termination::LineSearch;
            }
            memory.clear();
            continue;
        };
        failures = 0;
        iterations += 1;
        let s: Vec<f64> = x_new.iter().zip(&x).map(|(p, q)| p - q).collect();
        let y: Vec<f64> = g_new.iter().zip(&g).map(|(p, q)| p - q).collect();
        memory.push(s, y);
        recent.push(f);
        (x, f, g) = (x_new, f_new, g_new);
        if recent.stalled(f) {
            break Termination::Function;
        }
    };
    Ok(LbfgsOutcome {
        x,
        f,
        gradient: g,
        iterations,
        evaluations,
        termination,
    })
}

/// The function-value test of both minimisers: stop when f fell by at most
/// `function_tolerance` (relative to max(|f|, 1)) over the last `function_window` iterations.
struct FunctionWindow {
    recent: std::collections::VecDeque<f64>,
    window: usize,
    tolerance: f64,
}

impl FunctionWindow {
    fn new(settings: &LbfgsSettings) -> Self {
        FunctionWindow {
            recent: std::collections::VecDeque::new(),
            window: settings.function_window.max(1),
            tolerance: settings.function_tolerance,
        }
    }

    /// Records f before an iteration (the oldest value leaves once `window` are held).
    fn push(&mut self, f: f64) {
        self.recent.push_back(f);
        if self.recent.len() > self.window {
            self.recent.pop_front();
        }
    }

    /// Whether `f`, after the iteration, is at most the tolerance below the value `window`
    /// iterations back.
    fn stalled(&self, f: f64) -> bool {
        if self.recent.len() < self.window {
            return false;
        }
        let before = self.recent[0];
        before - f <= self.tolerance * before.abs().max(f.abs()).max(1.0)
    }
}

#[cfg(test)]
mod tests;
