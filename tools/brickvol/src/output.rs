//! Output files of `extract`, `slice`, `render`, `histogram` and `gen`, written so that nothing a
//! user holds is lost.
//!
//! [`Output::prepare`] checks the path before any work: it must name a file, not inside a store
//! (a directory holding a brickvol manifest or a build's marker, or the store being read), not
//! the same file as one of the store's, and (unless replacing is allowed) not an existing file.
//! [`Output::begin`] creates the parent directories and returns where the writer writes: a hidden name
//! in the same directory that ends with the output's own name (so format detection by extension
//! sees the same name), and [`Output::commit`] renames the file and its neighbours (a raw file's
//! `.json` sidecar) into place. An `Output` dropped without commit removes only the temporaries
//! it created; a file that was at the path stays as it was. A killed process can leave a
//! `.brickvol-PID-N-NAME` temporary behind, never a truncated output.

use std::path::{Component, Path, PathBuf};

use anyhow::{Context, Result, bail};

/// What an output may replace and what it must not touch.
pub struct Rules<'a> {
    /// The flag naming the output, for messages (`-o`).
    pub flag: &'a str,
    /// Whether an existing file at the path may be replaced (after success).
    pub replace: bool,
    /// How to allow replacing when it is not (`pass --force to replace it`).
    pub replace_hint: &'a str,
    /// Stores being read: the output may not be inside them or be one of their files.
    pub stores: &'a [&'a Path],
    /// Suffixes of neighbour files the writer creates beside the output (`.json`).
    pub neighbours: &'a [&'a str],
}

/// A validated output path with its temporary names; see the module documentation.
pub struct Output {
    /// Where the result goes (symbolic links in the user's path resolved).
    target: PathBuf,
    temp: PathBuf,
    /// (temporary, final) of each neighbour.
    neighbours: Vec<(PathBuf, PathBuf)>,
    committed: bool,
}

/// Whether `dir` is a store or a build's working directory: it holds a regular `manifest.json`
/// that names the brickvol format, or a build's `.brickvol-partial` marker.
pub fn is_store_dir(dir: &Path) -> bool {
    use std::io::Read;
    if dir.join(".brickvol-partial").is_file() {
        return true;
    }
    let manifest = dir.join("manifest.json");
    // Only a regular file is opened (a FIFO would block), and only its start is read.
    if !manifest.is_file() {
        return false;
    }
    let mut head = Vec::new();
    let read = std::fs::File::open(&manifest).and_then(|f| f.take(4096).read_to_end(&mut head));
    let head = String::from_utf8_lossy(&head);
    read.is_ok() && head.contains("\"format\"") && head.contains("\"brickvol\"")
}

#[cfg(unix)]
fn file_id(m: &std::fs::Metadata) -> Option<(u64, u64)> {
    use std::os::unix::fs::MetadataExt;
    Some((m.dev(), m.ino()))
}

#[cfg(not(unix))]
fn file_id(_: &std::fs::Metadata) -> Option<(u64, u64)> {
    None
}

fn with_suffix(p: &Path, suffix: &str) -> PathBuf {
    let mut s = p.as_os_str().to_owned();
    s.push(suffix);
    PathBuf::from(s)
}

