//! Golden images of the ray caster: small deterministic scenes rendered and compared with PNGs
//! committed under `tests/golden/`.
//!
//! **Tolerance.** A frame matches its golden image when, comparing 8-bit RGB channel by channel,
//! at most 0.5% of its pixels differ by more than 2/255 in any channel, and no pixel differs by
//! more than 24/255 in any channel. This absorbs the float rounding that differs across CPUs,
//! compilers and summation orders (a few pixels near an edge or a threshold may round the other
//! way) while catching real changes: a different step, shading, transfer function, level of
//! detail or a misplaced brick moves many pixels, or some by a lot.
//!
//! **On failure** the test writes `target/golden-failures/<name>-actual.png` (the frame) and
//! `<name>-diff.png` (the absolute difference ×8, clamped), and panics with the counts and the
//! paths.
//!
//! **Scenes** (each from a small synthetic volume built into a temporary directory; all render in
//! well under a second together):
//!
//! | golden image | what it shows |
//! |---|---|
//! | `ct-bone-shaded` (96×128) | the CT phantom (96 × 96 × 160) under `ct-bone`, shaded, orbit 30°/15° |
//! | `ct-bone-unshaded-lod` (96×128) | the same unshaded at LOD tolerance 2 px: a cut of levels 0 and 1 |
//! | `marschner-lobb-mip` (96×96) | MIP of Marschner–Lobb 48³, grey preset |
//! | `marschner-lobb-iso` (96×96) | the shaded isosurface 0.5 of Marschner–Lobb 64³ |
//! | `nan-inf-dvr` (96×96) | DVR of `nan-inf` 48³: the all-NaN octant is transparent |
//! | `blobs-anisotropic-ortho` (128×96) | Gaussian blobs on a grid of spacing 1 × 1.5 × 2.5, orthographic, over a non-black background |
//!
//! The scenes are chosen away from knife edges: each stays within the tolerance of itself when
//! its camera turns by up to 10⁻³ degrees or its step changes by up to 10⁻⁶ (the ignored test
//! `scenes_are_stable_under_tiny_perturbations` checks it; run it after changing a scene). The CT
//! scenes take step 0.25 for that: at 0.5, a pixel or two of the shaded phantom, dominated by one
//! or two nearly opaque samples of noisy bone, turns by more than 24/255 when the step changes
//! by 10⁻⁶. Isosurfaces hit or miss thin ripples at grazing angles, so that scene looks from
//! 60° up at the finer 64³ volume.
//!
//! **Blessing.** `BRICKVOL_BLESS=1 cargo test -p brickvol-render --test golden` (re)writes the
//! golden images instead of comparing; look at each one before committing it. A missing golden
//! image is a failure otherwise (a test never passes by writing its own expectation).

use std::io::Write;
use std::path::{Path, PathBuf};

use brickvol_render::{
    Aabb, Camera, ControlPoint, FrameStats, Image, Mode, Projection, RenderOptions, Shading,
    TransferFunction, render,
};
use brickvol_store::{BuildOptions, NoProgress, Store, StoreOptions, build};
use brickvol_volume::{Grid, MemoryReader, VolumeReader};
use tempfile::TempDir;

/// Pixels may differ by more than this (of 255) in some channel…
const SMALL: u8 = 2;
/// …if they are at most this fraction of the image…
const SMALL_FRACTION: f64 = 0.005;
/// …and none may differ by more than this.
const LARGE: u8 = 24;

/// A store of `reader` in `dir` with `brick`-voxel bricks.
fn store_of(dir: &Path, reader: &mut dyn VolumeReader, brick: usize) -> Store {
    let out = dir.join("v.bvol");
    let opts = BuildOptions {
        brick,
        ..Default::default()
    };
    build(reader, &out, &opts, &NoProgress).expect("build");
    Store::open_with(
        &out,
        &StoreOptions {
            cache_bytes: 256 << 20,
        },
    )
    .expect("open")
}

fn synthetic(dir: &Path, name: &str, dims: [usize; 3], brick: usize) -> Store {
    let mut r = brickvol_synthetic::dataset(name, Some(dims), 0).expect("synthetic dataset");
    store_of(dir, r.as_mut(), brick)
}

fn tf(points: &[[f32; 5]], name: &str) -> TransferFunction {
    TransferFunction::new(
        points
            .iter()
            .map(|p| ControlPoint {
                value: p[0],
                rgba: [p[1], p[2], p[3], p[4]],
            })
            .collect(),
        name,
    )
    .unwrap()
}

