//! Every file a command writes, and every file it reads besides the store, written and read so
//! that nothing a user holds is lost.
//!
//! [`Output::prepare`] checks one output path before any work: it must name a regular file (not a
//! FIFO or device, however linked), not inside a store (a directory holding a brickvol manifest or
//! a build's marker, or the store being read), not the same file as one of the store's, and
//! (unless replacing is allowed) not an existing file; its name and the hidden temporary beside it
//! must fit a file name's 255 bytes. [`Output::write`] writes the whole output under the
//! temporary name (in the same directory, ending with the output's own extension, so format
//! detection by extension sees the same kind) and syncs it; [`Output::commit`] renames it and its
//! neighbours (a raw file's `.json` sidecar) into place. An `Output` dropped without commit
//! removes only the temporaries it created; a file that was at the path stays as it was.
//!
//! [`Files`] holds all of one command's outputs and the other files it reads (`--tf`,
//! `--scene`): an output that is an input or another output (the same path or the same inode,
//! through links) is refused before any work, inputs are read only from regular files of bounded
//! size, and [`Files::commit`] renames the outputs only after every one of them was written.
//!
//! A killed process can leave a `.brickvol-PID-N-NAME` temporary (or an isosurface's spool
//! files, named after it) behind, never a truncated output; the next output prepared in that
//! directory removes those whose process is gone.

use std::path::{Component, Path, PathBuf};

use anyhow::{Context, Result, bail};

/// The longest file name (in bytes) the common file systems allow (ext4, XFS, Btrfs, tmpfs).
const NAME_MAX: usize = 255;
/// Bytes kept free in a temporary's name for what is appended to it: a neighbour's suffix
/// (`.json`) or the spool of an isosurface (`.spool.triangles` in place of the extension).
const SUFFIX_ROOM: usize = 24;
/// The largest text input (`--tf`, `--scene`, `--tf2d`) read: far above any transfer function
/// or scene (a 2D function of 20,000 widgets is 3 MB), far below what would strain memory.
pub const MAX_TEXT_INPUT: u64 = 16 << 20;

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
    /// The flag and the path as the user gave them, for messages.
    flag: String,
    shown: PathBuf,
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

/// The identity of the file at `path` (links followed), if it exists.
fn id_of(path: &Path) -> Option<(u64, u64)> {
    std::fs::metadata(path).ok().and_then(|m| file_id(&m))
}

/// What a file that is neither a regular file nor a directory is, in words.
fn special_kind(m: &std::fs::Metadata) -> Option<&'static str> {
    let t = m.file_type();
    if t.is_file() || t.is_dir() {
        return None;
    }
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        if t.is_fifo() {
            return Some("a FIFO (named pipe)");
        }
        if t.is_char_device() {
            return Some("a character device");
        }
        if t.is_block_device() {
            return Some("a block device");
        }
        if t.is_socket() {
            return Some("a socket");
        }
    }
    Some("not a regular file")
}

fn with_suffix(p: &Path, suffix: &str) -> PathBuf {
    let mut s = p.as_os_str().to_owned();
    s.push(suffix);
    PathBuf::from(s)
}

/// Removes the temporaries (`.brickvol-PID-N-NAME`, and spool files named after them) that
/// processes which no longer run left in `dir`: a killed command's, never a running one's (by
/// PID liveness), never anything else (by name and file type). Linux only (`/proc`).
fn remove_stale_temporaries(dir: &Path) {
    if !cfg!(target_os = "linux") {
        return;
    }
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    let me = std::process::id();
    for e in entries.flatten() {
        let name = e.file_name();
        let Some(pid) = temporary_pid(&name.to_string_lossy()) else {
            continue;
        };
        if pid == me || Path::new(&format!("/proc/{pid}")).exists() {
            continue;
        }
        if e.file_type().is_ok_and(|t| t.is_file()) {
            let _ = std::fs::remove_file(e.path());
        }
    }
}

/// The PID in a temporary's name `.brickvol-PID-N-…`, if `name` is one.
fn temporary_pid(name: &str) -> Option<u32> {
    let rest = name.strip_prefix(".brickvol-")?;
    let (pid, rest) = rest.split_once('-')?;
    let (n, _) = rest.split_once('-')?;
    let digits = |s: &str| !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit());
    if !digits(pid) || !digits(n) {
        return None;
    }
    pid.parse().ok()
}

