//! `Store::open` and every read of what opens, on mutated copies of the committed golden stores.
//!
//! The first byte is a mode: bit 0 reseal, bit 1 also recompute payload checksums, bit 2 the
//! store, bit 3 run `verify` too. The input picks a store (`u16-v1.1`, with histograms, or
//! `f32-v1.0`, NaN and ±Inf), then a list
//! of edits `(file, offset, byte)`: XOR the byte into manifest.json, index.bin, data.bin or
//! histograms.bin (a zero byte truncates the file there). With the reseal bit the edits are then
//! made consistent — record payload checksums, the index header's checksum, the histogram table's
//! binding and checksum, and the manifest's file sizes, checksums and self-seal are recomputed — so
//! the fuzzer reaches the structural validation and the decoders behind the checksums. Whatever
//! opens is read brick by brick, level by level, sampled, cut and verified; any error is fine, a
//! panic, hang or unbounded allocation is a bug.
#![no_main]

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use brickvol_store::format::{HIST_FILE, INDEX_HEADER_BYTES, RECORD_BYTES, hex64};
use brickvol_store::{Accessor, Manifest, Store, StoreOptions, Visit, verify};
use brickvol_volume::{Region, with_scalar};
use libfuzzer_sys::fuzz_target;

struct Golden {
    manifest: &'static [u8],
    index: &'static [u8],
    data: &'static [u8],
    hist: Option<&'static [u8]>,
}

const STORES: [Golden; 2] = [
    Golden {
        manifest: include_bytes!("../../crates/store/tests/golden/u16-v1.1/manifest.json"),
        index: include_bytes!("../../crates/store/tests/golden/u16-v1.1/index.bin"),
        data: include_bytes!("../../crates/store/tests/golden/u16-v1.1/data.bin"),
        hist: Some(include_bytes!(
            "../../crates/store/tests/golden/u16-v1.1/histograms.bin"
        )),
    },
    Golden {
        manifest: include_bytes!("../../crates/store/tests/golden/f32-v1.0/manifest.json"),
        index: include_bytes!("../../crates/store/tests/golden/f32-v1.0/index.bin"),
        data: include_bytes!("../../crates/store/tests/golden/f32-v1.0/data.bin"),
        hist: None,
    },
];

/// One directory per fuzzing process, rewritten for every input (tmpfs where there is one).
fn dir() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let base = if Path::new("/dev/shm").is_dir() {
            PathBuf::from("/dev/shm")
        } else {
            std::env::temp_dir()
        };
        let d = base.join(format!("brickvol-fuzz-store-{}.bvol", std::process::id()));
        std::fs::create_dir_all(&d).expect("fuzz directory");
        d
    })
}

fn reseal(files: &mut [Vec<u8>; 4], checksums: bool) {
    let [manifest, index, data, hist] = files;
    if index.len() >= INDEX_HEADER_BYTES {
        if checksums {
            for r in index[INDEX_HEADER_BYTES..].chunks_exact_mut(RECORD_BYTES) {
                let off = u64::from_le_bytes(r[0..8].try_into().unwrap()) as usize;
                let len = u32::from_le_bytes(r[16..20].try_into().unwrap()) as usize;
                if let Some(p) = off.checked_add(len).and_then(|e| data.get(off..e)) {
                    r[8..16].copy_from_slice(&xxhash_rust::xxh3::xxh3_64(p).to_le_bytes());
                }
            }
        }
        let body = xxhash_rust::xxh3::xxh3_64(&index[INDEX_HEADER_BYTES..]);
        index[32..40].copy_from_slice(&body.to_le_bytes());
    }
    let index_sum = xxhash_rust::xxh3::xxh3_64(index);
    if hist.len() >= 64 {
        hist[32..40].copy_from_slice(&index_sum.to_le_bytes());
        let body = xxhash_rust::xxh3::xxh3_64(&hist[64..]);
        hist[40..48].copy_from_slice(&body.to_le_bytes());
    }
    let Ok(text) = std::str::from_utf8(manifest) else {
        return;
    };
    let Ok(mut m) = serde_json::from_str::<Manifest>(text) else {
        return;
    };
    m.index.bytes = index.len() as u64;
    m.index.xxh3 = hex64(index_sum);
    m.data.bytes = data.len() as u64;
    m.data.xxh3 = hex64(xxhash_rust::xxh3::xxh3_64(data));
    *manifest = m.to_json_sealed().into_bytes();
}

