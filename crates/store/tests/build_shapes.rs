//! Builds of extreme shapes: a million one-voxel slices, slices far wider than the volume is
//! deep. They must be quick, warn where the format makes them wasteful, and size their buffers
//! (and the estimate that guards the memory budget) by what the volume can need.

mod common;

use std::time::Instant;

use brickvol_store::{BuildOptions, NoProgress, Store, build};
use brickvol_volume::{Grid, MemoryReader, Region};

/// A 1×1×n column: every slice is one voxel, so the cost is all per-slice bookkeeping.
#[test]
fn a_column_of_half_a_million_slices_builds_in_seconds() {
    let n = 1 << 19;
    let values: Vec<u8> = (0..n).map(|z| (z * 7 % 251) as u8).collect();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("c.bvol");
    let opts = BuildOptions {
        brick: 8,
        ..Default::default()
    };
    let t = Instant::now();
    let mut reader = MemoryReader::new(Grid::new([1, 1, n]), &values);
    build(&mut reader, &out, &opts, &NoProgress).expect("build");
    let seconds = t.elapsed().as_secs_f64();
    // About 1 s on the 2-core machine these tests run on, 20 to 40 s before the per-slice cost
    // stopped growing with the level's depth; the bound leaves room for a loaded machine.
    assert!(seconds < 10.0, "{seconds:.1} s for {n} one-voxel slices");
    let store = Store::open(&out).unwrap();
    let back: Vec<u8> = store
        .read_region(0, Region::new([0, 0, 0], [1, 1, n]))
        .unwrap();
    assert!(back == values, "level 0 reads back");
}
