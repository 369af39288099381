//! The generator framework: a [`Field`] computes rows of voxels on demand and [`Synthetic`] turns it
//! into a random-access [`VolumeReader`] that fills requested slices in parallel.

use std::path::PathBuf;

use brickvol_volume::{Grid, Orientation, Result, Scalar, VolumeError, VolumeInfo, VolumeReader};
use rayon::prelude::*;

/// A procedurally defined volume: rows of voxels computed from their indices alone.
///
/// `row` must be a pure function of `(y, z)` and the field's own parameters (and the per-slice
/// state from `slice`, itself a pure function of `z`), so results never depend on how a read is
/// split into slabs, threads or orders.
pub trait Field: Send + Sync {
    /// The stored voxel type.
    type Value: Scalar;
    /// Per-slice precomputation (geometry that depends on `z` only), shared by the slice's rows.
    type Slice: Send + Sync;

    fn slice(&self, z: usize) -> Self::Slice;

    /// Fills `out` (`dims[0]` voxels) with row `y` of slice `z`.
    fn row(&self, slice: &Self::Slice, y: usize, z: usize, out: &mut [Self::Value]);
}

/// A [`Field`] served as a [`VolumeReader`] (format "synthetic"): any slices, in any order, computed
/// on the fly in parallel over rows, so huge volumes never sit in memory.
pub struct Synthetic<F: Field> {
    info: VolumeInfo,
    field: F,
}

impl<F: Field> Synthetic<F> {
    /// `name` becomes the pseudo path `synthetic:NAME`. The grid is validated (non-zero dims whose
    /// voxel count fits, a slice that fits in memory, finite positive spacing).
    pub fn new(name: &str, grid: Grid, field: F) -> Result<Synthetic<F>> {
        let path = PathBuf::from(format!("synthetic:{name}"));
        let ctx = path.display().to_string();
        grid.validate(&ctx)?;
        let slice_bytes = grid.dims[0]
            .checked_mul(grid.dims[1])
            .and_then(|v| v.checked_mul(F::Value::TYPE.size()));
        if slice_bytes.is_none() {
            return Err(VolumeError::Size {
                context: ctx,
                message: format!(
                    "a {}x{} slice does not fit in memory",
                    grid.dims[0], grid.dims[1]
                ),
            });
        }
        let scalar = F::Value::TYPE;
        Ok(Synthetic {
            info: VolumeInfo {
                grid,
                scalar,
                source_type: scalar.source(),
                format: "synthetic",
                path,
                orientation: None,
            },
            field,
        })
    }

    /// The same volume, its voxel axes pointing towards `orientation` in the patient.
    pub fn with_orientation(mut self, orientation: Orientation) -> Synthetic<F> {
        self.info.orientation = Some(orientation);
        self
    }

    pub fn field(&self) -> &F {
        &self.field
    }

    pub fn grid(&self) -> &Grid {
        &self.info.grid
    }

    /// Computes slices `z0 .. z0 + out.len() / slice_voxels` into a typed buffer.
    pub fn fill(&self, z0: usize, out: &mut [F::Value]) -> Result<()> {
        let [nx, ny, nz] = self.info.grid.dims;
        let sv = nx * ny;
        if !out.len().is_multiple_of(sv) || z0.checked_add(out.len() / sv).is_none_or(|e| e > nz) {
            return Err(VolumeError::Invalid(format!(
                "{}: {} voxels from slice {z0} is not a whole number of slices inside the volume",
                self.info.path.display(),
                out.len()
            )));
        }
        let n = out.len() / sv;
        let plans: Vec<F::Slice> = (z0..z0 + n)
            .into_par_iter()
            .map(|z| self.field.slice(z))
            .collect();
        out.par_chunks_mut(nx)
            .with_min_len(min_rows(nx))
            .enumerate()
            .for_each(|(r, row)| {
                let (zi, y) = (r / ny, r % ny);
                self.field.row(&plans[zi], y, z0 + zi, row);
            });
        Ok(())
    }
}

/// Rows per parallel task: about 16 Ki voxels of work each.
fn min_rows(nx: usize) -> usize {
    (16_384 / nx.max(1)).max(1)
}

impl<F: Field> VolumeReader for Synthetic<F> {
    fn info(&self) -> &VolumeInfo {
        &self.info
    }

