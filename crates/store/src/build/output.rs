//! Where a build writes, and how it replaces what was there, so nothing a user holds is lost.
//!
//! - The output path is normalized (trailing `/` and `.` components dropped) and must name a
//!   directory; names ending in `.partial` or `.old` are reserved for the build's own working
//!   directories, and an output that is, or contains, the input is refused.
//! - With `overwrite` only a store (something [`Store::open`] accepts) is replaced; anything else
//!   is refused, never deleted.
//! - The build works in `OUT.partial/`, whose first file is the marker [`MARKER`] (with the pid
//!   of the build). A leftover `OUT.partial` (or `OUT.old`) is deleted only when it carries that
//!   marker, that is, when a build made it and was killed; otherwise the build refuses, naming it.
//! - Replacing a store: the old store is marked too, then on Linux the two directories are
//!   exchanged atomically (`renameat2(RENAME_EXCHANGE)`), so a store is at `OUT` at every
//!   instant, and the old one (now at `OUT.partial`) is removed, its marker last. Where the
//!   exchange is unavailable (other systems, or a filesystem without it) the old store is renamed
//!   to `OUT.old` and the new one into place: between those two renames `OUT` is briefly absent,
//!   and a kill there leaves the old store at `OUT.old` (marked) and the new one at `OUT.partial`.

use std::fs::File;
use std::io::ErrorKind;
use std::path::{Component, Path, PathBuf};

use crate::error::{Result, StoreError};
use crate::store::Store;

/// Name of the marker file a build writes first into its working directory (and into a store it
/// is about to replace). Its presence is what makes a leftover directory the build's to delete.
pub const MARKER: &str = ".brickvol-partial";

