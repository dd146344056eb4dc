//! `neural-oc bench --workload swarm-train` (or `corridor-train`) as one rank of an MPI job:
//! every rank times the same training steps in its own process, and rank 0 prints, per step
//! and rank, the compute (this rank's shards' rollout and backward pass), the all-reduce (from
//! the rank's entry into the sum of the gradients to its end, the wait for slower ranks
//! included) and the whole step; then the median step as the usual row.

use std::time::Instant;

use super::{BenchArgs, peak_rss_bytes, print_row, seconds, summarise, train_config};
use crate::cli::exit_code;
use crate::device::{device_for_local_rank, local_rank};
use crate::distributed::Job;
use crate::error::{Error, Result};
use crate::train::Trainer;
use crate::train::collective::gather_f64;

pub fn run(args: BenchArgs, job: Job) -> Result<()> {
    match measure(&args, &job) {
        Ok(()) => Ok(()),
        Err(e) => {
            eprintln!("error: rank {} of {}: {e}", job.rank(), job.size());
            job.abort(exit_code(&e))
        }
    }
}

fn measure(args: &BenchArgs, job: &Job) -> Result<()> {
    let workload = match args.workload.as_deref() {
        Some(w @ ("swarm-train" | "corridor-train")) => w,
        _ => {
            return Err(Error::Invalid(
                "under an MPI launcher, bench times a training workload: pass --workload \
                 swarm-train or --workload corridor-train"
                    .into(),
            ));
        }
    };
    if args.repeats == Some(0) {
        return Err(Error::Invalid("--repeats must be at least 1".into()));
    }
    let name = args.device.trim();
    let local = local_rank(|v| std::env::var(v).ok())?.unwrap_or(0);
    let device = device_for_local_rank(name, local)?;
    let (warmup, default_repeats) = if workload == "swarm-train" {
        (1, 3)
    } else {
        (2, 10)
    };
    let repeats = args.repeats.unwrap_or(default_repeats).max(1);
    let mut trainer = Trainer::new(train_config(workload, None)?, &device)?.with_ranks(job.ranks());
    // Per step: the step's wall seconds, its compute and its all-reduce.
    let mut mine = Vec::with_capacity(3 * repeats);
    for i in 0..warmup + repeats {
        let start = Instant::now();
        trainer.step()?;
        let step = start.elapsed().as_secs_f64();
        if i >= warmup {
            let t = trainer.last_step_times();
            mine.extend([step, t.compute_s, t.reduce_s]);
        }
    }
    let rss = peak_rss_bytes().map_or(-1.0, |b| b as f64);
    mine.push(rss);
    let all = gather_f64(job.ranks().as_ref(), &mine);
    if job.rank() != 0 {
        return Ok(());
    }
    let size = job.size();
    let line = |s: &str| crate::stdout::line(s);
    if !args.json {
        line(&format!(
            "{:<6} {:>5} {:>11} {:>11} {:>11} {:>8}",
            "step", "rank", "compute_s", "allreduce_s", "step_s", "reduce%"
        ))?;
    }
    for step in 0..repeats {
        for (rank, times) in all.iter().enumerate() {
            let [wall, compute, reduce] = [0, 1, 2].map(|j| times[3 * step + j]);
            if args.json {
                line(&format!(
                    "{{\"workload\":\"{workload}\",\"ranks\":{size},\"step\":{step},\"rank\":{rank},\
                     \"compute_s\":{compute},\"allreduce_s\":{reduce},\"step_s\":{wall}}}"
                ))?;
            } else {
                line(&format!(
                    "{:<6} {:>5} {:>11} {:>11} {:>11} {:>7.1}%",
                    step,
                    rank,
                    seconds(compute),
                    seconds(reduce),
                    seconds(wall),
                    100.0 * reduce / wall
                ))?;
            }
        }
    }
    let steps: Vec<f64> = (0..repeats).map(|s| all[0][3 * s]).collect();
    let peak = all[0][3 * repeats];
    let mut row = summarise(workload, name, steps, (peak >= 0.0).then_some(peak as u64));
    row.workload = format!("{workload}/{size}ranks");
    if !args.json {
        line(&format!(
            "{:<18} {:<8} {:>11} {:>11} {:>11} {:>9}",
            "workload", "device", "median_s", "min_s", "max_s", "peak_rss"
        ))?;
    }
    print_row(&row, args.json)
}
