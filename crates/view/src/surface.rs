//! Extracting the isosurface of the view's isovalue in the background, to PLY, OBJ, VTK or STL.
//!
//! [`Extraction::start`] runs `brickvol_iso`'s out-of-core extraction of one level on its own
//! thread (the bricks that cannot cross are never read; the mesh streams into a spool beside the
//! output, so a surface larger than memory is never held whole), reports its progress in bricks,
//! and can be cancelled. The file is written under a temporary name and then linked into place
//! only if nothing is there: an existing file is never replaced, and a cancelled or failed
//! extraction leaves nothing behind.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::Instant;

use brickvol_iso::extract::Room;
use brickvol_iso::{Extractor, IsoOptions, MeshFormat, MeshSink, Spool, write_source};
use brickvol_store::Store;

/// What a finished extraction wrote.
#[derive(Clone, Debug, PartialEq)]
pub struct Extracted {
    /// The file.
    pub path: PathBuf,
    /// Vertices and triangles of the surface.
    pub vertices: usize,
    /// Triangles.
    pub triangles: usize,
    /// Bytes of the file.
    pub bytes: u64,
    /// Wall seconds, extraction and writing.
    pub seconds: f64,
}

/// An extraction in the background (see the module documentation).
pub struct Extraction {
    cancel: Arc<AtomicBool>,
    progress: Arc<[AtomicU64; 2]>,
    thread: Option<JoinHandle<Result<Extracted, String>>>,
    path: PathBuf,
    iso: f32,
    level: usize,
}

/// A sink that stops the extraction (with an error) once `cancel` is set.
struct Cancellable<'a> {
    inner: &'a mut Spool,
    cancel: &'a AtomicBool,
}

fn cancelled() -> std::io::Error {
    std::io::Error::other("cancelled")
}

impl MeshSink for Cancellable<'_> {
    fn vertices(&mut self, positions: &[[f32; 3]], normals: &[[f32; 3]]) -> std::io::Result<()> {
        if self.cancel.load(Ordering::Relaxed) {
            return Err(cancelled());
        }
        self.inner.vertices(positions, normals)
    }

    fn triangles(&mut self, triangles: &[[u32; 3]]) -> std::io::Result<()> {
        if self.cancel.load(Ordering::Relaxed) {
            return Err(cancelled());
        }
        self.inner.triangles(triangles)
    }

    fn room(&mut self, vertices: usize, normals: usize, triangles: usize) -> Option<Room<'_>> {
        if self.cancel.load(Ordering::Relaxed) {
            // No room: the extraction falls back to `vertices`, which stops it.
            return None;
        }
        self.inner.room(vertices, normals, triangles)
    }
}

/// `DIR/.NAME.PID.part`: where the file is written before it is linked into place.
fn temporary(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map_or_else(|| "surface".into(), |n| n.to_string_lossy().into_owned());
    path.with_file_name(format!(".{name}.{}.part", std::process::id()))
}

impl Extraction {
    /// Starts extracting level `level` of `store` at `iso` into `path` (its extension names the
    /// format: `.ply`, `.obj`, `.vtk`, `.stl`). Fails at once, with what to do, when the format is
    /// unknown, the level does not exist or the file exists. `wake` is called when it finishes.
    pub fn start(
        store: Arc<Store>,
        iso: f32,
        level: usize,
        path: &Path,
        wake: Arc<dyn Fn() + Send + Sync>,
    ) -> Result<Extraction, String> {
        let format = MeshFormat::from_path(path, false).map_err(|e| e.to_string())?;
        if level >= store.level_count() {
            return Err(format!(
                "level {level}: the store has levels 0..{}",
                store.level_count()
            ));
        }
        if !iso.is_finite() {
            return Err(format!("isovalue {iso}: give a finite value"));
        }
        if path.symlink_metadata().is_ok() {
            return Err(format!(
                "{} exists; brickvol never replaces a file it did not make: choose another name",
                path.display()
            ));
        }
        let cancel = Arc::new(AtomicBool::new(false));
        let progress = Arc::new([AtomicU64::new(0), AtomicU64::new(0)]);
        let (c, p, out) = (cancel.clone(), progress.clone(), path.to_path_buf());
        let thread = std::thread::Builder::new()
            .name("brickvol-view-surface".into())
            .spawn(move || {
                let r = extract(&store, iso, level, &out, format, &c, &p);
                wake();
                r
            })
            .map_err(|e| format!("cannot start the extraction thread: {e}"))?;
        Ok(Extraction {
            cancel,
            progress,
            thread: Some(thread),
            path: path.to_path_buf(),
            iso,
            level,
        })
    }

