//! Data-parallel training over MPI (the `mpi` feature): the ranks of `mpirun -np K` or `srun`
//! as a [`Collective`] for the training loop. This room only converts: the slices, the order of
//! the sums and the validation on rank 0 are the library's ([`crate::train::collective`]).
//!
//! MPI is started only in a process that an MPI launcher started (its variables are set) and
//! only by the commands that train (`train`, `bench`); a job of one rank finalises it at once
//! and runs as a process without the feature does.

use mpi::environment::Universe;
use mpi::topology::SimpleCommunicator;
use mpi::traits::{Communicator, CommunicatorCollectives};

use crate::train::Collective;

/// Variables that MPI launchers set in the processes they start: Open MPI's `mpirun`, PMIx
/// (Open MPI 5, `srun --mpi=pmix`), PMI/PMI-2 (MPICH's and Intel MPI's hydra, `srun --mpi=pmi2`).
pub const LAUNCHER_VARIABLES: [&str; 4] =
    ["OMPI_COMM_WORLD_SIZE", "PMIX_RANK", "PMI_RANK", "PMI_SIZE"];

/// Whether this process was started by an MPI launcher, by its environment (`lookup`).
pub fn launched_by_mpi(lookup: impl Fn(&str) -> Option<String>) -> bool {
    LAUNCHER_VARIABLES.iter().any(|v| lookup(v).is_some())
}

/// An MPI job of at least two ranks; MPI is finalised when it is dropped, which every rank
/// must reach (a rank that fails alone calls [`Job::abort`] instead).
pub struct Job {
    world: SimpleCommunicator,
    // Dropped after `world`: finalises MPI.
    _universe: Universe,
}

impl Job {
    /// The job this process is a rank of, or `None` when it was not started by an MPI launcher
    /// or is the only rank.
    pub fn start() -> Option<Job> {
        if !launched_by_mpi(|v| std::env::var(v).ok()) {
            return None;
        }
        let universe = mpi::initialize()?;
        let world = universe.world();
        if world.size() <= 1 {
            return None;
        }
        Some(Job {
            world,
            _universe: universe,
        })
    }

    pub fn rank(&self) -> usize {
        self.world.rank() as usize
    }

    pub fn size(&self) -> usize {
        self.world.size() as usize
    }

    /// The ranks for [`crate::train::Trainer::with_ranks`].
    pub fn ranks(&self) -> Box<dyn Collective> {
        Box::new(MpiRanks {
            world: self.world.duplicate(),
        })
    }

    /// Ends the whole job at once with exit status `code` (a rank that fails alone: the others
    /// would wait for it in the next collective operation for ever).
    pub fn abort(&self, code: i32) -> ! {
        self.world.abort(code)
    }
}

/// MPI's world communicator (a duplicate, so that the training's messages never meet others).
struct MpiRanks {
    world: SimpleCommunicator,
}

impl Collective for MpiRanks {
    fn rank(&self) -> usize {
        self.world.rank() as usize
    }

    fn size(&self) -> usize {
        self.world.size() as usize
    }

    fn all_to_all(&self, send: &[f32], recv: &mut [f32]) {
        self.world.all_to_all_into(send, recv);
    }

    fn all_gather(&self, send: &[f32], recv: &mut [f32]) {
        self.world.all_gather_into(send, recv);
    }

    fn all_gather_f64(&self, send: &[f64], recv: &mut [f64]) {
        self.world.all_gather_into(send, recv);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_launcher_is_recognised_by_its_variables() {
        let env = |set: &'static [&'static str]| move |v: &str| set.contains(&v).then(String::new);
        assert!(!launched_by_mpi(env(&[])));
        assert!(!launched_by_mpi(env(&["SLURM_PROCID", "SLURM_LOCALID"])));
        assert!(launched_by_mpi(env(&["OMPI_COMM_WORLD_SIZE"])));
        assert!(launched_by_mpi(env(&["PMI_RANK", "PMI_SIZE"])));
        assert!(launched_by_mpi(env(&["PMIX_RANK"])));
    }
}