impl Output {
    /// Checks `path` under `rules`; nothing is created yet (stale temporaries of killed runs in
    /// its directory are removed).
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
        let longest = rules.neighbours.iter().map(|n| n.len()).max().unwrap_or(0);
        if name.len() + longest > NAME_MAX {
            bail!(
                "{flag} {shown}: the file name is {} bytes{}; a file name may have at most \
                 {NAME_MAX}: choose a shorter name",
                name.len(),
                if longest > 0 {
                    format!(" (and its sidecar adds {longest})")
                } else {
                    String::new()
                }
            );
        }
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
            // A rename would put a regular file in place of the device or FIFO (a link to
            // /dev/null would replace /dev/null): such a path is refused.
            if let Some(kind) = special_kind(&m) {
                bail!(
                    "{flag} {shown}: {} is {kind}, not a regular file; brickvol writes regular \
                     files only: name a file",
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
        remove_stale_temporaries(&dir);
        // A temporary name nobody uses: then everything found there later is ours to remove. A
        // long name is shortened to its extension, so that the temporary (and what is appended
        // to it) fits a file name.
        let name = name.to_string_lossy();
        let pid = std::process::id();
        let short = match Path::new(name.as_ref()).extension() {
            Some(e) => format!("~.{}", e.to_string_lossy()),
            None => "~".to_string(),
        };
        let (temp, temps) = (0u32..)
            .map(|n| {
                let mut t = format!(".brickvol-{pid}-{n}-{name}");
                if t.len() + SUFFIX_ROOM > NAME_MAX {
                    t = format!(".brickvol-{pid}-{n}-{short}");
                }
                let t = dir.join(t);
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
            flag: flag.to_string(),
            shown: path.to_path_buf(),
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

    /// Writes the whole output under its temporary name through `write` (buffered) and syncs it
    /// to disk; [`Output::commit`] then moves it into place. On an error the temporary is
    /// removed and the message names the output.
    pub fn write(
        &self,
        write: impl FnOnce(&mut std::io::BufWriter<std::fs::File>) -> std::io::Result<()>,
    ) -> Result<()> {
        let temp = self.begin()?;
        let done = (|| -> std::io::Result<()> {
            let mut w = std::io::BufWriter::new(std::fs::File::create(temp)?);
            write(&mut w)?;
            w.into_inner().map_err(|e| e.into_error())?.sync_all()
        })();
        if done.is_err() {
            let _ = std::fs::remove_file(temp);
        }
        done.with_context(|| format!("cannot write {}", self.shown.display()))
    }

    /// [`Output::write`] then [`Output::commit`]: for a command with this one output.
    pub fn write_with(
        self,
        write: impl FnOnce(&mut std::io::BufWriter<std::fs::File>) -> std::io::Result<()>,
    ) -> Result<()> {
        self.write(write)?;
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

    /// The path as the user gave it.
    pub fn path(&self) -> &Path {
        &self.shown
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
            .with_context(|| format!("cannot write {}", self.shown.display()))?;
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

/// A file a command reads besides the store, as [`Files`] remembers it.
struct Input {
    flag: String,
    shown: PathBuf,
    resolved: PathBuf,
    id: Option<(u64, u64)>,
}

/// All the files of one command but its store: the outputs it will write and the other files it
/// reads. See the module documentation.
pub struct Files {
    store: PathBuf,
    inputs: Vec<Input>,
    outputs: Vec<Output>,
}

/// Which output of a [`Files`].
#[derive(Clone, Copy, Debug)]
pub struct Slot(usize);

impl Files {
    /// The files of a command that reads `store` (outputs may not be inside it).
    pub fn new(store: &Path) -> Files {
        Files {
            store: store.to_path_buf(),
            inputs: Vec::new(),
            outputs: Vec::new(),
        }
    }

    /// Adds an output computed from the store (replaced after success if it exists): checked by
    /// [`Output::prepare`], then against the inputs and the other outputs.
    pub fn output(&mut self, path: &Path, flag: &str) -> Result<Slot> {
        let out = Output::from_store(path, flag, &self.store)?;
        let id = id_of(&out.target);
        for o in &self.outputs {
            if o.target == out.target || (id.is_some() && id_of(&o.target) == id) {
                bail!(
                    "{flag} {} and {} {} are the same file: one would overwrite the other; give \
                     each its own path",
                    path.display(),
                    o.flag,
                    o.shown.display()
                );
            }
        }
        for i in &self.inputs {
            if i.resolved == out.target || (id.is_some() && i.id == id) {
                bail!(
                    "{flag} {} is the same file as {} {}, which this command reads: writing it \
                     would lose it; choose another output path",
                    path.display(),
                    i.flag,
                    i.shown.display()
                );
            }
        }
        self.outputs.push(out);
        Ok(Slot(self.outputs.len() - 1))
    }

    /// Reads a text input (`--tf`, `--scene`) named by `flag`: a regular file (a FIFO would
    /// block, a device never end) of at most [`MAX_TEXT_INPUT`] bytes, UTF-8 with its byte
    /// order mark dropped, and not one of the outputs.
    pub fn read_text(&mut self, flag: &str, path: &Path, what: &str) -> Result<String> {
        let shown = path.display();
        let m = std::fs::metadata(path)
            .with_context(|| format!("{flag} {shown}: cannot read the {what}"))?;
        if m.is_dir() {
            bail!("{flag} {shown} is a directory; give the {what} file");
        }
        if let Some(kind) = special_kind(&m) {
            bail!("{flag} {shown} is {kind}; give the {what} as a regular file");
        }
        if m.len() > MAX_TEXT_INPUT {
            bail!(
                "{flag} {shown} is {} bytes; a {what} file is at most {} MiB (is it the right file?)",
                m.len(),
                MAX_TEXT_INPUT >> 20
            );
        }
        let resolved = brickvol_store::resolve_path(path);
        let id = file_id(&m);
        for o in &self.outputs {
            if o.target == resolved || (id.is_some() && id_of(&o.target) == id) {
                bail!(
                    "{flag} {shown} is the same file as {} {}, which this command writes: \
                     writing it would lose it; choose another output path",
                    o.flag,
                    o.shown.display()
                );
            }
        }
        let text = read_regular(path, MAX_TEXT_INPUT)
            .with_context(|| format!("{flag} {shown}: cannot read the {what}"))?;
        let text = String::from_utf8(text).map_err(|e| {
            anyhow::anyhow!(
                "{flag} {shown}: the {what} is not UTF-8 text (invalid byte at {}); give a JSON file",
                e.utf8_error().valid_up_to()
            )
        })?;
        self.inputs.push(Input {
            flag: flag.to_string(),
            shown: path.to_path_buf(),
            resolved,
            id,
        });
        Ok(text
            .strip_prefix('\u{feff}')
            .map(str::to_string)
            .unwrap_or(text))
    }

    /// Writes the output in `slot` under its temporary name ([`Output::write`]).
    pub fn write(
        &self,
        slot: Slot,
        write: impl FnOnce(&mut std::io::BufWriter<std::fs::File>) -> std::io::Result<()>,
    ) -> Result<()> {
        self.outputs[slot.0].write(write)
    }

    /// Moves every output into place, once all were written: a command that fails on its second
    /// output has replaced nothing.
    pub fn commit(self) -> Result<()> {
        for o in self.outputs {
            o.commit()?;
        }
        Ok(())
    }
}

/// Reads at most `cap` bytes of a regular file, opened without blocking (a FIFO swapped in after
/// the check would otherwise wait for a writer) and checked again once open.
fn read_regular(path: &Path, cap: u64) -> std::io::Result<Vec<u8>> {
    use std::io::Read;
    let mut o = std::fs::OpenOptions::new();
    o.read(true);
    #[cfg(unix)]
    std::os::unix::fs::OpenOptionsExt::custom_flags(&mut o, libc::O_NONBLOCK);
    let f = o.open(path)?;
    let m = f.metadata()?;
    if !m.is_file() {
        return Err(std::io::Error::other("not a regular file"));
    }
    let mut bytes = Vec::with_capacity(m.len().min(cap) as usize);
    f.take(cap + 1).read_to_end(&mut bytes)?;
    if bytes.len() as u64 > cap {
        return Err(std::io::Error::other(format!(
            "it grew past {} MiB while being read",
            cap >> 20
        )));
    }
    Ok(bytes)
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
