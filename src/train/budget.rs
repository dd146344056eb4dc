//! The memory a run or an evaluation needs, estimated before anything is allocated.
//!
//! Sizes come from user input (a config, an imported file's metadata, `--nt`, a states file), and
//! an absurd one must be a clear error naming its key rather than an allocation abort, a
//! capacity-overflow panic or a machine that swaps to a halt. The estimates are lower bounds of
//! what the code holds, in f32 (4 bytes), computed with checked arithmetic, so that no config
//! that runs is refused while an absurd one is refused by orders of magnitude:
//!
//! - parameters P = m(d+1) + m + (n_th − 1)(m² + m) + m + r(d+1) + (d+1) + 1, held about 8 times
//!   in training (the model, its gradient, Adam's two moments, the best copy, the autodiff
//!   copy and the serialised checkpoint);
//! - the autodiff tape of one training step: n_t RK4 steps × 4 stages × n_train samples × (2 m
//!   n_th + 2 (d+1)) values, at least the activations and a state and its gradient per stage;
//! - the validation and training batches, 2 × n_train × (d + m n_th);
//! - in evaluation, the grid the certificate records, states and velocities, 2 (n_t + 1) n d,
//!   beside the parameters (this also bounds the step count).
//!
//! Measured against the real peaks (docs/performance.md): the corridor's training step holds
//! 72 MB (estimate 46 MB), the swarm's 1.40 GB (estimate 1.02 GB).
//!
//! The limit is the smaller of the machine's available memory (`MemAvailable` in
//! `/proc/meminfo`, or [`FALLBACK_LIMIT`] where that cannot be read) and [`SANE_CAP`].

use crate::config::RunConfig;
use crate::error::{Error, Result};

/// The most any run may plan to use, whatever the machine has.
pub const SANE_CAP: u64 = 256 << 30;

/// The limit where the available memory cannot be read.
pub const FALLBACK_LIMIT: u64 = 8 << 30;

const F32: u64 = 4;

/// A size term: the key that sets it, its value, and the corridor default it compares with.
struct Key<'a> {
    name: &'a str,
    value: u64,
    typical: u64,
}

/// The key whose value is furthest above its typical value: the one to blame for a size.
fn culprit<'a>(keys: &[Key<'a>]) -> &'a str {
    keys.iter()
        .max_by(|a, b| {
            let ra = a.value as f64 / a.typical.max(1) as f64;
            let rb = b.value as f64 / b.typical.max(1) as f64;
            ra.total_cmp(&rb)
        })
        .map_or("?", |k| k.name)
}

/// `a · b · …` with overflow as `None`.
fn product(factors: &[u64]) -> Option<u64> {
    factors.iter().try_fold(1u64, |acc, &f| acc.checked_mul(f))
}

fn sum(terms: &[Option<u64>]) -> Option<u64> {
    terms
        .iter()
        .try_fold(0u64, |acc, t| t.and_then(|t| acc.checked_add(t)))
}

/// The number of parameters of Φ with state dimension `d`, width `m` and depth `n_th`.
pub fn parameter_count(d: u64, m: u64, n_th: u64) -> Option<u64> {
    let d1 = d.checked_add(1)?;
    let r = d1.min(10);
    let hidden = product(&[m, m])
        .and_then(|mm| mm.checked_add(m))
        .and_then(|per| per.checked_mul(n_th.saturating_sub(1)));
    sum(&[
        product(&[m, d1]),
        Some(m),
        hidden,
        Some(m),
        product(&[r, d1]),
        Some(d1),
        Some(1),
    ])
}

/// Bytes of one training step of `config` for a problem of dimension `d`, or `None` on overflow.
pub fn training_bytes(config: &RunConfig, d: usize) -> Option<u64> {
    let t = &config.train;
    let (d, m, n_th) = (
        d as u64,
        config.model.width as u64,
        config.model.depth as u64,
    );
    let (n, nt) = (t.largest_batch() as u64, t.nt as u64);
    let params = parameter_count(d, m, n_th)?.checked_mul(8 * F32)?;
    let per_sample = sum(&[product(&[2, m, n_th]), product(&[2, d.checked_add(1)?])])?;
    let tape = product(&[nt, 4, n, per_sample, F32])?;
    let batches = product(&[n, sum(&[Some(d), product(&[m, n_th])])?, F32, 2])?;
    sum(&[Some(params), Some(tape), Some(batches)])
}

/// Bytes of evaluating Φ (width `m`, depth `n_th`) from `n` states of dimension `d` with `nt`
/// RK4 steps, or `None` on overflow.
pub fn eval_bytes(d: usize, m: usize, n_th: usize, n: usize, nt: usize) -> Option<u64> {
    let (d, m, n_th, n, nt) = (d as u64, m as u64, n_th as u64, n as u64, nt as u64);
    let params = parameter_count(d, m, n_th)?.checked_mul(2 * F32)?;
    let grid = product(&[nt.checked_add(1)?, n, d, 2, F32])?;
    let work = product(&[n, sum(&[product(&[2, m, n_th]), product(&[2, d])])?, F32])?;
    sum(&[Some(params), Some(grid), Some(work)])
}

