//! The corridor's Q, W, G, ∇G, H and L against f64 formulas written here from SPEC §5.1.

use burn::tensor::Tensor;

use super::named;

use burn::tensor::Device;

use crate::problem::{Mode, Multipliers, Problem};

const RADIUS: f32 = 0.5;
use crate::tensor_io::{matrix, values};

fn device() -> Device {
    #[allow(deprecated)]
    Device::ndarray()
}

/// SPEC §5.1, in f64: Q(z) = Σ_agents Σ_k N(z_i; μ_k, diag(0.2, 0.2)), with
/// N(p; μ, Σ) = exp(−½|p−μ|²/0.2) / (2π · 0.2) in R².
fn q_ref(z: &[f64; 4]) -> f64 {
    let centres = [(-2.5, 0.0), (2.5, 0.0), (-1.5, 0.0), (1.5, 0.0)];
    let var = 0.2;
    let norm = 1.0 / (2.0 * std::f64::consts::PI * var);
    let mut q = 0.0;
    for agent in 0..2 {
        let (px, py) = (z[2 * agent], z[2 * agent + 1]);
        for &(mx, my) in &centres {
            let sq: f64 = (px - mx) * (px - mx) + (py - my) * (py - my);
            q += norm * (-0.5 * sq / var).exp();
        }
    }
    q
}

/// SPEC §5.1, in f64: W(z) = exp(−|z₁−z₂|²/(2r²)), r = 0.5, when |z₁−z₂| < 2.2r (training) or
/// < 2r (evaluation), else 0.
fn w_ref(z: &[f64; 4], mode: Mode) -> f64 {
    let r = 0.5;
    let dist = ((z[0] - z[2]).powi(2) + (z[1] - z[3]).powi(2)).sqrt();
    let cutoff = match mode {
        Mode::Train => 2.2 * r,
        Mode::Eval => 2.0 * r,
    };
    if dist < cutoff {
        (-dist * dist / (2.0 * r * r)).exp()
    } else {
        0.0
    }
}

/// Test states (z₁ₓ, z₁ᵧ, z₂ₓ, z₂ᵧ) and the pair distance each one is meant to have.
fn states() -> Vec<([f64; 4], &'static str)> {
    vec![
        // Near the obstacles, far apart (> 2.2r): W = 0 in both modes.
        ([-2.0, 0.1, 1.4, -0.3], "far, near obstacles"),
        // The nominal start x₀: Q tiny, W = 0.
        ([-2.0, -2.0, 2.0, -2.0], "x0"),
        // |z₁ − z₂| = √1.09 ≈ 1.044 ∈ (2r, 2.2r): W ≠ 0 in training only.
        ([-1.2, 0.3, -0.2, 0.6], "between 2r and 2.2r"),
        // |z₁ − z₂| = 1.09 ∈ (2r, 2.2r), close to 2.2r.
        ([0.0, 0.0, 1.09, 0.0], "just below 2.2r"),
        // |z₁ − z₂| = 1.12 > 2.2r: W = 0 in both modes.
        ([0.3, -0.4, 0.3, 0.72], "just beyond 2.2r"),
        // |z₁ − z₂| = 1 exactly (in f32 too): the evaluation cut-off is strict, W = 0 there.
        ([0.0, 0.5, 1.0, 0.5], "exactly 2r"),
        // |z₁ − z₂| = 0.99 < 2r: W ≠ 0 in both modes.
        ([1.0, 0.2, 1.99, 0.2], "just below 2r"),
        // |z₁ − z₂| = 0.6, next to the obstacle at (2.5, 0).
        ([2.3, -0.2, 2.66, 0.28], "close, on an obstacle"),
        // Both agents at the same spot between the hills: W = 1.
        ([0.0, 0.0, 0.0, 0.0], "coincident"),
        // On top of an obstacle centre.
        ([-1.5, 0.0, 2.5, 0.0], "on the centres"),
    ]
}

