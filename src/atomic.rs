//! Write-then-rename, so that a failed or interrupted write never leaves a
//! half-written file under the name the user asked for.

use std::fs;
use std::path::{Path, PathBuf};

use anyhow::Context;

/// A temporary sibling of the target, removed on drop unless committed.
pub struct TempTarget {
    tmp: PathBuf,
    target: PathBuf,
    committed: bool,
}

impl TempTarget {
    /// Reserves `.<name>.tmp-<pid>` next to `target`, creating it so that an
    /// unwritable place fails now with the operating system's reason.
    pub fn new(target: &Path) -> anyhow::Result<TempTarget> {
        let name = target
            .file_name()
            .with_context(|| format!("{}: output path has no file name", target.display()))?
            .to_string_lossy();
        let dir = match target.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        if target.is_dir() {
            anyhow::bail!("{}: is a directory; expected a file path", target.display());
        }
        // Writers that do not make their directories (convert, export-usd,
        // Hierarchy.write_vdb): say which is missing, not the system's "No
        // such file or directory" (for which part of the path?).
        if !dir.exists() {
            anyhow::bail!("cannot write {}: directory {} does not exist", target.display(), dir.display());
        }
        let tmp = dir.join(format!(".{name}.tmp-{}", std::process::id()));
        fs::File::create(&tmp).with_context(|| format!("cannot write {}", target.display()))?;
        Ok(TempTarget { tmp, target: target.to_path_buf(), committed: false })
    }

    /// Where to write the data.
    pub fn path(&self) -> &Path {
        &self.tmp
    }

    /// Moves the finished file into place.
    pub fn commit(mut self) -> anyhow::Result<()> {
        fs::rename(&self.tmp, &self.target)
            .with_context(|| format!("cannot move {} to {}", self.tmp.display(), self.target.display()))?;
        self.committed = true;
        Ok(())
    }
}

/// Runs `f` holding an exclusive lock tied to `target` (an advisory
/// `flock` on `.<name>.lock` beside it), so that read-modify-write updates of
/// one file by several processes (job-array shards, MPI ranks writing their
/// own frames, threads) happen one after another instead of losing each
/// other's changes. The lock file is removed when done; a waiter that then
/// finds it gone or replaced takes the new one, so two holders never overlap.
/// Cross-host exclusion needs a file system whose `flock` is shared (local
/// disks, NFS; Lustre mounted with `-o flock`).
pub fn with_lock<T>(target: &Path, f: impl FnOnce() -> anyhow::Result<T>) -> anyhow::Result<T> {
    use std::os::unix::fs::MetadataExt;
    let name =
        target.file_name().with_context(|| format!("{}: path has no file name", target.display()))?.to_string_lossy();
    let lock = target.with_file_name(format!(".{name}.lock"));
    loop {
        let file = fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&lock)
            .with_context(|| format!("cannot write {} (the lock of {})", lock.display(), target.display()))?;
        if let Err(e) = file.lock() {
            // ENOLCK, ENOSYS, EOPNOTSUPP: a file system without `flock`
            // (Lustre mounted without `-o flock`). Losing an entry to a
            // simultaneous writer is better than failing the run: go on
            // unlocked, and say so once.
            if matches!(e.raw_os_error(), Some(37 | 38 | 95)) {
                static WARNED: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);
                if !WARNED.swap(true, std::sync::atomic::Ordering::Relaxed) {
                    crate::monitor::warn(&format!(
                        "cannot lock {} ({e}): {} is updated without a lock, so writers at the same moment \
                         (shards, MPI ranks) may lose each other's entries",
                        lock.display(),
                        target.display()
                    ));
                }
                drop(file);
                let _ = fs::remove_file(&lock);
                return f();
            }
            return Err(e).with_context(|| format!("cannot lock {} (to update {})", lock.display(), target.display()));
        }
        // The holder before us may have removed the file we opened: only the
        // lock on the file the name still points to counts.
        let held = file.metadata().ok();
        let named = fs::metadata(&lock).ok();
        if let (Some(a), Some(b)) = (held, named) {
            if a.dev() == b.dev() && a.ino() == b.ino() {
                let result = f();
                let _ = fs::remove_file(&lock);
                return result; // dropping `file` releases the lock
            }
        }
    }
}

/// Creates directory `dir` and its missing parents; when a component is an
/// existing file, says which (instead of the system's "File exists").
pub fn create_dirs(dir: &Path) -> anyhow::Result<()> {
    if dir.as_os_str().is_empty() || dir.is_dir() {
        return Ok(());
    }
    if let Some(file) = dir.ancestors().find(|a| !a.as_os_str().is_empty() && a.exists() && !a.is_dir()) {
        anyhow::bail!("cannot create directory {}: {} is a file, not a directory", dir.display(), file.display());
    }
    fs::create_dir_all(dir).with_context(|| format!("cannot create directory {}", dir.display()))
}

impl Drop for TempTarget {
    fn drop(&mut self) {
        if !self.committed {
            let _ = fs::remove_file(&self.tmp);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_file_in_the_way_of_a_directory_is_named() {
        let d = tempfile::tempdir().unwrap();
        fs::write(d.path().join("afile"), b"x").unwrap();
        let e = create_dirs(&d.path().join("afile/sub/dir")).unwrap_err().to_string();
        assert!(e.contains("afile is a file, not a directory") && e.contains("afile/sub/dir"), "{e}");
        create_dirs(&d.path().join("new/sub")).unwrap();
        assert!(d.path().join("new/sub").is_dir());
    }

    #[test]
    fn dropped_target_leaves_nothing() {
        let d = tempfile::tempdir().unwrap();
        let t = d.path().join("a.vdb");
        {
            let tt = TempTarget::new(&t).unwrap();
            fs::write(tt.path(), b"half").unwrap();
        }
        assert_eq!(fs::read_dir(d.path()).unwrap().count(), 0);
        let tt = TempTarget::new(&t).unwrap();
        fs::write(tt.path(), b"whole").unwrap();
        tt.commit().unwrap();
        assert_eq!(fs::read(&t).unwrap(), b"whole");
        assert_eq!(fs::read_dir(d.path()).unwrap().count(), 1);
    }

    #[test]
    fn locked_updates_from_many_threads_lose_nothing() {
        // Read-modify-write of one file from 8 threads: without the lock,
        // updates read the same old content and overwrite each other.
        let d = tempfile::tempdir().unwrap();
        let target = d.path().join("count");
        fs::write(&target, "0").unwrap();
        std::thread::scope(|s| {
            for _ in 0..8 {
                s.spawn(|| {
                    for _ in 0..50 {
                        with_lock(&target, || {
                            let n: u64 = fs::read_to_string(&target)?.parse()?;
                            std::thread::yield_now();
                            fs::write(&target, (n + 1).to_string())?;
                            Ok(())
                        })
                        .unwrap();
                    }
                });
            }
        });
        assert_eq!(fs::read_to_string(&target).unwrap(), "400");
        let names: Vec<_> = fs::read_dir(d.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names, ["count"], "the lock file is removed");
    }

    #[test]
    fn a_missing_directory_is_named() {
        let d = tempfile::tempdir().unwrap();
        let e = TempTarget::new(&d.path().join("nodir/x.vdb")).err().unwrap().to_string();
        assert!(e.ends_with(&format!("x.vdb: directory {} does not exist", d.path().join("nodir").display())), "{e}");
    }

    #[test]
    fn unwritable_place_names_the_target() {
        let e = TempTarget::new(Path::new("/proc/x.vdb")).err().unwrap();
        assert!(format!("{e:#}").contains("cannot write /proc/x.vdb"), "{e:#}");
    }
}
