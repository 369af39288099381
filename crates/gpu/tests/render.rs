//! The GPU ray caster against the CPU one (`brickvol_render::render`) on every adapter present:
//! complete frames of small scenes (a CT phantom: DVR shaded and unshaded, pre-integrated,
//! MIP, an isosurface, a 2D transfer function, a mixed-LOD cut; a sparse dataset) at PSNR ≥
//! 40 dB with a stated largest channel error each; a pool far smaller than the cut renders
//! completely over several passes and equals the unconstrained frame; progressive frames
//! converge to the complete one; bad options give the CPU renderer's errors word for word.
//!
//! A failing comparison writes `actual`, `expected` and `diff` PNGs under
//! `target/gpu-test-failures/` and names them. Adapters are found at run time. None found:
//! under `CI=true` every test fails with the device's message; elsewhere it says why it skipped.

mod common;
use common::{SERIAL, adapters};

use std::path::PathBuf;
use std::sync::Arc;

use brickvol_gpu::{Gpu, GpuRenderOptions, GpuRenderer};
use brickvol_render::{
    Aabb, Camera, Image, Mode, Projection, RenderOptions, Shading, TransferFunction,
    TransferFunction2D,
};
use brickvol_store::{BuildOptions, NoProgress, Store, StoreOptions, build};

/// A synthetic dataset's store with bricks of `brick` and a cache of `cache` bytes.
fn synthetic(
    dir: &std::path::Path,
    name: &str,
    dims: [usize; 3],
    brick: usize,
    cache: u64,
) -> Arc<Store> {
    let mut r = brickvol_synthetic::dataset(name, Some(dims), 0).expect("synthetic dataset");
    let out = dir.join("v.bvol");
    let opts = BuildOptions {
        brick,
        ..Default::default()
    };
    build(r.as_mut(), &out, &opts, &NoProgress).expect("build");
    Arc::new(Store::open_with(&out, &StoreOptions { cache_bytes: cache }).expect("open"))
}

fn camera(store: &Store, azimuth: f32, elevation: f32, size: u32) -> Camera {
    let b = Aabb::of_grid(store.layout().grid());
    Camera::orbit(
        &b,
        azimuth,
        elevation,
        1.0,
        Projection::Perspective { fov_y_deg: 30.0 },
        [size, size],
    )
    .unwrap()
}

fn range(store: &Store) -> [f32; 2] {
    let r = store.manifest().value_range.expect("value range");
    [r[0] as f32, r[1] as f32]
}

/// PSNR (peak 1) over RGB and the largest channel difference.
fn measure(a: &Image, b: &Image) -> (f64, f32) {
    assert_eq!((a.width, a.height), (b.width, b.height));
    let (mut se, mut max) = (0f64, 0f32);
    for (p, q) in a.pixels.iter().zip(&b.pixels) {
        for c in 0..3 {
            let d = p[c] - q[c];
            se += f64::from(d) * f64::from(d);
            max = max.max(d.abs());
        }
    }
    let mse = se / (a.pixels.len() * 3) as f64;
    let psnr = if mse == 0.0 {
        f64::INFINITY
    } else {
        -10.0 * mse.log10()
    };
    (psnr, max)
}

fn failures_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../target/gpu-test-failures")
}

fn save(img: &Image, path: &std::path::Path) {
    image::save_buffer(
        path,
        &img.to_rgb8(),
        img.width,
        img.height,
        image::ColorType::Rgb8,
    )
    .expect("write a PNG");
}

/// Compares `actual` with `expected`: PSNR ≥ `min_psnr` and every channel within `max_err`;
/// otherwise writes the three PNGs and fails naming them. Returns what it measured.
fn compare(
    name: &str,
    adapter: &str,
    actual: &Image,
    expected: &Image,
    min_psnr: f64,
    max_err: f32,
) -> (f64, f32) {
    let (psnr, max) = measure(actual, expected);
    eprintln!("  {name} on {adapter}: PSNR {psnr:.1} dB, max channel error {max:.4}");
    if psnr < min_psnr || max > max_err {
        let dir = failures_dir();
        std::fs::create_dir_all(&dir).expect("failure directory");
        let tag: String = format!("{name}-{adapter}")
            .chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() || c == '-' {
                    c
                } else {
                    '_'
                }
            })
            .collect();
        let diff = Image {
            width: actual.width,
            height: actual.height,
            pixels: actual
                .pixels
                .iter()
                .zip(&expected.pixels)
                .map(|(p, q)| {
                    let d = |c: usize| ((p[c] - q[c]).abs() * 10.0).min(1.0);
                    [d(0), d(1), d(2), 1.0]
                })
                .collect(),
        };
        let paths = ["actual", "expected", "diff"].map(|k| dir.join(format!("{tag}-{k}.png")));
        save(actual, &paths[0]);
        save(expected, &paths[1]);
        save(&diff, &paths[2]);
        panic!(
            "{name} on {adapter}: PSNR {psnr:.2} dB (want ≥ {min_psnr}), max channel error {max} \
             (want ≤ {max_err}); wrote {}, {}, {}",
            paths[0].display(),
            paths[1].display(),
            paths[2].display()
        );
    }
    (psnr, max)
}