impl Output {
    /// Checks `path` under `rules`; nothing is created yet.
    pub fn prepare(path: &Path, rules: &Rules) -> Result<Output> {
        let flag = rules.flag;
        let shown = path.display();
        if path.as_os_str().as_encoded_bytes().ends_with(b"/") {
            bail!("{flag} {shown} ends with '/': name the file to write, such as {shown}out.nrrd");
        }
        let name = match path.components().next_back() {
            Some(Component::Normal(n)) => n.to_owned(),
            _ => bail!("{flag} {shown} has no file name: name the file to write"),
        };
        let target = brickvol_store::resolve_path(path);
        let dir = target
            .parent()
            .map(Path::to_path_buf)
            .unwrap_or_else(|| PathBuf::from("/"));
        // Inside a store (or the store being read, however it is spelled): refused, because
        // writing there can destroy it (a file it has mapped, its manifest).
        let stores: Vec<PathBuf> = rules
            .stores
            .iter()
            .map(|s| brickvol_store::resolve_path(s))
            .collect();
        for a in dir.ancestors() {
            if stores.iter().any(|s| s == a) || is_store_dir(a) {
                bail!(
                    "{flag} {shown} is inside the store {}; writing there could damage it, choose a path outside the store",
                    a.display()
                );
            }
        }
        // The nearest existing ancestor must be a directory (one that is a file cannot get children).
        if let Some(a) = dir
            .ancestors()
            .find(|a| std::fs::symlink_metadata(a).is_ok())
            && !a.is_dir()
        {
            bail!(
                "{flag} {shown}: '{}' is a file, not a directory, so nothing can be written under it",
                a.file_name().unwrap_or(a.as_os_str()).to_string_lossy()
            );
        }
        let mut finals = vec![target.clone()];
        finals.extend(rules.neighbours.iter().map(|s| with_suffix(&target, s)));
        // Each as the user spelled it, for messages.
        let mut spelled = vec![path.to_path_buf()];
        spelled.extend(rules.neighbours.iter().map(|s| with_suffix(path, s)));
        // The same file as one of a store's (a hard link elsewhere): writing it would change
        // the store under its reader.
        let store_files: Vec<((u64, u64), PathBuf)> = stores
            .iter()
            .filter_map(|s| std::fs::read_dir(s).ok())
            .flatten()
            .flatten()
            .filter_map(|e| {
                let m = std::fs::metadata(e.path()).ok()?;
                Some((file_id(&m)?, e.path()))
            })
            .collect();
        for (f, named) in finals.iter().zip(&spelled) {
            let Ok(m) = std::fs::metadata(f) else {
                continue;
            };
            if m.is_dir() {
                bail!(
                    "{flag} {shown}: {} is a directory; name a file",
                    named.display()
                );
            }
            if let Some((_, p)) =
                file_id(&m).and_then(|id| store_files.iter().find(|(sid, _)| *sid == id))
            {
                bail!(
                    "{flag} {shown}: {} is the same file as {} of the store being read; choose another path",
                    named.display(),
                    p.display()
                );
            }
            if !rules.replace {
                bail!("{} exists; {}", named.display(), rules.replace_hint);
            }
        }
        // A temporary name nobody uses: then everything found there later is ours to remove.
        let name = name.to_string_lossy();
        let (temp, temps) = (0u32..)
            .map(|n| {
                let t = dir.join(format!(".brickvol-{}-{n}-{name}", std::process::id()));
                let ts: Vec<PathBuf> = rules
                    .neighbours
                    .iter()
                    .map(|s| with_suffix(&t, s))
                    .collect();
                (t, ts)
            })
            .find(|(t, ts)| {
                std::fs::symlink_metadata(t).is_err()
                    && ts.iter().all(|t| std::fs::symlink_metadata(t).is_err())
            })
            .expect("a free temporary name");
        Ok(Output {
            neighbours: temps.into_iter().zip(finals.into_iter().skip(1)).collect(),
            target,
            temp,
            committed: false,
        })
    }

    /// A file computed from `store` (an image, a plot): replaced after success if it exists, never
    /// inside the store or one of its files.
    pub fn from_store(path: &Path, flag: &str, store: &Path) -> Result<Output> {
        Output::prepare(
            path,
            &Rules {
                flag,
                replace: true,
                replace_hint: "",
                stores: &[store],
                neighbours: &[],
            },
        )
    }

    /// Writes the whole output through `write` (buffered), syncs it to disk and moves it into
    /// place; on any error the old file stays and the temporary is removed.
    pub fn write_with(
        self,
        write: impl FnOnce(&mut std::io::BufWriter<std::fs::File>) -> std::io::Result<()>,
    ) -> Result<()> {
        let temp = self.begin()?;
        let done = (|| -> std::io::Result<()> {
            let mut w = std::io::BufWriter::new(std::fs::File::create(temp)?);
            write(&mut w)?;
            w.into_inner().map_err(|e| e.into_error())?.sync_all()
        })();
        done.with_context(|| format!("cannot write {}", self.target.display()))?;
        self.commit()
    }

