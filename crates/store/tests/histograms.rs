//! Per-brick histograms (format 1.1) against brute force: exact where a brick's integer values
//! span fewer than 256 values, within the documented split of fine bins otherwise; a coarse
//! brick's row is the sum of its children's; every row counts exactly the finite voxels of its
//! core footprint; the table is bound to its index and checked at open.

mod common;

use brickvol_store::{BrickKey, BuildOptions, Store};
use brickvol_volume::{Region, Scalar};
use common::{build_store, field};
use proptest::prelude::*;

/// The level-0 voxels of a brick's core footprint.
fn core_footprint<T: Scalar>(store: &Store, v0: &[T], key: BrickKey) -> Vec<f64> {
    let lay = store.layout();
    let d0 = lay.grid().dims;
    let f = lay.footprint(key.level as usize, lay.core(key));
    let mut out = Vec::new();
    for z in f.lo[2]..f.hi[2] {
        for y in f.lo[1]..f.hi[1] {
            for x in f.lo[0]..f.hi[0] {
                out.push(v0[(z * d0[1] + y) * d0[0] + x].to_f64());
            }
        }
    }
    out
}

/// Checks every row: the finite voxels of the core footprint in total, parents equal the sum of
/// their children, and level-0 rows within `slack(key, exact)` of the exact histogram (L1).
fn check<T: Scalar>(store: &Store, v0: &[T], slack: impl Fn(BrickKey, &[f64]) -> f64) {
    let h = store.brick_histograms().expect("format 1.1 has histograms");
    assert_eq!(h.bins(), 64);
    let lay = store.layout();
    for l in 0..store.level_count() {
        for key in lay.bricks(l) {
            let row = store.histogram(key).unwrap();
            let vals = core_footprint(store, v0, key);
            let finite = vals.iter().filter(|v| v.is_finite()).count() as f64;
            let total: f64 = row.iter().map(|&c| c as f64).sum();
            assert!(
                (total - finite).abs() <= 1e-3 * finite.max(1.0),
                "{key}: {total} counted, {finite} finite voxels"
            );
            if l > 0 {
                let mut sum = vec![0f64; 64];
                for c in lay.children(key) {
                    for (s, &v) in sum.iter_mut().zip(store.histogram(c).unwrap()) {
                        *s += v as f64;
                    }
                }
                for (j, (&r, s)) in row.iter().zip(&sum).enumerate() {
                    assert!((r as f64 - s).abs() <= 1e-3 * s.max(1.0), "{key} bin {j}");
                }
            } else {
                let mut exact = vec![0f64; 64];
                for &v in &vals {
                    if let Some(b) = h.bin_of(v) {
                        exact[b] += 1.0;
                    }
                }
                let l1: f64 = row
                    .iter()
                    .zip(&exact)
                    .map(|(&a, b)| (a as f64 - b).abs())
                    .sum();
                let allowed = slack(key, &vals);
                assert!(
                    l1 <= allowed + 1e-3,
                    "{key}: histogram off by {l1} (allowed {allowed})\n{row:?}\n{exact:?}"
                );
            }
        }
    }
}

