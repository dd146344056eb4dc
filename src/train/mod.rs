//! Training Φ (SPEC §4, paper Sec. IV): Adam on the rollout loss J over a cloud of initial
//! states, a step-decayed learning rate with a reset to the best validated parameters at each
//! decay, periodic redraws of the training batch, validation in evaluation mode, an optional
//! switch of the multipliers, an optional last phase with a larger batch at a fixed rate
//! (`[train.refine]`), a certify phase after the schedule (`[train] certify`, [`certify`]), and
//! checkpoints from which a run resumes exactly.

mod batches;
pub mod budget;
pub mod certify;
pub mod checkpoint;
pub mod collective;
mod data_parallel;
mod interrupt;
mod lock;
mod observer;
mod optimizer_check;

pub use batches::{batch_index, certify_pool, training_batch, validation_set};
pub use certify::{CertifyReport, CertifyState};
pub use checkpoint::{RunDir, RunState};
pub use collective::Collective;
pub use data_parallel::StepTimes;
pub use interrupt::Interrupt;
pub use lock::{LOCK_FILE, RunLock};
pub use observer::{Checkpointer, ConsoleLog, IterationReport, LOG_HEADER, MetricsFile, Observer};

use std::path::Path;
use std::time::Instant;

use burn::lr_scheduler::LrSchedulerRecord;
use burn::lr_scheduler::module_lr_scheduler::{ModuleLearningRate, ModuleLrScheduler};
use burn::lr_scheduler::step::StepLrSchedulerConfig;
use burn::module::Module;
use burn::optim::decay::WeightDecayConfig;
use burn::optim::{AdamConfig, ModuleOptimizer, OptimizerRecord};
use burn::tensor::{Device, Tensor};

use crate::config::{ModelInit, RunConfig};
use crate::error::{Error, Result};
use crate::problem::{Mode, Multipliers, Problem, build_problem};
use crate::rollout::{CostSummary, RolloutOptions, rollout};
use crate::value_fn::ValueFn;
use checkpoint::{
    StateId, checkpoint_name, commit_state, create_dir, non_finite_parameters, read_bytes,
    save_model, write_atomic,
};

/// Test-only: `NEURAL_OC_TEST_PAUSE_IN_CHECKPOINT=N` makes the checkpoint of iteration N stop
/// half-written (model files written, Adam state and `state.json` not yet), create
/// `DIR/.paused-in-checkpoint` and sleep, so that a test can kill the process inside the write.
pub const PAUSE_IN_CHECKPOINT_ENV: &str = "NEURAL_OC_TEST_PAUSE_IN_CHECKPOINT";

/// The marker file of [`PAUSE_IN_CHECKPOINT_ENV`].
pub const PAUSE_MARKER: &str = ".paused-in-checkpoint";

/// What a divergence keeps, before the caller knows the run directory.
const NOTHING_WRITTEN: &str = "no checkpoint is written from these parameters";

/// A training run in progress.
pub struct Trainer {
    config: RunConfig,
    problem: Box<dyn Problem>,
    /// The autodiff device training runs on.
    device: Device,
    /// The parameters being trained (on the autodiff device).
    model: ValueFn,
    /// The best validated parameters (on the plain device).
    best: ValueFn,
    best_val: f64,
    best_iteration: usize,
    optimizer: ModuleOptimizer,
    scheduler: ModuleLrScheduler,
    /// Iterations completed.
    iteration: usize,
    /// The validation set, on the plain device.
    val_set: Tensor<2>,
    /// The current training batch and its index.
    batch: Option<(u64, Tensor<2>)>,
    /// The iteration and loss of the last validation, so a checkpoint need not repeat it.
    last_val: Option<(usize, f64)>,
    origin: String,
    started: Instant,
    /// Whether the step's shards run side by side (see [`data_parallel`]).
    shard_threads: data_parallel::ShardThreads,
    /// The threads of the whole job the run is laid out for, when resumed from a state that
    /// records them (`RunState::layout_threads`); [`Trainer::with_ranks`] divides them.
    job_layout: Option<usize>,
    /// The other ranks of a data-parallel job, if this process is one of several.
    ranks: Option<Box<dyn Collective>>,
    /// What the last step's gradients cost.
    last_times: StepTimes,
    /// The certify phase, from the end of the schedule on.
    certify: Option<CertifyState>,
    /// The schedule's best parameters, kept while the certify phase trains rounds: a phase
    /// that ends not certified restores them.
    schedule_best: Option<ValueFn>,
}

