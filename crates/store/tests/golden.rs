//! Committed stores of format 1.0 (`tests/golden/`, a few KB each) open and read back exactly, so
//! every later version of the code keeps reading format v1 written by the first one.
//!
//! They were built from analytic volumes with the format-1.0 build (and `u16-v1.1` with the 1.1
//! build, which adds `histograms.bin`):
//! - `u16-v1.0`: 11×9×7 u16, `1000 + 37x + 101y + 523z + (xyz mod 17)`, spacing 0.5×0.75×2,
//!   brick 4, apron 1 (18 + 4 + 1 bricks);
//! - `f32-v1.0`: 7×5×3 f32, `x − 2y + z/2` with NaN at (1,1,1), +Inf at (6,4,2), −Inf at (0,4,0),
//!   brick 4, apron 1 (4 + 1 bricks).

use std::path::{Path, PathBuf};

use brickvol_store::{Accessor, BrickKey, Filter, Store, verify};
use brickvol_volume::{Region, ScalarType};

fn golden(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/golden")
        .join(name)
}

fn u16_value(x: usize, y: usize, z: usize) -> u16 {
    (1000 + 37 * x + 101 * y + 523 * z + (x * y * z % 17)) as u16
}

fn f32_value(x: usize, y: usize, z: usize) -> f32 {
    match (x, y, z) {
        (1, 1, 1) => f32::NAN,
        (6, 4, 2) => f32::INFINITY,
        (0, 4, 0) => f32::NEG_INFINITY,
        _ => x as f32 - 2.0 * y as f32 + 0.5 * z as f32,
    }
}

#[test]
fn u16_store_of_format_1_0_reads_back() {
    let path = golden("u16-v1.0");
    let store = Store::open(&path).unwrap();
    let m = store.manifest();
    assert_eq!((m.format_major, m.format_minor), (1, 0));
    assert_eq!(m.dims, [11, 9, 7]);
    assert_eq!(m.spacing, [0.5, 0.75, 2.0]);
    assert_eq!(m.scalar, ScalarType::U16);
    assert_eq!((m.brick, m.apron, m.filter), (4, 1, Filter::Mean));
    assert_eq!(store.level_count(), 3);
    assert_eq!(store.records().len(), 18 + 4 + 1);
    let v: Vec<u16> = store.read_region(0, Region::whole([11, 9, 7])).unwrap();
    for z in 0..7 {
        for y in 0..9 {
            for x in 0..11 {
                assert_eq!(v[(z * 9 + y) * 11 + x], u16_value(x, y, z), "({x},{y},{z})");
            }
        }
    }
    // Level 1 voxel (1, 2, 3) is the rounded mean of its 8 children; (5, ·, ·) has x = 10 only.
    let l1: Vec<u16> = store.read_region(1, Region::whole([6, 5, 4])).unwrap();
    let mean = |x0: usize, y0: usize, z0: usize| {
        let (mut s, mut n) = (0u32, 0u32);
        for z in z0..(z0 + 2).min(7) {
            for y in y0..(y0 + 2).min(9) {
                for x in x0..(x0 + 2).min(11) {
                    s += u16_value(x, y, z) as u32;
                    n += 1;
                }
            }
        }
        ((s as f64 / n as f64) + 0.5).floor() as u16
    };
    assert_eq!(l1[(3 * 5 + 2) * 6 + 1], mean(2, 4, 6));
    assert_eq!(l1[(5 + 1) * 6 + 5], mean(10, 2, 2)); // z = 1, y = 1, x = 5
    // Records: level-0 footprint min/max of brick (2, 2, 1) (x 7..11, y 7..9, z 3..7).
    let rec = store.record(BrickKey::new(0, [2, 2, 1])).unwrap();
    assert_eq!(rec.min, u16_value(7, 7, 3) as f32);
    assert!(rec.max >= u16_value(10, 8, 6) as f32);
    assert!(verify(&path, 1, &|_, _| {}).ok());
    // World geometry: level-1 voxel 0 sits at the centre of level-0 voxels 0 and 1.
    let g = store.layout().level_grid(1).unwrap();
    assert_eq!(g.origin, [0.25, 0.375, 1.0]);
    let mut acc = Accessor::<u16>::new(&store, 0).unwrap();
    assert_eq!(
        acc.sample([3.0, 4.0, 5.0]).unwrap(),
        u16_value(3, 4, 5) as f32
    );
}

#[test]
fn f32_store_of_format_1_0_keeps_nan_and_inf() {
    let path = golden("f32-v1.0");
    let store = Store::open(&path).unwrap();
    let m = store.manifest();
    assert_eq!((m.nan_voxels, m.inf_voxels), (1, 2));
    assert_eq!(m.value_range, Some([-7.5, 7.0]));
    let v: Vec<f32> = store.read_region(0, Region::whole([7, 5, 3])).unwrap();
    for z in 0..3 {
        for y in 0..5 {
            for x in 0..7 {
                let (got, want) = (v[(z * 5 + y) * 7 + x], f32_value(x, y, z));
                assert!(
                    got == want || (got.is_nan() && want.is_nan()),
                    "({x},{y},{z})"
                );
            }
        }
    }
    let r = store.record(BrickKey::new(0, [0, 0, 0])).unwrap();
    assert!(r.has_nan() && !r.is_all_nan() && r.may_contain(f32::NAN));
    let r = store.record(BrickKey::new(0, [1, 1, 0])).unwrap();
    assert!(r.has_inf(), "+Inf at (6,4,2) is in brick (1,1,0)");
    // (The format-1.0 build set HAS_NAN on coarse bricks only where a coarse voxel was NaN; the
    // build now sets it wherever the footprint holds one, which build_roundtrip checks.)
    let top = store.record(BrickKey::new(1, [0, 0, 0])).unwrap();
    assert!(top.error_max.is_infinite() && top.has_inf());
    assert_eq!(store.level(1).unwrap().unbounded_bricks, 1);
    assert!(verify(&path, 1, &|_, _| {}).ok());
}

/// Format 1.1 (the same volume as `u16-v1.0`, with `histograms.bin`) reads back, histograms
/// included.
#[test]
fn u16_store_of_format_1_1_has_brick_histograms() {
    let store = Store::open(&golden("u16-v1.1")).unwrap();
    assert_eq!(store.manifest().format_minor, 1);
    let v: Vec<u16> = store.read_region(0, Region::whole([11, 9, 7])).unwrap();
    assert!(
        v.iter()
            .enumerate()
            .all(|(i, &x)| x == u16_value(i % 11, i / 11 % 9, i / 99))
    );
    let h = store.brick_histograms().unwrap();
    assert_eq!((h.bins(), h.range()), (64, [1000.0, 5320.0]));
    let top = store.histogram(BrickKey::new(2, [0, 0, 0])).unwrap();
    assert_eq!(top.iter().sum::<f32>(), (11 * 9 * 7) as f32);
    // Brick (0,0,0) holds the minimum 1000 (bin 0); its 4³ core voxels are all counted.
    let first = store.histogram(BrickKey::new(0, [0, 0, 0])).unwrap();
    assert!(first[0] >= 1.0);
    assert_eq!(first.iter().sum::<f32>(), 64.0);
    assert!(verify(&golden("u16-v1.1"), 1, &|_, _| {}).ok());
    // Format 1.0 has none.
    assert!(
        Store::open(&golden("u16-v1.0"))
            .unwrap()
            .brick_histograms()
            .is_none()
    );
}
