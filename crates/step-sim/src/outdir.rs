//! # Output that an interrupted command leaves out of the way
//!
//! A command that writes a directory (`step dataset generate`, `step demo`, the plots and
//! storyboards of `step report`) builds it in a hidden sibling,
//! `PARENT/.NAME.partial-PID`, and renames it into place only when it is complete. A run
//! killed at any moment — `kill -9` included — therefore leaves either the previous
//! complete output or the new one at `PARENT/NAME`, never half of one, and the next run
//! is never refused because of it.
//!
//! What a killed run does leave is its hidden sibling. Each sibling holds a marker file,
//! [`MARKER`], locked (an OS advisory lock, like `step eval`'s run lock) for as long as
//! its writer lives; the kernel drops the lock when the writer dies. The next
//! [`Staged::begin`] on the same `NAME` removes every sibling whose marker it can lock (its
//! writer is gone) and leaves the others (another writer is at work).
//!
//! Replacing a directory takes two renames (the old output aside to `.NAME.old-PID`, the
//! new one in); a run killed between them leaves no `NAME` but a complete `.NAME.old-PID`,
//! which the next [`Staged::begin`] puts back before it decides anything.
//!
//! Single files (`report.md`, `report.json`, `report.html`) are written the same way by
//! [`write_file`]: into `.NAME.partial-PID`, then renamed over the old file, so a reader
//! sees the old bytes or the new ones.

use std::fs::{File, OpenOptions, TryLockError};
use std::io::Write;
use std::path::{Path, PathBuf};

/// The marker file in a directory under construction; locked while its writer lives.
pub const MARKER: &str = ".step-partial";

/// Why an output directory could not be prepared or put in place.
#[derive(Debug, thiserror::Error)]
pub enum OutDirError {
    /// A file or directory that cannot be read, written or renamed.
    #[error("{file}: {message}")]
    Io {
        /// The file or directory.
        file: String,
        /// What happened.
        message: String,
    },
    /// The destination exists and is not an output this command may replace.
    #[error("{dir}: {reason}; refusing to replace it")]
    NotReplaceable {
        /// The destination.
        dir: String,
        /// Why it is not ours.
        reason: String,
    },
}

fn io(file: &Path, e: impl std::fmt::Display) -> OutDirError {
    OutDirError::Io {
        file: file.display().to_string(),
        message: e.to_string(),
    }
}

/// The destination as an absolute parent and a file name: `.` and `..`, a trailing
/// slash and a symlinked destination (its target is replaced, not the link) all work.
fn split(dest: &Path) -> Result<(PathBuf, String), OutDirError> {
    let resolved = if dest.exists() {
        std::fs::canonicalize(dest).map_err(|e| io(dest, e))?
    } else {
        let name = dest
            .file_name()
            .ok_or_else(|| io(dest, "not a name a directory can have"))?;
        let parent = match dest.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        std::fs::create_dir_all(&parent).map_err(|e| io(&parent, e))?;
        std::fs::canonicalize(&parent)
            .map_err(|e| io(&parent, e))?
            .join(name)
    };
    let name = resolved
        .file_name()
        .and_then(|n| n.to_str())
        .ok_or_else(|| io(dest, "not a name a directory can have (or not UTF-8)"))?
        .to_string();
    let parent = resolved
        .parent()
        .ok_or_else(|| io(dest, "the file system root cannot be replaced"))?
        .to_path_buf();
    Ok((parent, name))
}

fn partial_prefix(name: &str) -> String {
    format!(".{name}.partial-")
}

fn old_prefix(name: &str) -> String {
    format!(".{name}.old-")
}

/// Is the writer of this partial directory gone? Its marker can be locked, or it never
/// got one (it died between making the directory and the marker).
fn abandoned(dir: &Path) -> bool {
    let marker = dir.join(MARKER);
    match OpenOptions::new().read(true).write(true).open(&marker) {
        Ok(f) => match f.try_lock() {
            Ok(()) => true,
            Err(TryLockError::WouldBlock) => false,
            Err(TryLockError::Error(_)) => false,
        },
        Err(e) => e.kind() == std::io::ErrorKind::NotFound,
    }
}

/// Removes what killed writers of `parent/name` left behind, and puts back a previous
/// output a writer had moved aside just before it died.
fn clean_up(parent: &Path, name: &str) -> Result<(), OutDirError> {
    let dest = parent.join(name);
    let partial = partial_prefix(name);
    let old = old_prefix(name);
    let mut entries: Vec<(String, PathBuf)> = std::fs::read_dir(parent)
        .map_err(|e| io(parent, e))?
        .filter_map(Result::ok)
        .filter_map(|e| Some((e.file_name().to_str()?.to_string(), e.path())))
        .filter(|(n, _)| n.starts_with(&partial) || n.starts_with(&old))
        .collect();
    entries.sort();
    for (n, path) in entries {
        if n.starts_with(&old) {
            if !dest.exists() {
                std::fs::rename(&path, &dest).map_err(|e| io(&path, e))?;
            } else {
                remove(&path)?;
            }
        } else if abandoned(&path) {
            remove(&path)?;
        }
    }
    Ok(())
}