/// A test scene: store, camera, transfer function, options, and the largest channel error
/// allowed (besides PSNR ≥ 40 dB).
///
/// The bounds: 0.05 where the GPU takes the CPU's samples (measured ≤ 3e-4 on llvmpipe and
/// lavapipe; the margin is for adapters that filter with 8-bit weights, about 2⁻⁹ of a corner
/// range per sample); 0.15 for pre-integration, where the CPU classifies segments that touch an
/// invisible macro-cell as point samples and the GPU does not skip macro-cells (measured 0.09);
/// 1.0 for the isosurface, where a silhouette pixel may hit or miss (PSNR bounds the rest).
struct Scene {
    name: &'static str,
    store: Arc<Store>,
    cam: Camera,
    tf: TransferFunction,
    opts: RenderOptions,
    max_err: f32,
}

/// Renders each scene on the CPU once and on every adapter, complete frames, and compares.
fn run_scenes(test: &str, scenes: &[Scene]) {
    let _serial = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let found = adapters(test);
    if found.is_empty() {
        return;
    }
    let expected: Vec<Image> = scenes
        .iter()
        .map(|s| {
            let t = std::time::Instant::now();
            let (img, st) = brickvol_render::render(&s.store, &s.cam, &s.tf, &s.opts).unwrap();
            eprintln!(
                "  {}: CPU {:.2} s, {} bricks in the cut, per level {:?}",
                s.name,
                t.elapsed().as_secs_f64(),
                st.bricks_in_cut,
                st.bricks_per_level
            );
            img
        })
        .collect();
    for (summary, options) in found {
        let label = summary.label();
        for (s, want) in scenes.iter().zip(&expected) {
            let gpu = Gpu::new(&options).expect("open the adapter");
            let mut r =
                GpuRenderer::new(gpu, s.store.clone(), GpuRenderOptions::default()).unwrap();
            let t = std::time::Instant::now();
            let (img, st) = r.frame(&s.cam, &s.tf, &s.opts, true).unwrap();
            eprintln!(
                "  {} on {label}: {:.2} s, {} passes, {} bricks uploaded, {} samples",
                s.name,
                t.elapsed().as_secs_f64(),
                st.frames,
                st.bricks_uploaded,
                st.frame.samples
            );
            assert!(!st.frame.progressive);
            compare(s.name, &label, &img, want, 40.0, s.max_err);
        }
    }
}

fn ct_store(dir: &std::path::Path) -> Arc<Store> {
    synthetic(dir, "ct-phantom", [64, 64, 96], 16, 64 << 20)
}

#[test]
fn ct_phantom_dvr_shaded_unshaded_and_preintegrated_equal_the_cpu() {
    let dir = tempfile::tempdir().unwrap();
    let store = ct_store(dir.path());
    let bone = TransferFunction::preset("ct-bone", range(&store)).unwrap();
    let soft = TransferFunction::preset("ct-soft", range(&store)).unwrap();
    let cam = camera(&store, 30.0, 15.0, 80);
    let shaded = RenderOptions::default();
    let unshaded = RenderOptions {
        shading: None,
        ..RenderOptions::default()
    };
    let preint = RenderOptions {
        preintegrated: true,
        step: 1.5,
        ..RenderOptions::default()
    };
    run_scenes(
        "ct_phantom_dvr",
        &[
            Scene {
                name: "ct-dvr-shaded",
                store: store.clone(),
                cam,
                tf: bone.clone(),
                opts: shaded,
                max_err: 0.05,
            },
            Scene {
                name: "ct-dvr-unshaded",
                store: store.clone(),
                cam,
                tf: soft,
                opts: unshaded,
                max_err: 0.05,
            },
            Scene {
                name: "ct-dvr-preintegrated",
                store,
                cam,
                tf: bone,
                opts: preint,
                max_err: 0.15,
            },
        ],
    );
}