fn bad(path: &Path, reason: impl Into<String>) -> StoreError {
    StoreError::BadOutput {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

/// `out` without trailing slashes and `.` components; refuses paths without a final name
/// (`.`, `..`, `/`, `x/..`) and the reserved suffixes `.partial` and `.old`.
pub fn normalize(out: &Path) -> Result<PathBuf> {
    let norm: PathBuf = out.components().collect();
    match norm.components().next_back() {
        Some(Component::Normal(name)) => {
            let name = name.to_string_lossy();
            if name.ends_with(".partial") || name.ends_with(".old") {
                return Err(bad(
                    out,
                    "names ending in .partial or .old are reserved for a build's working \
                     directories; choose another name, such as NAME.bvol",
                ));
            }
            Ok(norm)
        }
        _ => Err(bad(
            out,
            "this path has no final name to build into; name the store directory, such as NAME.bvol",
        )),
    }
}

/// `path` made absolute with every existing prefix canonicalized (symbolic links resolved) and
/// the rest, which does not exist yet, appended lexically: how outputs are compared with inputs
/// and stores before they exist.
pub fn resolve_path(path: &Path) -> PathBuf {
    let abs = if path.is_absolute() {
        path.to_path_buf()
    } else {
        std::env::current_dir()
            .unwrap_or_else(|_| PathBuf::from("/"))
            .join(path)
    };
    let mut rest = Vec::new();
    let mut base = abs.as_path();
    loop {
        if let Ok(c) = std::fs::canonicalize(base) {
            let mut p = c;
            for part in rest.iter().rev() {
                match part {
                    Component::ParentDir => {
                        p.pop();
                    }
                    Component::Normal(n) => p.push(n),
                    _ => {}
                }
            }
            return p;
        }
        match (base.parent(), base.components().next_back()) {
            (Some(parent), Some(last)) => {
                rest.push(last);
                base = parent;
            }
            _ => return abs,
        }
    }
}

/// Checks `out` before a build starts. Returns whether a store at `out` is to be replaced.
pub fn check(out: &Path, input: &Path, overwrite: bool) -> Result<bool> {
    // A build never replaces its own input: not the file itself, not a directory holding it.
    if input.exists() {
        let (inp, o) = (resolve_path(input), resolve_path(out));
        if inp.starts_with(&o) {
            return Err(bad(
                out,
                format!(
                    "this output is, or contains, the input {}; a build never replaces its input, \
                     choose another output path",
                    input.display()
                ),
            ));
        }
    }
    // A file where a parent directory should be: say so rather than "File exists".
    if let Some(a) = out
        .ancestors()
        .skip(1)
        .filter(|a| !a.as_os_str().is_empty())
        .find(|a| std::fs::symlink_metadata(a).is_ok())
        && !a.is_dir()
    {
        return Err(bad(
            out,
            format!(
                "'{}' is a file, not a directory, so the store cannot be created under it",
                a.file_name().unwrap_or(a.as_os_str()).to_string_lossy()
            ),
        ));
    }
    let meta = match std::fs::symlink_metadata(out) {
        Ok(m) => m,
        Err(e) if e.kind() == ErrorKind::NotFound => return Ok(false),
        Err(e) => return Err(StoreError::io(out, e)),
    };
    if !overwrite {
        return Err(StoreError::OutputExists {
            path: out.to_path_buf(),
        });
    }
    if meta.file_type().is_symlink() {
        return Err(bad(
            out,
            "is a symbolic link; refusing to replace it: give the path of the store itself",
        ));
    }
    if let Err(e) = Store::open(out) {
        let why = match e {
            StoreError::Corrupt { message, .. } => message,
            e => e.to_string(),
        };
        return Err(bad(
            out,
            format!(
                "refusing to replace it: it is not a brickvol store that opens ({why}); only a \
                 store is replaced, so remove it yourself or choose another output path"
            ),
        ));
    }
    Ok(true)
}

/// `OUT.old`: where the old store waits while it is replaced without an atomic exchange.
pub fn old_path(out: &Path) -> PathBuf {
    let mut p = out.as_os_str().to_owned();
    p.push(".old");
    PathBuf::from(p)
}

/// Removes a leftover working directory at `path` if a build made it (it carries [`MARKER`]);
/// refuses, naming it, if anything else is there.
pub fn clear_leftover(path: &Path) -> Result<()> {
    let meta = match std::fs::symlink_metadata(path) {
        Ok(m) => m,
        Err(e) if e.kind() == ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(StoreError::io(path, e)),
    };
    let marker = path.join(MARKER);
    let marked =
        meta.is_dir() && std::fs::symlink_metadata(&marker).is_ok_and(|m| m.file_type().is_file());
    if !marked {
        return Err(bad(
            path,
            format!(
                "exists and was not made by a brickvol build (it has no {MARKER} marker), so it \
                 is left alone; remove it or move it away, then build again"
            ),
        ));
    }
    if let Some(pid) = running_pid(&marker) {
        return Err(bad(
            path,
            format!(
                "another build (pid {pid}) is working here; wait for it to finish, or remove \
                 this directory if no build is running"
            ),
        ));
    }
    remove_marked(path)
}

/// The pid in a marker when that process is alive and is not this one (Linux: `/proc/PID`).
fn running_pid(marker: &Path) -> Option<u32> {
    let text = std::fs::read_to_string(marker).ok()?;
    let pid: u32 = text
        .lines()
        .find_map(|l| l.strip_prefix("pid "))?
        .trim()
        .parse()
        .ok()?;
    let alive = cfg!(target_os = "linux")
        && pid != std::process::id()
        && pid != 0
        && Path::new("/proc").join(pid.to_string()).exists();
    alive.then_some(pid)
}

/// Writes [`MARKER`] into `dir`.
pub fn mark(dir: &Path, what: &str) -> Result<()> {
    let marker = dir.join(MARKER);
    let text = format!(
        "{what}; written by a brickvol build, which removes this directory when it ends. A later \
         build deletes it if this one was killed.\npid {}\n",
        std::process::id()
    );
    std::fs::write(&marker, text).map_err(|e| StoreError::io(&marker, e))
}

/// Creates the working directory `partial` (and its parents) with [`MARKER`] as its first file.
pub fn create_work_dir(partial: &Path) -> Result<()> {
    if let Some(parent) = partial.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).map_err(|e| StoreError::io(parent, e))?;
    }
    // create_dir, not create_dir_all: a directory that appeared since the leftover check is not ours.
    std::fs::create_dir(partial).map_err(|e| StoreError::io(partial, e))?;
    mark(partial, "the working directory of a build")
}

/// Removes a marked directory: its entries first and the marker last, so a directory a kill
/// interrupts still carries the marker and the next build finishes the job.
pub fn remove_marked(dir: &Path) -> Result<()> {
    let entries = std::fs::read_dir(dir).map_err(|e| StoreError::io(dir, e))?;
    for entry in entries {
        let entry = entry.map_err(|e| StoreError::io(dir, e))?;
        if entry.file_name() == MARKER {
            continue;
        }
        let p = entry.path();
        let is_dir = entry.file_type().is_ok_and(|t| t.is_dir());
        let r = if is_dir {
            std::fs::remove_dir_all(&p)
        } else {
            std::fs::remove_file(&p)
        };
        r.map_err(|e| StoreError::io(&p, e))?;
    }
    let marker = dir.join(MARKER);
    match std::fs::remove_file(&marker) {
        Err(e) if e.kind() != ErrorKind::NotFound => return Err(StoreError::io(&marker, e)),
        _ => {}
    }
    std::fs::remove_dir(dir).map_err(|e| StoreError::io(dir, e))
}