impl Trainer {
    /// A fresh run of `config` on `device` (a plain device; autodiff is added here).
    pub fn new(config: RunConfig, device: &Device) -> Result<Self> {
        let problem = Self::checked_problem(&config)?;
        let plain = device.clone().without_autodiff();
        let ad = plain.clone().autodiff();
        let mut model = config
            .value_fn_config(problem.state_dim())
            .init(config.train.seed, &ad);
        if config.model.init == ModelInit::Straight {
            model = straight_line_start(model, problem.as_ref())?;
        }
        Self::assemble(config, problem, model, plain, ad)
    }

    /// Starts training from given parameters (an imported model, say), with a fresh optimizer.
    pub fn from_model(config: RunConfig, model: ValueFn, device: &Device) -> Result<Self> {
        let problem = Self::checked_problem(&config)?;
        let plain = device.clone().without_autodiff();
        let ad = plain.clone().autodiff();
        let model = model.valid().to_device(&plain).train();
        let model = model.fork(&ad);
        Self::assemble(config, problem, model, plain, ad)
    }

    /// The problem of `config`, after checking that a training of it fits in memory (before
    /// and after building the problem, whose dimension may come from the config).
    fn checked_problem(config: &RunConfig) -> Result<Box<dyn Problem>> {
        let origin = "config";
        budget::check_training(config, config.problem.dim.unwrap_or(1), origin)?;
        let problem = build_problem(&config.problem_spec())?;
        budget::check_training(config, problem.state_dim(), origin)?;
        Ok(problem)
    }

    fn assemble(
        config: RunConfig,
        problem: Box<dyn Problem>,
        model: ValueFn,
        plain: Device,
        ad: Device,
    ) -> Result<Self> {
        let t = &config.train;
        let mut adam = AdamConfig::new().with_epsilon(1e-8);
        if t.weight_decay > 0.0 {
            adam = adam.with_weight_decay(Some(WeightDecayConfig::new(t.weight_decay as f32)));
        }
        let scheduler = schedule(t)?;
        let val_set = validation_set(problem.as_ref(), t.n_train, t.seed, &plain);
        let best = model.valid();
        Ok(Trainer {
            problem,
            device: ad,
            best,
            best_val: f64::INFINITY,
            best_iteration: 0,
            model,
            optimizer: adam.init(),
            scheduler,
            iteration: 0,
            val_set,
            batch: None,
            last_val: None,
            origin: "trained".into(),
            started: Instant::now(),
            shard_threads: Default::default(),
            job_layout: None,
            ranks: None,
            last_times: StepTimes::default(),
            certify: None,
            schedule_best: None,
            config,
        })
    }

    /// Reopens the run in `dir` where its last checkpoint left it. `iters`, if given, replaces
    /// the total iteration count (so a finished run can be extended). The Adam and scheduler
    /// state must be there and fit the model: see [`Trainer::resume_with`].
    pub fn resume(dir: &Path, iters: Option<usize>, device: &Device) -> Result<Self> {
        Self::resume_with(dir, iters, false, device)
    }