fn as_tensor(zs: &[[f64; 4]], device: &Device) -> Tensor<2> {
    let flat: Vec<f32> = zs.iter().flatten().map(|&v| v as f32).collect();
    matrix(flat, zs.len(), 4, device)
}

/// The f32-rounded state, so that references are evaluated where the library is.
fn rounded(z: &[f64; 4]) -> [f64; 4] {
    z.map(|v| v as f32 as f64)
}

fn close(got: f32, want: f64, rel: f64, abs: f64) -> bool {
    ((got as f64) - want).abs() <= rel * want.abs() + abs
}

#[test]
fn metadata_matches_spec() {
    let p = named("corridor");
    assert_eq!(p.name(), "corridor");
    assert_eq!(p.state_dim(), 4);
    assert_eq!(p.control_dim(), 4);
    assert_eq!(p.initial_state(), &[-2.0, -2.0, 2.0, -2.0]);
    assert_eq!(p.target(), &[2.0, 2.0, -2.0, 2.0]);
    assert_eq!(p.initial_std(), 1.0);
    let m = p.multipliers();
    assert_eq!(m.alpha, [100.0, 10_000.0, 300.0]);
    assert_eq!(m.beta, [0.02, 0.02, 0.02]);
    let g = p.geometry().expect("the corridor has agents");
    assert_eq!((g.agent_dim(), g.radius, g.hard.len()), (2, RADIUS, 0));
    let i = p.scenario().interaction.expect("W");
    assert_eq!(i.cutoff(Mode::Eval, RADIUS), 1.0);
    assert!((i.cutoff(Mode::Train, RADIUS) - 1.1).abs() < 1e-6);
}

#[test]
fn obstacle_matches_normalised_gaussians_in_both_modes() {
    let device = device();
    let p = named("corridor");
    let cases = states();
    let zs: Vec<[f64; 4]> = cases.iter().map(|c| c.0).collect();
    for mode in [Mode::Train, Mode::Eval] {
        let q = p
            .obstacle(as_tensor(&zs, &device), mode)
            .expect("corridor has an obstacle");
        assert_eq!(q.dims(), [zs.len(), 1]);
        let q = values(q);
        for (i, (z, what)) in cases.iter().enumerate() {
            let want = q_ref(&rounded(z));
            assert!(
                close(q[i], want, 1e-5, 1e-7),
                "{mode:?} {what}: Q = {}, f64 {want}",
                q[i]
            );
        }
    }
    // The peak of one Gaussian is 1/(2π·0.2) ≈ 0.7958: a single agent on a centre, the other
    // far away, gives Q ≈ 0.7958 plus the tails of the others.
    let q = values(
        p.obstacle(as_tensor(&[[1.5, 0.0, 0.0, 40.0]], &device), Mode::Eval)
            .unwrap(),
    );
    let peak = 1.0 / (2.0 * std::f64::consts::PI * 0.2);
    let tail = (-0.5 * 1.0 / 0.2f64).exp() * peak
        + (-0.5 * 9.0 / 0.2f64).exp() * peak
        + (-0.5 * 16.0 / 0.2f64).exp() * peak;
    assert!(
        close(q[0], peak + tail, 1e-5, 1e-7),
        "Q = {}, expected {}",
        q[0],
        peak + tail
    );
}

