//! Files the commands write: output folders, JSON summaries, figures — all of one command
//! as a set, complete or not at all.
//!
//! Every output goes first to a temporary file beside its target (`.NAME.echolock-tmp-PID`,
//! same folder, so the same file system) and is registered here. When the command has
//! succeeded, `main` calls [`commit`]: each file is flushed to disk and renamed over its
//! target (an atomic replacement on POSIX). When it fails — a full disk, bad input found
//! late, a NaN — `main` calls [`discard`] and every previous output is left exactly as it
//! was.
//!
//! POSIX renames one file at a time, so [`commit`] makes the set's replacement as atomic as
//! it can: before the first rename each existing target gets a second name, a hard link
//! `.NAME.echolock-bak-PID` (no data is copied and no space taken); if a rename then fails
//! (the folder changed under the command: a target replaced by a folder, permissions), the
//! targets already replaced get their previous files back by renaming the backups over
//! them, new ones are removed, and the error is reported: the previous set stays whole. The
//! backups are removed once every rename has succeeded. Only a crash of the machine or a
//! `kill -9` between two renames (microseconds) can leave a mixed set, and then the previous
//! files are still there under their backup names.

use crate::error::CliError;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// Where a simulated run writes, and what.
#[derive(Clone, Debug)]
pub struct RunOutput {
    /// The output folder.
    pub dir: PathBuf,
    /// Print the JSON summary to standard output (and nothing else).
    pub json: bool,
    /// Write the per-sample time series.
    pub series: bool,
    /// Draw the figures.
    pub figures: bool,
}

/// Outputs written to their temporary files, not yet renamed: (temporary, target).
static STAGED: Mutex<Vec<(PathBuf, PathBuf)>> = Mutex::new(Vec::new());

fn staged_list() -> std::sync::MutexGuard<'static, Vec<(PathBuf, PathBuf)>> {
    STAGED.lock().unwrap_or_else(|e| e.into_inner())
}

/// The temporary name of `target` (same folder), registered for [`commit`] or [`discard`].
/// Writing `target` twice in one command keeps the last.
pub fn staged(target: &Path) -> Result<PathBuf, CliError> {
    refuse_device(target)?;
    let name = target
        .file_name()
        .ok_or_else(|| CliError::input(format!("{}: not a file name", target.display())))?;
    let tmp = target.with_file_name(format!(
        ".{}.echolock-tmp-{}",
        name.to_string_lossy(),
        std::process::id()
    ));
    let mut list = staged_list();
    if !list.iter().any(|(t, _)| *t == tmp) {
        list.push((tmp.clone(), target.to_path_buf()));
    }
    Ok(tmp)
}

/// Rename every staged output into place (after flushing it to disk), all or none: a
/// failure leaves every previous output as it was (see the module's documentation).
pub fn commit() -> Result<(), CliError> {
    let list = std::mem::take(&mut *staged_list());
    for (tmp, target) in &list {
        let synced = std::fs::File::open(tmp).and_then(|f| f.sync_all());
        if let Err(e) = synced {
            remove_all(&list);
            return Err(CliError::io(target, e));
        }
    }
    // A second name for each existing target, before anything is replaced.
    let mut backups: Vec<Option<PathBuf>> = Vec::with_capacity(list.len());
    for (_, target) in &list {
        let backup = match std::fs::symlink_metadata(target) {
            Ok(m) if m.is_file() => {
                let b = backup_name(target);
                let _ = std::fs::remove_file(&b);
                if let Err(e) = std::fs::hard_link(target, &b) {
                    remove_backups(&backups);
                    remove_all(&list);
                    return Err(CliError::io(target, e));
                }
                Some(b)
            }
            _ => None,
        };
        backups.push(backup);
    }
    for (k, (tmp, target)) in list.iter().enumerate() {
        let renamed = fail_point(k).and_then(|()| std::fs::rename(tmp, target));
        if let Err(e) = renamed {
            // Put back what was replaced, remove what was new.
            for ((_, done), backup) in list[..k].iter().zip(&backups) {
                match backup {
                    Some(b) => {
                        let _ = std::fs::rename(b, done);
                    }
                    None => {
                        let _ = std::fs::remove_file(done);
                    }
                }
            }
            remove_backups(&backups);
            remove_all(&list[k..]);
            return Err(CliError::io(target, e));
        }
    }
    remove_backups(&backups);
    // The renames themselves on disk: the folders' entries.
    let mut dirs: Vec<&Path> = list.iter().filter_map(|(_, t)| t.parent()).collect();
    dirs.sort();
    dirs.dedup();
    for d in dirs {
        let d = if d.as_os_str().is_empty() {
            Path::new(".")
        } else {
            d
        };
        let _ = std::fs::File::open(d).and_then(|f| f.sync_all());
    }
    Ok(())
}

/// The backup name of `target` while a commit runs.
fn backup_name(target: &Path) -> PathBuf {
    let name = target
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    target.with_file_name(format!(".{name}.echolock-bak-{}", std::process::id()))
}

fn remove_backups(backups: &[Option<PathBuf>]) {
    for b in backups.iter().flatten() {
        let _ = std::fs::remove_file(b);
    }
}