fn value_range(store: &Store) -> [f32; 2] {
    let r = store.manifest().value_range.expect("value range");
    [r[0] as f32, r[1] as f32]
}

/// What two 8-bit RGB images of the same size differ by.
#[derive(Debug, PartialEq)]
struct Difference {
    /// Pixels with a channel off by more than [`SMALL`].
    over_small: usize,
    /// Pixels with a channel off by more than [`LARGE`].
    over_large: usize,
    /// The largest channel difference.
    max: u8,
    /// All pixels.
    pixels: usize,
}

impl Difference {
    fn of(a: &[u8], b: &[u8]) -> Difference {
        assert_eq!(a.len(), b.len());
        let mut d = Difference {
            over_small: 0,
            over_large: 0,
            max: 0,
            pixels: a.len() / 3,
        };
        for (p, q) in a.chunks_exact(3).zip(b.chunks_exact(3)) {
            let m = (0..3).map(|c| p[c].abs_diff(q[c])).max().unwrap();
            d.max = d.max.max(m);
            d.over_small += usize::from(m > SMALL);
            d.over_large += usize::from(m > LARGE);
        }
        d
    }

    fn within_tolerance(&self) -> bool {
        self.over_large == 0 && self.over_small as f64 <= SMALL_FRACTION * self.pixels as f64
    }
}

fn golden_path(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/golden")
        .join(format!("{name}.png"))
}

/// `target/golden-failures` (the target directory is the parent of Cargo's test tmpdir).
fn failure_dir() -> PathBuf {
    let tmp = Path::new(env!("CARGO_TARGET_TMPDIR"));
    tmp.parent().unwrap_or(tmp).join("golden-failures")
}

fn save_png(path: &Path, width: u32, height: u32, rgb: Vec<u8>) {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).unwrap();
    }
    image::RgbImage::from_raw(width, height, rgb)
        .expect("buffer of the image's size")
        .save(path)
        .unwrap_or_else(|e| panic!("cannot write {}: {e}", path.display()));
}

/// Compares `img` with the golden image `name` (or blesses it under `BRICKVOL_BLESS=1`).
fn check(name: &str, img: &Image) {
    let (w, h) = (img.width, img.height);
    let actual = img.to_rgb8();
    let golden = golden_path(name);
    if std::env::var_os("BRICKVOL_BLESS").is_some_and(|v| v == "1") {
        save_png(&golden, w, h, actual);
        // Past the test harness's capture, so that it shows although the test passes.
        let _ = writeln!(
            std::io::stderr(),
            "BRICKVOL_BLESS=1: wrote golden image {}",
            golden.display()
        );
        return;
    }
    if !golden.exists() {
        panic!(
            "golden image {} is missing: create it with `BRICKVOL_BLESS=1 cargo test -p \
             brickvol-render --test golden`, look at it, and commit it",
            golden.display()
        );
    }
    let expected = image::open(&golden)
        .unwrap_or_else(|e| panic!("cannot read golden image {}: {e}", golden.display()))
        .to_rgb8();
    let dir = failure_dir();
    let actual_path = dir.join(format!("{name}-actual.png"));
    let diff_path = dir.join(format!("{name}-diff.png"));
    if expected.dimensions() != (w, h) {
        save_png(&actual_path, w, h, actual);
        panic!(
            "{name}: the frame is {w}×{h} but the golden image {} is {}×{}; wrote the frame to {}",
            golden.display(),
            expected.width(),
            expected.height(),
            actual_path.display()
        );
    }
    let expected = expected.into_raw();
    let d = Difference::of(&actual, &expected);
    if d.within_tolerance() {
        return;
    }
    let diff: Vec<u8> = actual
        .iter()
        .zip(&expected)
        .map(|(a, b)| a.abs_diff(*b).saturating_mul(8))
        .collect();
    save_png(&actual_path, w, h, actual);
    save_png(&diff_path, w, h, diff);
    panic!(
        "{name}: differs from {}: {} of {} pixels ({:.2}%) by more than {SMALL}/255 (at most \
         {:.1}% may), {} by more than {LARGE}/255 (none may), largest difference {}/255.\n  \
         actual: {}\n  difference ×8: {}\n  (if the change is intended, bless with \
         BRICKVOL_BLESS=1 and look at the new image)",
        golden.display(),
        d.over_small,
        d.pixels,
        100.0 * d.over_small as f64 / d.pixels as f64,
        100.0 * SMALL_FRACTION,
        d.over_large,
        d.max,
        actual_path.display(),
        diff_path.display()
    );
}

