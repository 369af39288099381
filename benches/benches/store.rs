//! Criterion benches of the store on 256³ synthetic volumes: build, codec, brick decode and cache
//! access, trilinear sampling and region reads. See `benches/README.md`; the full-size report is
//! `brickvol bench build`.
//!
//! After criterion's own output, the run writes `out/bench/criterion-store.{md,csv}` (machine, date,
//! median/min/max per benchmark, throughput) from what criterion saved under `target/criterion`.

use std::hint::black_box;
use std::path::Path;
use std::time::{Duration, SystemTime};

use brickvol_benches::{Meta, SliceReader, SplitMix, collect, criterion_dir, write_report};
use brickvol_store::format::codec;
use brickvol_store::{
    Accessor, BrickKey, BuildOptions, BuildSummary, NoProgress, Store, StoreOptions, build,
};
use brickvol_volume::{Grid, MemoryReader, Region, VolumeInfo, read_all};
use criterion::{BatchSize, BenchmarkId, Criterion, SamplingMode, Throughput};

const DIMS: [usize; 3] = [256, 256, 256];
const SIZE: &str = "256x256x256";
const SEED: u64 = 0;
const EXACT: &str = "exact (lossless)";

/// A generated volume held in memory.
struct Input {
    /// Name in benchmark ids: dataset and type, e.g. `ct-phantom-i16`.
    label: String,
    info: VolumeInfo,
    bytes: Vec<u8>,
}

impl Input {
    fn generate(name: &str) -> Input {
        let mut r = brickvol_synthetic::dataset(name, Some(DIMS), SEED).expect("dataset");
        let info = r.info().clone();
        let bytes = read_all(r.as_mut()).expect("generate");
        Input {
            label: format!("{name}-{}", info.scalar),
            info,
            bytes,
        }
    }

    fn build(&self, out: &Path, opts: &BuildOptions) -> BuildSummary {
        let mut reader = SliceReader::new(self.info.clone(), &self.bytes);
        build(&mut reader, out, opts, &NoProgress).expect("build")
    }
}

/// Inputs and the ct-phantom store the read benches share (one temporary directory).
struct Fixture {
    phantom: Input,
    sparse: Input,
    store: Store,
    /// The phantom as u16 (HU + 1024), for the u16 view bench.
    store_u16: Store,
    dir: tempfile::TempDir,
    meta: Vec<Meta>,
}

impl Fixture {
    fn new() -> Fixture {
        let phantom = Input::generate("ct-phantom");
        let sparse = Input::generate("sparse");
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("phantom.bvol");
        let summary = phantom.build(&path, &BuildOptions::default());
        eprintln!(
            "fixture: {} {SIZE} store, {} levels, level-0 ratio {:.2}x, built in {:.2} s",
            phantom.label,
            summary.levels.len(),
            summary.level0_ratio,
            summary.seconds
        );
        let store = Store::open_with(&path, &StoreOptions::default()).expect("open");
        let as_u16: Vec<u16> = phantom
            .bytes
            .chunks_exact(2)
            .map(|b| (i16::from_le_bytes([b[0], b[1]]) as i32 + 1024).clamp(0, 65535) as u16)
            .collect();
        let path_u16 = dir.path().join("phantom-u16.bvol");
        let mut reader = MemoryReader::new(Grid::new(DIMS), &as_u16);
        build(
            &mut reader,
            &path_u16,
            &BuildOptions::default(),
            &NoProgress,
        )
        .expect("build u16");
        let store_u16 = Store::open(&path_u16).expect("open u16");
        Fixture {
            phantom,
            sparse,
            store,
            store_u16,
            dir,
            meta: Vec::new(),
        }
    }

    fn note(&mut self, id: String, unit: &'static str, error: &str, note: String) {
        self.meta.push(Meta {
            id,
            unit,
            error: error.into(),
            note,
        });
    }

    /// Every level-0 brick key, x fastest.
    fn level0_keys(&self) -> Vec<BrickKey> {
        self.store.layout().bricks(0).collect()
    }

    /// Decodes every level-0 brick into the cache.
    fn warm(&self) {
        for k in self.level0_keys() {
            self.store.brick(k).expect("brick");
        }
    }
}

