//! Builds of extreme shapes: a million one-voxel slices, slices far wider than the volume is
//! deep. They must be quick, warn where the format makes them wasteful, and size their buffers
//! (and the estimate that guards the memory budget) by what the volume can need.

mod common;

use brickvol_store::{BuildOptions, NoProgress, Store, build};
use brickvol_volume::{Grid, MemoryReader, Region};

/// A 1×1×n column: every slice is one voxel, so the cost is all per-slice bookkeeping (its speed
/// is measured by `brickvol bench build`; 20 to 40 s before the per-slice cost stopped growing
/// with the level's depth, about 1 s after). Here: it reads back, it warns that the cubic payloads
/// are mostly clamped copies and which brick edge stores fewer, and its buffers do not grow with
/// the number of slices beyond the records.
#[test]
fn a_column_of_half_a_million_slices_builds_reads_back_and_warns() {
    let n = 1 << 19;
    let values: Vec<u8> = (0..n).map(|z| (z * 7 % 251) as u8).collect();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("c.bvol");
    let opts = BuildOptions {
        brick: 8,
        ..Default::default()
    };
    let mut reader = MemoryReader::new(Grid::new([1, 1, n]), &values);
    let summary = build(&mut reader, &out, &opts, &NoProgress).expect("build");
    let warning = summary
        .warnings
        .iter()
        .find(|w| w.contains("clamped copies"))
        .unwrap_or_else(|| panic!("no clamped-payload warning in {:?}", summary.warnings));
    assert!(warning.contains("brick edge of 4"), "{warning}");
    // Records of every brick (1.14 per level-0 brick over all levels, 64 bytes each) dominate;
    // the slab rings are a few slices of one voxel.
    let bricks = summary.levels.iter().map(|l| l.bricks).sum::<u64>();
    assert!(
        summary.estimated_buffer_bytes < bricks * 2 * 64 + (48 << 20),
        "estimate {} for {bricks} bricks",
        summary.estimated_buffer_bytes
    );
    let store = Store::open(&out).unwrap();
    let back: Vec<u8> = store
        .read_region(0, Region::new([0, 0, 0], [1, 1, n]))
        .unwrap();
    assert!(back == values, "level 0 reads back");
}

/// A cube that fills its payloads: no clamped-payload warning.
#[test]
fn a_cube_does_not_warn() {
    let dims = [24, 20, 18];
    let values: Vec<u8> = (0..dims.iter().product::<usize>())
        .map(|i| (i % 7) as u8)
        .collect();
    let dir = tempfile::tempdir().unwrap();
    let opts = BuildOptions {
        brick: 8,
        ..Default::default()
    };
    let mut reader = MemoryReader::new(Grid::new(dims), &values);
    let summary = build(&mut reader, &dir.path().join("c.bvol"), &opts, &NoProgress).unwrap();
    assert!(summary.warnings.is_empty(), "{:?}", summary.warnings);
}