/// A camera orbiting the volume's box (see [`Camera::orbit`]).
#[derive(Clone, Copy, Debug)]
struct View {
    azimuth: f32,
    elevation: f32,
    zoom: f32,
    projection: Projection,
    size: [u32; 2],
}

/// A deterministic frame: a store built into a temporary directory, a view, a transfer function
/// and options.
struct Scene {
    name: &'static str,
    store: Store,
    view: View,
    tf: TransferFunction,
    opts: RenderOptions,
    _dir: TempDir,
}

impl Scene {
    fn camera(&self) -> Camera {
        let v = &self.view;
        Camera::orbit(
            &Aabb::of_grid(self.store.layout().grid()),
            v.azimuth,
            v.elevation,
            v.zoom,
            v.projection,
            v.size,
        )
        .unwrap()
    }

    fn render(&self) -> (Image, FrameStats) {
        render(&self.store, &self.camera(), &self.tf, &self.opts).expect("render")
    }
}

const PERSPECTIVE: Projection = Projection::Perspective { fov_y_deg: 30.0 };

/// Renders `scene` and compares the frame with its golden image.
fn check_scene(scene: &Scene) {
    check(scene.name, &scene.render().0);
}

const CT_DIMS: [usize; 3] = [96, 96, 160];
/// The phantom is a whole body, five times as tall as it is wide: a portrait frame.
const CT_VIEW: View = View {
    azimuth: 30.0,
    elevation: 15.0,
    zoom: 1.7,
    projection: PERSPECTIVE,
    size: [96, 128],
};

/// The CT phantom (96 × 96 × 160 voxels of 3.7 × 3.7 × 11.7 mm, 16³ bricks) under the `ct-bone`
/// preset; the image is upside down (the phantom's z runs from the head to the feet, the orbit's
/// up is +z).
fn ct_bone(name: &'static str, opts: RenderOptions) -> Scene {
    let dir = tempfile::tempdir().unwrap();
    let store = synthetic(dir.path(), "ct-phantom", CT_DIMS, 16);
    let tf = TransferFunction::preset("ct-bone", value_range(&store)).unwrap();
    Scene {
        name,
        store,
        view: CT_VIEW,
        tf,
        opts,
        _dir: dir,
    }
}

fn ct_bone_shaded() -> Scene {
    ct_bone(
        "ct-bone-shaded",
        RenderOptions {
            step: 0.25,
            ..Default::default()
        },
    )
}

fn ct_bone_unshaded_lod() -> Scene {
    ct_bone(
        "ct-bone-unshaded-lod",
        RenderOptions {
            shading: None,
            tolerance: 2.0,
            step: 0.25,
            ..Default::default()
        },
    )
}

fn marschner_lobb_mip() -> Scene {
    let dir = tempfile::tempdir().unwrap();
    let store = synthetic(dir.path(), "marschner-lobb", [48; 3], 16);
    let tf = TransferFunction::preset("grey", value_range(&store)).unwrap();
    Scene {
        name: "marschner-lobb-mip",
        store,
        view: View {
            azimuth: 30.0,
            elevation: 70.0,
            zoom: 1.0,
            projection: PERSPECTIVE,
            size: [96, 96],
        },
        tf,
        opts: RenderOptions {
            mode: Mode::Mip,
            ..Default::default()
        },
        _dir: dir,
    }
}

fn marschner_lobb_iso() -> Scene {
    let dir = tempfile::tempdir().unwrap();
    let store = synthetic(dir.path(), "marschner-lobb", [64; 3], 16);
    let tf = tf(
        &[[0.0, 0.95, 0.7, 0.35, 1.0], [1.0, 0.95, 0.7, 0.35, 1.0]],
        "amber",
    );
    Scene {
        name: "marschner-lobb-iso",
        store,
        view: View {
            azimuth: 30.0,
            elevation: 60.0,
            zoom: 1.0,
            projection: PERSPECTIVE,
            size: [96, 96],
        },
        tf,
        opts: RenderOptions {
            mode: Mode::Iso,
            iso: 0.5,
            shading: Some(Shading::default()),
            ..Default::default()
        },
        _dir: dir,
    }
}

