//! Criterion benches of isosurface extraction on the Marschner–Lobb signal at iso 0.5: the
//! per-block kernel on an unbricked 128³ volume (`isosurface_grid`, one thread) for each method,
//! and `isosurface` over a built 256³ store with every brick resident, on two threads.
//! Throughput in voxels of the volume. See `benches/README.md`.

use std::hint::black_box;
use std::time::Duration;

use brickvol_iso::{IsoOptions, Method, isosurface, isosurface_grid};
use brickvol_store::{BuildOptions, NoProgress, Store, StoreOptions, build};
use brickvol_volume::read_all;
use criterion::{BenchmarkId, Criterion, SamplingMode, Throughput};

/// The Marschner–Lobb isovalue (values in [0, 1]).
const ISO: f32 = 0.5;

fn options(method: Method) -> IsoOptions {
    IsoOptions {
        iso: ISO,
        method,
        ..Default::default()
    }
}

fn size(dims: [usize; 3]) -> String {
    format!("{}x{}x{}", dims[0], dims[1], dims[2])
}

fn main() {
    let mut c = Criterion::default()
        .sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3))
        .configure_from_args();

    // (1) The kernel: one block covering the whole unbricked volume, on the calling thread.
    let dims = [128, 128, 128];
    let mut reader = brickvol_synthetic::dataset("marschner-lobb", Some(dims), 0).expect("dataset");
    let grid = reader.info().grid;
    let values: Vec<f32> = read_all(reader.as_mut())
        .expect("generate")
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    let voxels = values.len() as u64;
    let mut g = c.benchmark_group("iso/grid");
    g.throughput(Throughput::Elements(voxels));
    for method in [Method::Mc33, Method::McClassic, Method::Tetra] {
        let o = options(method);
        let (mesh, _) = isosurface_grid(&values, &grid, &o).expect("surface");
        eprintln!(
            "grid {} {}: {} triangles, {} vertices",
            method.name(),
            size(dims),
            mesh.triangle_count(),
            mesh.vertex_count()
        );
        g.bench_function(
            BenchmarkId::new(method.name(), format!("ml-{}", size(dims))),
            |b| b.iter(|| isosurface_grid(black_box(&values), &grid, &o).expect("surface")),
        );
    }
    g.finish();
    drop(values);

    // (2) The store: bricks of 64 (apron 1, the build's defaults), every brick resident after the
    // first run (the cache holds all of level 0), two worker threads.
    let dims = [256, 256, 256];
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("ml.bvol");
    let mut reader = brickvol_synthetic::dataset("marschner-lobb", Some(dims), 0).expect("dataset");
    let summary = build(
        reader.as_mut(),
        &path,
        &BuildOptions::default(),
        &NoProgress,
    )
    .expect("build");
    let store = Store::open_with(
        &path,
        &StoreOptions {
            cache_bytes: 1 << 30,
        },
    )
    .expect("open");
    let threads = 2;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("thread pool");
    let o = options(Method::Mc33);
    let (mesh, stats) = pool.install(|| isosurface(&store, &o)).expect("surface");
    assert_eq!(
        store.cache().stats().evictions,
        0,
        "every brick stays resident"
    );
    eprintln!(
        "store mc33 {}: built in {:.2} s; {} triangles, {} vertices, {} of {} bricks visited",
        size(dims),
        summary.seconds,
        mesh.triangle_count(),
        mesh.vertex_count(),
        stats.bricks_visited,
        stats.bricks_total
    );
    let mut g = c.benchmark_group("iso/store");
    // An iteration takes tens of milliseconds: flat sampling fits 10 samples in the time.
    g.sampling_mode(SamplingMode::Flat);
    g.throughput(Throughput::Elements(stats.level_voxels));
    g.bench_function(
        BenchmarkId::new("mc33-warm", format!("ml-{}/{threads}-threads", size(dims))),
        |b| {
            b.iter(|| {
                pool.install(|| isosurface(&store, black_box(&o)))
                    .expect("surface")
            })
        },
    );
    g.finish();
    c.final_summary();
}
