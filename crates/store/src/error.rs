use std::path::PathBuf;
use std::sync::Arc;

use brickvol_volume::{ScalarType, VolumeError};

use crate::layout::BrickKey;

/// Errors of building, opening and reading a store. Messages name the store, the brick or the file
/// and say what to do.
///
/// Cloneable (I/O and volume errors are shared behind an `Arc`), so one failed decode can be handed
/// to every thread that waited for it and collected by the prefetcher.
#[derive(Clone, Debug, thiserror::Error)]
pub enum StoreError {
    /// Reading the input volume failed.
    #[error(transparent)]
    Volume(Arc<VolumeError>),
    /// A file of the store (or of the build) could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        #[source]
        source: Arc<std::io::Error>,
    },
    /// The store on disk is damaged or is not a store at all.
    #[error("{path}: {message}")]
    Corrupt {
        /// The store or the file in it.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// One brick's payload fails its checksum or does not decode.
    #[error("{path}: {key}: {message}; the store is damaged: verify it and rebuild it")]
    BadBrick {
        /// The store.
        path: PathBuf,
        /// The brick.
        key: BrickKey,
        /// What is wrong with it.
        message: String,
    },
    /// A level that the store does not have.
    #[error("level {level} does not exist; this store has levels 0..={}", levels - 1)]
    NoSuchLevel {
        /// The level asked for.
        level: usize,
        /// How many levels the store has (at least 1).
        levels: usize,
    },
    /// A brick outside its level's brick grid.
    #[error("{0} does not exist in this store")]
    NoSuchBrick(BrickKey),
    /// Voxels asked for as a type the store does not hold.
    #[error("the store holds {store} voxels, not {requested}")]
    WrongType {
        /// The store's type.
        store: ScalarType,
        /// The type asked for.
        requested: ScalarType,
    },
    /// A build option or a query that cannot be satisfied.
    #[error("{0}")]
    Invalid(String),
    /// The build was cancelled through its progress callback.
    #[error("build cancelled")]
    Cancelled,
    /// A build option outside what the build accepts. `option` is the [`crate::BuildOptions`]
    /// field (`brick`, `apron`, `max_levels`, `threads`, `memory`), so a front end can name its
    /// own flag for it; `what` and the message speak of the option, never of a flag.
    #[error("{what} {value}: {reason}")]
    InvalidOption {
        /// The [`crate::BuildOptions`] field ("brick").
        option: &'static str,
        /// The option in words ("brick edge").
        what: &'static str,
        /// The value given, with its unit where it has one ("64 MiB").
        value: String,
        /// Why it is refused and what would be accepted.
        reason: String,
    },
    /// Something is at the build's output path and [`crate::BuildOptions::overwrite`] is off.
    #[error(
        "{path} already exists; remove it, or set overwrite to replace it (only a store is replaced)"
    )]
    OutputExists {
        /// The output path.
        path: PathBuf,
    },
    /// The build's output path cannot be used: `reason` says why and what to do.
    #[error("{path}: {reason}")]
    BadOutput {
        /// The output path (or the leftover working directory in its way).
        path: PathBuf,
        /// Why it cannot be used and what to do.
        reason: String,
    },
}

impl StoreError {
    /// An I/O error on `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        StoreError::Io {
            path: path.into(),
            source: Arc::new(source),
        }
    }

    /// A damaged store or file at `path`.
    pub fn corrupt(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        StoreError::Corrupt {
            path: path.into(),
            message: message.into(),
        }
    }
}

impl From<VolumeError> for StoreError {
    fn from(e: VolumeError) -> Self {
        StoreError::Volume(Arc::new(e))
    }
}

/// `Result` with [`StoreError`].
pub type Result<T, E = StoreError> = std::result::Result<T, E>;