fn nan_inf_dvr() -> Scene {
    let dir = tempfile::tempdir().unwrap();
    let store = synthetic(dir.path(), "nan-inf", [48; 3], 16);
    // Sphere radius 0.35·47 ≈ 16 voxels: blue at the centre to orange at the surface.
    let tf = tf(
        &[
            [-17.0, 0.2, 0.4, 1.0, 0.08],
            [-8.0, 0.4, 0.8, 0.9, 0.04],
            [-1.0, 1.0, 0.6, 0.2, 0.3],
            [0.0, 1.0, 0.6, 0.2, 0.0],
        ],
        "sphere",
    );
    Scene {
        name: "nan-inf-dvr",
        store,
        // From the all-NaN octant's side (−x, −y, −z).
        view: View {
            azimuth: -45.0,
            elevation: -30.0,
            zoom: 1.0,
            projection: PERSPECTIVE,
            size: [96, 96],
        },
        tf,
        opts: RenderOptions::default(),
        _dir: dir,
    }
}

fn blobs_anisotropic_ortho() -> Scene {
    let dir = tempfile::tempdir().unwrap();
    let dims = [48usize, 40, 24];
    let spacing = [1.0f64, 1.5, 2.5];
    // Centres in world units, radii, peak values.
    let blobs = [
        ([14.0, 20.0, 20.0], 8.0, 1000.0),
        ([32.0, 36.0, 30.0], 10.0, 800.0),
        ([24.0, 34.0, 44.0], 6.0, 1000.0),
        ([36.0, 16.0, 40.0], 7.0, 600.0),
    ];
    let values: Vec<u16> = (0..dims.iter().product::<usize>())
        .map(|i| {
            let v = [i % dims[0], i / dims[0] % dims[1], i / (dims[0] * dims[1])];
            let p: [f64; 3] = std::array::from_fn(|a| v[a] as f64 * spacing[a]);
            let s: f64 = blobs
                .iter()
                .map(|(c, r, peak)| {
                    let d2: f64 = (0..3).map(|a| (p[a] - c[a]).powi(2)).sum();
                    peak * (-d2 / (r * r)).exp()
                })
                .sum();
            s.min(65535.0).round() as u16
        })
        .collect();
    let grid = Grid::new(dims).with_spacing(spacing);
    let mut r = MemoryReader::new(grid, &values);
    let store = store_of(dir.path(), &mut r, 16);
    let tf = tf(
        &[
            [200.0, 0.2, 0.9, 0.4, 0.0],
            [350.0, 0.3, 0.9, 0.4, 0.12],
            [600.0, 1.0, 0.8, 0.2, 0.5],
            [900.0, 1.0, 0.3, 0.2, 0.9],
        ],
        "blobs",
    );
    Scene {
        name: "blobs-anisotropic-ortho",
        store,
        view: View {
            azimuth: 40.0,
            elevation: 30.0,
            zoom: 1.5,
            projection: Projection::Orthographic { height: 1.0 },
            size: [128, 96],
        },
        tf,
        opts: RenderOptions {
            background: [0.25, 0.35, 0.5],
            ..Default::default()
        },
        _dir: dir,
    }
}

fn all_scenes() -> Vec<Scene> {
    vec![
        ct_bone_shaded(),
        ct_bone_unshaded_lod(),
        marschner_lobb_mip(),
        marschner_lobb_iso(),
        nan_inf_dvr(),
        blobs_anisotropic_ortho(),
    ]
}

/// (a) The CT phantom under `ct-bone`, shaded: the skeleton lit by the headlight (orbit 30°,
/// 15°; the table's thin shells show as faint rings, where the global sample lattice crosses them).
#[test]
fn ct_bone_shaded_matches_its_golden_image() {
    check_scene(&ct_bone_shaded());
}

/// (b) The same unshaded at a level-of-detail tolerance of 2 pixels: a cut of levels 0 and 1.
#[test]
fn ct_bone_unshaded_at_lod_tolerance_2_matches_its_golden_image() {
    let s = ct_bone_unshaded_lod();
    let (img, stats) = s.render();
    let levels = stats.bricks_per_level.iter().filter(|&&n| n > 0).count();
    assert!(
        levels >= 2,
        "the scene is meant to draw a cut of mixed levels; bricks per level {:?}",
        stats.bricks_per_level
    );
    check(s.name, &img);
}