    /// [`Trainer::resume`]; with `reset_optimizer`, a missing or mismatched Adam or scheduler
    /// state is replaced by a fresh one (the scheduler stepped to the run's iteration) instead
    /// of being an error, and the run is then no longer bit-identical to an uninterrupted one.
    pub fn resume_with(
        dir: &Path,
        iters: Option<usize>,
        reset_optimizer: bool,
        device: &Device,
    ) -> Result<Self> {
        let run = RunDir::open(dir)?;
        let mut config = run.config.clone();
        if let Some(n) = iters {
            config.train.iters = n;
        }
        let mut trainer = Self::new(config, device)?;
        let plain = trainer.device.clone().without_autodiff();
        trainer.model = run.last_model(&plain)?.train().fork(&trainer.device);
        trainer.best = run.best_model(&plain)?;
        trainer.best_val = run.state.best_val.unwrap_or(f64::INFINITY);
        trainer.best_iteration = run.state.best_iteration;
        trainer.iteration = run.state.iteration;
        trainer.origin = run.state.origin.clone();
        let schedule_iters = trainer.config.train.iters;
        trainer.certify =
            (run.state.certify.clone()).filter(|c| c.schedule_iters == schedule_iters);
        if trainer.certify.as_ref().is_some_and(CertifyState::pending) {
            trainer.schedule_best = run.schedule_best_model(&plain)?;
        }
        if let Some(threads) = run.state.layout_threads {
            trainer.shard_threads = data_parallel::ShardThreads::laid_out_for(threads);
            trainer.job_layout = Some(threads);
        }
        let advice = "resume with --reset-optimizer to start Adam and the learning-rate \
                      schedule afresh (the run is then no longer identical to an uninterrupted one)";
        // A recorded state must be the one saved with this checkpoint: another run's, or an
        // older checkpoint's copied here, would resume without an error and end elsewhere.
        let recorded = |path: &Path, id: &Option<StateId>| -> Result<()> {
            let Some(id) = id else { return Ok(()) };
            let found = StateId::of(&read_bytes(path)?, run.state.iteration);
            if found != *id {
                return Err(Error::checkpoint(
                    path,
                    format!(
                        "a foreign state: not the one saved with this checkpoint (state.json \
                         records iteration {} and hash {}, the file hashes to {}); {advice}",
                        id.iteration, id.fnv1a64, found.fnv1a64
                    ),
                ));
            }
            Ok(())
        };
        let optim_path = run.file("optimizer.bpk");
        let optimizer = if optim_path.is_file() {
            recorded(&optim_path, &run.state.optimizer)
                .and_then(|()| {
                    optimizer_check::check(
                        read_bytes(&optim_path)?,
                        &trainer.model,
                        run.state.iteration,
                    )
                    .map_err(|e| Error::checkpoint(&optim_path, format!("{e}; {advice}")))
                })
                .and_then(|()| {
                    OptimizerRecord::from_bytes(read_bytes(&optim_path)?)
                        .map_err(|e| Error::checkpoint(&optim_path, e))
                })
        } else {
            Err(Error::checkpoint(
                &optim_path,
                format!("the Adam state is missing; {advice}"),
            ))
        };
        match optimizer {
            Ok(record) => trainer.optimizer = trainer.optimizer.load_record(record),
            Err(_) if reset_optimizer => {}
            Err(e) => return Err(e),
        }
        let sched_path = run.file("scheduler.bpk");
        let scheduler = if sched_path.is_file() {
            recorded(&sched_path, &run.state.scheduler).and_then(|()| {
                LrSchedulerRecord::from_bytes(read_bytes(&sched_path)?).map_err(|e| {
                    Error::checkpoint(
                        &sched_path,
                        format!("unreadable scheduler state ({e}); {advice}"),
                    )
                })
            })
        } else {
            Err(Error::checkpoint(
                &sched_path,
                format!("the learning-rate scheduler state is missing; {advice}"),
            ))
        };
        match scheduler {
            Ok(record) => trainer.scheduler = trainer.scheduler.load_record(record),
            Err(_) if reset_optimizer => {
                for _ in 0..trainer.iteration {
                    trainer.scheduler.step();
                }
            }
            Err(e) => return Err(e),
        }
        Ok(trainer)
    }

    /// Makes this trainer one rank of a data-parallel job: every rank must run the same
    /// config from the same state, and each step then computes this rank's slice of the
    /// batch and sums the gradients over the ranks ([`collective`]). Only rank 0 validates;
    /// its losses are sent to the others, so that every rank keeps the same best parameters.
    /// Observers (logs, metrics, checkpoints) are the caller's business: rank 0's alone.
    pub fn with_ranks(mut self, ranks: Box<dyn Collective>) -> Self {
        if let Some(threads) = self.job_layout {
            let per_rank = (threads / ranks.size()).max(1);
            self.shard_threads = data_parallel::ShardThreads::laid_out_for(per_rank);
        }
        self.ranks = (ranks.size() > 1).then_some(ranks);
        self
    }