    fn read_slices(&mut self, z0: usize, dst: &mut [u8]) -> Result<()> {
        let sb = self.info.slice_bytes();
        let n = dst.len() / sb.max(1);
        if sb == 0
            || !dst.len().is_multiple_of(sb)
            || z0.checked_add(n).is_none_or(|e| e > self.info.grid.dims[2])
        {
            return Err(VolumeError::Invalid(format!(
                "{}: read of {} bytes from slice {z0} is not a whole number of {sb}-byte slices inside the {} slices",
                self.info.path.display(),
                dst.len(),
                self.info.grid.dims[2]
            )));
        }
        match bytemuck::try_cast_slice_mut::<u8, F::Value>(dst) {
            Ok(values) => self.fill(z0, values),
            Err(_) => {
                // Misaligned destination: compute rows into an aligned buffer and copy the bytes.
                let [nx, ny, _] = self.info.grid.dims;
                let plans: Vec<F::Slice> = (z0..z0 + n)
                    .into_par_iter()
                    .map(|z| self.field.slice(z))
                    .collect();
                let row_bytes = nx * F::Value::TYPE.size();
                dst.par_chunks_mut(row_bytes)
                    .with_min_len(min_rows(nx))
                    .enumerate()
                    .for_each_init(
                        || vec![<F::Value as bytemuck::Zeroable>::zeroed(); nx],
                        |buf, (r, bytes)| {
                            let (zi, y) = (r / ny, r % ny);
                            self.field.row(&plans[zi], y, z0 + zi, buf);
                            bytes.copy_from_slice(bytemuck::cast_slice(buf));
                        },
                    );
                Ok(())
            }
        }
    }
}

/// Maps voxel index `i` of an axis with `n` voxels onto `[lo, hi]` (both ends sampled; a single
/// voxel sits at the midpoint). Computed from the index every time, never accumulated.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AxisMap {
    pub lo: f64,
    pub step: f64,
}

impl AxisMap {
    pub fn new(n: usize, lo: f64, hi: f64) -> AxisMap {
        if n <= 1 {
            AxisMap {
                lo: 0.5 * (lo + hi),
                step: hi - lo,
            }
        } else {
            AxisMap {
                lo,
                step: (hi - lo) / (n - 1) as f64,
            }
        }
    }

    #[inline]
    pub fn at(&self, i: usize) -> f64 {
        self.lo + self.step * i as f64
    }
}

/// A grid whose world coordinates are the function domain `[lo, hi]` on every axis.
pub fn domain_grid(dims: [usize; 3], lo: f64, hi: f64) -> (Grid, [AxisMap; 3]) {
    let maps = dims.map(|n| AxisMap::new(n, lo, hi));
    let grid = Grid::new(dims)
        .with_spacing(maps.map(|m| m.step))
        .with_origin(maps.map(|m| m.lo));
    (grid, maps)
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Index;
    impl Field for Index {
        type Value = u16;
        type Slice = usize;
        fn slice(&self, z: usize) -> usize {
            z * 100
        }
        fn row(&self, s: &usize, y: usize, _z: usize, out: &mut [u16]) {
            for (x, v) in out.iter_mut().enumerate() {
                *v = (s + y * 10 + x) as u16;
            }
        }
    }

    #[test]
    fn reads_any_slices_aligned_or_not() {
        let mut r = Synthetic::new("index", Grid::new([3, 2, 4]), Index).unwrap();
        let mut buf = [0u8; 2 * 12 + 1];
        r.read_slices(1, &mut buf[1..]).unwrap();
        let got: Vec<u16> = buf[1..]
            .chunks(2)
            .map(|c| u16::from_le_bytes([c[0], c[1]]))
            .collect();
        assert_eq!(
            got,
            vec![100, 101, 102, 110, 111, 112, 200, 201, 202, 210, 211, 212]
        );
        let mut b2 = vec![0u8; 12];
        r.read_slices(3, &mut b2).unwrap();
        assert_eq!(bytemuck::cast_slice::<u8, u16>(&b2)[5], 312);
        assert!(r.read_slices(4, &mut b2).is_err());
        assert!(r.read_slices(0, &mut b2[..5]).is_err());
        assert!(r.read_slices(usize::MAX, &mut b2).is_err());
    }

    #[test]
    fn invalid_grids_are_rejected() {
        assert!(Synthetic::new("x", Grid::new([0, 2, 2]), Index).is_err());
        assert!(Synthetic::new("x", Grid::new([1 << 40, 1 << 40, 1]), Index).is_err());
    }

    #[test]
    fn axis_map_hits_both_ends() {
        let m = AxisMap::new(5, -1.0, 1.0);
        assert_eq!(m.at(0), -1.0);
        assert_eq!(m.at(4), 1.0);
        assert_eq!(AxisMap::new(1, -1.0, 1.0).at(0), 0.0);
    }
}