/// Tests that stage outputs share the one list: they take this lock.
#[cfg(test)]
pub(crate) fn test_lock() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: Mutex<()> = Mutex::new(());
    LOCK.lock().unwrap_or_else(|e| e.into_inner())
}

#[cfg(test)]
thread_local! {
    /// Tests: make the rename of the n-th staged output fail.
    static FAIL_RENAME: std::cell::Cell<Option<usize>> = const { std::cell::Cell::new(None) };
}

/// Tests inject a failure of the `k`-th rename here; nothing otherwise.
fn fail_point(k: usize) -> std::io::Result<()> {
    #[cfg(test)]
    if FAIL_RENAME.with(|f| f.get()) == Some(k) {
        return Err(std::io::Error::other("injected failure"));
    }
    let _ = k;
    Ok(())
}

/// Give the staged output for `from` the target `to` instead (its temporary file moves
/// beside `to` now).
pub fn retarget(from: &Path, to: &Path) -> Result<(), CliError> {
    let tmp_to = staged(to)?;
    let mut list = staged_list();
    list.retain(|(t, target)| !(*t == tmp_to && target == to));
    let Some(k) = list.iter().position(|(_, t)| t == from) else {
        return Err(CliError::failure(format!(
            "{}: not an output of this command",
            from.display()
        )));
    };
    let (tmp_from, _) = list.remove(k);
    std::fs::rename(&tmp_from, &tmp_to).map_err(|e| CliError::io(to, e))?;
    list.push((tmp_to, to.to_path_buf()));
    Ok(())
}

/// Drop the staged output for `target` (its temporary file is removed).
pub fn unstage(target: &Path) {
    let mut list = staged_list();
    list.retain(|(tmp, t)| {
        let keep = t != target;
        if !keep {
            let _ = std::fs::remove_file(tmp);
        }
        keep
    });
}

/// Remove every staged output: the targets stay as they were.
pub fn discard() {
    let list = std::mem::take(&mut *staged_list());
    remove_all(&list);
}

fn remove_all(list: &[(PathBuf, PathBuf)]) {
    for (tmp, _) in list {
        let _ = std::fs::remove_file(tmp);
    }
}

/// Refuse an output that is a device, a pipe or a folder (`--out /dev/null`).
pub fn refuse_device(target: &Path) -> Result<(), CliError> {
    match std::fs::metadata(target) {
        Ok(m) if m.is_dir() => Err(CliError::input(format!(
            "{}: is a folder; an output must be a file",
            target.display()
        ))),
        Ok(m) if !m.is_file() => Err(CliError::input(format!(
            "{}: is a device or a pipe, not a file; outputs are written as files (give a file name)",
            target.display()
        ))),
        _ => Ok(()),
    }
}

/// Refuse an output folder that is a device or an existing file.
pub fn refuse_non_folder(dir: &Path) -> Result<(), CliError> {
    match std::fs::metadata(dir) {
        Ok(m) if !m.is_dir() => Err(CliError::input(format!(
            "{}: is not a folder; give the folder to write the outputs into",
            dir.display()
        ))),
        _ => Ok(()),
    }
}

/// Whether two paths name the same existing file (same device and inode).
fn same_file(a: &Path, b: &Path) -> bool {
    use std::os::unix::fs::MetadataExt;
    match (std::fs::metadata(a), std::fs::metadata(b)) {
        (Ok(x), Ok(y)) => x.dev() == y.dev() && x.ino() == y.ino(),
        _ => false,
    }
}

/// Refuse an output that would overwrite an input (or the JSON sidecar beside it, or a
/// device): `fourpoint X.mat --out X.mat`.
pub fn refuse_overwriting_inputs(target: &Path, inputs: &[&Path]) -> Result<(), CliError> {
    refuse_device(target)?;
    for input in inputs {
        let sidecar = sidecar_of(input);
        for candidate in std::iter::once(input.to_path_buf()).chain(sidecar) {
            if same_file(target, &candidate) {
                return Err(CliError::input(format!(
                    "--out {}: is the input {}; write the results to another file",
                    target.display(),
                    candidate.display()
                )));
            }
        }
    }
    Ok(())
}

/// The JSON sidecar of a facility export (`NAME_raw.csv` → `NAME.json`), if any.
fn sidecar_of(input: &Path) -> Option<PathBuf> {
    let name = input.file_name()?.to_string_lossy().into_owned();
    let stem = name.strip_suffix("_raw.csv")?;
    Some(input.with_file_name(format!("{stem}.json")))
}

/// Create the output folder (and its parents).
pub fn prepare_dir(dir: &Path) -> Result<(), CliError> {
    refuse_non_folder(dir)?;
    std::fs::create_dir_all(dir).map_err(|e| CliError::io(dir, e))
}

/// Write `bytes` to `path` (staged: renamed into place when the command succeeds).
pub fn write(path: &Path, bytes: impl AsRef<[u8]>) -> std::io::Result<()> {
    let tmp = staged(path).map_err(std::io::Error::other)?;
    std::fs::write(&tmp, bytes)
}