    /// This process's rank in its job (0 in a run of one process).
    pub fn rank(&self) -> usize {
        self.ranks.as_ref().map_or(0, |r| r.rank())
    }

    /// What the last step's gradients cost (compute, and the sum over the ranks).
    pub fn last_step_times(&self) -> StepTimes {
        self.last_times
    }

    pub fn config(&self) -> &RunConfig {
        &self.config
    }

    pub fn problem(&self) -> &dyn Problem {
        self.problem.as_ref()
    }

    /// Iterations completed.
    pub fn iteration(&self) -> usize {
        self.iteration
    }

    /// The number of samples in the current training batch (none drawn before the first step).
    pub fn batch_size(&self) -> Option<usize> {
        self.batch.as_ref().map(|(_, x)| x.dims()[0])
    }

    /// The best validation loss so far.
    pub fn best_val(&self) -> f64 {
        self.best_val
    }

    /// The parameters being trained, on the plain device.
    pub fn model(&self) -> ValueFn {
        self.model.valid()
    }

    /// The best validated parameters, on the plain device.
    pub fn best_model(&self) -> &ValueFn {
        &self.best
    }

    /// Marks where the parameters came from (recorded in `state.json`).
    pub fn set_origin(&mut self, origin: impl Into<String>) {
        self.origin = origin.into();
    }

    /// The multipliers in force at iteration `iteration` (1-based): the config's, or in a
    /// certify round its raised ones.
    pub fn multipliers_at(&self, iteration: usize) -> Multipliers {
        self.certify_multipliers(iteration)
            .unwrap_or_else(|| self.config.multipliers_at(iteration))
    }

    /// Runs until the configured number of iterations and through the certify phase,
    /// reporting to `observers`.
    pub fn run(&mut self, observers: &mut [Box<dyn Observer>]) -> Result<()> {
        self.run_until(observers, &Interrupt::new())
    }

    /// [`Trainer::run`], looking at `interrupt` after each iteration: once it is raised, the
    /// observers' [`Observer::on_interrupt`] run (the checkpointer commits a checkpoint) and
    /// the result is [`Error::Interrupted`].
    pub fn run_until(
        &mut self,
        observers: &mut [Box<dyn Observer>],
        interrupt: &Interrupt,
    ) -> Result<()> {
        self.train_to(self.config.train.iters, observers, interrupt)?;
        self.certify_phase(observers, interrupt)?;
        for obs in observers.iter_mut() {
            obs.on_finish(self)?;
        }
        Ok(())
    }

    /// Steps until iteration `end`, looking at `interrupt` after each iteration but the last.
    fn train_to(
        &mut self,
        end: usize,
        observers: &mut [Box<dyn Observer>],
        interrupt: &Interrupt,
    ) -> Result<()> {
        while self.iteration < end {
            let report = self.step()?;
            for obs in observers.iter_mut() {
                obs.on_iteration(self, &report)?;
            }
            if self.iteration < end && self.any_rank(interrupt.is_raised()) {
                for obs in observers.iter_mut() {
                    obs.on_interrupt(self)?;
                }
                return Err(Error::Interrupted {
                    iteration: self.iteration,
                    message: "stopped by a signal".into(),
                });
            }
        }
        Ok(())
    }

