//! The runtime: accessor and brick-view sampling equal unbricked sampling at every level, owned
//! cells partition a level, the cache budget holds (also hammered by 8 threads) and CLOCK keeps
//! what is used, one decode per brick, the prefetcher serves by priority and drops stale frames,
//! cuts decode nothing, and damaged stores are refused or named by `verify`.

mod common;

use std::collections::{HashMap, HashSet};
use std::sync::Arc;
use std::time::{Duration, Instant};

use brickvol_store::{
    Accessor, Brick, BrickKey, BuildOptions, Prefetcher, Progress, Store, StoreError, StoreOptions,
    Visit, build, verify,
};
use brickvol_volume::{Grid, MemoryReader, Region, Scalar, ScalarType};
use common::{build_store, field, same_f32, trilinear_f32};
use proptest::prelude::*;

fn i16_field(dims: [usize; 3], seed: u64) -> Vec<i16> {
    field(dims, seed, 80.0)
        .iter()
        .map(|v| i16::from_f64(*v * 10.0))
        .collect()
}

/// A small xorshift generator in [0, 1).
fn rng(seed: u64) -> impl FnMut() -> f64 {
    let mut s = seed.wrapping_mul(0x9e3779b97f4a7c15) | 1;
    move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 11) as f64 / (1u64 << 53) as f64
    }
}

proptest! {
    #![proptest_config(common::proptest_config(16))]
    /// Samples and gradients anywhere (also on brick faces and outside the volume) equal the
    /// unbricked computation bit for bit, at every level; brick views agree with the accessor
    /// wherever the cell lies in their payload.
    #[test]
    fn accessor_and_views_equal_unbricked(dx in 1usize..30, dy in 1usize..22, dz in 1usize..26, apron in 0usize..3, seed in 0u64..100) {
        let dims0 = [dx, dy, dz];
        let v0 = i16_field(dims0, seed);
        let dir = tempfile::tempdir().unwrap();
        let store = build_store(dir.path(), dims0, &v0, &BuildOptions { brick: 8, apron, ..Default::default() });
        let mut next = rng(seed);
        for l in 0..store.level_count() {
            let dims = store.level(l).unwrap().dims;
            // The level's voxels, unbricked (equal to an independent box filter: build_roundtrip).
            let v: Vec<i16> = store.read_region(l, Region::whole(dims)).unwrap();
            let mut acc = Accessor::<i16>::new(&store, l).unwrap();
            for s in 0..200 {
                // Points on a 1/64 grid, so payload-local coordinates are exact in f32; every
                // fourth on a brick face; some outside the level.
                let p: [f64; 3] = std::array::from_fn(|a| {
                    let d = dims[a] as f64;
                    if s % 4 == 0 { (8 * (s / 4 % 4)) as f64 } else { ((-1.0 + next() * (d + 1.0)) * 64.0).round() / 64.0 }
                });
                let want = trilinear_f32(dims, &v, p);
                let got = acc.sample(p).unwrap();
                prop_assert!(same_f32(got, want), "level {} sample at {:?}: {} vs {}", l, p, got, want);
                let g = acc.gradient(p).unwrap();
                for a in 0..3 {
                    let (mut lo, mut hi) = (p, p);
                    lo[a] -= 1.0;
                    hi[a] += 1.0;
                    let w = (trilinear_f32(dims, &v, hi) - trilinear_f32(dims, &v, lo)) * 0.5;
                    prop_assert!(same_f32(g[a], w), "level {} gradient {} at {:?}: {} vs {}", l, a, p, g[a], w);
                }
                // The view of the brick holding the clamped point, where its cell is in the payload.
                let c: [f64; 3] = std::array::from_fn(|a| p[a].clamp(0.0, (dims[a] - 1) as f64));
                let key = store.layout().brick_of(l, c.map(|x| x as usize)).unwrap();
                let brick = store.brick(key).unwrap();
                let view = brick.view::<i16>().unwrap();
                let o = view.origin();
                let local: [f32; 3] = std::array::from_fn(|a| (c[a] - o[a] as f64) as f32);
                let e = view.edge() as f32;
                let inside = (0..3).all(|a| {
                    let top = (dims[a] - 1) as f64;
                    // Both corners of the cell inside the payload (or clamped at the level border).
                    local[a] >= 0.0 && (local[a].floor() + 1.0 < e || c[a] >= top)
                });
                if inside {
                    prop_assert!(same_f32(view.sample(local), want), "level {} view at {:?}", l, p);
                }
            }
        }
        prop_assert!(Accessor::<u16>::new(&store, 0).is_err(), "the wrong type is refused");
        prop_assert!(Accessor::<i16>::new(&store, store.level_count()).is_err());
    }
}

