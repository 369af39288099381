//! Uniform scalar volumes for brickvol: grid geometry, scalar types and streaming readers/writers.
//!
//! - [`Grid`]: dims, anisotropic spacing and origin of a uniform grid (x fastest); [`Region`] a box in it.
//! - [`ScalarType`]: the four stored voxel types (u8, u16, i16, f32); [`SourceType`] the wider set
//!   files hold, converted on read by the one [`Decoder`] (with a warning when values change).
//! - [`VolumeReader`]: a volume delivered z-slice by z-slice. [`open`] picks the reader for a path:
//!   raw (+ JSON sidecar), NRRD, NIfTI-1, VTK legacy, or a directory of PNG/TIFF slices.
//!   Uncompressed data is memory-mapped ([`MappedReader`]); compressed data streams ([`StreamReader`]).
//!   [`open_memory`] opens the same formats from bytes in memory (what the fuzz targets drive).
//! - [`Orientation`]: where the voxel axes point in the patient (NIfTI qform/sform, NRRD `space
//!   directions`), read where the file says it.
//! - [`VolumeWriter`]: the reverse, for raw, NRRD and VTK legacy ([`create_writer`]).
//!
//! ```
//! use brickvol_volume::{open_raw, read_all, RawLayout, SourceType, VolumeReader};
//! # let dir = tempfile::tempdir().unwrap();
//! # let path = dir.path().join("ct.raw");
//! std::fs::write(&path, [1u8, 2, 3, 4, 5, 6, 7, 8]).unwrap();
//! let mut reader = open_raw(&path, &RawLayout::new([2, 2, 2], SourceType::U8)).unwrap();
//! let mut slice = [0u8; 4];
//! reader.read_slices(1, &mut slice).unwrap();
//! assert_eq!(slice, [5, 6, 7, 8]);
//! ```

#[cfg(not(target_endian = "little"))]
compile_error!(
    "brickvol keeps voxels little-endian in memory and on disk; big-endian hosts are not supported"
);

pub mod error;
pub mod formats;
pub mod grid;
mod input;
pub mod memory;
mod mmap;
pub mod orientation;
pub mod reader;
pub mod scalar;
pub mod writer;

pub use error::{Result, VolumeError};
pub use grid::{AXES, Grid, Region, checked_product};
pub use memory::MemoryReader;
pub use orientation::{Direction, Orientation};
pub use reader::{
    MappedReader, OpenOptions, RawLayout, StreamReader, VolumeInfo, VolumeReader, open,
    open_memory, open_raw, read_all,
};
pub use scalar::{Decoder, Endian, Lost, Scalar, ScalarType, SourceType};
pub use writer::{RawWriter, VolumeWriter, WriteFormat, create_writer, create_writer_oriented};