    /// One training iteration: rollout, loss, backward, Adam step; then validation, the decay
    /// reset and the batch redraw as the schedule says.
    pub fn step(&mut self) -> Result<IterationReport> {
        let itr = self.iteration + 1;
        let t = self.config.train.clone();
        let multipliers = self.multipliers_at(itr);
        if t.switch.as_ref().is_some_and(|s| s.iter == itr) {
            // The loss changes scale with the multipliers: earlier bests are not comparable.
            self.best_val = f64::INFINITY;
        }
        self.problem.set_multipliers(multipliers);

        let index = batch_index(itr, t.sample_freq);
        let size = t.batch_size_at(itr);
        if self
            .batch
            .as_ref()
            .is_none_or(|(i, x)| *i != index || x.dims()[0] != size)
        {
            let x = training_batch(self.problem.as_ref(), size, t.seed, index, &self.device);
            self.batch = Some((index, x));
        }
        let x = self.batch.as_ref().expect("batch drawn").1.clone();
        let x = self.with_hard_starts(itr, x);

        // The schedule steps in the refinement phase too, so that its state stays that of
        // the iteration (checkpoints, resume); the phase's fixed rate replaces its value, and
        // without one the phase keeps the rate the schedule gave its first iteration.
        let scheduled = self.scheduler.step();
        let lr = match t.refine_at(itr) {
            Some(r) => match r.lr {
                Some(fixed) => ModuleLearningRate::from(fixed),
                None => {
                    let mut first = schedule(&t)?;
                    (1..r.iter).for_each(|_| drop(first.step()));
                    first.step()
                }
            },
            None => scheduled,
        };
        let lr = self.certify_lr(itr).map_or(lr, ModuleLearningRate::from);
        let end = self.phase_end(itr);
        let (train, grads, times) = data_parallel::loss_gradients(
            &self.model,
            self.problem.as_ref(),
            x,
            RolloutOptions::new(self.certify_nt(itr).unwrap_or(t.nt), Mode::Train),
            &multipliers,
            &mut self.shard_threads,
            self.ranks.as_deref(),
        );
        self.last_times = times;
        if !train.loss.is_finite() {
            return Err(Error::Diverged {
                iteration: itr,
                what: "the training loss".into(),
                value: train.loss,
                kept: NOTHING_WRITTEN.into(),
            });
        }
        self.model = self.optimizer.step(lr.clone(), self.model.clone(), grads);
        self.iteration = itr;

        let mut val = None;
        let mut new_best = false;
        if itr.is_multiple_of(t.val_freq) || itr == end {
            self.check_ranks_agree(itr)?;
            let summary = self.validate_on_rank_0(t.nt_val);
            self.last_val = Some((itr, summary.loss));
            if !summary.loss.is_finite() {
                return Err(Error::Diverged {
                    iteration: itr,
                    what: "the validation loss".into(),
                    value: summary.loss,
                    kept: NOTHING_WRITTEN.into(),
                });
            }
            if summary.loss < self.best_val {
                self.best_val = summary.loss;
                self.best_iteration = itr;
                self.best = self.model.valid();
                new_best = true;
            }
            val = Some(summary);
        }
        if t.reset_to_best
            && t.refine_at(itr).is_none()
            && itr.is_multiple_of(t.lr_freq)
            && itr < t.iters
            && self.best_val.is_finite()
        {
            self.model = self.best.clone().train().fork(&self.device);
        }
        Ok(IterationReport {
            iteration: itr,
            iters: end,
            lr: lr.base(),
            elapsed_s: self.started.elapsed().as_secs_f64(),
            train,
            val,
            new_best,
        })
    }

    /// The validation columns of the current parameters: `nt` steps, evaluation mode.
    pub fn validate(&self, nt: usize) -> CostSummary {
        let model = self.model.valid();
        let multipliers = self.problem.multipliers();
        let out = rollout(
            &model,
            self.problem.as_ref(),
            self.val_set.clone(),
            RolloutOptions::new(nt, Mode::Eval),
        );
        out.costs.summary(&multipliers)
    }

    /// [`Trainer::validate`] on rank 0, its columns sent to the other ranks of a job.
    fn validate_on_rank_0(&self, nt: usize) -> CostSummary {
        let Some(ranks) = self.ranks.as_deref() else {
            return self.validate(nt);
        };
        let mine = (ranks.rank() == 0).then(|| self.validate(nt));
        data_parallel::broadcast_summary(ranks, mine.as_ref())
    }

