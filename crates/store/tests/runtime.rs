//! The runtime: accessor sampling equals unbricked sampling, the cache budget holds, the prefetcher
//! fills the cache, and damaged stores are refused or named by `verify`.

mod common;

use std::sync::Arc;

use brickvol_store::{
    Accessor, BrickKey, BuildOptions, Prefetcher, Progress, Store, StoreError, StoreOptions, build,
    verify,
};
use brickvol_volume::{Grid, MemoryReader, Scalar};
use common::{build_store, field, trilinear};
use proptest::prelude::*;

fn i16_field(dims: [usize; 3], seed: u64) -> Vec<i16> {
    field(dims, seed, 80.0)
        .iter()
        .map(|v| i16::from_f64(*v * 10.0))
        .collect()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 16, .. ProptestConfig::default() })]
    /// Samples and gradients anywhere (also on brick faces and outside the volume) equal the
    /// unbricked computation at every level.
    #[test]
    fn accessor_equals_unbricked(dx in 1usize..30, dy in 1usize..22, dz in 1usize..26, apron in 0usize..3, seed in 0u64..100) {
        let dims = [dx, dy, dz];
        let v = i16_field(dims, seed);
        let dir = tempfile::tempdir().unwrap();
        let store = build_store(dir.path(), dims, &v, &BuildOptions { brick: 8, apron, ..Default::default() });
        let mut acc = Accessor::new(&store, 0).unwrap();
        let mut rng = seed.wrapping_mul(0x9e3779b97f4a7c15) | 1;
        let mut next = || { rng ^= rng << 13; rng ^= rng >> 7; rng ^= rng << 17; (rng >> 11) as f64 / (1u64 << 53) as f64 };
        for s in 0..200 {
            let p: [f64; 3] = std::array::from_fn(|a| {
                let d = dims[a] as f64;
                // Every fourth sample sits exactly on a brick face.
                if s % 4 == 0 { (8 * (s / 4 % 4)) as f64 } else { -1.0 + next() * (d + 1.0) }
            });
            let want = trilinear(dims, &v, p);
            let got = acc.sample(p).unwrap();
            prop_assert!((got - want).abs() <= 1e-9 * want.abs().max(1.0), "sample at {:?}: {} vs {}", p, got, want);
            let g = acc.gradient(p).unwrap();
            for a in 0..3 {
                let (mut lo, mut hi) = (p, p);
                lo[a] -= 1.0;
                hi[a] += 1.0;
                let w = (trilinear(dims, &v, hi) - trilinear(dims, &v, lo)) * 0.5;
                prop_assert!((g[a] - w).abs() <= 1e-9 * w.abs().max(1.0));
            }
        }
    }
}

#[test]
fn cache_budget_holds_and_counts() {
    let dims = [64, 64, 64];
    let v = i16_field(dims, 7);
    let dir = tempfile::tempdir().unwrap();
    build_store(
        dir.path(),
        dims,
        &v,
        &BuildOptions {
            brick: 8,
            ..Default::default()
        },
    );
    let payload = 10usize.pow(3) * 2 + 64;
    let budget = (payload * 40) as u64;
    let store = Store::open_with(
        &dir.path().join("v.bvol"),
        &StoreOptions {
            cache_bytes: budget,
        },
    )
    .unwrap();
    let mut acc = Accessor::new(&store, 0).unwrap();
    for z in 0..64 {
        for y in (0..64).step_by(3) {
            for x in (0..64).step_by(5) {
                assert_eq!(
                    acc.voxel([x, y, z]).unwrap(),
                    v[(z as usize * 64 + y as usize) * 64 + x as usize] as f64
                );
                assert!(store.cache().stats().resident_bytes <= budget);
            }
        }
    }
    let s = store.cache().stats();
    assert!(s.evictions > 0 && s.misses >= 512, "{s:?}");
    assert!(s.resident_bytes <= budget);
}

#[test]
fn prefetcher_fills_the_cache() {
    let dims = [40, 40, 40];
    let v = i16_field(dims, 8);
    let dir = tempfile::tempdir().unwrap();
    let store = Arc::new(build_store(
        dir.path(),
        dims,
        &v,
        &BuildOptions {
            brick: 8,
            ..Default::default()
        },
    ));
    let pf = Prefetcher::new(store.clone(), 2);
    let keys: Vec<BrickKey> = (0..5)
        .flat_map(|z| (0..5).map(move |x| BrickKey::new(0, [x, 2, z])))
        .collect();
    for k in &keys {
        pf.request(*k);
    }
    pf.wait_idle();
    assert!(pf.take_errors().is_empty());
    assert!(keys.iter().all(|k| store.cache().contains(k)));
    assert!(!pf.request(keys[0]), "resident bricks are not queued again");
}

/// Builds a 24³ store with 8³ bricks into a fresh directory.
fn damaged_store() -> (tempfile::TempDir, std::path::PathBuf) {
    let dims = [24, 24, 24];
    let v = i16_field(dims, 9);
    let dir = tempfile::tempdir().unwrap();
    build_store(
        dir.path(),
        dims,
        &v,
        &BuildOptions {
            brick: 8,
            ..Default::default()
        },
    );
    let p = dir.path().join("v.bvol");
    (dir, p)
}

fn flip(path: &std::path::Path, offset: usize) {
    let mut bytes = std::fs::read(path).unwrap();
    bytes[offset] ^= 0x10;
    std::fs::write(path, bytes).unwrap();
}

