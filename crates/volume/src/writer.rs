//! Streaming volume writers: slices go out as they come, so writing never holds a whole volume.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use crate::error::{Result, VolumeError};
use crate::grid::Grid;
use crate::orientation::Orientation;
use crate::reader::RawLayout;
use crate::scalar::{Endian, ScalarType};

/// Receives a volume z-slice by z-slice (stored type, native byte order, x fastest).
pub trait VolumeWriter {
    /// Appends whole slices.
    fn write_slices(&mut self, data: &[u8]) -> Result<()>;
    /// Flushes and checks that exactly `dims[2]` slices were written.
    fn finish(self: Box<Self>) -> Result<()>;
}

/// Output formats by file extension.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WriteFormat {
    /// Headerless little-endian voxels plus a `NAME.raw.json` sidecar with the layout.
    Raw,
    Nrrd,
    Vtk,
}

impl WriteFormat {
    pub fn from_path(path: &Path) -> Result<WriteFormat> {
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().to_ascii_lowercase())
            .unwrap_or_default();
        if name.ends_with(".nrrd") {
            Ok(WriteFormat::Nrrd)
        } else if name.ends_with(".vtk") {
            Ok(WriteFormat::Vtk)
        } else if name.ends_with(".raw") || name.ends_with(".bin") {
            Ok(WriteFormat::Raw)
        } else {
            Err(VolumeError::Invalid(format!(
                "{}: cannot tell the output format; name it .raw, .nrrd or .vtk",
                path.display()
            )))
        }
    }
}

/// Creates a writer for `path`, choosing the format by extension.
pub fn create_writer(path: &Path, grid: Grid, scalar: ScalarType) -> Result<Box<dyn VolumeWriter>> {
    create_writer_oriented(path, grid, scalar, None)
}

/// [`create_writer`] for a volume of known `orientation`, which NRRD files keep (as `space:
/// left-posterior-superior` and signed `space directions`); raw and VTK legacy files cannot.
pub fn create_writer_oriented(
    path: &Path,
    grid: Grid,
    scalar: ScalarType,
    orientation: Option<Orientation>,
) -> Result<Box<dyn VolumeWriter>> {
    grid.validate(&path.display().to_string())?;
    match WriteFormat::from_path(path)? {
        WriteFormat::Raw => Ok(Box::new(RawWriter::create(path, grid, scalar, true)?)),
        WriteFormat::Nrrd => crate::formats::create_nrrd(path, grid, scalar, orientation),
        WriteFormat::Vtk => crate::formats::create_vtk(path, grid, scalar),
    }
}

/// Little-endian voxels with nothing before them; optionally a JSON sidecar describing them.
pub struct RawWriter {
    path: PathBuf,
    out: BufWriter<File>,
    slice_bytes: usize,
    slices_left: usize,
}

impl RawWriter {
    pub fn create(path: &Path, grid: Grid, scalar: ScalarType, sidecar: bool) -> Result<RawWriter> {
        let file = File::create(path).map_err(|e| VolumeError::io(path, e))?;
        if sidecar {
            let mut layout = RawLayout::new(grid.dims, scalar.source());
            layout.spacing = grid.spacing;
            layout.origin = grid.origin;
            layout.endian = Endian::Little;
            let mut side = path.as_os_str().to_owned();
            side.push(".json");
            layout.write_sidecar(Path::new(&side))?;
        }
        Ok(RawWriter::from_file(path, file, grid, scalar))
    }

    /// Wraps an already positioned file (used by formats whose header precedes raw voxels).
    pub fn from_file(path: &Path, file: File, grid: Grid, scalar: ScalarType) -> RawWriter {
        RawWriter {
            path: path.into(),
            out: BufWriter::with_capacity(1 << 20, file),
            slice_bytes: grid.slice_voxels() * scalar.size(),
            slices_left: grid.dims[2],
        }
    }
}

impl VolumeWriter for RawWriter {
    fn write_slices(&mut self, data: &[u8]) -> Result<()> {
        if !data.len().is_multiple_of(self.slice_bytes)
            || data.len() / self.slice_bytes > self.slices_left
        {
            return Err(VolumeError::Invalid(format!(
                "{}: {} bytes is not a whole number of slices within the volume",
                self.path.display(),
                data.len()
            )));
        }
        self.slices_left -= data.len() / self.slice_bytes;
        // The store and every in-memory buffer are little-endian (the crate requires a
        // little-endian host), so bytes go out as they are.
        self.out
            .write_all(data)
            .map_err(|e| VolumeError::io(&self.path, e))
    }

    fn finish(mut self: Box<Self>) -> Result<()> {
        if self.slices_left != 0 {
            return Err(VolumeError::Invalid(format!(
                "{}: {} slices were never written",
                self.path.display(),
                self.slices_left
            )));
        }
        self.out
            .flush()
            .map_err(|e| VolumeError::io(&self.path, e))?;
        self.out
            .get_ref()
            .sync_all()
            .map_err(|e| VolumeError::io(&self.path, e))
    }
}
