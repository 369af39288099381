use std::path::PathBuf;

/// Everything that can go wrong while reading or writing a volume file.
///
/// Messages name the file, what is wrong and, where it helps, what to do about it.
#[derive(Debug, thiserror::Error)]
pub enum VolumeError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The file's header or structure is not what its format requires.
    #[error("{path}: {message}")]
    Format { path: PathBuf, message: String },
    /// The file ends before the data its header announces.
    #[error(
        "{path}: file holds {actual} bytes of voxel data but the header needs {expected}; the file is truncated or the header is wrong"
    )]
    Truncated {
        path: PathBuf,
        expected: u64,
        actual: u64,
    },
    /// Dimensions that are zero or whose voxel count or byte size overflows.
    #[error("{context}: {message}")]
    Size { context: String, message: String },
    /// A request (region, slice range, option) that does not fit the volume.
    #[error("{0}")]
    Invalid(String),
    #[error("unsupported: {0}")]
    Unsupported(String),
    /// A path whose format is not recognized and that has no raw sidecar: it needs its raw layout.
    #[error(
        "{path}: unknown format: not .nrrd/.nhdr, .nii/.nii.gz, .vtk or a slice directory, and no raw \
         sidecar (NAME.raw.json); a raw file needs its layout (dims, voxel type, byte order)"
    )]
    UnknownFormat {
        /// The path.
        path: PathBuf,
    },
}

impl VolumeError {
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        VolumeError::Io {
            path: path.into(),
            source,
        }
    }

    pub fn format(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        VolumeError::Format {
            path: path.into(),
            message: message.into(),
        }
    }
}

pub type Result<T, E = VolumeError> = std::result::Result<T, E>;
