//! A volume held in memory, for tests and small generated data.

use std::path::PathBuf;

use crate::error::Result;
use crate::grid::Grid;
use crate::reader::{VolumeInfo, VolumeReader, check_request};
use crate::scalar::Scalar;

/// A [`VolumeReader`] over voxels already in memory (x fastest).
pub struct MemoryReader {
    info: VolumeInfo,
    bytes: Vec<u8>,
}

impl MemoryReader {
    /// Panics if `values.len()` is not the grid's voxel count (a programming error, not input).
    pub fn new<T: Scalar>(grid: Grid, values: &[T]) -> Self {
        assert_eq!(
            values.len(),
            grid.dims.iter().product::<usize>(),
            "values do not fill the grid"
        );
        MemoryReader {
            info: VolumeInfo {
                grid,
                scalar: T::TYPE,
                source_type: T::TYPE.source(),
                format: "memory",
                path: PathBuf::from("memory"),
                orientation: None,
            },
            bytes: bytemuck::cast_slice(values).to_vec(),
        }
    }
}

impl VolumeReader for MemoryReader {
    fn info(&self) -> &VolumeInfo {
        &self.info
    }

    fn read_slices(&mut self, z0: usize, dst: &mut [u8]) -> Result<()> {
        check_request(&self.info, z0, dst)?;
        let start = z0 * self.info.slice_bytes();
        dst.copy_from_slice(&self.bytes[start..start + dst.len()]);
        Ok(())
    }
}