proptest! {
    #![proptest_config(common::proptest_config(12))]
    /// Small-amplitude i16 data: every level-0 brick spans fewer than 256 values, so its fine bins
    /// are single values and every row is exact.
    #[test]
    fn narrow_integer_bricks_are_exact(dx in 1usize..30, dy in 1usize..25, dz in 1usize..20, apron in 0usize..3, seed in 0u64..50) {
        let dims = [dx, dy, dz];
        let v: Vec<i16> = field(dims, seed, 40.0).iter().map(|x| i16::from_f64(x - 60.0)).collect();
        let dir = tempfile::tempdir().unwrap();
        let store = build_store(dir.path(), dims, &v, &BuildOptions { brick: 8, apron, ..Default::default() });
        check(&store, &v, |_, _| 0.0);
    }

    /// Wide-span u16 and f32 data (with NaN and ±Inf): level-0 rows may differ from the exact one
    /// only by the voxels in fine bins that straddle a bin edge (twice, moved out and in).
    #[test]
    fn wide_bricks_stay_within_the_fine_bin_split(dx in 2usize..30, dy in 2usize..25, dz in 2usize..20, seed in 0u64..50) {
        let dims = [dx, dy, dz];
        let base = field(dims, seed, 3000.0);
        let vu: Vec<u16> = base.iter().map(|x| u16::from_f64(x * 20.0 + 1000.0)).collect();
        let mut vf: Vec<f32> = base.iter().map(|&x| x as f32 * 0.37).collect();
        for (i, v) in vf.iter_mut().enumerate() {
            match (i as u64).wrapping_mul(seed + 7) % 97 {
                0 => *v = f32::NAN,
                1 => *v = f32::INFINITY,
                2 => *v = f32::NEG_INFINITY,
                _ => {}
            }
        }
        let dir = tempfile::tempdir().unwrap();
        let opts = BuildOptions { brick: 8, ..Default::default() };
        let su = build_store(dir.path(), dims, &vu, &opts);
        let hu = su.brick_histograms().unwrap();
        check(&su, &vu, |key, vals| {
            // Fine bins of this brick: 2^s wide from its payload minimum.
            let p = su.layout().payload(key);
            let payload: Vec<u16> = su.read_region(0, p).unwrap();
            let (lo, hi) = (*payload.iter().min().unwrap() as i64, *payload.iter().max().unwrap() as i64);
            let s = (0..32).find(|&s| ((hi - lo) as u64) >> s < 256).unwrap();
            let straddles = |v: f64| {
                let j = (v as i64 - lo) >> s;
                let (a, b) = ((lo + (j << s)) as f64, (lo + ((j + 1) << s) - 1) as f64);
                hu.bin_of(a) != hu.bin_of(b.min(hu.range()[1]))
            };
            2.0 * vals.iter().filter(|&&v| straddles(v)).count() as f64
        });
        let dir = tempfile::tempdir().unwrap();
        let sf = build_store(dir.path(), dims, &vf, &opts);
        let hf = sf.brick_histograms().unwrap();
        check(&sf, &vf, |key, vals| {
            let p = sf.layout().payload(key);
            let payload: Vec<f32> = sf.read_region(0, p).unwrap();
            let fin: Vec<f64> = payload.iter().map(|&v| v as f64).filter(|v| v.is_finite()).collect();
            if fin.is_empty() {
                return 0.0;
            }
            // The core's finite range when the payload holds ±Inf, else the payload's.
            let src: Vec<f64> = if fin.len() < payload.iter().filter(|v| !v.is_nan()).count() {
                vals.iter().copied().filter(|v| v.is_finite()).collect()
            } else {
                fin
            };
            let lo = src.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = src.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let w = (hi - lo) / 256.0;
            let straddles = |v: f64| {
                if w <= 0.0 { return false; }
                let j = (((v - lo) / w) as usize).min(255) as f64;
                hf.bin_of(lo + j * w) != hf.bin_of((lo + (j + 1.0) * w).min(hf.range()[1]))
            };
            2.0 * vals.iter().filter(|&&v| v.is_finite() && straddles(v)).count() as f64
        });
    }
}

#[test]
fn histograms_are_bound_to_their_store() {
    let dims = [20, 20, 20];
    let v: Vec<u16> = field(dims, 1, 500.0)
        .iter()
        .map(|x| u16::from_f64(x * 10.0))
        .collect();
    let (d1, d2) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let opts = BuildOptions {
        brick: 8,
        ..Default::default()
    };
    let a = build_store(d1.path(), dims, &v, &opts);
    let w: Vec<u16> = v.iter().map(|x| x / 2).collect();
    let b = build_store(d2.path(), dims, &w, &opts);
    assert_eq!(a.manifest().format_minor, 2);
    let whole: Vec<u16> = a.read_region(0, Region::whole(dims)).unwrap();
    assert_eq!(whole, v);
    let (pa, pb) = (a.path().to_path_buf(), b.path().to_path_buf());
    drop((a, b));
    // Another store's table is refused, and so is a flipped byte or a missing file.
    let hist = pa.join("histograms.bin");
    let mine = std::fs::read(&hist).unwrap();
    std::fs::copy(pb.join("histograms.bin"), &hist).unwrap();
    let e = Store::open(&pa).unwrap_err().to_string();
    assert!(e.contains("histograms.bin"), "{e}");
    let mut bad = mine.clone();
    bad[64 + 100] ^= 1;
    std::fs::write(&hist, &bad).unwrap();
    assert!(
        Store::open(&pa)
            .unwrap_err()
            .to_string()
            .contains("checksum")
    );
    std::fs::remove_file(&hist).unwrap();
    assert!(Store::open(&pa).is_err());
    std::fs::write(&hist, &mine).unwrap();
    assert!(Store::open(&pa).is_ok());
}
