use std::path::PathBuf;

use brickvol_volume::VolumeError;

/// Errors of building, opening and reading a store. Messages name the store, the brick or the file
/// and say what to do.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error(transparent)]
    Volume(#[from] VolumeError),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The store on disk is damaged or is not a store at all.
    #[error("{path}: {message}")]
    Corrupt { path: PathBuf, message: String },
    /// One brick's payload fails its checksum or does not decode.
    #[error(
        "{path}: brick level {level} ({x},{y},{z}): {message}; run `brickvol verify` and rebuild the store"
    )]
    BadBrick {
        path: PathBuf,
        level: u32,
        x: u32,
        y: u32,
        z: u32,
        message: String,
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
        option: &'static str,
        /// The option in words ("brick edge").
        what: &'static str,
        value: String,
        reason: String,
    },
    /// Something is at the build's output path and [`crate::BuildOptions::overwrite`] is off.
    #[error(
        "{path} already exists; remove it, or set overwrite to replace it (only a store is replaced)"
    )]
    OutputExists { path: PathBuf },
    /// The build's output path cannot be used: `reason` says why and what to do.
    #[error("{path}: {reason}")]
    BadOutput { path: PathBuf, reason: String },
}

impl StoreError {
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        StoreError::Io {
            path: path.into(),
            source,
        }
    }

    pub fn corrupt(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        StoreError::Corrupt {
            path: path.into(),
            message: message.into(),
        }
    }
}

pub type Result<T, E = StoreError> = std::result::Result<T, E>;