fn remove(path: &Path) -> Result<(), OutDirError> {
    let r = if path.is_dir() {
        std::fs::remove_dir_all(path)
    } else {
        std::fs::remove_file(path)
    };
    match r {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(io(path, e)),
        _ => Ok(()),
    }
}

/// A directory under construction: write into [`Staged::path`], then
/// [`Staged::commit`]. Dropped without a commit (an error on the way), it is removed.
#[derive(Debug)]
pub struct Staged {
    dest: PathBuf,
    staging: PathBuf,
    marker: Option<File>,
}

impl Staged {
    /// Starts building the directory `dest`. Cleans up after killed writers first; then,
    /// if `dest` exists, it must be a directory that is empty or that `replaceable`
    /// accepts (`Err(reason)` refuses, with the reason in the error). Nothing at `dest`
    /// changes until [`Staged::commit`].
    pub fn begin(
        dest: &Path,
        replaceable: impl Fn(&Path) -> Result<(), String>,
    ) -> Result<Staged, OutDirError> {
        let (parent, name) = split(dest)?;
        clean_up(&parent, &name)?;
        let dest = parent.join(&name);
        if dest.exists() {
            if !dest.is_dir() {
                return Err(OutDirError::NotReplaceable {
                    dir: dest.display().to_string(),
                    reason: "not a directory".into(),
                });
            }
            let empty = std::fs::read_dir(&dest)
                .map_err(|e| io(&dest, e))?
                .next()
                .is_none();
            if !empty {
                replaceable(&dest).map_err(|reason| OutDirError::NotReplaceable {
                    dir: dest.display().to_string(),
                    reason,
                })?;
            }
        }
        let staging = parent.join(format!("{}{}", partial_prefix(&name), std::process::id()));
        // A sibling of our own pid is a previous life of this process id: gone.
        remove(&staging)?;
        std::fs::create_dir(&staging).map_err(|e| io(&staging, e))?;
        let mut staged = Staged {
            dest,
            staging,
            marker: None,
        };
        let marker_path = staged.staging.join(MARKER);
        let mut marker = File::create(&marker_path).map_err(|e| io(&marker_path, e))?;
        marker.try_lock().map_err(|e| io(&marker_path, e))?;
        let _ = writeln!(marker, "{}", std::process::id());
        staged.marker = Some(marker);
        Ok(staged)
    }

    /// Where to write.
    pub fn path(&self) -> &Path {
        &self.staging
    }

    /// Where the directory goes.
    pub fn dest(&self) -> &Path {
        &self.dest
    }

    /// Puts the finished directory in place of `dest` (removing the previous output).
    pub fn commit(mut self) -> Result<PathBuf, OutDirError> {
        let marker_path = self.staging.join(MARKER);
        std::fs::remove_file(&marker_path).map_err(|e| io(&marker_path, e))?;
        if self.dest.exists() {
            let (parent, name) = split(&self.dest)?;
            let aside = parent.join(format!("{}{}", old_prefix(&name), std::process::id()));
            remove(&aside)?;
            std::fs::rename(&self.dest, &aside).map_err(|e| io(&self.dest, e))?;
            std::fs::rename(&self.staging, &self.dest).map_err(|e| io(&self.staging, e))?;
            remove(&aside)?;
        } else {
            std::fs::rename(&self.staging, &self.dest).map_err(|e| io(&self.staging, e))?;
        }
        // Committed: nothing left for Drop to remove, and the lock goes with the file.
        self.marker = None;
        Ok(self.dest.clone())
    }
}

impl Drop for Staged {
    fn drop(&mut self) {
        if self.marker.take().is_some() {
            let _ = std::fs::remove_dir_all(&self.staging);
        }
    }
}