/// Removes the marker from a finished store (best effort: a stray marker in a store is harmless).
pub fn unmark(dir: &Path) {
    let _ = std::fs::remove_file(dir.join(MARKER));
}

/// Whether a rename error means "this system or filesystem cannot do that kind of rename".
#[cfg(any(target_os = "linux", target_os = "android"))]
fn unsupported(e: &rustix::io::Errno) -> bool {
    *e == rustix::io::Errno::INVAL || *e == rustix::io::Errno::NOSYS
}

/// Atomically exchanges the directories `a` and `b` (both must exist). `Ok(false)` when the
/// system or filesystem cannot, and nothing was changed.
pub fn exchange(a: &Path, b: &Path) -> Result<bool> {
    #[cfg(any(target_os = "linux", target_os = "android"))]
    {
        use rustix::fs::{CWD, RenameFlags, renameat_with};
        match renameat_with(CWD, a, CWD, b, RenameFlags::EXCHANGE) {
            Ok(()) => Ok(true),
            Err(e) if unsupported(&e) => Ok(false),
            Err(e) => Err(StoreError::io(b, e.into())),
        }
    }
    #[cfg(not(any(target_os = "linux", target_os = "android")))]
    {
        let _ = (a, b);
        Ok(false)
    }
}

/// Renames `from` to `to` unless something is at `to` (atomically where the system can).
pub fn rename_new(from: &Path, to: &Path) -> Result<()> {
    #[cfg(any(target_os = "linux", target_os = "android"))]
    {
        use rustix::fs::{CWD, RenameFlags, renameat_with};
        match renameat_with(CWD, from, CWD, to, RenameFlags::NOREPLACE) {
            Ok(()) => return Ok(()),
            Err(e) if e == rustix::io::Errno::EXIST => {
                return Err(StoreError::OutputExists {
                    path: to.to_path_buf(),
                });
            }
            Err(e) if unsupported(&e) => {}
            Err(e) => return Err(StoreError::io(to, e.into())),
        }
    }
    // A plain rename replaces an empty directory silently: look first (a small race remains).
    if std::fs::symlink_metadata(to).is_ok() {
        return Err(StoreError::OutputExists {
            path: to.to_path_buf(),
        });
    }
    std::fs::rename(from, to).map_err(|e| StoreError::io(to, e))
}