fn bench_build(c: &mut Criterion, fx: &mut Fixture) {
    let mut g = c.benchmark_group("build");
    // One build takes a good fraction of a second: flat sampling keeps 10 samples within the time.
    g.sample_size(10)
        .sampling_mode(SamplingMode::Flat)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(4));
    let shuffle_on = BuildOptions::default();
    let shuffle_off = BuildOptions {
        shuffle: false,
        ..BuildOptions::default()
    };
    // The sparse dataset is u8 by default: shuffling one-byte voxels is a no-op, so one config.
    let configs = [
        (&fx.phantom, "shuffle", &shuffle_on),
        (&fx.phantom, "no-shuffle", &shuffle_off),
        (&fx.sparse, "shuffle", &shuffle_on),
    ];
    let mut notes = Vec::new();
    for (input, name, opts) in configs {
        let id = BenchmarkId::new(format!("{}/{name}", input.label), SIZE);
        let probe = input.build(&fx.dir.path().join("probe.bvol"), opts);
        std::fs::remove_dir_all(&probe.path).expect("remove probe");
        notes.push((
            format!("build/{}/{name}/{SIZE}", input.label),
            format!(
                "level-0 ratio {:.2}x, store {:.1} MB",
                probe.level0_ratio,
                probe.store_bytes as f64 / 1e6
            ),
        ));
        g.throughput(Throughput::Bytes(input.bytes.len() as u64));
        g.bench_function(id, |b| {
            b.iter_batched(
                || tempfile::tempdir_in(fx.dir.path()).expect("tempdir"),
                |dir| {
                    black_box(input.build(&dir.path().join("s.bvol"), opts));
                    dir // removed after the timing
                },
                BatchSize::PerIteration,
            )
        });
    }
    g.finish();
    for (id, note) in notes {
        fx.note(id, "", EXACT, note);
    }
}

fn bench_codec(c: &mut Criterion, fx: &mut Fixture) {
    // An interior brick of the phantom: noisy tissue, the common case.
    let key = BrickKey::new(0, [1, 1, 1]);
    assert!(!fx.store.record(key).expect("record").is_uniform());
    let brick = fx.store.decode(key).expect("decode");
    let raw: &[u8] = brick.payload_bytes().expect("a brick with voxels");
    let size = 2;
    let label = format!("{e}x{e}x{e}-i16", e = brick.place().edge);
    let mut g = c.benchmark_group("codec");
    g.sample_size(10)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(2))
        .throughput(Throughput::Bytes(raw.len() as u64));
    let mut notes = Vec::new();
    for (name, shuffle) in [("shuffle", true), ("no-shuffle", false)] {
        let (mut scratch, mut out) = (Vec::new(), Vec::new());
        let lz4 = codec::encode(raw, size, shuffle, &mut scratch, &mut out);
        let ratio = raw.len() as f64 / out.len() as f64;
        for op in ["encode", "decode"] {
            notes.push((
                format!("codec/{op}/{name}/{label}"),
                format!(
                    "{} → {} bytes, ratio {ratio:.2}x{}",
                    raw.len(),
                    out.len(),
                    if lz4 { "" } else { " (stored)" }
                ),
            ));
        }
        g.bench_function(BenchmarkId::new(format!("encode/{name}"), &label), |b| {
            let (mut scratch, mut enc) = (Vec::new(), Vec::new());
            b.iter(|| codec::encode(black_box(raw), size, shuffle, &mut scratch, &mut enc))
        });
        g.bench_function(BenchmarkId::new(format!("decode/{name}"), &label), |b| {
            let mut scratch = Vec::new();
            let mut dst = vec![0u8; raw.len()];
            b.iter(|| {
                codec::decode(black_box(&out), size, shuffle, lz4, &mut scratch, &mut dst)
                    .expect("decode")
            });
            assert_eq!(dst, raw, "codec round trip");
        });
    }
    g.finish();
    for (id, note) in notes {
        fx.note(id, "", EXACT, note);
    }
}

