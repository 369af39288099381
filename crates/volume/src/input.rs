//! Where a volume file's bytes come from: a file on disk, or a buffer in memory that stands for
//! one file ([`crate::open_memory`]: fuzzing, tests, data that never touched a disk).
//!
//! Readers ask an [`Input`] only for its length, a buffered stream from an offset, or the whole
//! content as one byte slice (a read-only memory map for files). Formats that name other files
//! (detached NRRD data files, the image of a NIfTI `.hdr`) ask for a sibling, which a memory
//! input refuses: it holds exactly one file.

use std::fs::File;
use std::io::{BufRead, BufReader, Cursor, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use memmap2::Mmap;

use crate::error::{Result, VolumeError};

#[derive(Clone, Debug)]
pub(crate) enum Input {
    File(PathBuf),
    /// One file's content; `path` names it in messages (and picks the format by extension).
    Memory {
        path: PathBuf,
        bytes: Arc<[u8]>,
    },
}

/// The whole content of an input, for the memory-mapped data path.
pub(crate) enum Bytes {
    Map(Mmap),
    Memory(Arc<[u8]>),
}

impl std::ops::Deref for Bytes {
    type Target = [u8];

    fn deref(&self) -> &[u8] {
        match self {
            Bytes::Map(m) => m,
            Bytes::Memory(b) => b,
        }
    }
}

impl Input {
    pub(crate) fn path(&self) -> &Path {
        match self {
            Input::File(p) | Input::Memory { path: p, .. } => p,
        }
    }

    /// Length in bytes.
    pub(crate) fn len(&self) -> Result<u64> {
        match self {
            Input::File(p) => Ok(std::fs::metadata(p)
                .map_err(|e| VolumeError::io(p, e))?
                .len()),
            Input::Memory { bytes, .. } => Ok(bytes.len() as u64),
        }
    }

    /// A buffered stream positioned at byte `offset` (at the end when `offset` is past it).
    pub(crate) fn open_at(&self, offset: u64) -> Result<Box<dyn BufRead + Send>> {
        match self {
            Input::File(p) => {
                let mut file = File::open(p).map_err(|e| VolumeError::io(p, e))?;
                file.seek(SeekFrom::Start(offset))
                    .map_err(|e| VolumeError::io(p, e))?;
                Ok(Box::new(BufReader::with_capacity(256 * 1024, file)))
            }
            Input::Memory { bytes, .. } => {
                let mut c = Cursor::new(bytes.clone());
                c.set_position(offset);
                Ok(Box::new(c))
            }
        }
    }

    /// The whole content: a read-only map of a file (see `mmap.rs` for why that is sound), or
    /// the buffer itself.
    pub(crate) fn bytes(&self) -> Result<Bytes> {
        match self {
            Input::File(p) => {
                let file = File::open(p).map_err(|e| VolumeError::io(p, e))?;
                let map = crate::mmap::map_readonly(&file).map_err(|e| VolumeError::io(p, e))?;
                Ok(Bytes::Map(map))
            }
            Input::Memory { bytes, .. } => Ok(Bytes::Memory(bytes.clone())),
        }
    }

    /// Another file this one names (`path` already resolved against this file's directory).
    pub(crate) fn sibling(&self, path: PathBuf) -> Result<Input> {
        match self {
            Input::File(_) => Ok(Input::File(path)),
            Input::Memory { path: me, .. } => Err(VolumeError::Unsupported(format!(
                "{}: the header names another file ({}); an in-memory input holds one file only, \
                 so open it from disk instead",
                me.display(),
                path.display()
            ))),
        }
    }

    /// Whether the file exists (a memory input has no siblings, so only itself exists).
    pub(crate) fn exists(&self) -> bool {
        match self {
            Input::File(p) => p.exists(),
            Input::Memory { .. } => true,
        }
    }

    pub(crate) fn is_memory(&self) -> bool {
        matches!(self, Input::Memory { .. })
    }
}