/// Write `v` as pretty JSON with a final newline (staged).
pub fn write_json(path: &Path, v: &serde_json::Value) -> Result<(), CliError> {
    let text = serde_json::to_string_pretty(v).map_err(CliError::failure)?;
    write(path, text + "\n").map_err(|e| CliError::io(path, e))
}

/// Draw `fig` as `dir/stem.png` and `dir/stem.svg` (staged); returns the targets.
pub fn save(
    fig: &echolock_plot::Figure,
    dir: &Path,
    stem: &str,
) -> Result<Vec<PathBuf>, echolock_plot::PlotError> {
    let tmp_stem = format!(".{stem}.echolock-tmp-{}", std::process::id());
    let written = echolock_plot::save(fig, dir, &tmp_stem)?;
    let mut targets = Vec::new();
    for w in written {
        let ext = w
            .extension()
            .map(|e| e.to_string_lossy().into_owned())
            .unwrap_or_default();
        let target = dir.join(format!("{stem}.{ext}"));
        staged_list().push((w, target.clone()));
        targets.push(target);
    }
    Ok(targets)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn outputs_appear_on_commit_only_and_discard_leaves_the_old() {
        let _serial = test_lock();
        let dir = std::env::temp_dir().join(format!("echolock-files-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (a, b) = (dir.join("a.txt"), dir.join("b.txt"));
        std::fs::write(&a, "old").unwrap();
        write(&a, "new").unwrap();
        write(&b, "new b").unwrap();
        assert_eq!(std::fs::read_to_string(&a).unwrap(), "old");
        assert!(!b.exists());
        discard();
        assert_eq!(std::fs::read_to_string(&a).unwrap(), "old");
        assert!(!b.exists());
        assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 1);
        write(&a, "new").unwrap();
        write(&b, "new b").unwrap();
        commit().unwrap();
        assert_eq!(std::fs::read_to_string(&a).unwrap(), "new");
        assert_eq!(std::fs::read_to_string(&b).unwrap(), "new b");
        assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 2);
        // Devices and inputs are refused.
        assert!(refuse_device(Path::new("/dev/null")).is_err());
        assert!(refuse_overwriting_inputs(&a, &[&a]).is_err());
        let raw = dir.join("x_raw.csv");
        let json = dir.join("x.json");
        std::fs::write(&raw, "").unwrap();
        std::fs::write(&json, "").unwrap();
        assert!(refuse_overwriting_inputs(&json, &[&raw]).is_err());
        assert!(refuse_overwriting_inputs(&b, &[&raw]).is_ok());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    fn names(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    /// A rename that fails after others have succeeded: the set is put back as it was.
    #[test]
    fn a_failure_between_renames_leaves_the_previous_set() {
        let _serial = test_lock();
        let dir = std::env::temp_dir().join(format!("echolock-files-set-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let (a, b, c, d) = (
            dir.join("a.txt"),
            dir.join("b.txt"),
            dir.join("c.txt"),
            dir.join("d.txt"),
        );
        for (p, t) in [(&a, "old a"), (&b, "old b"), (&c, "old c")] {
            std::fs::write(p, t).unwrap();
        }
        let before = names(&dir);
        // Injected: the third rename fails (staged a, d, c, b: a replaced and d new
        // before c fails).
        write(&a, "new a").unwrap();
        write(&d, "new d").unwrap();
        write(&c, "new c").unwrap();
        write(&b, "new b").unwrap();
        FAIL_RENAME.with(|f| f.set(Some(2)));
        let e = commit().unwrap_err();
        FAIL_RENAME.with(|f| f.set(None));
        assert!(e.to_string().contains("injected"), "{e}");
        assert_eq!(std::fs::read_to_string(&a).unwrap(), "old a");
        assert_eq!(std::fs::read_to_string(&b).unwrap(), "old b");
        assert_eq!(std::fs::read_to_string(&c).unwrap(), "old c");
        assert!(!d.exists());
        assert_eq!(names(&dir), before, "no temporary or backup file stays");
        // A real one: a target turned into a folder while the command ran (rename fails
        // with EISDIR) after the first target was replaced.
        write(&a, "new a").unwrap();
        write(&b, "new b").unwrap();
        std::fs::remove_file(&b).unwrap();
        std::fs::create_dir(&b).unwrap();
        std::fs::write(b.join("inside"), "x").unwrap();
        let before: Vec<String> = names(&dir)
            .into_iter()
            .filter(|n| !n.contains("echolock-tmp"))
            .collect();
        assert!(commit().is_err());
        assert_eq!(std::fs::read_to_string(&a).unwrap(), "old a");
        assert_eq!(std::fs::read_to_string(b.join("inside")).unwrap(), "x");
        assert_eq!(names(&dir), before);
        // And a commit that succeeds leaves no backup.
        std::fs::remove_dir_all(&b).unwrap();
        write(&a, "new a").unwrap();
        write(&b, "new b").unwrap();
        commit().unwrap();
        assert_eq!(std::fs::read_to_string(&a).unwrap(), "new a");
        assert_eq!(std::fs::read_to_string(&b).unwrap(), "new b");
        assert_eq!(names(&dir), ["a.txt", "b.txt", "c.txt"]);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