/// Moves the finished build in `partial` to `out`. With `replace`, the store at `out` is marked
/// as the build's, exchanged with `partial` by `exchange` (atomic; or, where that returns
/// `false`, moved to `OUT.old` before `partial` moves in) and then removed. Returns warnings for
/// what could not be cleaned up after the new store was in place. On error `partial` holds the
/// new build and `out` whatever it held before.
pub fn install(
    partial: &Path,
    out: &Path,
    replace: bool,
    exchange: fn(&Path, &Path) -> Result<bool>,
) -> Result<Vec<String>> {
    let mut warnings = Vec::new();
    let old = if replace {
        // Best effort: without the mark a kill after the exchange leaves the old store at
        // OUT.partial unmarked, which the next build refuses to delete rather than deletes.
        let _ = mark(out, "a store being replaced by a new build");
        if exchange(partial, out).inspect_err(|_| unmark(out))? {
            partial.to_path_buf()
        } else {
            let old = old_path(out);
            clear_leftover(&old).inspect_err(|_| unmark(out))?;
            std::fs::rename(out, &old).map_err(|e| {
                unmark(out);
                StoreError::io(out, e)
            })?;
            if let Err(e) = std::fs::rename(partial, out) {
                // Put the old store back; if even that fails, unmark it so no build deletes it.
                if std::fs::rename(&old, out).is_ok() {
                    unmark(out);
                } else {
                    unmark(&old);
                }
                return Err(StoreError::io(out, e));
            }
            old
        }
    } else {
        rename_new(partial, out)?;
        partial.to_path_buf()
    };
    unmark(out);
    if let Some(parent) = out.parent() {
        let parent = if parent.as_os_str().is_empty() {
            Path::new(".")
        } else {
            parent
        };
        if let Ok(dir) = File::open(parent) {
            let _ = dir.sync_all();
        }
    }
    if replace && let Err(e) = remove_marked(&old) {
        warnings.push(format!(
            "the replaced store at {} could not be removed ({e}); the next build removes it",
            old.display()
        ));
    }
    Ok(warnings)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normalize_drops_slashes_and_dots_and_refuses_reserved_names() {
        let n = |s: &str| normalize(Path::new(s)).map(|p| p.display().to_string());
        assert_eq!(n("a.bvol/").unwrap(), "a.bvol");
        assert_eq!(n("d/a.bvol/./").unwrap(), "d/a.bvol");
        assert_eq!(n("./a.bvol").unwrap(), "./a.bvol");
        for bad in [
            ".",
            "./",
            "..",
            "d/..",
            "/",
            "",
            "x.partial",
            "x.partial/.",
            "x.old/",
        ] {
            assert!(n(bad).is_err(), "{bad:?} should be refused");
        }
    }

    #[cfg(unix)]
    #[test]
    fn resolve_follows_what_exists_and_appends_the_rest() {
        let dir = tempfile::tempdir().unwrap();
        let real = std::fs::canonicalize(dir.path()).unwrap();
        std::fs::create_dir(real.join("a")).unwrap();
        std::os::unix::fs::symlink(real.join("a"), real.join("l")).unwrap();
        assert_eq!(resolve_path(&real.join("l/x/y")), real.join("a/x/y"));
        assert_eq!(resolve_path(&real.join("l/x/../z")), real.join("a/z"));
    }

    /// A directory standing in for a store: one file saying which build it is.
    fn fake_store(p: &Path, tag: &str) {
        std::fs::create_dir(p).unwrap();
        std::fs::write(p.join("manifest.json"), tag).unwrap();
    }

    fn no_exchange(_: &Path, _: &Path) -> Result<bool> {
        Ok(false)
    }

    #[test]
    fn install_replaces_with_and_without_the_exchange() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("s.bvol");
        let partial = dir.path().join("s.bvol.partial");
        for (round, exchange) in [exchange as fn(&Path, &Path) -> Result<bool>, no_exchange]
            .into_iter()
            .enumerate()
        {
            // Fresh output.
            create_work_dir(&partial).unwrap();
            std::fs::write(partial.join("manifest.json"), "one").unwrap();
            assert!(install(&partial, &out, false, exchange).unwrap().is_empty());
            // Replacement.
            create_work_dir(&partial).unwrap();
            std::fs::write(partial.join("manifest.json"), "two").unwrap();
            assert!(install(&partial, &out, true, exchange).unwrap().is_empty());
            assert_eq!(
                std::fs::read(out.join("manifest.json")).unwrap(),
                b"two",
                "{round}"
            );
            let mut names: Vec<_> = std::fs::read_dir(dir.path())
                .unwrap()
                .map(|e| e.unwrap().file_name())
                .collect();
            names.sort();
            assert_eq!(names, ["s.bvol"], "{round}: only the new store is left");
            assert!(
                !out.join(MARKER).exists(),
                "{round}: the new store is unmarked"
            );
            std::fs::remove_dir_all(&out).unwrap();
        }
        // Without the exchange a user's OUT.old is in the way: refused, nothing changes.
        fake_store(&out, "old");
        std::fs::create_dir(dir.path().join("s.bvol.old")).unwrap();
        create_work_dir(&partial).unwrap();
        assert!(install(&partial, &out, true, no_exchange).is_err());
        assert_eq!(std::fs::read(out.join("manifest.json")).unwrap(), b"old");
        assert!(!out.join(MARKER).exists());
        assert!(
            partial.join(MARKER).exists(),
            "the new build is still in partial"
        );
        // A fresh install never replaces something that appeared meanwhile.
        assert!(matches!(
            install(&partial, &out, false, exchange),
            Err(StoreError::OutputExists { .. })
        ));
    }

    #[test]
    fn leftovers_are_removed_only_with_the_marker() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("o.bvol.partial");
        std::fs::create_dir(&p).unwrap();
        std::fs::write(p.join("keep"), b"x").unwrap();
        assert!(clear_leftover(&p).is_err());
        assert!(p.join("keep").exists());
        std::fs::write(p.join(MARKER), "pid 0\n").unwrap();
        std::fs::create_dir(p.join("sub")).unwrap();
        clear_leftover(&p).unwrap();
        assert!(!p.exists());
        create_work_dir(&p).unwrap();
        // Our own pid is not "another build".
        clear_leftover(&p).unwrap();
        assert!(!p.exists());
    }
}