/// (c) Maximum intensity projection of Marschner–Lobb (48³) under the grey preset, from high
/// above: the rings of its radial term.
#[test]
fn marschner_lobb_mip_matches_its_golden_image() {
    check_scene(&marschner_lobb_mip());
}

/// (d) The shaded isosurface 0.5 of Marschner–Lobb (64³): the rippled sheet near z = 0 over
/// the inside below it, which the box's faces cut.
#[test]
fn marschner_lobb_isosurface_matches_its_golden_image() {
    check_scene(&marschner_lobb_iso());
}

/// (e) DVR of `nan-inf` (48³): a sphere of negative distances with an all-NaN octant, seen from
/// that octant's side (NaN is transparent: the octant is cut away, showing the inside), and
/// scattered NaN and ±∞ voxels.
#[test]
fn nan_and_infinite_voxels_match_their_golden_image() {
    check_scene(&nan_inf_dvr());
}

/// (f) Gaussian blobs, round in world units, on a 48 × 40 × 24 grid of spacing 1 × 1.5 × 2.5,
/// orthographic, shaded, over a slate-blue background.
#[test]
fn anisotropic_orthographic_blobs_match_their_golden_image() {
    check_scene(&blobs_anisotropic_ortho());
}

/// The comparison itself: small differences on a few pixels pass, many or large ones fail.
#[test]
fn the_tolerance_accepts_rounding_and_rejects_changes() {
    let n = 100 * 100;
    let a = vec![100u8; 3 * n];
    let with = |k: usize, by: u8| {
        let mut b = a.clone();
        for p in 0..k {
            b[3 * p + 1] += by;
        }
        b
    };
    assert!(Difference::of(&a, &a).within_tolerance());
    assert!(Difference::of(&a, &with(n, 2)).within_tolerance());
    assert!(Difference::of(&a, &with(50, 24)).within_tolerance());
    let d = Difference::of(&a, &with(51, 3));
    assert_eq!((d.over_small, d.over_large, d.max), (51, 0, 3));
    assert!(!d.within_tolerance());
    assert!(!Difference::of(&a, &with(1, 25)).within_tolerance());
}

/// Not a golden test: how far each scene is from a knife edge. Renders every scene again with the
/// camera turned by 10⁻⁴ to 10⁻³ degrees and the step changed by 3·10⁻⁷ and 10⁻⁶ (far more than
/// rounding moves a ray or a sample) and asserts each stays within the tolerance of the
/// unperturbed frame. Run it after changing a scene:
/// `cargo test -p brickvol-render --test golden -- --ignored`.
#[test]
#[ignore = "a check of the scenes themselves; run after changing one"]
fn scenes_are_stable_under_tiny_perturbations() {
    let probes: [(&str, f32, f32); 10] = [
        ("az+3e-4", 3e-4, 0.0),
        ("az-3e-4", -3e-4, 0.0),
        ("az+1e-4", 1e-4, 0.0),
        ("az-1e-4", -1e-4, 0.0),
        ("az+1e-3", 1e-3, 0.0),
        ("az-1e-3", -1e-3, 0.0),
        ("step+3e-7", 0.0, 3e-7),
        ("step-3e-7", 0.0, -3e-7),
        ("step+1e-6", 0.0, 1e-6),
        ("step-1e-6", 0.0, -1e-6),
    ];
    let mut unstable = 0;
    for mut s in all_scenes() {
        let base = s.render().0.to_rgb8();
        let mut line = format!("{:26}", s.name);
        let mut stable = true;
        for (label, daz, dstep) in probes {
            let (az, st) = (s.view.azimuth, s.opts.step);
            s.view.azimuth += daz;
            s.opts.step += dstep;
            let d = Difference::of(&base, &s.render().0.to_rgb8());
            s.view.azimuth = az;
            s.opts.step = st;
            stable &= d.within_tolerance();
            line += &format!(" {label}:{}/{}/{}", d.over_small, d.over_large, d.max);
        }
        eprintln!("{line}");
        unstable += usize::from(!stable);
    }
    assert_eq!(
        unstable, 0,
        "scenes outside the tolerance of themselves under tiny perturbations (above: pixels over \
         {SMALL}/255, over {LARGE}/255, largest difference)"
    );
}
