//! Helpers the iso crate's integration tests share.
#![allow(dead_code)]

use brickvol_store::{BuildOptions, NoProgress, Store, build};
use brickvol_volume::{Grid, MemoryReader, Scalar};

/// Values of `f` at every voxel (x fastest).
pub fn field<T>(dims: [usize; 3], mut f: impl FnMut([f64; 3]) -> T) -> Vec<T> {
    let mut v = Vec::with_capacity(dims.iter().product());
    for z in 0..dims[2] {
        for y in 0..dims[1] {
            for x in 0..dims[0] {
                v.push(f([x as f64, y as f64, z as f64]));
            }
        }
    }
    v
}

/// A store of `values` on `grid` with bricks of `brick` and apron `apron`, in a temporary
/// directory kept alive by the first element.
pub fn store_of<T: Scalar>(
    grid: Grid,
    values: &[T],
    brick: usize,
    apron: usize,
) -> (tempfile::TempDir, Store) {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("v.bvol");
    let mut reader = MemoryReader::new(grid, values);
    let options = BuildOptions {
        brick,
        apron,
        ..Default::default()
    };
    build(&mut reader, &out, &options, &NoProgress).unwrap();
    let store = Store::open(&out).unwrap();
    (dir, store)
}