    /// Creates the parent directories (as `build` does) and returns where the writer writes.
    pub fn begin(&self) -> Result<&Path> {
        if let Some(dir) = self.target.parent() {
            std::fs::create_dir_all(dir)
                .with_context(|| format!("cannot create {}", dir.display()))?;
        }
        Ok(&self.temp)
    }

    /// Moves the finished output (and the neighbours the writer created) into place: the
    /// neighbours first, the file itself last, then syncs the directory.
    pub fn commit(mut self) -> Result<()> {
        for (t, f) in &self.neighbours {
            if t.exists() {
                std::fs::rename(t, f).with_context(|| format!("cannot write {}", f.display()))?;
            }
        }
        std::fs::rename(&self.temp, &self.target)
            .with_context(|| format!("cannot write {}", self.target.display()))?;
        self.committed = true;
        if let Some(dir) = self.target.parent()
            && let Ok(d) = std::fs::File::open(dir)
        {
            let _ = d.sync_all();
        }
        Ok(())
    }
}

impl Drop for Output {
    fn drop(&mut self) {
        if !self.committed {
            let _ = std::fs::remove_file(&self.temp);
            for (t, _) in &self.neighbours {
                let _ = std::fs::remove_file(t);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rules<'a>(stores: &'a [&'a Path], replace: bool) -> Rules<'a> {
        Rules {
            flag: "-o",
            replace,
            replace_hint: "pass --force to replace it",
            stores,
            neighbours: &[".json"],
        }
    }

    #[test]
    fn failure_keeps_the_old_file_and_removes_temporaries() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("a.raw");
        std::fs::write(&out, b"old").unwrap();
        {
            let o = Output::prepare(&out, &rules(&[], true)).unwrap();
            let t = o.begin().unwrap();
            std::fs::write(t, b"partial").unwrap();
            std::fs::write(with_suffix(t, ".json"), b"{}").unwrap();
            // Dropped without commit.
        }
        assert_eq!(std::fs::read(&out).unwrap(), b"old");
        let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
        assert_eq!(names.len(), 1);

        let o = Output::prepare(&out, &rules(&[], true)).unwrap();
        let t = o.begin().unwrap();
        std::fs::write(t, b"new").unwrap();
        std::fs::write(with_suffix(t, ".json"), b"{}").unwrap();
        o.commit().unwrap();
        assert_eq!(std::fs::read(&out).unwrap(), b"new");
        assert_eq!(std::fs::read(dir.path().join("a.raw.json")).unwrap(), b"{}");
        assert!(Output::prepare(&out, &rules(&[], false)).is_err());
    }

    #[test]
    fn paths_inside_stores_and_without_names_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let st = dir.path().join("s.bvol");
        std::fs::create_dir(&st).unwrap();
        std::fs::write(
            st.join("manifest.json"),
            "{\n  \"format\": \"brickvol\",\n  \"format_major\": 1\n}",
        )
        .unwrap();
        for p in [st.join("x.raw"), st.join("new/x.raw"), st.join("./y.raw")] {
            let e = Output::prepare(&p, &rules(&[], true)).err().unwrap();
            assert!(e.to_string().contains("inside the store"), "{e}");
        }
        assert!(!st.join("new").exists());
        let other = dir.path().join("damaged.bvol");
        std::fs::create_dir(&other).unwrap();
        let e = Output::prepare(&other.join("x.raw"), &rules(&[other.as_path()], true))
            .err()
            .unwrap();
        assert!(e.to_string().contains("inside the store"), "{e}");
        for p in ["d/", ".", ".."] {
            assert!(
                Output::prepare(Path::new(p), &rules(&[], true)).is_err(),
                "{p}"
            );
        }
    }
}