/// Writes `bytes` to `path` through a sibling `.NAME.partial-PID` and a rename, so the
/// file holds its old bytes or the new ones, never a part.
pub fn write_file(path: &Path, bytes: impl AsRef<[u8]>) -> Result<(), OutDirError> {
    let name = path
        .file_name()
        .and_then(|n| n.to_str())
        .ok_or_else(|| io(path, "not a file name (or not UTF-8)"))?;
    let tmp = path.with_file_name(format!("{}{}", partial_prefix(name), std::process::id()));
    std::fs::write(&tmp, bytes).map_err(|e| io(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        io(path, e)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    fn ok(_: &Path) -> Result<(), String> {
        Ok(())
    }

    #[test]
    fn nothing_appears_at_the_destination_before_the_commit() {
        let tmp = tempfile::tempdir().unwrap();
        let dest = tmp.path().join("out");
        let s = Staged::begin(&dest, ok).unwrap();
        std::fs::write(s.path().join("a.txt"), "new").unwrap();
        assert!(!dest.exists());
        s.commit().unwrap();
        assert_eq!(names(&dest), ["a.txt"], "the marker does not survive");
        assert_eq!(names(tmp.path()), ["out"], "no sibling is left");
    }

    #[test]
    fn a_commit_replaces_the_previous_output_and_a_drop_keeps_it() {
        let tmp = tempfile::tempdir().unwrap();
        let dest = tmp.path().join("out");
        std::fs::create_dir(&dest).unwrap();
        std::fs::write(dest.join("old.txt"), "old").unwrap();
        let s = Staged::begin(&dest, ok).unwrap();
        std::fs::write(s.path().join("new.txt"), "new").unwrap();
        drop(s);
        assert_eq!(names(&dest), ["old.txt"]);
        assert_eq!(names(tmp.path()), ["out"], "a dropped stage is removed");
        let s = Staged::begin(&dest, ok).unwrap();
        std::fs::write(s.path().join("new.txt"), "new").unwrap();
        s.commit().unwrap();
        assert_eq!(names(&dest), ["new.txt"]);
        assert_eq!(names(tmp.path()), ["out"]);
    }

    #[test]
    fn a_foreign_directory_is_refused_with_the_reason() {
        let tmp = tempfile::tempdir().unwrap();
        std::fs::write(tmp.path().join("x"), "mine").unwrap();
        let e = Staged::begin(tmp.path(), |_| Err("not a dataset".into())).unwrap_err();
        assert!(e.to_string().contains("not a dataset; refusing"), "{e}");
        assert_eq!(names(tmp.path()), ["x"]);
        let file = tmp.path().join("x");
        assert!(matches!(
            Staged::begin(&file, ok),
            Err(OutDirError::NotReplaceable { .. })
        ));
    }

    #[test]
    fn leftovers_of_a_dead_writer_are_removed_and_a_live_one_is_kept() {
        let tmp = tempfile::tempdir().unwrap();
        let dest = tmp.path().join("out");
        // A dead writer: its marker is unlocked. One that died before its marker.
        for (dir, marker) in [(".out.partial-1", true), (".out.partial-2", false)] {
            std::fs::create_dir(tmp.path().join(dir)).unwrap();
            std::fs::write(tmp.path().join(dir).join("half.png"), "x").unwrap();
            if marker {
                std::fs::write(tmp.path().join(dir).join(MARKER), "1").unwrap();
            }
        }
        // A live writer (another stage of this process holds its lock).
        let live = Staged::begin(&tmp.path().join("out2"), ok).unwrap();
        let live_name = live.path().file_name().unwrap().to_owned();
        let live_as_out = tmp.path().join(".out.partial-999999999");
        std::fs::rename(live.path(), &live_as_out).unwrap();
        let s = Staged::begin(&dest, ok).unwrap();
        let left = names(tmp.path());
        assert!(!left.contains(&".out.partial-1".to_string()), "{left:?}");
        assert!(!left.contains(&".out.partial-2".to_string()), "{left:?}");
        assert!(
            left.contains(&".out.partial-999999999".to_string()),
            "{left:?}"
        );
        drop(s);
        std::fs::rename(&live_as_out, tmp.path().join(live_name)).unwrap();
        drop(live);
    }

    #[test]
    fn an_output_moved_aside_by_a_writer_that_died_is_put_back() {
        let tmp = tempfile::tempdir().unwrap();
        let aside = tmp.path().join(".out.old-7");
        std::fs::create_dir(&aside).unwrap();
        std::fs::write(aside.join("done.txt"), "complete").unwrap();
        let dest = tmp.path().join("out");
        let s = Staged::begin(&dest, ok).unwrap();
        assert_eq!(names(&dest), ["done.txt"]);
        drop(s);
        assert_eq!(names(tmp.path()), ["out"]);
    }

    #[test]
    fn dot_and_a_trailing_slash_name_the_directory_itself() {
        let tmp = tempfile::tempdir().unwrap();
        let dest = tmp.path().join("out");
        std::fs::create_dir(&dest).unwrap();
        let s = Staged::begin(&dest.join("."), ok).unwrap();
        assert_eq!(s.dest(), std::fs::canonicalize(&dest).unwrap());
        drop(s);
        let mut slash = dest.as_os_str().to_owned();
        slash.push("/");
        let s = Staged::begin(Path::new(&slash), ok).unwrap();
        assert_eq!(s.dest(), std::fs::canonicalize(&dest).unwrap());
    }

    #[test]
    fn a_file_is_replaced_whole() {
        let tmp = tempfile::tempdir().unwrap();
        let p = tmp.path().join("report.md");
        write_file(&p, "one").unwrap();
        write_file(&p, "two").unwrap();
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "two");
        assert_eq!(names(tmp.path()), ["report.md"]);
    }
}
