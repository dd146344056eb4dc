//! What hangs off the training loop: log lines, the metrics file, the progress bar and the
//! checkpoints, each an observer that acts on its own frequency.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;

use super::Trainer;
use super::certify::CertifyReport;
use super::checkpoint::write_atomic;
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

    /// Called when a signal asks training to stop, after the iteration's `on_iteration`.
    fn on_interrupt(&mut self, trainer: &Trainer) -> Result<()> {
        let _ = trainer;
        Ok(())
    }

    /// Called after each certificate of the certify phase, its state already updated (the
    /// next round, or the phase's end).
    fn on_certify(&mut self, trainer: &Trainer, report: &CertifyReport) -> Result<()> {
        let _ = (trainer, report);
        Ok(())
    }

    /// Called once when training ends normally.
    fn on_finish(&mut self, trainer: &Trainer) -> Result<()> {
        let _ = trainer;
        Ok(())
    }
}

/// Prints a log line every `freq` iterations (and on validation iterations), through the
/// progress bar when there is one so the two do not tear each other.
///
/// When stdout is a pipe whose reader has gone (`train … | head -2`), the log stops, a note
/// says so on stderr, and training goes on: `metrics.jsonl` still has every logged row.
pub struct ConsoleLog {
    freq: usize,
    bar: Option<ProgressBar>,
    header_done: bool,
    stdout_closed: bool,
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
            stdout_closed: false,
        }
    }

    fn print(&mut self, line: &str) -> Result<()> {
        match &self.bar {
            Some(bar) => bar.println(line),
            None if self.stdout_closed => {}
            None => match crate::stdout::line(line) {
                Ok(()) => {}
                Err(e) if crate::stdout::is_closed(&e) => {
                    self.stdout_closed = true;
                    eprintln!(
                        "stdout was closed; training goes on without the log on stdout \
                         (metrics.jsonl has every logged row)"
                    );
                }
                // A full disk or device (`train > /dev/full`): the log is a copy of
                // metrics.jsonl, so losing it must not stop the run half-made.
                Err(e) => {
                    self.stdout_closed = true;
                    eprintln!(
                        "{e}; training goes on without the log on stdout (metrics.jsonl has \
                         every logged row)"
                    );
                }
            },
        }
        Ok(())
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
                self.print(LOG_HEADER)?;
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
            self.print(&line)?;
        }
        Ok(())
    }

    fn on_certify(&mut self, _trainer: &Trainer, report: &CertifyReport) -> Result<()> {
        if let (Some(bar), Some(next)) = (&self.bar, &report.next) {
            bar.set_length((report.iteration + next.iters) as u64);
        }
        self.print(&report.line())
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
    /// The iteration and round of the last `certify` row kept on resume: a run stopped after
    /// logging it and before committing its checkpoint certifies that iteration again, and the
    /// row is not written twice.
    last_certify: Option<(u64, u64)>,
}

impl MetricsFile {
    /// Opens (appending) `dir/metrics.jsonl`.
    pub fn open(dir: &Path, freq: usize) -> Result<Self> {
        let path = dir.join("metrics.jsonl");
        Self::append(path, freq)
    }

    /// Opens `dir/metrics.jsonl` for a run resumed at `iteration`: the rows after it (logged
    /// by the process that was stopped after its last checkpoint, and about to be logged again)
    /// and any torn last line are cut first, so the file stays one row per iteration, in order.
    pub fn resume(dir: &Path, freq: usize, iteration: usize) -> Result<Self> {
        let path = dir.join("metrics.jsonl");
        if path.is_file() {
            let text = std::fs::read_to_string(&path).map_err(|e| Error::io(&path, e))?;
            let kept = metrics_up_to(&text, iteration);
            if kept.len() != text.len() {
                write_atomic(&path, kept.as_bytes())?;
            }
            let mut file = Self::append(path, freq)?;
            file.last_certify = kept.lines().rev().find_map(|line| {
                let row = serde_json::from_str::<serde_json::Value>(line).ok()?;
                (row.get("kind")?.as_str()? == "certify")
                    .then(|| Some((row.get("iteration")?.as_u64()?, row.get("round")?.as_u64()?)))
                    .flatten()
            });
            return Ok(file);
        }
        Self::append(path, freq)
    }

    fn append(path: PathBuf, freq: usize) -> Result<Self> {
        use std::os::unix::fs::OpenOptionsExt;
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .custom_flags(libc::O_NOFOLLOW)
            .open(&path)
            .map_err(|e| Error::io(&path, e))?;
        Ok(MetricsFile {
            path,
            out: BufWriter::new(file),
            freq,
            last_certify: None,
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

    fn on_certify(&mut self, _trainer: &Trainer, report: &CertifyReport) -> Result<()> {
        if self.last_certify == Some((report.iteration as u64, report.round as u64)) {
            return Ok(());
        }
        let line = serde_json::to_string(report).expect("report serialises");
        writeln!(self.out, "{line}")
            .and_then(|_| self.out.flush())
            .map_err(|e| Error::io(&self.path, e))
    }
}

/// The complete rows of a `metrics.jsonl` text up to iteration `iteration`, in their order.
pub fn metrics_up_to(text: &str, iteration: usize) -> String {
    let mut kept = String::with_capacity(text.len());
    for line in text.split_inclusive('\n') {
        if !line.ends_with('\n') {
            break; // torn by a kill in the middle of a write
        }
        let row: Option<usize> = serde_json::from_str::<serde_json::Value>(line)
            .ok()
            .and_then(|v| v.get("iteration")?.as_u64())
            .and_then(|i| usize::try_from(i).ok());
        match row {
            Some(i) if i <= iteration => kept.push_str(line),
            _ => break,
        }
    }
    kept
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

    /// The certificate's decision (a round begun, or the phase's end) is committed with the
    /// parameters it was made for, so a resumed run goes on from it.
    fn on_certify(&mut self, trainer: &Trainer, _report: &CertifyReport) -> Result<()> {
        trainer.save_checkpoint(&self.dir)
    }

    fn on_interrupt(&mut self, trainer: &Trainer) -> Result<()> {
        let done = trainer.iteration().is_multiple_of(self.freq);
        if !done {
            trainer.save_checkpoint(&self.dir)?;
        }
        Ok(())
    }
}
