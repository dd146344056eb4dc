//! What hangs off the training loop: log lines, the metrics file, the progress bar and the
//! checkpoints, each an observer that acts on its own frequency.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;

use super::Trainer;
use crate::error::{Error, Result};
use crate::rollout::CostSummary;

/// What happened in one training iteration.
#[derive(Debug, Clone, Serialize)]
pub struct IterationReport {
    pub iteration: usize,
    pub iters: usize,
    pub lr: f64,
    /// Seconds since this process started training.
    pub elapsed_s: f64,
    pub train: CostSummary,
    /// Present on validation iterations.
    pub val: Option<CostSummary>,
    /// The validation loss is the best so far.
    pub new_best: bool,
}

/// Something that watches training.
pub trait Observer {
    /// Called after every iteration.
    fn on_iteration(&mut self, trainer: &Trainer, report: &IterationReport) -> Result<()>;

    /// Called once when training ends normally.
    fn on_finish(&mut self, trainer: &Trainer) -> Result<()> {
        let _ = trainer;
        Ok(())
    }
}

/// Prints a log line every `freq` iterations (and on validation iterations), through the
/// progress bar when there is one so the two do not tear each other.
pub struct ConsoleLog {
    freq: usize,
    bar: Option<ProgressBar>,
    header_done: bool,
}

impl ConsoleLog {
    /// Logs every `freq` iterations; shows a progress bar when stderr is a terminal.
    pub fn new(freq: usize, iters: usize, start: usize, progress: bool) -> Self {
        let bar = progress.then(|| {
            let bar = ProgressBar::new(iters as u64);
            bar.set_style(
                ProgressStyle::with_template(
                    "{bar:40} {pos}/{len} iters  {elapsed} < {eta}  {msg}",
                )
                .expect("valid template"),
            );
            bar.set_position(start as u64);
            bar
        });
        ConsoleLog {
            freq,
            bar,
            header_done: false,
        }
    }

    fn print(&self, line: &str) {
        match &self.bar {
            Some(bar) => bar.println(line),
            None => println!("{line}"),
        }
    }
}

/// The log line's header.
pub const LOG_HEADER: &str = "   iter       lr     time      loss         l         G       HJt     HJfin    HJgrad         Q         W |  val loss     val l     val G  val l+G";

impl Observer for ConsoleLog {
    fn on_iteration(&mut self, _trainer: &Trainer, r: &IterationReport) -> Result<()> {
        if let Some(bar) = &self.bar {
            bar.set_position(r.iteration as u64);
            bar.set_message(format!("loss {:.3}", r.train.loss));
        }
        if r.iteration.is_multiple_of(self.freq) || r.val.is_some() || r.iteration == r.iters {
            if !self.header_done {
                self.print(LOG_HEADER);
                self.header_done = true;
            }
            let t = &r.train;
            let mut line = format!(
                "{:7} {:8.1e} {:8.1} {:9.3e} {:9.3e} {:9.3e} {:9.3e} {:9.3e} {:9.3e} {:9.3e} {:9.3e}",
                r.iteration,
                r.lr,
                r.elapsed_s,
                t.loss,
                t.l,
                t.g,
                t.hjt,
                t.hjfin,
                t.hjgrad,
                t.q,
                t.w
            );
            if let Some(v) = &r.val {
                line.push_str(&format!(
                    " | {:9.3e} {:9.3e} {:9.3e} {:8.3}{}",
                    v.loss,
                    v.l,
                    v.g,
                    v.l_plus_g,
                    if r.new_best { " *" } else { "" }
                ));
            }
            self.print(&line);
        }
        Ok(())
    }

    fn on_finish(&mut self, _trainer: &Trainer) -> Result<()> {
        if let Some(bar) = &self.bar {
            bar.finish_and_clear();
        }
        Ok(())
    }
}

/// Appends one JSON object per logged or validated iteration to `metrics.jsonl`.
pub struct MetricsFile {
    path: PathBuf,
    out: BufWriter<File>,
    freq: usize,
}

impl MetricsFile {
    /// Opens (appending) `dir/metrics.jsonl`.
    pub fn open(dir: &Path, freq: usize) -> Result<Self> {
        let path = dir.join("metrics.jsonl");
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .map_err(|e| Error::io(&path, e))?;
        Ok(MetricsFile {
            path,
            out: BufWriter::new(file),
            freq,
        })
    }
}

impl Observer for MetricsFile {
    fn on_iteration(&mut self, _trainer: &Trainer, r: &IterationReport) -> Result<()> {
        if r.iteration.is_multiple_of(self.freq) || r.val.is_some() || r.iteration == r.iters {
            let line = serde_json::to_string(r).expect("report serialises");
            writeln!(self.out, "{line}")
                .and_then(|_| self.out.flush())
                .map_err(|e| Error::io(&self.path, e))?;
        }
        Ok(())
    }
}

/// Writes a checkpoint every `freq` iterations and at the end.
pub struct Checkpointer {
    pub dir: PathBuf,
    pub freq: usize,
}

impl Observer for Checkpointer {
    fn on_iteration(&mut self, trainer: &Trainer, r: &IterationReport) -> Result<()> {
        if r.iteration.is_multiple_of(self.freq) || r.iteration == r.iters {
            trainer.save_checkpoint(&self.dir)?;
        }
        Ok(())
    }
}