fn bench_decode(c: &mut Criterion, fx: &mut Fixture) {
    let keys = fx.level0_keys();
    let payload = fx.store.manifest().payload_bytes() as u64;
    let voxel_bricks = keys
        .iter()
        .filter(|k| !fx.store.record(**k).expect("record").is_uniform())
        .count() as u64;
    let mut g = c.benchmark_group("decode");
    g.sample_size(10)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(3));

    let id = format!("level0/{}-bricks", keys.len());
    g.throughput(Throughput::Bytes(voxel_bricks * payload));
    g.bench_function(BenchmarkId::new(&id, SIZE), |b| {
        b.iter(|| {
            for &k in &keys {
                black_box(fx.store.decode(k).expect("decode"));
            }
        })
    });

    // Random level-0 bricks, the same sequence every run.
    let mut rng = SplitMix(7);
    let random: Vec<BrickKey> = (0..1024).map(|_| keys[rng.below(keys.len())]).collect();

    g.throughput(Throughput::Elements(1));
    g.bench_function(BenchmarkId::new("brick/cold", SIZE), |b| {
        let mut i = 0;
        b.iter_batched(
            || {
                fx.store.cache().clear();
                i = (i + 1) % random.len();
                random[i]
            },
            |k| fx.store.brick(k).expect("brick"),
            BatchSize::PerIteration,
        )
    });

    fx.warm();
    g.throughput(Throughput::Elements(random.len() as u64));
    g.bench_function(BenchmarkId::new("brick/warm", SIZE), |b| {
        b.iter(|| {
            for &k in &random {
                black_box(fx.store.brick(k).expect("brick"));
            }
        })
    });
    let stats = fx.store.cache().stats();
    g.finish();

    fx.note(
        format!("decode/{id}/{SIZE}"),
        "",
        EXACT,
        format!(
            "{voxel_bricks} of {} bricks hold voxels, {payload} B each",
            keys.len()
        ),
    );
    fx.note(
        format!("decode/brick/cold/{SIZE}"),
        "bricks",
        EXACT,
        "cache cleared before each access (not timed)".into(),
    );
    fx.note(
        format!("decode/brick/warm/{SIZE}"),
        "bricks",
        EXACT,
        format!(
            "1024 random hits per iteration; hit rate {:.3}",
            stats.hit_rate()
        ),
    );
}

fn bench_sample(c: &mut Criterion, fx: &mut Fixture) {
    fx.warm();
    let dims = fx.store.level(0).expect("level 0").dims;
    let n = 4096;
    let mut rng = SplitMix(11);
    let random: Vec<[f64; 3]> = (0..n)
        .map(|_| std::array::from_fn(|a| rng.unit() * (dims[a] - 1) as f64))
        .collect();
    // Coherent points: 16 straight rays through the volume at half-voxel steps, as a ray caster
    // asks for them, so the accessor's last brick is reused.
    let mut rays = Vec::with_capacity(n);
    while rays.len() < n {
        let o: [f64; 3] = std::array::from_fn(|a| rng.unit() * (dims[a] - 1) as f64);
        let d: [f64; 3] = std::array::from_fn(|_| rng.unit() - 0.5);
        let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt().max(1e-9);
        for s in 0..256 {
            if rays.len() == n {
                break;
            }
            let t = 0.5 * s as f64 / len;
            rays.push(std::array::from_fn(|a| {
                (o[a] + d[a] * t).clamp(0.0, (dims[a] - 1) as f64)
            }));
        }
    }
    let mut g = c.benchmark_group("sample");
    g.sample_size(10)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(2))
        .throughput(Throughput::Elements(n as u64));
    let store = &fx.store;
    for (name, points) in [("trilinear/random", &random), ("trilinear/rays", &rays)] {
        g.bench_function(BenchmarkId::new(name, SIZE), |b| {
            let mut acc = Accessor::<i16>::new(store, 0).expect("accessor");
            b.iter(|| {
                let mut sum = 0.0;
                for &p in points {
                    sum += acc.sample(black_box(p)).expect("sample");
                }
                sum
            })
        });
    }
    g.bench_function(BenchmarkId::new("gradient/random", SIZE), |b| {
        let mut acc = Accessor::<i16>::new(store, 0).expect("accessor");
        b.iter(|| {
            let mut sum = 0.0;
            for &p in &random {
                let gr = acc.gradient(black_box(p)).expect("gradient");
                sum += gr[0] + gr[1] + gr[2];
            }
            sum
        })
    });
    g.finish();
    for (id, unit, note) in [
        (
            "trilinear/random",
            "samples",
            "uniform random points, warm cache",
        ),
        (
            "trilinear/rays",
            "samples",
            "16 rays at 0.5-voxel steps, warm cache",
        ),
        (
            "gradient/random",
            "gradients",
            "central differences: 6 samples each",
        ),
    ] {
        fx.note(
            format!("sample/{id}/{SIZE}"),
            unit,
            "exact (equals the unbricked level)",
            note.into(),
        );
    }
}

