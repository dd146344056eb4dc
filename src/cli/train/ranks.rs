//! `neural-oc train` as one rank of an MPI job (`mpirun -np K`, `srun`): every rank opens the
//! run (rank 0 alone locks and writes the directory), the ranks agree that all of them could,
//! and then train together, rank 0 alone logging and checkpointing.
//!
//! How a job ends: normally, every rank finalises MPI. An interrupt is agreed by all ranks
//! (rank 0 commits a checkpoint) and ends every rank with status 130. Any other error ends the
//! whole job at once through `MPI_Abort` from the rank that has it, after it printed it: a rank
//! that returned alone would leave the others waiting in their next collective operation.
//! A rank that is killed is the launcher's to report (`mpirun` ends the others and names it);
//! the last committed checkpoint stays whole either way (`train/checkpoint.rs`).

use super::{TrainArgs, open, train};
use crate::cli::exit_code;
use crate::device::{device_for_local_rank, local_rank};
use crate::distributed::Job;
use crate::error::{Error, Result};
use crate::train::collective::gather_f64;

pub fn run(args: TrainArgs, job: Job) -> Result<()> {
    let (rank, size) = (job.rank(), job.size());
    let writer = rank == 0;
    let opened = local_rank(|v| std::env::var(v).ok()).and_then(|local| {
        let device = device_for_local_rank(&args.device, local.unwrap_or(0))?;
        open(&args, &device, writer)
    });
    let ranks = job.ranks();
    let ok = f64::from(u8::from(opened.is_ok()));
    let failed: Vec<usize> = gather_f64(ranks.as_ref(), &[ok])
        .iter()
        .enumerate()
        .filter(|(_, v)| v[0] == 0.0)
        .map(|(r, _)| r)
        .collect();
    let (trainer, dir, _lock) = match opened {
        Ok(opened) if failed.is_empty() => opened,
        // Every rank knows the run did not start: all of them finalise MPI and exit.
        Err(e) if writer => return Err(e),
        // What rank 0 could not open, it says; a rank says only what is its own.
        Err(e) if failed.contains(&0) => quiet_exit(job, exit_code(&e)),
        Err(e) => return Err(Error::Invalid(format!("rank {rank} of {size}: {e}"))),
        Ok(_) if writer => {
            return Err(Error::Invalid(format!(
                "nothing was trained: rank(s) {} of {size} could not open the run (their \
                 messages are above)",
                failed
                    .iter()
                    .map(usize::to_string)
                    .collect::<Vec<_>>()
                    .join(", ")
            )));
        }
        Ok(_) => quiet_exit(job, 1),
    };
    if writer {
        eprintln!("data-parallel over {size} ranks: each takes 1/{size} of every batch");
    }
    let trainer = trainer.with_ranks(ranks);
    match train(trainer, &dir, &args, writer) {
        Ok(()) => Ok(()),
        Err(e @ Error::Interrupted { .. }) if writer => Err(e),
        Err(e @ Error::Interrupted { .. }) => quiet_exit(job, exit_code(&e)),
        Err(e) => {
            // A divergence is seen by every rank at once; rank 0 says it.
            if writer || !matches!(e, Error::Diverged { .. }) {
                let who = if writer {
                    String::new()
                } else {
                    format!("rank {rank} of {size}: ")
                };
                eprintln!("error: {who}{e}");
            }
            job.abort(exit_code(&e))
        }
    }
}

/// Ends a rank other than 0 whose error rank 0 reports: MPI finalised, nothing printed.
fn quiet_exit(job: Job, code: i32) -> ! {
    drop(job);
    std::process::exit(code)
}