    /// Bricks done and bricks in all (0, 0 before the first batch).
    pub fn progress(&self) -> (u64, u64) {
        (
            self.progress[0].load(Ordering::Relaxed),
            self.progress[1].load(Ordering::Relaxed),
        )
    }

    /// Asks the extraction to stop; it ends with an error saying so, and writes nothing.
    pub fn cancel(&self) {
        self.cancel.store(true, Ordering::Relaxed);
    }

    /// The file it writes, its isovalue and level.
    pub fn target(&self) -> (&Path, f32, usize) {
        (&self.path, self.iso, self.level)
    }

    /// Its result once it has finished (then `None` again after).
    pub fn finished(&mut self) -> Option<Result<Extracted, String>> {
        if !self.thread.as_ref()?.is_finished() {
            return None;
        }
        let t = self.thread.take()?;
        Some(
            t.join()
                .unwrap_or_else(|_| Err("the extraction thread panicked".into())),
        )
    }
}

impl Drop for Extraction {
    fn drop(&mut self) {
        self.cancel();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn extract(
    store: &Store,
    iso: f32,
    level: usize,
    path: &Path,
    format: MeshFormat,
    cancel: &AtomicBool,
    progress: &[AtomicU64; 2],
) -> Result<Extracted, String> {
    let t = Instant::now();
    let tmp = temporary(path);
    let shown = path.display();
    let options = IsoOptions {
        iso,
        level,
        ..Default::default()
    };
    let mut spool = Spool::create(&tmp.with_extension("spool"))
        .map_err(|e| format!("{shown}: cannot write the mesh's spool beside it: {e}"))?;
    let report = |done: u64, total: u64| {
        progress[0].store(done, Ordering::Relaxed);
        progress[1].store(total, Ordering::Relaxed);
    };
    let stats = Extractor::default()
        .isosurface_into(
            store,
            &options,
            &mut Cancellable {
                inner: &mut spool,
                cancel,
            },
            &report,
        )
        .map_err(|e| {
            if cancel.load(Ordering::Relaxed) {
                "extraction cancelled; nothing written".to_string()
            } else {
                format!("{shown}: the extraction failed: {e}")
            }
        })?;
    let mut mesh = spool
        .finish()
        .map_err(|e| format!("{shown}: cannot write the mesh: {e}"))?;
    // Removed afterwards only if this run made it: a file of that name that was there is kept.
    let mut made = false;
    let written = (|| -> Result<u64, String> {
        let file = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&tmp)
            .map_err(|e| format!("{}: {e}", tmp.display()))?;
        made = true;
        let mut w = std::io::BufWriter::new(file);
        write_source(&mut mesh, format, &mut w).map_err(|e| e.to_string())?;
        let file = w.into_inner().map_err(|e| e.error().to_string())?;
        file.sync_all().map_err(|e| e.to_string())?;
        // A hard link never replaces what is there: a file made meanwhile is kept.
        std::fs::hard_link(&tmp, path).map_err(|e| {
            if e.kind() == std::io::ErrorKind::AlreadyExists {
                format!("{shown} appeared meanwhile; it was kept, choose another name")
            } else {
                e.to_string()
            }
        })?;
        Ok(file.metadata().map(|m| m.len()).unwrap_or(0))
    })();
    if made {
        let _ = std::fs::remove_file(&tmp);
    }
    let bytes = written.map_err(|e| format!("{shown}: cannot write the mesh: {e}"))?;
    Ok(Extracted {
        path: path.to_path_buf(),
        vertices: stats.vertices,
        triangles: stats.triangles,
        bytes,
        seconds: t.elapsed().as_secs_f64(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use brickvol_store::{BuildOptions, NoProgress, build};

    fn store(dir: &Path) -> Arc<Store> {
        let mut r = brickvol_synthetic::dataset("sphere", Some([24, 24, 24]), 0).unwrap();
        let out = dir.join("s.bvol");
        let opts = BuildOptions {
            brick: 8,
            ..Default::default()
        };
        build(r.as_mut(), &out, &opts, &NoProgress).unwrap();
        Arc::new(Store::open(&out).unwrap())
    }

    fn files(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| n != "s.bvol")
            .collect();
        v.sort();
        v
    }

    /// The background extraction writes the surface `brickvol_iso::isosurface` makes (read back
    /// from the PLY: the same vertices and triangles), reports its bricks, and leaves nothing
    /// else beside it; an existing file is refused untouched.
    #[test]
    fn extraction_writes_the_isosurface_and_never_replaces_a_file() {
        let dir = tempfile::tempdir().unwrap();
        let store = store(dir.path());
        let iso = 0.5
            * (store.manifest().value_range.unwrap()[0] as f32
                + store.manifest().value_range.unwrap()[1] as f32);
        let path = dir.path().join("ball.ply");
        let mut e = Extraction::start(store.clone(), iso, 0, &path, Arc::new(|| {})).unwrap();
        let done = loop {
            if let Some(r) = e.finished() {
                break r.unwrap();
            }
            std::thread::sleep(std::time::Duration::from_millis(5));
        };
        let (n, total) = e.progress();
        assert!(total > 0 && n == total, "{n}/{total}");
        let (want, _) = brickvol_iso::isosurface(
            &store,
            &IsoOptions {
                iso,
                ..Default::default()
            },
        )
        .unwrap();
        let mut r = std::io::BufReader::new(std::fs::File::open(&path).unwrap());
        let got = brickvol_iso::read_mesh(&mut r, MeshFormat::PlyBinary).unwrap();
        assert!(!want.triangles.is_empty());
        assert_eq!(got.positions, want.positions);
        assert_eq!(got.triangles, want.triangles);
        assert_eq!(
            (done.vertices, done.triangles),
            (want.positions.len(), want.triangles.len())
        );
        assert_eq!(done.bytes, std::fs::metadata(&path).unwrap().len());
        assert_eq!(files(dir.path()), ["ball.ply"]);
        // Again to the same name: refused, the file kept as it was.
        let before = std::fs::read(&path).unwrap();
        let err = Extraction::start(store.clone(), iso, 0, &path, Arc::new(|| {}))
            .err()
            .unwrap();
        assert!(
            err.contains("exists") && err.contains("another name"),
            "{err}"
        );
        assert_eq!(std::fs::read(&path).unwrap(), before);
        for (p, l, want) in [("ball.xyz", 0, "ball.xyz"), ("b.ply", 9, "level 9")] {
            let err =
                Extraction::start(store.clone(), iso, l, &dir.path().join(p), Arc::new(|| {}))
                    .err()
                    .unwrap();
            assert!(err.contains(want), "{err}");
        }
    }

    /// A file that happens to have the temporary's name is never removed: the extraction fails
    /// and leaves it as it was.
    #[test]
    fn a_file_named_as_the_temporary_is_kept() {
        let dir = tempfile::tempdir().unwrap();
        let store = store(dir.path());
        let path = dir.path().join("ball.ply");
        let squatter = temporary(&path);
        std::fs::write(&squatter, b"mine").unwrap();
        let cancel = AtomicBool::new(false);
        let progress = [AtomicU64::new(0), AtomicU64::new(0)];
        let iso = 0.5
            * (store.manifest().value_range.unwrap()[0] as f32
                + store.manifest().value_range.unwrap()[1] as f32);
        let err = extract(
            &store,
            iso,
            0,
            &path,
            MeshFormat::PlyBinary,
            &cancel,
            &progress,
        )
        .unwrap_err();
        assert!(err.contains("cannot write"), "{err}");
        assert_eq!(std::fs::read(&squatter).unwrap(), b"mine");
        assert!(!path.exists());
    }

    /// A cancelled extraction ends with "cancelled" and leaves no file, spool or temporary.
    #[test]
    fn a_cancelled_extraction_writes_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let store = store(dir.path());
        let path = dir.path().join("ball.obj");
        let cancel = AtomicBool::new(true);
        let progress = [AtomicU64::new(0), AtomicU64::new(0)];
        let r = extract(&store, 0.5, 0, &path, MeshFormat::Obj, &cancel, &progress);
        let err = r.unwrap_err();
        assert!(err.contains("cancelled"), "{err}");
        assert!(files(dir.path()).is_empty(), "{:?}", files(dir.path()));
    }
}
