//! File formats beyond raw: NRRD, NIfTI-1, VTK legacy and 2D slice stacks.
//!
//! Each format lives in its own module whose header says which subset it reads and writes. All
//! readers deliver z-slices through [`VolumeReader`]: uncompressed data is memory-mapped
//! ([`crate::MappedReader`]), gzip streams front to back ([`crate::StreamReader`] over a verifying
//! [`gzip::GzipReader`]), text is parsed
//! token by token ([`text::TextReader`]) and slice stacks decode one image per slice.

use std::path::Path;

use crate::error::Result;
use crate::grid::Grid;
use crate::orientation::Orientation;
use crate::reader::{VolumeInfo, VolumeReader};
use crate::scalar::ScalarType;
use crate::writer::VolumeWriter;

pub mod gzip;
pub mod nifti;
pub mod nrrd;
pub mod slices;
pub mod text;
pub(crate) mod util;
pub mod vtk;

/// Opens a NRRD file: attached (`.nrrd`) or detached (`.nhdr` + data file(s)), raw, gzip or ASCII.
pub fn open_nrrd(path: &Path) -> Result<Box<dyn VolumeReader>> {
    nrrd::open(path)
}

/// Opens a NIfTI-1 file: `.nii`, `.nii.gz` or a `.hdr`/`.img` pair.
pub fn open_nifti(path: &Path) -> Result<Box<dyn VolumeReader>> {
    nifti::open(path)
}

/// Opens a VTK legacy `STRUCTURED_POINTS` file (ASCII or BINARY).
pub fn open_vtk(path: &Path) -> Result<Box<dyn VolumeReader>> {
    vtk::open(path)
}

/// Opens a directory of 2D PNG/TIFF slices as a volume.
pub fn open_slices(path: &Path) -> Result<Box<dyn VolumeReader>> {
    slices::open(path)
}

/// Creates an attached, raw, little-endian NRRD file.
pub fn create_nrrd(
    path: &Path,
    grid: Grid,
    scalar: ScalarType,
    orientation: Option<Orientation>,
) -> Result<Box<dyn VolumeWriter>> {
    nrrd::create(path, grid, scalar, orientation)
}

/// Creates a VTK legacy BINARY (big-endian) `STRUCTURED_POINTS` file.
pub fn create_vtk(path: &Path, grid: Grid, scalar: ScalarType) -> Result<Box<dyn VolumeWriter>> {
    vtk::create(path, grid, scalar)
}

/// A reader plus what its format found in the header: warnings (such as a replaced zero spacing),
/// reported before the inner reader's own, and the volume's orientation.
pub(crate) struct Annotated {
    inner: Box<dyn VolumeReader>,
    info: VolumeInfo,
    notes: Vec<String>,
}

impl Annotated {
    /// Wraps `inner` only when there is something to say.
    pub(crate) fn wrap(inner: Box<dyn VolumeReader>, notes: Vec<String>) -> Box<dyn VolumeReader> {
        Annotated::oriented(inner, notes, None)
    }

    /// Wraps `inner`, giving it `orientation` (when the header told one).
    pub(crate) fn oriented(
        inner: Box<dyn VolumeReader>,
        notes: Vec<String>,
        orientation: Option<Orientation>,
    ) -> Box<dyn VolumeReader> {
        if notes.is_empty() && orientation.is_none() {
            return inner;
        }
        let mut info = inner.info().clone();
        info.orientation = orientation.or(info.orientation);
        Box::new(Annotated { inner, info, notes })
    }
}

impl VolumeReader for Annotated {
    fn info(&self) -> &VolumeInfo {
        &self.info
    }

    fn read_slices(&mut self, z0: usize, dst: &mut [u8]) -> Result<()> {
        self.inner.read_slices(z0, dst)
    }

    fn warnings(&self) -> Vec<String> {
        let mut w = self.notes.clone();
        w.extend(self.inner.warnings());
        w
    }
}