#[test]
fn ct_phantom_mip_iso_and_2d_equal_the_cpu() {
    let dir = tempfile::tempdir().unwrap();
    let store = ct_store(dir.path());
    let bone = TransferFunction::preset("ct-bone", range(&store)).unwrap();
    let cam = camera(&store, -40.0, 20.0, 80);
    run_scenes(
        "ct_phantom_mip_iso_2d",
        &[
            Scene {
                name: "ct-mip",
                store: store.clone(),
                cam,
                tf: bone.clone(),
                opts: RenderOptions {
                    mode: Mode::Mip,
                    ..RenderOptions::default()
                },
                max_err: 0.05,
            },
            Scene {
                name: "ct-iso",
                store: store.clone(),
                cam,
                tf: bone.clone(),
                opts: RenderOptions {
                    mode: Mode::Iso,
                    iso: 300.0,
                    ..RenderOptions::default()
                },
                max_err: 1.0,
            },
            Scene {
                name: "ct-tf2d",
                store,
                cam,
                tf: bone,
                opts: RenderOptions {
                    tf2d: Some(TransferFunction2D::preset("ct-bone-surface").unwrap()),
                    ..RenderOptions::default()
                },
                max_err: 0.05,
            },
        ],
    );
}

#[test]
fn a_mixed_lod_cut_and_a_sparse_dataset_equal_the_cpu() {
    let dir = tempfile::tempdir().unwrap();
    // A cache of about 40 level-0 payloads (18³ i16), of which the cut may use 3/4: about half
    // of the 78 visible level-0 bricks, so the cut is budget-limited and levels mix.
    let ct = synthetic(
        dir.path(),
        "ct-phantom",
        [64, 64, 96],
        16,
        40 * 18 * 18 * 18 * 2,
    );
    let bone = TransferFunction::preset("ct-bone", range(&ct)).unwrap();
    let cam = camera(&ct, 60.0, 10.0, 80);
    let lod = RenderOptions {
        tolerance: 0.5,
        ..RenderOptions::default()
    };
    let (_, st) = brickvol_render::render(&ct, &cam, &bone, &lod).unwrap();
    let levels = st.bricks_per_level.iter().filter(|&&n| n > 0).count();
    assert!(levels >= 2, "a mixed cut: {:?}", st.bricks_per_level);
    let sdir = tempfile::tempdir().unwrap();
    let sparse = synthetic(sdir.path(), "sparse", [64, 64, 64], 16, 64 << 20);
    let grey = TransferFunction::preset("grey", range(&sparse)).unwrap();
    let scam = camera(&sparse, 20.0, 25.0, 80);
    run_scenes(
        "mixed_lod_and_sparse",
        &[
            Scene {
                name: "ct-mixed-lod",
                store: ct,
                cam,
                tf: bone,
                opts: lod,
                max_err: 0.05,
            },
            Scene {
                name: "sparse-dvr",
                store: sparse,
                cam: scam,
                tf: grey,
                opts: RenderOptions::default(),
                max_err: 0.05,
            },
        ],
    );
}