    /// Fails on every rank if some rank's parameters are not bit for bit rank 0's: the ranks
    /// apply the same summed gradients, so they differ only where their arithmetic does (nodes
    /// of different CPU kinds, say), and training on would silently mix different models.
    fn check_ranks_agree(&self, itr: usize) -> Result<()> {
        let Some(ranks) = self.ranks.as_deref() else {
            return Ok(());
        };
        // FNV-1a over the parameters' bits, sent as two exact 32-bit halves.
        let mut hash = 0xcbf2_9ce4_8422_2325u64;
        for p in self.model.valid().params() {
            for v in crate::tensor_io::values(p.val()) {
                hash = (hash ^ u64::from(v.to_bits())).wrapping_mul(0x100_0000_01b3);
            }
        }
        let halves = [(hash >> 32) as f64, (hash & 0xffff_ffff) as f64];
        let all = collective::gather_f64(ranks, &halves);
        let differ = all.iter().filter(|h| **h != all[0]).count();
        if differ > 0 {
            return Err(Error::Diverged {
                iteration: itr,
                what: "the number of ranks whose parameters differ from rank 0's".into(),
                value: differ as f64,
                kept: NOTHING_WRITTEN.into(),
            });
        }
        Ok(())
    }

    /// Whether `flag` holds on any rank of the job (this process's `flag` alone).
    fn any_rank(&self, flag: bool) -> bool {
        match self.ranks.as_deref() {
            Some(ranks) => collective::any(ranks, flag),
            None => flag,
        }
    }

    /// Refuses to checkpoint parameters that are not finite, or whose validation loss is not
    /// (the training loss of the iteration was finite, or [`Trainer::step`] would have failed).
    fn check_finite(&self) -> Result<()> {
        let diverged = |what: String, value: f64| Error::Diverged {
            iteration: self.iteration,
            what,
            value,
            kept: NOTHING_WRITTEN.into(),
        };
        for (which, model) in [("trained", &self.model.valid()), ("best", &self.best)] {
            let bad = non_finite_parameters(model);
            if bad > 0 {
                return Err(diverged(
                    format!("the number of non-finite {which} parameters"),
                    bad as f64,
                ));
            }
        }
        let val = match self.last_val {
            Some((itr, loss)) if itr == self.iteration => loss,
            _ => self.validate(self.config.train.nt_val).loss,
        };
        if !val.is_finite() {
            return Err(diverged("the validation loss".into(), val));
        }
        Ok(())
    }

    /// Writes a checkpoint of the whole training state to the run directory `dir`, after
    /// checking that the parameters and their validation loss are finite.
    pub fn save_checkpoint(&self, dir: &Path) -> Result<()> {
        self.check_finite()?;
        create_dir(dir)?;
        let name = checkpoint_name(self.iteration);
        let folder = dir.join(&name);
        checkpoint::create_run_folder(&folder)?;
        save_model(&self.model.valid(), &folder.join("model.bpk"))?;
        save_model(&self.best, &folder.join("best.bpk"))?;
        if let Some(kept) = &self.schedule_best {
            save_model(kept, &folder.join(checkpoint::SCHEDULE_BEST))?;
        }
        pause_for_tests(dir, self.iteration);
        let path = folder.join("optimizer.bpk");
        let bytes = self
            .optimizer
            .to_record()
            .into_bytes()
            .map_err(|e| Error::checkpoint(&path, e))?;
        write_atomic(&path, &bytes)?;
        let optimizer = StateId::of(&bytes, self.iteration);
        let path = folder.join("scheduler.bpk");
        let bytes = self
            .scheduler
            .to_record()
            .into_bytes()
            .map_err(|e| Error::checkpoint(&path, e))?;
        write_atomic(&path, &bytes)?;
        let scheduler = StateId::of(&bytes, self.iteration);
        commit_state(
            dir,
            &RunState {
                format: checkpoint::FORMAT,
                iteration: self.iteration,
                checkpoint: name,
                best_val: self.best_val.is_finite().then_some(self.best_val),
                best_iteration: self.best_iteration,
                origin: self.origin.clone(),
                optimizer: Some(optimizer),
                scheduler: Some(scheduler),
                certify: self.certify.clone(),
                layout_threads: Some(
                    self.shard_threads.layout() * self.ranks.as_ref().map_or(1, |r| r.size()),
                ),
            },
        )?;
        // A checkpoint of the same iteration written while the schedule's parameters were
        // kept (the round's end, before its certificate) left their copy in this folder; the
        // committed state no longer reads it.
        if self.schedule_best.is_none() {
            let stale = folder.join(checkpoint::SCHEDULE_BEST);
            if stale.exists() {
                std::fs::remove_file(&stale).map_err(|e| Error::io(&stale, e))?;
            }
        }
        Ok(())
    }
}

