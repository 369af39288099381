//! Fixtures shared by the ray caster's test files: a store built from values in memory, and a
//! transfer function from `[value, r, g, b, a]` rows.

// Each test file uses its own part of these.
#![allow(dead_code)]

use brickvol_render::{ControlPoint, TransferFunction};
use brickvol_store::{BuildOptions, NoProgress, Store, StoreOptions, build};
use brickvol_volume::{Grid, MemoryReader, Scalar};

/// A store of `values` on `grid` with bricks of `brick`, opened with a cache of `cache` bytes.
pub fn store_cached<T: Scalar>(
    dir: &std::path::Path,
    grid: Grid,
    values: &[T],
    brick: usize,
    cache: u64,
) -> Store {
    let out = dir.join("v.bvol");
    let mut r = MemoryReader::new(grid, values);
    let opts = BuildOptions {
        brick,
        ..Default::default()
    };
    build(&mut r, &out, &opts, &NoProgress).expect("build");
    Store::open_with(&out, &StoreOptions { cache_bytes: cache }).expect("open")
}

/// [`store_cached`] with a 64 MiB cache (every test store fits).
pub fn store_of<T: Scalar>(dir: &std::path::Path, grid: Grid, values: &[T], brick: usize) -> Store {
    store_cached(dir, grid, values, brick, 64 << 20)
}

/// A transfer function of `[value, r, g, b, a]` rows.
pub fn tf(points: &[[f32; 5]]) -> TransferFunction {
    TransferFunction::new(
        points
            .iter()
            .map(|p| ControlPoint {
                value: p[0],
                rgba: [p[1], p[2], p[3], p[4]],
            })
            .collect(),
        "test",
    )
    .unwrap()
}