/// Reads everything a store that opened holds, through every path of the API (and `verify`, when
/// asked: it decodes everything again).
fn exercise(store: &Store, path: &Path, check: bool) {
    let lay = store.layout();
    let mut buf = vec![0u8; store.manifest().payload_bytes()];
    let mut scratch = Vec::new();
    for l in 0..store.level_count() {
        for key in lay.bricks(l) {
            let _ = store.brick(key);
            let _ = store.decode_into(key, &mut buf, &mut scratch);
            let _ = store.histogram(key);
        }
        let Ok(info) = store.level(l) else { continue };
        let region = Region::whole(info.dims);
        let n = info.dims.iter().product::<usize>() * store.scalar().size();
        if n <= 1 << 20 {
            let mut dst = vec![0u8; n];
            let _ = store.read_region_into(l, region, &mut dst, l % 2 == 0);
        }
        with_scalar!(store.scalar(), T => {
            if let Ok(mut acc) = Accessor::<T>::new(store, l) {
                let d = info.dims.map(|v| v as f64);
                for p in [[0.0; 3], [d[0] * 0.5, d[1] * 0.3, d[2] * 0.7], [d[0], -1.0, f64::NAN]] {
                    let _ = acc.sample(p);
                    let _ = acc.gradient(p);
                }
                if let Ok(b) = store.brick(brickvol_store::BrickKey::new(l as u32, [0, 0, 0])) {
                    if let Some(v) = b.view::<T>() {
                        let _ = v.sample([1.5, 0.25, 2.0]);
                        v.for_each_cell(|_, c| {
                            std::hint::black_box(c);
                        });
                    }
                }
            }
        });
    }
    let _ = store.cut(|k, r| {
        if !r.may_cross(1234.5) {
            Visit::Skip
        } else if k.level > 0 {
            Visit::Descend
        } else {
            Visit::Accept
        }
    });
    if check {
        let _ = verify(path, 1, &|_, _| {});
    }
}

fuzz_target!(|input: &[u8]| {
    let Some((&mode, edits)) = input.split_first() else {
        return;
    };
    let g = &STORES[(mode >> 2) as usize % STORES.len()];
    let mut files = [
        g.manifest.to_vec(),
        g.index.to_vec(),
        g.data.to_vec(),
        g.hist.map(<[u8]>::to_vec).unwrap_or_default(),
    ];
    for e in edits.chunks_exact(4).take(64) {
        let f = &mut files[e[0] as usize % 4];
        if f.is_empty() {
            continue;
        }
        let at = u16::from_le_bytes([e[1], e[2]]) as usize % f.len();
        if e[3] == 0 {
            f.truncate(at);
        } else {
            f[at] ^= e[3];
        }
    }
    if mode & 1 != 0 {
        reseal(&mut files, mode & 2 != 0);
    }
    let d = dir();
    for (name, bytes) in ["manifest.json", "index.bin", "data.bin", HIST_FILE]
        .iter()
        .zip(&files)
    {
        let p = d.join(name);
        if *name == HIST_FILE && g.hist.is_none() {
            let _ = std::fs::remove_file(&p);
            continue;
        }
        std::fs::write(&p, bytes).expect("write the fuzz store");
    }
    if let Ok(store) = Store::open_with(
        d,
        &StoreOptions {
            cache_bytes: 1 << 20,
        },
    ) {
        exercise(&store, d, mode & 8 != 0);
    }
});