/// The memory a run may use: `MemAvailable`, at most [`SANE_CAP`].
pub fn memory_limit() -> (u64, &'static str) {
    match available_memory() {
        Some(bytes) if bytes < SANE_CAP => (bytes, "the memory available on this machine"),
        Some(_) => (SANE_CAP, "the cap on any run"),
        None => (
            FALLBACK_LIMIT,
            "the cap where the available memory is unknown",
        ),
    }
}

/// `MemAvailable` from `/proc/meminfo`, in bytes.
pub fn available_memory() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    parse_meminfo(&text)
}

/// The `MemAvailable` line of a `/proc/meminfo` text, in bytes.
pub fn parse_meminfo(text: &str) -> Option<u64> {
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    kb.checked_mul(1024)
}

/// Bytes in a human unit (binary prefixes up to EiB).
pub fn human(bytes: u64) -> String {
    let units = ["B", "KiB", "MiB", "GiB", "TiB", "PiB", "EiB"];
    let mut value = bytes as f64;
    let mut unit = 0;
    while value >= 1024.0 && unit + 1 < units.len() {
        value /= 1024.0;
        unit += 1;
    }
    format!("{value:.1} {}", units[unit])
}

fn refuse(origin: &str, keys: &[Key], needed: Option<u64>) -> Result<()> {
    let (limit, why) = memory_limit();
    if needed.is_some_and(|n| n <= limit) {
        return Ok(());
    }
    let key = culprit(keys);
    let value = keys
        .iter()
        .find(|k| k.name == key)
        .map_or(String::new(), |k| k.value.to_string());
    Err(Error::TooLarge {
        origin: origin.to_string(),
        key: key.to_string(),
        detail: format!(
            "= {value} needs {} of memory, more than the {} allowed ({why})",
            needed.map_or(
                "more than 16 EiB (the size overflows 64 bits)".into(),
                |b| { format!("about {}", human(b)) }
            ),
            human(limit)
        ),
    })
}

fn model_keys(config: &RunConfig, d: usize) -> Vec<Key<'static>> {
    vec![
        Key {
            name: "model.width",
            value: config.model.width as u64,
            typical: 32,
        },
        Key {
            name: "model.depth",
            value: config.model.depth as u64,
            typical: 2,
        },
        Key {
            name: "problem.dim",
            value: d as u64,
            typical: 150,
        },
    ]
}

/// Refuses a training of `config` (problem dimension `d`) that would not fit in memory; `origin`
/// names the config in the error.
pub fn check_training(config: &RunConfig, d: usize, origin: &str) -> Result<()> {
    let t = &config.train;
    let mut keys = model_keys(config, d);
    keys.extend([
        Key {
            name: if t.largest_batch() > t.n_train {
                "train.refine.n_train"
            } else {
                "train.n_train"
            },
            value: t.largest_batch() as u64,
            typical: 1024,
        },
        Key {
            name: "train.nt",
            value: t.nt as u64,
            typical: 20,
        },
    ]);
    refuse(origin, &keys, training_bytes(config, d))?;
    // Validation runs n_t_val steps without a tape; it is bounded as an evaluation of the
    // validation set, which also refuses a step count that could never finish.
    let val = eval_bytes(
        d,
        config.model.width,
        config.model.depth,
        t.n_train,
        t.nt_val,
    );
    let val_keys = [Key {
        name: "train.nt_val",
        value: t.nt_val as u64,
        typical: 32,
    }];
    refuse(origin, &val_keys, val)
}

/// Refuses a Φ of `config`'s shape for dimension `d` whose parameters alone would not fit.
pub fn check_model(config: &RunConfig, d: usize, origin: &str) -> Result<()> {
    let (m, n_th) = (config.model.width as u64, config.model.depth as u64);
    let bytes = parameter_count(d as u64, m, n_th).and_then(|p| p.checked_mul(2 * F32));
    refuse(origin, &model_keys(config, d), bytes)
}

/// Refuses an evaluation of `n` states with `nt` steps that would not fit in memory.
pub fn check_eval(config: &RunConfig, d: usize, n: usize, nt: usize, origin: &str) -> Result<()> {
    let mut keys = model_keys(config, d);
    keys.extend([
        Key {
            name: "--nt",
            value: nt as u64,
            typical: 80,
        },
        Key {
            name: "the number of initial states",
            value: n as u64,
            typical: 1024,
        },
    ]);
    let bytes = eval_bytes(d, config.model.width, config.model.depth, n, nt);
    refuse(origin, &keys, bytes)
}

#[cfg(test)]
mod tests;