#[test]
fn a_flipped_payload_byte_is_named_and_never_read_as_data() {
    let (_d, p) = damaged_store();
    let store = Store::open(&p).unwrap();
    let rec = *store
        .records()
        .iter()
        .find(|r| r.level == 0 && r.length > 0)
        .unwrap();
    drop(store);
    flip(
        &p.join("data.bin"),
        rec.offset as usize + rec.length as usize / 2,
    );
    let store = Store::open(&p).unwrap();
    let err = store.brick(BrickKey::new(0, rec.coord)).unwrap_err();
    assert!(matches!(err, StoreError::BadBrick { .. }), "{err}");
    assert!(err.to_string().contains("checksum"));
    let report = verify(&p, 1, &|_, _| {});
    assert!(!report.ok());
    let named: Vec<_> = report
        .problems
        .iter()
        .filter(|x| x.brick == Some(rec.coord) && x.level == Some(0))
        .collect();
    assert_eq!(named.len(), 1, "{:?}", report.problems);
}

#[test]
fn a_flipped_index_or_manifest_byte_is_refused_at_open() {
    let (_d, p) = damaged_store();
    assert!(verify(&p, 1, &|_, _| {}).ok());
    flip(&p.join("index.bin"), 64 + 64 * 3 + 26);
    let msg = Store::open(&p).unwrap_err().to_string();
    assert!(msg.contains("index.bin"), "{msg}");
    assert!(!verify(&p, 1, &|_, _| {}).ok());

    let (_d, p) = damaged_store();
    let m = p.join("manifest.json");
    let text = std::fs::read_to_string(&m).unwrap();
    let pos = text.find("\"spacing\"").unwrap() + 20;
    flip(&m, pos);
    assert!(Store::open(&p).is_err());
    std::fs::write(&m, &text[..text.len() / 2]).unwrap();
    assert!(
        Store::open(&p)
            .unwrap_err()
            .to_string()
            .contains("manifest")
    );
    std::fs::remove_file(&m).unwrap();
    assert!(
        Store::open(&p)
            .unwrap_err()
            .to_string()
            .contains("not a brickvol store")
    );
}

#[test]
fn truncated_data_is_refused() {
    let (_d, p) = damaged_store();
    let data = p.join("data.bin");
    let len = std::fs::metadata(&data).unwrap().len();
    std::fs::OpenOptions::new()
        .write(true)
        .open(&data)
        .unwrap()
        .set_len(len - 100)
        .unwrap();
    assert!(
        Store::open(&p)
            .unwrap_err()
            .to_string()
            .contains("truncated")
    );
}

struct CancelAfter(std::sync::atomic::AtomicU64);
impl Progress for CancelAfter {
    fn advance(&self, slices: u64, _bytes: u64) {
        self.0
            .fetch_add(slices, std::sync::atomic::Ordering::Relaxed);
    }
    fn cancelled(&self) -> bool {
        self.0.load(std::sync::atomic::Ordering::Relaxed) >= 16
    }
}

#[test]
fn a_failed_or_cancelled_build_leaves_no_store() {
    let dims = [32, 32, 64];
    let v = i16_field(dims, 10);
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("c.bvol");
    let mut r = MemoryReader::new(Grid::new(dims), &v);
    let err = build(
        &mut r,
        &out,
        &BuildOptions {
            brick: 8,
            ..Default::default()
        },
        &CancelAfter(0.into()),
    )
    .unwrap_err();
    assert!(matches!(err, StoreError::Cancelled));
    assert!(!out.exists());
    assert!(!dir.path().join("c.bvol.partial").exists());
    // A partial directory left by a killed build never opens, even with a manifest inside.
    let mut r = MemoryReader::new(Grid::new(dims), &v);
    build(
        &mut r,
        &out,
        &BuildOptions {
            brick: 8,
            ..Default::default()
        },
        &brickvol_store::NoProgress,
    )
    .unwrap();
    let partial = dir.path().join("k.bvol.partial");
    std::fs::rename(&out, &partial).unwrap();
    assert!(
        Store::open(&partial)
            .unwrap_err()
            .to_string()
            .contains("unfinished")
    );
    // Building over an existing store needs overwrite.
    let mut r = MemoryReader::new(Grid::new(dims), &v);
    std::fs::create_dir(&out).unwrap();
    assert!(
        build(
            &mut r,
            &out,
            &BuildOptions::default(),
            &brickvol_store::NoProgress
        )
        .unwrap_err()
        .to_string()
        .contains("already exists")
    );
}

#[test]
fn bad_options_are_clear_errors() {
    let v = vec![0u8; 8];
    let dir = tempfile::tempdir().unwrap();
    for (opts, needle) in [
        (
            BuildOptions {
                brick: 48,
                ..Default::default()
            },
            "power of two",
        ),
        (
            BuildOptions {
                brick: 8,
                apron: 5,
                ..Default::default()
            },
            "apron",
        ),
        (
            BuildOptions {
                max_levels: Some(0),
                ..Default::default()
            },
            "levels 0",
        ),
        (
            BuildOptions {
                memory: 1000,
                ..Default::default()
            },
            "memory budget",
        ),
    ] {
        let mut r = MemoryReader::new(Grid::new([2, 2, 2]), &v);
        let e = build(
            &mut r,
            &dir.path().join("x.bvol"),
            &opts,
            &brickvol_store::NoProgress,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains(needle), "{e}");
    }
}