#[test]
fn interaction_matches_masked_gaussian_in_both_modes() {
    let device = device();
    let p = named("corridor");
    let cases = states();
    let zs: Vec<[f64; 4]> = cases.iter().map(|c| c.0).collect();
    let mut saw_mode_difference = false;
    for mode in [Mode::Train, Mode::Eval] {
        let w = p
            .interaction(as_tensor(&zs, &device), mode)
            .expect("corridor has W");
        assert_eq!(w.dims(), [zs.len(), 1]);
        let w = values(w);
        for (i, (z, what)) in cases.iter().enumerate() {
            let want = w_ref(&rounded(z), mode);
            assert!(
                close(w[i], want, 1e-5, 1e-7),
                "{mode:?} {what}: W = {}, f64 {want}",
                w[i]
            );
        }
    }
    // The specific cases, spelled out.
    let at =
        |z: [f64; 4], mode: Mode| values(p.interaction(as_tensor(&[z], &device), mode).unwrap())[0];
    for (z, what) in &cases {
        let (train, eval) = (at(*z, Mode::Train), at(*z, Mode::Eval));
        match *what {
            "between 2r and 2.2r" | "just below 2.2r" => {
                assert!(
                    train > 0.0 && eval == 0.0,
                    "{what}: train {train}, eval {eval}"
                );
                saw_mode_difference = true;
            }
            "far, near obstacles" | "x0" | "just beyond 2.2r" => {
                assert!(
                    train == 0.0 && eval == 0.0,
                    "{what}: train {train}, eval {eval}"
                );
            }
            "exactly 2r" => {
                assert!(eval == 0.0, "|z₁ − z₂| = 2r is not < 2r: W = {eval}");
                assert!(
                    close(train, (-2.0f64).exp(), 1e-6, 0.0),
                    "{what}: train {train}"
                );
            }
            "just below 2r" | "close, on an obstacle" => {
                assert!(
                    train > 0.0 && train == eval,
                    "{what}: train {train}, eval {eval}"
                );
            }
            "coincident" => assert!(train == 1.0 && eval == 1.0),
            _ => {}
        }
    }
    assert!(saw_mode_difference);
    // |z₁ − z₂|² = 1.09, r = 0.5: W = exp(−1.09 / 0.5).
    let w = at([-1.2, 0.3, -0.2, 0.6], Mode::Train) as f64;
    assert!((w - (-2.18f64).exp()).abs() < 1e-6, "W = {w}");
}

#[test]
fn terminal_cost_and_gradient() {
    let device = device();
    for alpha1 in [100.0f32, 3.5] {
        let mut p = named("corridor");
        p.set_multipliers(Multipliers {
            alpha: [alpha1, 10_000.0, 300.0],
            beta: [0.02; 3],
        });
        let y = [2.0, 2.0, -2.0, 2.0];
        let zs: Vec<[f64; 4]> = states().into_iter().map(|c| c.0).collect();
        let g = values(p.terminal_cost(as_tensor(&zs, &device)));
        let dg = values(p.terminal_gradient(as_tensor(&zs, &device)));
        assert_eq!(g.len(), zs.len());
        assert_eq!(dg.len(), 4 * zs.len());
        for (i, z) in zs.iter().enumerate() {
            let z = rounded(z);
            let r: Vec<f64> = (0..4).map(|k| z[k] - y[k]).collect();
            let want = alpha1 as f64 / 2.0 * r.iter().map(|v| v * v).sum::<f64>();
            assert!(close(g[i], want, 1e-6, 1e-6), "G = {}, f64 {want}", g[i]);
            for k in 0..4 {
                let want = alpha1 as f64 * r[k];
                assert!(
                    close(dg[4 * i + k], want, 1e-6, 1e-6),
                    "∇G = {}, f64 {want}",
                    dg[4 * i + k]
                );
            }
        }
        // G(y) = 0 and ∇G(y) = 0.
        assert_eq!(values(p.terminal_cost(as_tensor(&[y], &device))), vec![0.0]);
        assert_eq!(
            values(p.terminal_gradient(as_tensor(&[y], &device))),
            vec![0.0; 4]
        );
    }
}

