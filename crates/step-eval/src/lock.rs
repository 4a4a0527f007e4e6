//! One writer per run directory.
//!
//! `step eval` holds an exclusive advisory lock on `RUN/eval.lock` for as long as it
//! runs, so a second `step eval` on the same directory (which would run, and pay for,
//! the same units) refuses at once instead of waiting. The lock is the operating
//! system's (`flock` on Unix, through [`std::fs::File::try_lock`]): it belongs to the
//! open file, so the kernel releases it when the holder exits in any way, a `kill -9`
//! included, and a stale lock file never blocks a later run. The file itself stays and
//! holds the holder's process id, for the message.
//!
//! Readers do not lock: `step report` and `step eval --dry-run` only read the results
//! database, which SQLite keeps consistent while a writer commits.

use std::fs::{File, OpenOptions, TryLockError};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use crate::error::EvalError;

/// Name of the lock file in a run directory.
pub const LOCK_FILE: &str = "eval.lock";

/// The held lock of a run directory; released when dropped (or when the process ends).
#[derive(Debug)]
pub struct RunLock {
    // Held for its lock; the kernel drops the lock with the file.
    _file: File,
    path: PathBuf,
}

impl RunLock {
    /// Takes the lock of `run_dir` (creating the directory and the file), or fails at
    /// once with [`EvalError::RunInUse`] if another process holds it.
    pub fn acquire(run_dir: &Path) -> Result<Self, EvalError> {
        std::fs::create_dir_all(run_dir).map_err(|e| EvalError::io(run_dir, e))?;
        let path = run_dir.join(LOCK_FILE);
        // Not truncated on open: the holder's process id must survive a loser's open.
        let mut file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(|e| EvalError::io(&path, e))?;
        // A FIFO or a device planted as the lock file is refused, not locked or read.
        let meta = file.metadata().map_err(|e| EvalError::io(&path, e))?;
        if !meta.is_file() {
            return Err(EvalError::io(&path, "not a regular file"));
        }
        match file.try_lock() {
            Ok(()) => {}
            Err(TryLockError::WouldBlock) => {
                let mut holder = String::new();
                // A process id is a few digits: read no more than that.
                let _ = (&mut file).take(64).read_to_string(&mut holder);
                let holder = holder.trim();
                return Err(EvalError::RunInUse {
                    run: run_dir.display().to_string(),
                    holder: if holder.is_empty() {
                        "another process".to_string()
                    } else {
                        format!("process {holder}")
                    },
                });
            }
            Err(TryLockError::Error(e)) => return Err(EvalError::io(&path, e)),
        }
        let pid = std::process::id().to_string();
        file.set_len(0)
            .and_then(|()| file.seek(SeekFrom::Start(0)))
            .and_then(|_| file.write_all(pid.as_bytes()))
            .and_then(|()| file.flush())
            .map_err(|e| EvalError::io(&path, e))?;
        Ok(RunLock { _file: file, path })
    }

    /// The lock file.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
    use super::*;

    #[test]
    fn a_second_lock_on_the_same_run_is_refused_until_the_first_is_dropped() {
        let tmp = tempfile::tempdir().unwrap();
        let run = tmp.path().join("run");
        let first = RunLock::acquire(&run).unwrap();
        let text = std::fs::read_to_string(first.path()).unwrap();
        assert_eq!(text, std::process::id().to_string());
        // flock locks belong to the open file, so a second open in the same process
        // conflicts too.
        let err = RunLock::acquire(&run).unwrap_err().to_string();
        assert!(err.contains("in use"), "{err}");
        assert!(
            err.contains(&format!("process {}", std::process::id())),
            "{err}"
        );
        drop(first);
        let again = RunLock::acquire(&run).unwrap();
        drop(again);
    }
}
