//! `neural-oc bench`: medians of wall times of the workloads that matter.

use std::time::Instant;

use clap::Args;
use serde::Serialize;

use crate::config::RunConfig;
use crate::device::{default_device_name, device_by_name};
use crate::error::{Error, Result};
use crate::train::Trainer;

/// The workloads `bench` knows.
pub const WORKLOADS: [&str; 1] = ["corridor-train"];

#[derive(Debug, Args)]
pub struct BenchArgs {
    /// One workload (default: all): corridor-train.
    #[arg(long)]
    pub workload: Option<String>,
    /// Devices to measure, comma-separated (default: ndarray).
    #[arg(long, default_value_t = default_device_name().to_string())]
    pub device: String,
    /// Timed repetitions (after two warm-up runs).
    #[arg(long, default_value_t = 10)]
    pub repeats: usize,
    /// One JSON object per line.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Serialize)]
struct BenchRow {
    workload: String,
    device: String,
    median_s: f64,
    min_s: f64,
    max_s: f64,
    repeats: usize,
}

pub fn run(args: BenchArgs) -> Result<()> {
    let workloads: Vec<&str> = match &args.workload {
        Some(w) if WORKLOADS.contains(&w.as_str()) => vec![w.as_str()],
        Some(w) => {
            return Err(Error::Invalid(format!(
                "unknown workload `{w}`; allowed: {}",
                WORKLOADS.join(", ")
            )));
        }
        None => WORKLOADS.to_vec(),
    };
    if args.repeats == 0 {
        return Err(Error::Invalid("--repeats must be at least 1".into()));
    }
    if !args.json {
        println!(
            "{:<18} {:<8} {:>10} {:>10} {:>10}",
            "workload", "device", "median_s", "min_s", "max_s"
        );
    }
    for device_name in args.device.split(',').map(str::trim) {
        let device = device_by_name(device_name)?;
        for &workload in &workloads {
            let mut times = match workload {
                "corridor-train" => corridor_train(&device, args.repeats)?,
                _ => unreachable!("checked above"),
            };
            times.sort_by(f64::total_cmp);
            let row = BenchRow {
                workload: workload.to_string(),
                device: device_name.to_string(),
                median_s: median(&times),
                min_s: times[0],
                max_s: times[times.len() - 1],
                repeats: times.len(),
            };
            if args.json {
                println!("{}", serde_json::to_string(&row).expect("row serialises"));
            } else {
                println!(
                    "{:<18} {:<8} {:>10.4} {:>10.4} {:>10.4}",
                    row.workload, row.device, row.median_s, row.min_s, row.max_s
                );
            }
        }
    }
    Ok(())
}

fn median(sorted: &[f64]) -> f64 {
    let n = sorted.len();
    if n % 2 == 1 {
        sorted[n / 2]
    } else {
        0.5 * (sorted[n / 2 - 1] + sorted[n / 2])
    }
}

/// One corridor training iteration at the reference scale (d = 4, m = 32, n = 1024, n_t = 20):
/// rollout, backward and Adam step. Validation is pushed past the timed iterations.
fn corridor_train(device: &burn::tensor::Device, repeats: usize) -> Result<Vec<f64>> {
    let mut config = RunConfig::default_corridor();
    config.train.iters = 1_000_000;
    config.train.val_freq = 1_000_000;
    let mut trainer = Trainer::new(config, device)?;
    let mut times = Vec::with_capacity(repeats);
    for i in 0..repeats + 2 {
        let start = Instant::now();
        trainer.step()?;
        if i >= 2 {
            times.push(start.elapsed().as_secs_f64());
        }
    }
    Ok(times)
}