/// The cells brick views own partition each level's cells (apron ≥ 1), with the level's voxel
/// values; with apron 0 exactly the cells that straddle a brick face are missing.
#[test]
fn owned_cells_partition_the_level() {
    for apron in [0usize, 1, 2] {
        for dims0 in [[19usize, 17, 9], [8, 8, 8], [1, 13, 5]] {
            let v0 = i16_field(dims0, 3);
            let dir = tempfile::tempdir().unwrap();
            let store = build_store(
                dir.path(),
                dims0,
                &v0,
                &BuildOptions {
                    brick: 4,
                    apron,
                    ..Default::default()
                },
            );
            for l in 0..store.level_count() {
                let dims = store.level(l).unwrap().dims;
                let v: Vec<i16> = store.read_region(l, Region::whole(dims)).unwrap();
                let at = |x: i64, y: i64, z: i64| {
                    let c = [x, y, z];
                    let i: [usize; 3] =
                        std::array::from_fn(|a| c[a].clamp(0, dims[a] as i64 - 1) as usize);
                    v[(i[2] * dims[1] + i[1]) * dims[0] + i[0]] as f32
                };
                let mut seen = HashMap::new();
                for key in store.layout().bricks(l) {
                    let brick = store.brick(key).unwrap();
                    brick.view::<i16>().unwrap().for_each_cell(|c, vals| {
                        for (n, &val) in vals.iter().enumerate() {
                            let want = at(
                                c[0] + (n & 1) as i64,
                                c[1] + (n >> 1 & 1) as i64,
                                c[2] + (n >> 2 & 1) as i64,
                            );
                            assert_eq!(val, want, "cell {c:?} corner {n} of {key}");
                        }
                        assert!(seen.insert(c, key).is_none(), "cell {c:?} twice");
                    });
                }
                // Every cell of the level (a one-voxel axis has the one degenerate cell at 0).
                let cells = dims.map(|d| d.max(2) - 1);
                let b = 4i64;
                let mut missing = 0;
                for z in 0..cells[2] as i64 {
                    for y in 0..cells[1] as i64 {
                        for x in 0..cells[0] as i64 {
                            let straddles = [x, y, z]
                                .iter()
                                .zip(dims)
                                .any(|(&c, d)| d > 1 && (c + 1) % b == 0);
                            let owned = seen.contains_key(&[x, y, z]);
                            if apron > 0 || !straddles {
                                assert!(
                                    owned,
                                    "apron {apron} level {l}: cell ({x},{y},{z}) unowned"
                                );
                            } else {
                                assert!(!owned);
                                missing += 1;
                            }
                        }
                    }
                }
                assert_eq!(seen.len() + missing, cells.iter().product::<usize>());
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
    let payload = Brick::payload_resident_bytes(10, ScalarType::I16);
    // Budgets from one brick (one shard) to many (16 shards), each strict.
    for bricks in [1usize, 3, 40, 200] {
        let budget = (payload * bricks) as u64;
        let store = Store::open_with(
            &dir.path().join("v.bvol"),
            &StoreOptions {
                cache_bytes: budget,
            },
        )
        .unwrap();
        let mut acc = Accessor::<i16>::new(&store, 0).unwrap();
        for z in 0..64 {
            for y in (0..64).step_by(3) {
                for x in (0..64).step_by(5) {
                    assert_eq!(
                        acc.voxel([x, y, z]).unwrap(),
                        v[(z as usize * 64 + y as usize) * 64 + x as usize]
                    );
                    assert!(store.cache().stats().resident_bytes <= budget);
                }
            }
        }
        let s = store.cache().stats();
        assert!(s.evictions > 0 && s.misses >= 512, "{s:?}");
        assert!(
            s.resident_bytes <= budget && s.resident_bricks >= 1,
            "{s:?}"
        );
    }
    // A budget below one brick keeps nothing and still serves every brick.
    let store = Store::open_with(
        &dir.path().join("v.bvol"),
        &StoreOptions { cache_bytes: 100 },
    )
    .unwrap();
    let mut acc = Accessor::<i16>::new(&store, 0).unwrap();
    assert_eq!(acc.voxel([9, 9, 9]).unwrap(), v[(9 * 64 + 9) * 64 + 9]);
    assert_eq!(store.cache().stats().resident_bytes, 0);
}

/// CLOCK gives a brick used since the hand last passed a second chance; a second lookup of a
/// resident brick is a hit, not a second insert.
#[test]
fn clock_keeps_recently_used_bricks() {
    let dims = [64, 8, 8];
    let v = i16_field(dims, 5);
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
    let payload = Brick::payload_resident_bytes(10, ScalarType::I16) as u64;
    // Room for exactly 4 bricks in one shard (4 bricks / (4 per shard) = 1 shard).
    let store = Store::open_with(
        &dir.path().join("v.bvol"),
        &StoreOptions {
            cache_bytes: 4 * payload,
        },
    )
    .unwrap();
    let k = |x: u32| BrickKey::new(0, [x, 0, 0]);
    for x in 0..4 {
        store.brick(k(x)).unwrap();
    }
    store.brick(k(0)).unwrap();
    let s = store.cache().stats();
    assert_eq!((s.hits, s.misses, s.resident_bricks), (1, 4, 4), "{s:?}");
    assert_eq!(s.inserted_bytes, 4 * payload, "a hit inserts nothing");
    // E: every bit is set (all were just inserted), so the hand clears them all and takes the
    // first, brick 0.
    store.brick(k(4)).unwrap();
    assert!(!store.cache().contains(&k(0)));
    // Use brick 2; then F evicts 1 (unreferenced) and G skips 2 (second chance) to evict 3.
    assert!(store.try_brick(k(2)).is_some());
    store.brick(k(5)).unwrap();
    store.brick(k(6)).unwrap();
    let resident: Vec<u32> = (0..7).filter(|&x| store.cache().contains(&k(x))).collect();
    assert_eq!(resident, vec![2, 4, 5, 6]);
}

/// Eight threads asking for the same missing brick at once decode it once.
#[test]
fn concurrent_misses_decode_once() {
    let dims = [64, 64, 64];
    let v = i16_field(dims, 6);
    let dir = tempfile::tempdir().unwrap();
    let store = build_store(dir.path(), dims, &v, &BuildOptions::default());
    let key = BrickKey::new(0, [0, 0, 0]);
    for round in 0..20 {
        store.cache().clear();
        let before = store.cache().stats();
        let barrier = std::sync::Barrier::new(8);
        std::thread::scope(|s| {
            for _ in 0..8 {
                s.spawn(|| {
                    barrier.wait();
                    store.brick(key).unwrap();
                });
            }
        });
        let after = store.cache().stats();
        let misses = after.misses - before.misses;
        let shared = after.shared_decodes - before.shared_decodes;
        assert_eq!(misses - shared, 1, "round {round}: {after:?}");
        assert_eq!(
            after.inserted_bytes - before.inserted_bytes,
            Brick::payload_resident_bytes(store.layout().payload_edge(), ScalarType::I16) as u64
        );
    }
}

/// Eight threads hammer one small cache with random bricks of every level through `brick`,
/// `try_brick` and accessors for a bounded time: the budget holds at every check, nothing
/// deadlocks, every brick read equals its payload decoded without the cache.
#[test]
fn eight_threads_hammer_a_small_cache() {
    let dims = [40, 36, 30];
    let v = Arc::new(i16_field(dims, 11));
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("v.bvol");
    build_store(
        dir.path(),
        dims,
        &v,
        &BuildOptions {
            brick: 8,
            ..Default::default()
        },
    );
    let payload = Brick::payload_resident_bytes(10, ScalarType::I16) as u64;
    let budget = 12 * payload;
    let store = Arc::new(
        Store::open_with(
            &path,
            &StoreOptions {
                cache_bytes: budget,
            },
        )
        .unwrap(),
    );
    let keys: Vec<BrickKey> = (0..store.level_count())
        .flat_map(|l| store.layout().bricks(l).collect::<Vec<_>>())
        .collect();
    let expected: HashMap<BrickKey, Option<Vec<u8>>> = keys
        .iter()
        .map(|&k| {
            let b = store.decode(k).unwrap();
            (k, b.payload_bytes().map(|p| p.to_vec()))
        })
        .collect();
    let expected = Arc::new(expected);
    let (done_tx, done_rx) = std::sync::mpsc::channel();
    let deadline = Instant::now() + Duration::from_millis(1500);
    for t in 0..8u64 {
        let (store, keys, expected, done, v) = (
            store.clone(),
            keys.clone(),
            expected.clone(),
            done_tx.clone(),
            v.clone(),
        );
        std::thread::spawn(move || {
            let mut next = rng(t + 1);
            let mut reads = 0u64;
            let mut acc = Accessor::<i16>::new(&store, 0).unwrap();
            while Instant::now() < deadline {
                let key = keys[(next() * keys.len() as f64) as usize];
                let brick = if t % 3 == 0 {
                    store
                        .try_brick(key)
                        .unwrap_or_else(|| store.brick(key).unwrap())
                } else {
                    store.brick(key).unwrap()
                };
                assert_eq!(brick.key(), key);
                assert_eq!(
                    brick.payload_bytes().map(|p| p.to_vec()),
                    expected[&key],
                    "{key} differs from its payload"
                );
                let p = [next() * 39.0, next() * 35.0, next() * 29.0];
                let want = trilinear_f32(dims, &v, p);
                assert!(same_f32(acc.sample(p).unwrap(), want));
                assert!(store.cache().stats().resident_bytes <= budget);
                reads += 1;
            }
            done.send(reads).unwrap();
        });
    }
    drop(done_tx);
    let mut total = 0;
    for _ in 0..8 {
        // A deadlock (or a panic, which drops the sender) fails here instead of hanging.
        total += done_rx
            .recv_timeout(Duration::from_secs(60))
            .expect("a hammering thread hung or panicked");
    }
    let s = store.cache().stats();
    assert!(total > 100 && s.evictions > 0, "{total} reads, {s:?}");
    assert!(s.resident_bytes <= budget);
}

#[test]
fn decode_into_a_reused_buffer_equals_decode() {
    let dims = [30, 20, 20];
    let mut v = i16_field(dims, 8);
    // A flat corner so some bricks are uniform.
    for z in 0..9 {
        for y in 0..9 {
            for x in 0..9 {
                v[(z * 20 + y) * 30 + x] = 77;
            }
        }
    }
    let dir = tempfile::tempdir().unwrap();
    let store = build_store(
        dir.path(),
        dims,
        &v,
        &BuildOptions {
            brick: 8,
            ..Default::default()
        },
    );
    let mut buf = vec![0u8; store.manifest().payload_bytes()];
    let mut scratch = Vec::new();
    let mut uniform = 0;
    for l in 0..store.level_count() {
        for key in store.layout().bricks(l) {
            store.decode_into(key, &mut buf, &mut scratch).unwrap();
            let brick = store.decode(key).unwrap();
            match brick.payload_bytes() {
                Some(p) => assert_eq!(p, &buf[..]),
                None => {
                    uniform += 1;
                    let u = brick.uniform_value().unwrap() as i16;
                    assert!(
                        buf.chunks_exact(2)
                            .all(|c| i16::from_le_bytes([c[0], c[1]]) == u)
                    );
                }
            }
        }
    }
    assert!(uniform > 0);
    let mut short = vec![0u8; 10];
    assert!(
        store
            .decode_into(BrickKey::new(0, [0, 0, 0]), &mut short, &mut scratch)
            .is_err()
    );
    assert!(matches!(
        store.decode_into(BrickKey::new(0, [9, 0, 0]), &mut buf, &mut scratch),
        Err(StoreError::NoSuchBrick(_))
    ));
}

fn prefetch_store(dims: [usize; 3], brick: usize) -> (tempfile::TempDir, Arc<Store>) {
    let v = i16_field(dims, 8);
    let dir = tempfile::tempdir().unwrap();
    let store = Arc::new(build_store(
        dir.path(),
        dims,
        &v,
        &BuildOptions {
            brick,
            ..Default::default()
        },
    ));
    (dir, store)
}

#[test]
fn prefetcher_fills_the_cache_and_reports_completions() {
    let (_d, store) = prefetch_store([40, 40, 40], 8);
    let pf = Prefetcher::new(store.clone(), 2).unwrap();
    let keys: Vec<BrickKey> = (0..5)
        .flat_map(|z| (0..5).map(move |x| BrickKey::new(0, [x, 2, z])))
        .collect();
    assert_eq!(pf.request_batch(keys.iter().map(|&k| (k, 0))), keys.len());
    pf.wait_idle();
    assert!(pf.take_errors().is_empty());
    assert!(keys.iter().all(|k| store.cache().contains(k)));
    let done: HashSet<BrickKey> = pf.completed().into_iter().collect();
    assert_eq!(done, keys.iter().copied().collect::<HashSet<_>>());
    assert!(pf.completed().is_empty(), "completions are drained");
    assert!(
        !pf.request(keys[0], 0),
        "resident bricks are not queued again"
    );
    assert_eq!(pf.pending(), 0);
}

/// One decode thread serves a batch in priority order (smaller first, then oldest).
#[test]
fn prefetcher_serves_by_priority() {
    let (_d, store) = prefetch_store([64, 64, 64], 8);
    let pf = Prefetcher::new(store.clone(), 1).unwrap();
    let keys: Vec<BrickKey> = store.layout().bricks(0).take(60).collect();
    // Priorities scrambled against the key order; duplicates keep their smaller priority.
    let prio = |i: usize| ((i * 37) % 60) as u64 + 1;
    let mut batch: Vec<(BrickKey, u64)> = keys
        .iter()
        .enumerate()
        .map(|(i, &k)| (k, prio(i)))
        .collect();
    batch.push((keys[59], 0)); // re-requested sooner
    batch.push((keys[0], 1000)); // re-requested later: keeps prio(0) = 1
    pf.request_batch(batch);
    pf.wait_idle();
    let order = pf.completed();
    assert_eq!(order.len(), 60);
    let pos = |k: BrickKey| keys.iter().position(|&x| x == k).unwrap();
    let got: Vec<u64> = order
        .iter()
        .map(|&k| if k == keys[59] { 0 } else { prio(pos(k)) })
        .collect();
    // The first request may start before the rest are queued; the remainder is in order.
    assert!(got[1..].windows(2).all(|w| w[0] <= w[1]), "{got:?}");
    assert_eq!(order[0], keys[59], "the smallest priority first: {got:?}");
}

/// The exact priority key: the tier first, then the distance, with nothing rounded away (a
/// float `tier·1e9 + distance` cannot tell 3.0 from 3.5 at tier 1); NaN is farthest.
#[test]
fn priority_keys_order_tier_then_exact_distance() {
    use brickvol_store::priority_key;
    let keys = [
        priority_key(0, 0.0),
        priority_key(0, 1e-30),
        priority_key(0, 3.0),
        priority_key(0, f32::MAX),
        priority_key(0, f32::NAN),
        priority_key(1, 0.0),
        priority_key(1, 3.0),
        priority_key(1, 3.5),
        priority_key(7, 1e9),
        priority_key(7, 1e9 + 128.0),
    ];
    assert!(keys.windows(2).all(|w| w[0] < w[1]), "{keys:?}");
    assert_eq!(priority_key(2, -5.0), priority_key(2, 0.0));
    assert_eq!(priority_key(2, -0.0), priority_key(2, 0.0));
}

/// Thread counts out of range are refused with the limit named, before anything is allocated.
#[test]
fn prefetcher_refuses_thread_counts_out_of_range() {
    let (_d, store) = prefetch_store([16, 16, 16], 8);
    for n in [0, brickvol_store::MAX_THREADS + 1, usize::MAX] {
        let e = Prefetcher::new(store.clone(), n).err().expect("refused");
        let msg = e.to_string();
        assert!(
            msg.contains("decode threads") && msg.contains("1024"),
            "{msg}"
        );
    }
}

/// A new frame drops the requests no thread has started; errors are typed and name the brick.
#[test]
fn prefetcher_drops_stale_frames_and_reports_errors() {
    let (_d, store) = prefetch_store([128, 128, 64], 32);
    let pf = Prefetcher::new(store.clone(), 1).unwrap();
    let keys: Vec<BrickKey> = store.layout().bricks(0).collect();
    assert_eq!(pf.epoch(), 0);
    pf.request_batch(keys.iter().map(|&k| (k, 1)));
    assert_eq!(pf.begin_frame(), 1);
    // Only decodes already running are left.
    assert!(pf.pending() <= 1, "{}", pf.pending());
    pf.wait_idle();
    let done = pf.completed();
    for k in &keys {
        assert_eq!(store.cache().contains(k), done.contains(k), "{k}");
    }
    // Bad requests come back as typed errors with their brick.
    let missing = BrickKey::new(0, [99, 0, 0]);
    assert!(!pf.request(missing, 0));
    let errs = pf.take_errors();
    assert!(
        matches!(errs.as_slice(), [(k, StoreError::NoSuchBrick(_))] if *k == missing),
        "{errs:?}"
    );
    // The next frame is served in full.
    pf.begin_frame();
    pf.request_batch(keys.iter().map(|&k| (k, 0)));
    pf.wait_idle();
    assert!(keys.iter().all(|k| store.cache().contains(k)));
}

/// A damaged brick requested through the prefetcher is a `BadBrick` error naming it.
#[test]
fn prefetcher_collects_decode_errors() {
    let (_d, p) = damaged_store();
    let store = Store::open(&p).unwrap();
    let rec = *store
        .records()
        .iter()
        .find(|r| r.level == 0 && r.length > 0)
        .unwrap();
    drop(store);
    flip(&p.join("data.bin"), rec.offset as usize + 3);
    let store = Arc::new(Store::open(&p).unwrap());
    let pf = Prefetcher::new(store.clone(), 2).unwrap();
    pf.request(rec.key(), 0);
    pf.wait_idle();
    let errs = pf.take_errors();
    assert_eq!(errs.len(), 1);
    assert_eq!(errs[0].0, rec.key());
    assert!(matches!(&errs[0].1, StoreError::BadBrick { key, .. } if *key == rec.key()));
    assert!(pf.completed().is_empty());
}

/// An isosurface cut found from the index equals the brute-force set of level-0 bricks whose
/// payload footprint straddles the isovalue, and decodes nothing; level tables match records;
/// `resident_or_ancestor` walks up to what is cached.
#[test]
fn cuts_tables_and_ancestors() {
    let dims = [40, 33, 27];
    let v = i16_field(dims, 12);
    let dir = tempfile::tempdir().unwrap();
    let store = build_store(
        dir.path(),
        dims,
        &v,
        &BuildOptions {
            brick: 8,
            ..Default::default()
        },
    );
    let lay = store.layout();
    for iso in [300.0f32, 600.0, 900.5, -1e9, 1e9] {
        let cut = store.cut(|key, rec| {
            if !rec.may_cross(iso) {
                Visit::Skip
            } else {
                Visit::Descend
            }
            .then_accept_at(key.level)
        });
        let brute: HashSet<BrickKey> = lay
            .bricks(0)
            .filter(|&k| {
                let p = lay.payload(k);
                let (mut below, mut above) = (false, false);
                for z in p.lo[2]..p.hi[2] {
                    for y in p.lo[1]..p.hi[1] {
                        for x in p.lo[0]..p.hi[0] {
                            let val = v[(z * dims[1] + y) * dims[0] + x] as f32;
                            below |= val < iso;
                            above |= val >= iso;
                        }
                    }
                }
                below && above
            })
            .collect();
        let got: HashSet<BrickKey> = cut.bricks.iter().copied().collect();
        assert_eq!(got, brute, "iso {iso}");
        assert_eq!(got.len(), cut.bricks.len(), "no brick twice");
        assert!(cut.visited >= cut.skipped + cut.bricks.len() as u64);
    }
    assert_eq!(store.cache().stats().misses, 0, "cuts decode nothing");
    // Accepting at the top level gives the top level.
    let top = store.cut(|_, _| Visit::Accept);
    assert_eq!(
        top.bricks,
        lay.bricks(lay.level_count() - 1).collect::<Vec<_>>()
    );
    for l in 0..store.level_count() {
        let t = store.level_table(l).unwrap();
        assert_eq!(t.iter().len(), lay.level(l).unwrap().brick_count());
        for (rec, key) in t.iter().zip(lay.bricks(l)) {
            assert_eq!(rec.key(), key);
            assert_eq!(store.record(key), Some(rec));
            assert_eq!(t.get(key.coord), Some(rec));
        }
    }
    assert!(store.level_table(store.level_count()).is_err());
    let fine = BrickKey::new(0, [4, 3, 2]);
    assert!(store.resident_or_ancestor(fine).is_none());
    let grand = lay.parent(lay.parent(fine).unwrap()).unwrap();
    store.brick(grand).unwrap();
    assert_eq!(store.resident_or_ancestor(fine).unwrap().key(), grand);
    store.brick(fine).unwrap();
    assert_eq!(store.resident_or_ancestor(fine).unwrap().key(), fine);
    assert!(
        store
            .resident_or_ancestor(BrickKey::new(0, [99, 0, 0]))
            .is_none()
    );
}

trait AcceptAtZero {
    fn then_accept_at(self, level: u32) -> Visit;
}
impl AcceptAtZero for Visit {
    /// Descend is Accept at level 0 anyway; spelled out so the test reads as a user writes it.
    fn then_accept_at(self, level: u32) -> Visit {
        if self == Visit::Descend && level == 0 {
            Visit::Accept
        } else {
            self
        }
    }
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

/// A record whose min disagrees with its payload, in a store whose checksums were all redone
/// (what a build bug would write), is named by `verify`.
#[test]
fn verify_names_a_brick_whose_min_max_is_wrong() {
    use brickvol_store::Manifest;
    use brickvol_store::format::{INDEX_HEADER_BYTES, RECORD_BYTES, hex64};
    let (_d, p) = damaged_store();
    let store = Store::open(&p).unwrap();
    let (i, rec) = store
        .records()
        .iter()
        .enumerate()
        .find(|(_, r)| r.level == 0 && r.length > 0)
        .map(|(i, r)| (i, *r))
        .unwrap();
    drop(store);
    let ipath = p.join("index.bin");
    let mut index = std::fs::read(&ipath).unwrap();
    let at = INDEX_HEADER_BYTES + i * RECORD_BYTES + 24; // BrickRecord::min
    index[at..at + 4].copy_from_slice(&(rec.min - 5.0).to_le_bytes());
    let body = xxhash_rust::xxh3::xxh3_64(&index[INDEX_HEADER_BYTES..]);
    index[32..40].copy_from_slice(&body.to_le_bytes());
    std::fs::write(&ipath, &index).unwrap();
    let whole = xxhash_rust::xxh3::xxh3_64(&index);
    let hpath = p.join("histograms.bin");
    let mut hist = std::fs::read(&hpath).unwrap();
    hist[32..40].copy_from_slice(&whole.to_le_bytes());
    std::fs::write(&hpath, &hist).unwrap();
    let mpath = p.join("manifest.json");
    let mut m: Manifest = serde_json::from_str(&std::fs::read_to_string(&mpath).unwrap()).unwrap();
    m.index.xxh3 = hex64(whole);
    std::fs::write(&mpath, m.to_json_sealed()).unwrap();
    assert!(Store::open(&p).is_ok(), "every checksum matches");
    let report = verify(&p, 1, &|_, _| {});
    let named: Vec<_> = report
        .problems
        .iter()
        .filter(|x| x.brick == Some(rec.coord) && x.level == Some(0))
        .collect();
    assert_eq!(named.len(), 1, "{:?}", report.problems);
    assert!(named[0].message.contains("span"), "{}", named[0].message);
    assert_eq!(report.problems.len(), 1);
}
