//! One run per output directory: an advisory lock on `DIR/.foamdem.lock`, held for the
//! whole run and released by the operating system when the process ends, however it ends.
//! The file names its holder (process id, host, start time) so a refused run can say who
//! has the directory.

use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

pub const LOCK_FILE: &str = ".foamdem.lock";

/// Another run holds the directory: refused before any work (exit code 2).
#[derive(Debug, Clone)]
pub struct Busy(pub String);

impl std::fmt::Display for Busy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for Busy {}

/// The lock; dropping it releases the directory.
#[derive(Debug)]
pub struct OutputLock {
    _file: File,
    pub path: PathBuf,
}

impl OutputLock {
    /// Lock `dir` (which must exist) for this process, or say which run holds it.
    pub fn acquire(dir: &Path) -> anyhow::Result<Self> {
        let path = dir.join(LOCK_FILE);
        let mut file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(|e| anyhow::anyhow!("cannot open the lock file {}: {e}", path.display()))?;
        match file.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => {
                let mut holder = String::new();
                let _ = file.read_to_string(&mut holder);
                return Err(Busy(format!(
                    "{} is in use by another foamdem run ({}): two runs in one output directory would mix their \
                     files; wait for it to end or give another output.directory",
                    dir.display(),
                    holder.trim().replace('\n', ", ")
                ))
                .into());
            }
            Err(std::fs::TryLockError::Error(e)) => {
                anyhow::bail!("cannot lock {}: {e}", path.display())
            }
        }
        let host = std::fs::read_to_string("/proc/sys/kernel/hostname").unwrap_or_default();
        let since =
            std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0);
        let text = format!("pid {}\nhost {}\nsince {since} (unix time)\n", std::process::id(), host.trim());
        // the lock is on the open file, not its contents: rewrite them in place
        let _ = file.set_len(0);
        let _ = file.seek(SeekFrom::Start(0));
        let _ = file.write_all(text.as_bytes());
        Ok(Self { _file: file, path })
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_second_lock_on_the_directory_is_refused_naming_the_holder() {
        let dir = tempfile::tempdir().unwrap();
        let first = super::OutputLock::acquire(dir.path()).unwrap();
        let e = super::OutputLock::acquire(dir.path()).unwrap_err().to_string();
        assert!(
            e.contains("in use by another foamdem run") && e.contains(&format!("pid {}", std::process::id())),
            "{e}"
        );
        drop(first);
        super::OutputLock::acquire(dir.path()).unwrap();
    }
}