#[test]
fn a_pool_far_below_the_cut_renders_completely_and_equals_the_unconstrained_frame() {
    let _serial = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let found = adapters("a_pool_far_below_the_cut");
    if found.is_empty() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let store = ct_store(dir.path());
    let bone = TransferFunction::preset("ct-bone", range(&store)).unwrap();
    let cam = camera(&store, 30.0, 15.0, 64);
    let opts = RenderOptions::default();
    for (summary, options) in found {
        let label = summary.label();
        let mut free = GpuRenderer::new(
            Gpu::new(&options).unwrap(),
            store.clone(),
            GpuRenderOptions::default(),
        )
        .unwrap();
        let (want, all) = free.frame(&cam, &bone, &opts, true).unwrap();
        // Twelve slots (and two uploads a pass) for a cut of many more bricks.
        let slot = free.pool().pool_bytes() / u64::from(free.pool().slot_count());
        let budget = 12 * slot + slot / 2;
        let mut small = GpuRenderer::new(
            Gpu::new(&options).unwrap(),
            store.clone(),
            GpuRenderOptions {
                budget_bytes: budget,
                upload_bytes_per_frame: 2 * slot,
            },
        )
        .unwrap();
        let (got, st) = small.frame(&cam, &bone, &opts, true).unwrap();
        eprintln!(
            "  on {label}: {} bricks uploaded unconstrained in {} pass(es); {} slots: {} passes, \
             {} uploads, pool {} bytes ≤ {budget}",
            all.bricks_uploaded,
            all.frames,
            st.pool_slots,
            st.frames,
            st.bricks_uploaded,
            st.pool_bytes
        );
        assert!(st.pool_bytes <= budget);
        assert_eq!(st.pool_slots, 12);
        assert!(
            all.bricks_uploaded > 2 * u64::from(st.pool_slots),
            "the cut ({} bricks) is far larger than the pool",
            all.bricks_uploaded
        );
        assert!(st.frames > 1 && !st.frame.progressive);
        // The same samples in the same order; only the slots differ, and with them the atlas
        // extents the texture unit normalizes coordinates by: its rounding moves a filtered
        // sample by about 2⁻¹⁵ of its corners' range (crates/gpu/src/pool.rs, measured there).
        // Measured here: 113.8 dB, 6.2e-5 on lavapipe/llvmpipe.
        compare("small-pool", &label, &got, &want, 90.0, 1e-3);
    }
}

#[test]
fn progressive_frames_converge_to_the_complete_frame() {
    let _serial = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let found = adapters("progressive_frames_converge");
    if found.is_empty() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let store = ct_store(dir.path());
    let bone = TransferFunction::preset("ct-bone", range(&store)).unwrap();
    let cam = camera(&store, 30.0, 15.0, 64);
    let opts = RenderOptions {
        tolerance: 1.0,
        ..RenderOptions::default()
    };
    for (summary, options) in found {
        let label = summary.label();
        let mut r = GpuRenderer::new(
            Gpu::new(&options).unwrap(),
            store.clone(),
            GpuRenderOptions {
                budget_bytes: 256 << 20,
                // Four bricks a frame.
                upload_bytes_per_frame: 4 * 18 * 18 * 18 * 2,
            },
        )
        .unwrap();
        let mut frames = 0;
        let mut first_progressive = false;
        let last = loop {
            let (img, st) = r.frame(&cam, &bone, &opts, false).unwrap();
            frames += 1;
            if frames == 1 {
                first_progressive = st.frame.progressive && st.bricks_requested > 0;
            }
            if !st.frame.progressive && st.bricks_requested == 0 {
                break img;
            }
            assert!(frames < 200, "no convergence after {frames} frames");
        };
        assert!(
            first_progressive,
            "the first frame stands in for missing bricks"
        );
        let (complete, _) = r.frame(&cam, &bone, &opts, true).unwrap();
        eprintln!("  on {label}: complete after {frames} progressive frames");
        compare("progressive", &label, &last, &complete, f64::INFINITY, 0.0);
    }
}

#[test]
fn bad_options_give_the_cpu_renderers_errors() {
    let _serial = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let Some((_, options)) = adapters("bad_options").into_iter().next() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let store = synthetic(dir.path(), "sparse", [32, 32, 32], 16, 16 << 20);
    let tf = TransferFunction::preset("grey", range(&store)).unwrap();
    let cam = camera(&store, 0.0, 0.0, 16);
    let mut r = GpuRenderer::new(
        Gpu::new(&options).unwrap(),
        store.clone(),
        GpuRenderOptions::default(),
    )
    .unwrap();
    for bad in [
        RenderOptions {
            step: -1.0,
            ..RenderOptions::default()
        },
        RenderOptions {
            ert: 1.0,
            ..RenderOptions::default()
        },
        RenderOptions {
            tolerance: f32::NAN,
            ..RenderOptions::default()
        },
        RenderOptions {
            mode: Mode::Iso,
            iso: f32::INFINITY,
            ..RenderOptions::default()
        },
        RenderOptions {
            level: 99,
            ..RenderOptions::default()
        },
        RenderOptions {
            shading: Some(Shading::default()),
            step: 0.0,
            ..RenderOptions::default()
        },
    ] {
        let cpu = brickvol_render::render(&store, &cam, &tf, &bad).unwrap_err();
        let gpu = r.frame(&cam, &tf, &bad, true).unwrap_err();
        assert_eq!(gpu.to_string(), cpu.to_string());
    }
}
