//! The exclusive lock of a run directory: one writer at a time.
//!
//! An OS advisory lock (`flock` on Unix, through std's `File::try_lock`) on `DIR/train.lock`,
//! held for as long as the [`RunLock`] lives. The kernel drops it when the process ends in any
//! way, `kill -9` included, so a stale lock file never blocks a later run. The holder writes its
//! pid into the file so that a second writer's error can name it. Readers (`eval`, `plot`,
//! `export`) never take the lock: they read the last committed checkpoint, which the commit
//! protocol of [`super::checkpoint`] keeps whole at every moment.

use std::fs::{File, OpenOptions, TryLockError};
use std::io::{Read, Seek, SeekFrom, Write};
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};

/// The lock file's name inside a run directory.
pub const LOCK_FILE: &str = "train.lock";

/// The held lock of a run directory; dropping it releases the lock.
#[derive(Debug)]
pub struct RunLock {
    _file: File,
    path: PathBuf,
}

impl RunLock {
    /// Takes the lock of the existing directory `dir`, or fails at once with
    /// [`Error::Locked`] naming the process that holds it. A directory that holds a symbolic
    /// link is refused first, and the lock file is never opened through one (`O_NOFOLLOW`).
    pub fn acquire(dir: &Path) -> Result<Self> {
        super::checkpoint::refuse_links(dir)?;
        let path = dir.join(LOCK_FILE);
        let mut file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .custom_flags(libc::O_NOFOLLOW)
            .open(&path)
            .map_err(|e| Error::io(&path, e))?;
        match file.try_lock() {
            Ok(()) => {}
            Err(TryLockError::WouldBlock) => {
                let mut holder = String::new();
                let _ = file.read_to_string(&mut holder);
                let holder = holder.trim();
                return Err(Error::Locked {
                    dir: dir.to_path_buf(),
                    holder: if holder.is_empty() {
                        "its process id is unknown".into()
                    } else {
                        format!("held by process {holder}")
                    },
                });
            }
            Err(TryLockError::Error(e)) => return Err(Error::io(&path, e)),
        }
        let write = |file: &mut File| -> std::io::Result<()> {
            file.set_len(0)?;
            file.seek(SeekFrom::Start(0))?;
            writeln!(file, "{}", std::process::id())?;
            file.sync_all()
        };
        write(&mut file).map_err(|e| Error::io(&path, e))?;
        Ok(RunLock { _file: file, path })
    }

    /// The lock file.
    pub fn path(&self) -> &Path {
        &self.path
    }
}
