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
    fn unwritable_place_names_the_target() {
        let e = TempTarget::new(Path::new("/proc/amrcast-test/x.vdb")).err().unwrap();
        assert!(format!("{e:#}").contains("cannot write /proc/amrcast-test/x.vdb"), "{e:#}");
    }
}