/// `BrickView::sample` along rays inside one brick's payload: the ray caster's inner loop, for
/// i16 and u16 (converted to f32).
fn bench_view(c: &mut Criterion, fx: &mut Fixture) {
    let key = BrickKey::new(0, [1, 1, 1]);
    let n = 4096;
    let mut rng = SplitMix(13);
    let edge = fx.store.layout().payload_edge() as f64;
    // 16 rays at 0.5-voxel steps, each clipped to the payload [0, edge − 1]³ (local coordinates).
    let mut rays: Vec<[f32; 3]> = Vec::with_capacity(n);
    while rays.len() < n {
        let o: [f64; 3] = std::array::from_fn(|_| rng.unit() * (edge - 1.0));
        let d: [f64; 3] = std::array::from_fn(|_| rng.unit() - 0.5);
        let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt().max(1e-9);
        for s in 0..256 {
            let p: [f64; 3] = std::array::from_fn(|a| o[a] + d[a] * 0.5 * s as f64 / len);
            if rays.len() == n || p.iter().any(|&v| !(0.0..=edge - 1.0).contains(&v)) {
                break;
            }
            rays.push(p.map(|v| v as f32));
        }
    }
    let mut g = c.benchmark_group("sample");
    g.sample_size(10)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(2))
        .throughput(Throughput::Elements(n as u64));
    let b16 = fx.store.brick(key).expect("brick");
    let bu16 = fx.store_u16.brick(key).expect("brick");
    assert!(b16.uniform_value().is_none() && bu16.uniform_value().is_none());
    let v16 = b16.view::<i16>().expect("i16 view");
    let vu16 = bu16.view::<u16>().expect("u16 view");
    g.bench_function(BenchmarkId::new("view/rays-in-brick/i16", SIZE), |b| {
        b.iter(|| {
            black_box(&rays[..])
                .iter()
                .map(|&p| v16.sample(p))
                .sum::<f32>()
        })
    });
    g.bench_function(BenchmarkId::new("view/rays-in-brick/u16", SIZE), |b| {
        b.iter(|| {
            black_box(&rays[..])
                .iter()
                .map(|&p| vu16.sample(p))
                .sum::<f32>()
        })
    });
    // The same points through the batch entry point, in one call (the ray steps in order).
    let mut out = vec![0f32; rays.len()];
    v16.sample_many(&rays, &mut out);
    assert!(
        rays.iter()
            .zip(&out)
            .all(|(&p, o)| o.to_bits() == v16.sample(p).to_bits()),
        "the batch equals the one-point samples"
    );
    g.bench_function(
        BenchmarkId::new("view/rays-in-brick-batch/i16", SIZE),
        |b| {
            b.iter(|| {
                v16.sample_many(black_box(&rays[..]), &mut out);
                out.iter().sum::<f32>()
            })
        },
    );
    g.bench_function(
        BenchmarkId::new("view/rays-in-brick-batch/u16", SIZE),
        |b| {
            b.iter(|| {
                vu16.sample_many(black_box(&rays[..]), &mut out);
                out.iter().sum::<f32>()
            })
        },
    );
    g.finish();
    // The kernel on two cores: two threads, each 16 passes over the batch, counted together.
    let mut g2 = c.benchmark_group("sample");
    g2.sample_size(10)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(2))
        .throughput(Throughput::Elements(2 * 16 * n as u64));
    g2.bench_function(
        BenchmarkId::new("view/rays-in-brick-batch-2-threads/i16", SIZE),
        |b| {
            b.iter(|| {
                std::thread::scope(|s| {
                    let h: Vec<_> = (0..2)
                        .map(|_| {
                            s.spawn(|| {
                                let mut o = vec![0f32; rays.len()];
                                // Several passes a spawn, so the threads' start is not measured.
                                for _ in 0..16 {
                                    v16.sample_many(black_box(&rays[..]), &mut o);
                                }
                                o.iter().sum::<f32>()
                            })
                        })
                        .collect();
                    h.into_iter().map(|t| t.join().unwrap_or(0.0)).sum::<f32>()
                })
            })
        },
    );
    g2.finish();
    fx.note(
        format!("sample/view/rays-in-brick-batch-2-threads/i16/{SIZE}"),
        "samples",
        "exact (equals BrickView::sample bit for bit)",
        "BrickView::sample_many on two threads at once, 16 passes each over the same 16 rays \
         (thread start-up included)"
            .into(),
    );
    for t in ["i16", "u16"] {
        fx.note(
            format!("sample/view/rays-in-brick-batch/{t}/{SIZE}"),
            "samples",
            "exact (equals BrickView::sample bit for bit)",
            format!("BrickView::sample_many over the same 16 rays, {t} → f32"),
        );
    }
    for t in ["i16", "u16"] {
        fx.note(
            format!("sample/view/rays-in-brick/{t}/{SIZE}"),
            "samples",
            "exact (equals the unbricked level)",
            format!(
                "BrickView::sample, 16 rays at 0.5-voxel steps inside brick (1,1,1), {t} → f32"
            ),
        );
    }
}

