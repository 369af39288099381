//! Criterion benches of the ray caster's kernels: warm frames (bricks resident) of a small CT
//! phantom, shaded and unshaded DVR and MIP, throughput in samples taken. Frames of real sizes,
//! against their error, are `brickvol bench render`.

use std::hint::black_box;
use std::time::Duration;

use brickvol_render::{Aabb, Camera, Mode, Projection, RenderOptions, TransferFunction, render};
use brickvol_store::{BuildOptions, NoProgress, Store, build};
use criterion::{BenchmarkId, Criterion, Throughput};

fn main() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("ct.bvol");
    let dims = [192, 192, 256];
    let mut reader = brickvol_synthetic::dataset("ct-phantom", Some(dims), 0).expect("dataset");
    build(
        reader.as_mut(),
        &path,
        &BuildOptions::default(),
        &NoProgress,
    )
    .expect("build");
    let store = Store::open(&path).expect("open");
    let range = store.manifest().value_range.unwrap_or([0.0, 1.0]);
    let tf = TransferFunction::preset("ct-bone", [range[0] as f32, range[1] as f32]).expect("tf");
    let cam = Camera::orbit(
        &Aabb::of_grid(store.layout().grid()),
        30.0,
        10.0,
        1.0,
        Projection::Perspective { fov_y_deg: 30.0 },
        [256, 256],
    )
    .expect("camera");
    let mut c = Criterion::default()
        .sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3))
        .configure_from_args();
    let mut g = c.benchmark_group("render");
    for (name, opts) in [
        ("dvr-shaded", RenderOptions::default()),
        (
            "dvr-unshaded",
            RenderOptions {
                shading: None,
                ..Default::default()
            },
        ),
        (
            "mip",
            RenderOptions {
                mode: Mode::Mip,
                ..Default::default()
            },
        ),
        (
            "dvr-shaded-no-skipping",
            RenderOptions {
                ess: false,
                ert: 0.0,
                ..Default::default()
            },
        ),
    ] {
        // Warm: the first frame loads the bricks; the count is the frame's samples.
        let (_, stats) = render(&store, &cam, &tf, &opts).expect("frame");
        g.throughput(Throughput::Elements(stats.samples));
        g.bench_function(BenchmarkId::new(name, "ct-192x192x256/256x256"), |b| {
            b.iter(|| render(&store, &cam, black_box(&tf), &opts).expect("frame"))
        });
    }
    g.finish();
    c.final_summary();
}
