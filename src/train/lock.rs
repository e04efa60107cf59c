//! One writer per run folder: an exclusive advisory lock (`flock`) on `RUN/oac2.lock`, held
//! for as long as the [`RunLock`] lives (for the CLI: the whole process).
//!
//! `train`, `resume` and `train --force` take the lock before they read or change anything
//! in the folder; a second writer fails at once with [`TrainError::RunFolderInUse`] naming the
//! holder's process id (which the holder writes into the lock file). The kernel drops the
//! lock when its process ends, however it ends, so a SIGKILLed run never leaves a stale lock:
//! the next writer simply takes it (the old pid left in the file is overwritten). The lock file
//! is never deleted — deleting it while held would let a second process lock a new file of
//! the same name — and it does not count as a run file ([`MetricsWriter::create`] ignores it).
//!
//! Readers (`eval`, `plot`, `export`) take no lock: checkpoints are renamed into place whole,
//! so the newest one is always consistent (see [`super::load_policy`]).
//!
//! [`MetricsWriter::create`]: super::metrics::MetricsWriter::create

use super::TrainError;
use std::fs::{File, OpenOptions, TryLockError};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

/// The lock file's name inside a run folder.
pub const LOCK_FILE: &str = "oac2.lock";

/// The exclusive lock on a run folder; released when dropped (or when the process ends).
#[derive(Debug)]
pub struct RunLock {
    _file: File,
    path: PathBuf,
}

impl RunLock {
    /// Takes the lock of run folder `dir` (which must exist), without waiting: if another
    /// process holds it, [`TrainError::RunFolderInUse`] with that process's id.
    pub fn acquire(dir: &Path) -> Result<RunLock, TrainError> {
        let path = dir.join(LOCK_FILE);
        let io = |source| TrainError::Io {
            path: path.clone(),
            source,
        };
        // Never truncate on open: the holder's pid is in there.
        let mut file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(io)?;
        match file.try_lock() {
            Ok(()) => {}
            Err(TryLockError::WouldBlock) => {
                let mut text = String::new();
                let _ = file.read_to_string(&mut text);
                return Err(TrainError::RunFolderInUse {
                    path: dir.to_path_buf(),
                    pid: text.trim().parse().ok(),
                });
            }
            Err(TryLockError::Error(source)) => return Err(io(source)),
        }
        let pid = format!("{}\n", std::process::id());
        file.set_len(0)
            .and_then(|()| file.seek(SeekFrom::Start(0)).map(|_| ()))
            .and_then(|()| file.write_all(pid.as_bytes()))
            .map_err(io)?;
        Ok(RunLock { _file: file, path })
    }

    /// The lock file.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_lock_on_the_same_folder_fails_naming_the_holder_until_the_first_is_dropped() {
        let dir = tempfile::tempdir().unwrap();
        let first = RunLock::acquire(dir.path()).unwrap();
        // flock locks belong to the open file description: a second open in the same process
        // conflicts just as another process would.
        match RunLock::acquire(dir.path()) {
            Err(TrainError::RunFolderInUse { pid, .. }) => {
                assert_eq!(pid, Some(std::process::id()))
            }
            other => panic!("expected RunFolderInUse, got {other:?}"),
        }
        let msg = RunLock::acquire(dir.path()).unwrap_err().to_string();
        assert!(
            msg.contains("is in use by process") && msg.contains(&std::process::id().to_string()),
            "{msg}"
        );
        drop(first);
        let again = RunLock::acquire(dir.path()).unwrap();
        assert_eq!(again.path(), dir.path().join(LOCK_FILE));
    }
}