fn bench_region(c: &mut Criterion, fx: &mut Fixture) {
    // Not brick-aligned: 40..168 touches 3³ bricks, as an arbitrary region of interest would.
    let region = Region::new([40; 3], [168; 3]);
    let rd = region.dims();
    let bytes = rd.iter().product::<usize>() * fx.store.scalar().size();
    let label = format!("{}x{}x{}", rd[0], rd[1], rd[2]);
    let mut dst = vec![0u8; bytes];
    let mut g = c.benchmark_group("region");
    g.sample_size(10)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(2))
        .throughput(Throughput::Bytes(bytes as u64));
    fx.warm();
    for (name, cached) in [("warm", true), ("uncached", false)] {
        g.bench_function(BenchmarkId::new(name, &label), |b| {
            b.iter(|| {
                fx.store
                    .read_region_into(0, black_box(region), &mut dst, cached)
                    .expect("region")
            })
        });
    }
    g.finish();
    fx.note(
        format!("region/warm/{label}"),
        "",
        "exact (bit-identical voxels)",
        "level 0 at (40,40,40), 27 bricks, all cached".into(),
    );
    fx.note(
        format!("region/uncached/{label}"),
        "",
        "exact (bit-identical voxels)",
        "level 0 at (40,40,40), 27 bricks decoded per read".into(),
    );
}

fn main() {
    // A second of slack: file times may be coarser than the clock.
    let start = SystemTime::now() - Duration::from_secs(1);
    let mut c = Criterion::default()
        .sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(2))
        .configure_from_args();
    let mut fx = Fixture::new();
    bench_build(&mut c, &mut fx);
    bench_codec(&mut c, &mut fx);
    bench_decode(&mut c, &mut fx);
    bench_sample(&mut c, &mut fx);
    bench_view(&mut c, &mut fx);
    bench_region(&mut c, &mut fx);
    c.final_summary();

    let rows = collect(&criterion_dir(), start);
    if rows.is_empty() {
        return; // test mode, --list, or a filter that matched nothing
    }
    let out = brickvol_benches::workspace_root().join("out").join("bench");
    match write_report(
        &out,
        "criterion-store",
        "brickvol store benches (criterion)",
        &rows,
        &fx.meta,
    ) {
        Ok(p) => eprintln!("report: {}", p.display()),
        Err(e) => eprintln!("report not written to {}: {e}", out.display()),
    }
}