/// u* = −p, ż = −p, L = ½|p|² + α₂Q + α₃W, H = ½|p|² − α₂Q − α₃W (SPEC §2), both modes, the
/// default multipliers and distinct small ones (so that swapped α indices show).
#[test]
fn closed_loop_hamiltonian_and_running_cost() {
    let device = device();
    let cases = states();
    let zs: Vec<[f64; 4]> = cases.iter().map(|c| c.0).collect();
    let n = zs.len();
    // A fixed, non-trivial p for each state.
    let ps: Vec<[f64; 4]> = (0..n)
        .map(|i| {
            let i = i as f64;
            [
                0.3 * i - 1.0,
                (1.7 * i).sin() * 2.0,
                0.5 - 0.1 * i * i,
                (0.9 * i).cos(),
            ]
        })
        .collect();
    let alphas = [[100.0f32, 10_000.0, 300.0], [2.0, 7.0, 13.0]];
    for alpha in alphas {
        let mut p = named("corridor");
        p.set_multipliers(Multipliers {
            alpha,
            beta: [0.02; 3],
        });
        for mode in [Mode::Train, Mode::Eval] {
            let t = 0.37;
            let cl = p.closed_loop(t, as_tensor(&zs, &device), as_tensor(&ps, &device), mode);
            let control = values(cl.control);
            let velocity = values(cl.velocity);
            let l = values(cl.running_cost);
            let h = values(cl.hamiltonian);
            let q = values(cl.obstacle.expect("Q"));
            let w = values(cl.interaction.expect("W"));
            assert_eq!(l.len(), n);
            assert_eq!(h.len(), n);
            for (i, (z, what)) in cases.iter().enumerate() {
                let z = rounded(z);
                let pv = rounded(&ps[i]);
                for k in 0..4 {
                    assert_eq!(control[4 * i + k] as f64, -pv[k], "u* = −p");
                    assert_eq!(velocity[4 * i + k] as f64, -pv[k], "ż = −p");
                }
                let half_p2 = 0.5 * pv.iter().map(|v| v * v).sum::<f64>();
                let (qr, wr) = (q_ref(&z), w_ref(&z, mode));
                let (a2, a3) = (alpha[1] as f64, alpha[2] as f64);
                let scale = half_p2 + a2 * qr + a3 * wr;
                let want_l = half_p2 + a2 * qr + a3 * wr;
                let want_h = half_p2 - a2 * qr - a3 * wr;
                assert!(close(q[i], qr, 1e-5, 1e-7), "{what}: Q");
                assert!(close(w[i], wr, 1e-5, 1e-7), "{what}: W");
                assert!(
                    ((l[i] as f64) - want_l).abs() <= 1e-5 * scale + 1e-6,
                    "{mode:?} α={alpha:?} {what}: L = {}, f64 {want_l}",
                    l[i]
                );
                assert!(
                    ((h[i] as f64) - want_h).abs() <= 1e-5 * scale + 1e-6,
                    "{mode:?} α={alpha:?} {what}: H = {}, f64 {want_h}",
                    h[i]
                );
            }
        }
    }
}

/// The generic `running_cost` with an arbitrary (not optimal) control: ½|u|² + α₂Q + α₃W.
#[test]
fn running_cost_with_arbitrary_control() {
    let device = device();
    let p = named("corridor");
    let z = [-1.2, 0.3, -0.2, 0.6];
    let u = [0.5, -1.5, 2.0, 0.25];
    for mode in [Mode::Train, Mode::Eval] {
        let (l, q, w) = p.running_cost(
            0.0,
            as_tensor(&[z], &device),
            as_tensor(&[u], &device),
            mode,
        );
        let zr = rounded(&z);
        let want = 0.5 * u.iter().map(|v| v * v).sum::<f64>()
            + 1e4 * q_ref(&zr)
            + 300.0 * w_ref(&zr, mode);
        let got = values(l)[0] as f64;
        assert!(
            (got - want).abs() <= 1e-5 * want,
            "{mode:?}: L = {got}, f64 {want}"
        );
        assert!(q.is_some() && w.is_some());
    }
    // The dynamics are f = u whatever z and t.
    let f = values(p.dynamics(0.9, as_tensor(&[z], &device), as_tensor(&[u], &device)));
    assert_eq!(f, u.map(|v| v as f32).to_vec());
}