/// The step-decayed learning-rate schedule of `[train]`, before its first step.
fn schedule(t: &crate::config::TrainSection) -> Result<ModuleLrScheduler> {
    StepLrSchedulerConfig::new(t.lr, t.lr_freq)
        .with_gamma(t.lr_decay)
        .init()
        .map_err(Error::Invalid)
}

/// The warning a process that trains prints first when [`PAUSE_IN_CHECKPOINT_ENV`] is set, so
/// that a test hook left in a user's environment never stalls a training silently.
pub fn test_hook_warning() -> Option<String> {
    let value = std::env::var_os(PAUSE_IN_CHECKPOINT_ENV)?;
    Some(format!(
        "warning: {PAUSE_IN_CHECKPOINT_ENV}={} is set: this is a test hook; the checkpoint of \
         that iteration will stop half-written for 600 s and leave `{PAUSE_MARKER}` in the run \
         directory (unset it to train normally)",
        value.to_string_lossy()
    ))
}

/// The test-only pause of [`PAUSE_IN_CHECKPOINT_ENV`].
fn pause_for_tests(dir: &Path, iteration: usize) {
    let wanted = std::env::var(PAUSE_IN_CHECKPOINT_ENV).ok();
    if wanted.and_then(|v| v.trim().parse::<usize>().ok()) == Some(iteration) {
        eprintln!(
            "warning: {PAUSE_IN_CHECKPOINT_ENV}: pausing inside the checkpoint of iteration \
             {iteration} for 600 s (a test hook)"
        );
        let _ = std::fs::write(dir.join(PAUSE_MARKER), checkpoint_name(iteration));
        std::thread::sleep(std::time::Duration::from_secs(600));
    }
}

/// Φ with its linear term b set for `[model] init = "straight"` ([`ModelInit::Straight`]): the
/// feedback −R⁻¹∇ₓΦ of the initialised Φ plus bₓ = R (x₀ − y) starts as the straight line from
/// x₀ to y over [0, 1]; b_t = ½ (x₀ − y)ᵀ R (x₀ − y) = H(bₓ) makes that line's HJB residual 0
/// where Q = W = 0. Only for ż = u (checked at x₀: no drift, B = I), where that line is a
/// control.
///
/// # Errors
/// [`Error::ConfigKey`] naming `model.init` for any other dynamics.
pub fn straight_line_start(model: ValueFn, problem: &dyn Problem) -> Result<ValueFn> {
    let sys = problem.system();
    let d = problem.state_dim();
    let x0 = problem.initial_state();
    let y = problem.target();
    let refuse = || Error::ConfigKey {
        path: "config".into(),
        key: "model.init".into(),
        message: format!(
            "`straight` needs point agents (ż = u: no drift and B = I), which problem `{}` \
                 does not have; allowed: `reference` (the default) or `straight`",
            problem.name()
        ),
    };
    if sys.control_dim() != d {
        return Err(refuse());
    }
    let mut drift = vec![0.0f32; d];
    sys.drift_host(0.0, x0, &mut drift);
    if drift.iter().any(|&v| v != 0.0) {
        return Err(refuse());
    }
    let mut u = vec![0.0f32; d];
    let mut moved = vec![0.0f32; d];
    for k in 0..d {
        u[k] = 1.0;
        moved.iter_mut().for_each(|v| *v = 0.0);
        sys.add_input_host(0.0, x0, &u, &mut moved);
        u[k] = 0.0;
        if moved
            .iter()
            .enumerate()
            .any(|(j, &v)| v != if j == k { 1.0 } else { 0.0 })
        {
            return Err(refuse());
        }
    }
    let weights = sys.control_weights();
    let mut b = vec![0.0f32; d + 1];
    let mut h = 0.0f64;
    for k in 0..d {
        let gap = (x0[k] - y[k]) as f64;
        let r = weights.get(k).copied().unwrap_or(1.0) as f64;
        b[k] = (r * gap) as f32;
        h += 0.5 * r * gap * gap;
    }
    b[d] = h as f32;
    Ok(model.with_linear_term(&b))
}

#[cfg(test)]
mod tests;
