//! The baseline ray caster against closed forms and an independent unbricked renderer.

mod common;
use common::store_of;

use brickvol_render::{
    Aabb, Camera, ControlPoint, Projection, RenderOptions, TransferFunction, correct_opacity,
    lattice_range, render,
};
use brickvol_store::{BuildOptions, NoProgress, Store, build};
use brickvol_volume::{Grid, MemoryReader};
use glam::Vec3;

/// A constant volume under a constant transfer function: every pixel is
/// `c · A + (1 − A) · background` with `A = 1 − (1 − α_step)^n`, n the lattice samples in the box.
#[test]
fn a_constant_volume_renders_the_closed_form_colour() {
    let dir = tempfile::tempdir().unwrap();
    let grid = Grid::new([12, 10, 9]).with_spacing([1.0, 1.0, 2.0]);
    let store = store_of(dir.path(), grid, &vec![100u16; 12 * 10 * 9], 8);
    let c = [0.2f32, 0.4, 0.6];
    let tf = TransferFunction::new(
        vec![ControlPoint {
            value: 50.0,
            rgba: [c[0], c[1], c[2], 0.1],
        }],
        "test",
    )
    .unwrap();
    let bg = [0.9f32, 0.1, 0.3];
    let opts = RenderOptions {
        step: 0.7,
        ert: 0.0,
        background: bg,
        ..Default::default()
    };
    for cam in [
        Camera::look_at(
            Vec3::new(5.5, 4.5, -10.0),
            Vec3::new(5.5, 4.5, 0.0),
            Vec3::Y,
            Projection::Orthographic { height: 14.0 },
            [9, 7],
        )
        .unwrap(),
        Camera::look_at(
            Vec3::new(-20.0, -15.0, 30.0),
            Vec3::new(5.5, 4.5, 8.0),
            Vec3::Z,
            Projection::Perspective { fov_y_deg: 40.0 },
            [16, 12],
        )
        .unwrap(),
    ] {
        let (img, stats) = render(&store, &cam, &tf, &opts).unwrap();
        let bounds = Aabb::of_grid(&grid);
        let a_step = f64::from(correct_opacity(0.1, 0.7));
        let (mut hit, mut missed) = (0, 0);
        for y in 0..img.height {
            for x in 0..img.width {
                let ray = cam.ray(x as f32 + 0.5, y as f32 + 0.5);
                let n = bounds
                    .clip(&ray)
                    .and_then(|(t0, t1)| lattice_range(t0, t1, 0.7))
                    .map_or(0, |(f, l)| l - f + 1);
                if n > 0 {
                    hit += 1
                } else {
                    missed += 1
                }
                let a = 1.0 - (1.0 - a_step).powi(n as i32);
                let px = img.pixels[(y * img.width + x) as usize];
                for k in 0..3 {
                    let want = f64::from(c[k]) * a + (1.0 - a) * f64::from(bg[k]);
                    assert!(
                        (f64::from(px[k]) - want).abs() < 1e-5,
                        "({x},{y}) {px:?} n {n}"
                    );
                }
                assert!((f64::from(px[3]) - a).abs() < 1e-5);
            }
        }
        assert!(hit > 0 && stats.rays_in_volume == hit);
        let _ = missed;
    }
}

/// Trilinear at world point `p` on the unbricked level 0 (clamped at the borders), in f64.
fn sample_unbricked(grid: &Grid, v: &[u16], p: Vec3) -> f64 {
    let d = grid.dims;
    let q: [f64; 3] = std::array::from_fn(|a| {
        ((f64::from(p[a]) - grid.origin[a]) / grid.spacing[a]).clamp(0.0, (d[a] - 1) as f64)
    });
    let f: [usize; 3] =
        std::array::from_fn(|a| (q[a].floor() as usize).min(d[a].saturating_sub(2)));
    let t: [f64; 3] = std::array::from_fn(|a| q[a] - f[a] as f64);
    let at = |x: usize, y: usize, z: usize| {
        let (x, y, z) = (x.min(d[0] - 1), y.min(d[1] - 1), z.min(d[2] - 1));
        f64::from(v[(z * d[1] + y) * d[0] + x])
    };
    let mut s = 0.0;
    for k in 0..8 {
        let (dx, dy, dz) = (k & 1, k >> 1 & 1, k >> 2 & 1);
        let w = (if dx == 1 { t[0] } else { 1.0 - t[0] })
            * (if dy == 1 { t[1] } else { 1.0 - t[1] })
            * (if dz == 1 { t[2] } else { 1.0 - t[2] });
        s += w * at(f[0] + dx, f[1] + dy, f[2] + dz);
    }
    s
}

#[test]
fn bricked_rendering_equals_an_unbricked_renderer_and_any_thread_count() {
    let dir = tempfile::tempdir().unwrap();
    let d = [30usize, 26, 22];
    let grid = Grid::new(d).with_spacing([0.8, 1.0, 1.3]);
    let values: Vec<u16> = (0..d[0] * d[1] * d[2])
        .map(|i| {
            let (x, y, z) = (
                (i % d[0]) as f64,
                (i / d[0] % d[1]) as f64,
                (i / d[0] / d[1]) as f64,
            );
            (1000.0 + 800.0 * ((x * 0.31).sin() * (y * 0.23).cos() + (z * 0.17).sin())) as u16
        })
        .collect();
    let store = store_of(dir.path(), grid, &values, 8);
    let (lo, hi) = (
        *values.iter().min().unwrap() as f32,
        *values.iter().max().unwrap() as f32,
    );
    let tf = TransferFunction::new(
        vec![
            ControlPoint {
                value: lo,
                rgba: [0.0, 0.0, 0.0, 0.0],
            },
            ControlPoint {
                value: hi,
                rgba: [1.0, 0.8, 0.6, 0.3],
            },
        ],
        "ramp",
    )
    .unwrap();
    let bounds = Aabb::of_grid(&grid);
    let cam = Camera::orbit(
        &bounds,
        30.0,
        20.0,
        1.2,
        Projection::Perspective { fov_y_deg: 35.0 },
        [40, 30],
    )
    .unwrap();
    let opts = RenderOptions {
        step: 0.5,
        ert: 0.0,
        shading: None,
        ..Default::default()
    };
    let (img, stats) = render(&store, &cam, &tf, &opts).unwrap();
    assert!(stats.samples > 1000);
    let dt = 0.5 * 0.8;
    let mut worst = 0.0f64;
    for y in 0..30u32 {
        for x in 0..40u32 {
            let ray = cam.ray(x as f32 + 0.5, y as f32 + 0.5);
            let (mut c, mut a) = ([0.0f64; 3], 0.0f64);
            if let Some((f, l)) = bounds
                .clip(&ray)
                .and_then(|(t0, t1)| lattice_range(t0, t1, dt))
            {
                for i in f..=l {
                    let v = sample_unbricked(&grid, &values, ray.at(i as f32 * dt));
                    let e = tf.eval(v as f32);
                    let al = f64::from(correct_opacity(e[3], 0.5));
                    for k in 0..3 {
                        c[k] += (1.0 - a) * al * f64::from(e[k]);
                    }
                    a += (1.0 - a) * al;
                }
            }
            let px = img.pixels[(y * 40 + x) as usize];
            for k in 0..3 {
                worst = worst.max((f64::from(px[k]) - c[k]).abs());
            }
            worst = worst.max((f64::from(px[3]) - a).abs());
        }
    }
    // f32 sampling and the 4096-entry table against f64 and exact evaluation.
    assert!(worst < 2e-3, "worst channel difference {worst}");
    for threads in [1, 3] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        let (other, _) = pool.install(|| render(&store, &cam, &tf, &opts)).unwrap();
        assert!(other == img, "{threads} threads give another image");
    }
}

#[test]
fn bad_options_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let store = store_of(dir.path(), Grid::new([4, 4, 4]), &[7u16; 64], 4);
    let tf = TransferFunction::preset("grey", [0.0, 10.0]).unwrap();
    let cam = Camera::orbit(
        &Aabb::of_grid(&Grid::new([4, 4, 4])),
        0.0,
        0.0,
        1.0,
        Projection::Perspective { fov_y_deg: 30.0 },
        [4, 4],
    )
    .unwrap();
    for (opts, needle) in [
        (
            RenderOptions {
                step: 0.0,
                ..Default::default()
            },
            "step 0",
        ),
        (
            RenderOptions {
                ert: 1.0,
                ..Default::default()
            },
            "[0, 1)",
        ),
        (
            RenderOptions {
                level: 9,
                ..Default::default()
            },
            "level 9",
        ),
    ] {
        let e = render(&store, &cam, &tf, &opts).unwrap_err().to_string();
        assert!(e.contains(needle), "{e}");
    }
}

/// Empty-space skipping takes fewer samples and changes no pixel, bit for bit, with and without an
/// apron, at every level, from outside and from inside the volume.
#[test]
fn empty_space_skipping_changes_no_pixel() {
    let d = [40usize, 36, 33];
    let blobs = [
        ([8.0, 9.0, 7.0], 5.0),
        ([30.0, 25.0, 24.0], 6.5),
        ([21.0, 8.0, 27.0], 3.5),
    ];
    let values: Vec<u16> = (0..d[0] * d[1] * d[2])
        .map(|i| {
            let p = [
                (i % d[0]) as f64,
                (i / d[0] % d[1]) as f64,
                (i / d[0] / d[1]) as f64,
            ];
            blobs
                .iter()
                .map(|(c, r)| {
                    let dist = (0..3).map(|a| (p[a] - c[a]).powi(2)).sum::<f64>().sqrt();
                    (1000.0 * (1.0 - dist / r)).max(0.0)
                })
                .fold(0.0, f64::max) as u16
        })
        .collect();
    let tf = TransferFunction::new(
        vec![
            ControlPoint {
                value: 100.0,
                rgba: [0.2, 0.3, 0.9, 0.0],
            },
            ControlPoint {
                value: 600.0,
                rgba: [1.0, 0.9, 0.7, 0.6],
            },
        ],
        "blobs",
    )
    .unwrap();
    // And a half-space of bright voxels starting exactly at a brick face (x = 16): a skip that
    // overshoots the exit of an empty brick drops the first samples of the bright one.
    let half: Vec<u16> = (0..d[0] * d[1] * d[2])
        .map(|i| if i % d[0] >= 16 { 900 } else { 0 })
        .collect();
    for (vol, apron) in [(&values, 0usize), (&values, 1), (&half, 0), (&half, 1)] {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("b.bvol");
        let grid = Grid::new(d).with_spacing([1.0, 0.9, 1.2]);
        let mut r = MemoryReader::new(grid, vol);
        let opts = BuildOptions {
            brick: 8,
            apron,
            ..Default::default()
        };
        build(&mut r, &out, &opts, &NoProgress).unwrap();
        let store = Store::open(&out).unwrap();
        let bounds = Aabb::of_grid(&grid);
        for level in 0..2 {
            // Azimuth 270 looks along +x, into the bright half through the empty one.
            for (az, el, zoom) in [
                (0.0, 0.0, 1.0),
                (40.0, 25.0, 1.3),
                (200.0, -35.0, 6.0),
                (270.0, 5.0, 1.0),
            ] {
                let cam = Camera::orbit(
                    &bounds,
                    az,
                    el,
                    zoom,
                    Projection::Perspective { fov_y_deg: 50.0 },
                    [48, 40],
                )
                .unwrap();
                let base = RenderOptions {
                    level,
                    step: 0.6,
                    ert: 0.0,
                    ess: false,
                    ..Default::default()
                };
                let (full, s_full) = render(&store, &cam, &tf, &base).unwrap();
                let (fast, s_fast) = render(
                    &store,
                    &cam,
                    &tf,
                    &RenderOptions {
                        ess: true,
                        ..base.clone()
                    },
                )
                .unwrap();
                let what = format!("apron {apron} level {level} az {az} zoom {zoom}");
                assert!(fast == full, "{what}: skipping changed the image");
                assert_eq!(
                    s_full.samples,
                    s_fast.samples + s_fast.samples_skipped,
                    "{what}"
                );
                // Level 1 has 3³ bricks, which the blobs (with apron 0, their neighbours) fill.
                if level == 0 {
                    assert!(s_fast.samples_skipped > 0, "{what}: nothing skipped");
                }
                assert!(
                    full.pixels.iter().any(|p| p[3] > 0.05),
                    "{what}: blobs not visible"
                );
            }
        }
    }
}

/// Projections of a ramp v = 10·z viewed along +z: the maximum, minimum and mean of the samples
/// through the whole depth, mapped by a grey ramp of full opacity.
#[test]
fn projections_of_a_ramp_are_its_max_min_and_mean() {
    let dir = tempfile::tempdir().unwrap();
    let d = [6usize, 5, 20];
    let values: Vec<u16> = (0..d[0] * d[1] * d[2])
        .map(|i| (10 * (i / 30)) as u16)
        .collect();
    let store = store_of(dir.path(), Grid::new(d), &values, 8);
    let tf = TransferFunction::new(
        vec![
            ControlPoint {
                value: 0.0,
                rgba: [0.0, 0.0, 0.0, 1.0],
            },
            ControlPoint {
                value: 190.0,
                rgba: [1.0, 1.0, 1.0, 1.0],
            },
        ],
        "grey",
    )
    .unwrap();
    let cam = Camera::look_at(
        Vec3::new(2.5, 2.0, -10.0),
        Vec3::new(2.5, 2.0, 0.0),
        Vec3::Y,
        Projection::Orthographic { height: 3.0 },
        [6, 6],
    )
    .unwrap();
    for (mode, want) in [
        (brickvol_render::Mode::Mip, 1.0f32),
        (brickvol_render::Mode::MinIp, 0.0),
        (brickvol_render::Mode::Average, 0.5),
    ] {
        let opts = |ess| RenderOptions {
            mode,
            step: 0.5,
            ess,
            ..Default::default()
        };
        let (img, stats) = render(&store, &cam, &tf, &opts(false)).unwrap();
        assert_eq!(
            stats.samples,
            36 * 39,
            "{mode:?}: every sample of every ray, z = 0, 0.5, …, 19"
        );
        for p in &img.pixels {
            assert!((p[0] - want).abs() < 1e-6 && p[3] == 1.0, "{mode:?}: {p:?}");
        }
        // Skipping what cannot raise the maximum (lower the minimum) changes nothing; along the
        // ramp the minimum is the first sample, so MinIP leaves out the bricks behind it.
        let (fast, st) = render(&store, &cam, &tf, &opts(true)).unwrap();
        assert_eq!(fast, img, "{mode:?}");
        assert_eq!(st.samples + st.samples_skipped, 36 * 39, "{mode:?}");
        if mode == brickvol_render::Mode::MinIp {
            assert!(st.samples_skipped > 0);
        }
    }
}

/// A ramp along x seen head-on is lit fully (`ambient + diffuse = 1` plus the specular); seen at
/// 60° the diffuse term falls to cos 60°; a constant volume keeps its colour (no normal).
#[test]
fn shading_follows_the_gradient_and_falls_back_where_it_vanishes() {
    let dir = tempfile::tempdir().unwrap();
    let d = [20usize, 12, 12];
    let values: Vec<u16> = (0..d[0] * d[1] * d[2])
        .map(|i| (100 + 10 * (i % 20)) as u16)
        .collect();
    let store = store_of(
        dir.path(),
        Grid::new(d).with_spacing([0.5, 1.0, 1.0]),
        &values,
        8,
    );
    let c = [0.3f32, 0.4, 0.5];
    let tf = TransferFunction::new(
        vec![ControlPoint {
            value: 0.0,
            rgba: [c[0], c[1], c[2], 0.5],
        }],
        "flat",
    )
    .unwrap();
    let sh = brickvol_render::Shading::default();
    for (deg, ndv) in [(0.0f32, 1.0f32), (60.0, 0.5)] {
        // Looking along −x, tilted by `deg` about z; the gradient is along +x.
        let (s, co) = deg.to_radians().sin_cos();
        let target = Vec3::new(4.75, 5.5, 5.5);
        let eye = target + Vec3::new(co, s, 0.0) * 30.0;
        let cam = Camera::look_at(
            eye,
            target,
            Vec3::Z,
            Projection::Orthographic { height: 2.0 },
            [1, 1],
        )
        .unwrap();
        let opts = RenderOptions {
            step: 0.25,
            ert: 0.0,
            ..Default::default()
        };
        let (img, _) = render(&store, &cam, &tf, &opts).unwrap();
        let a = img.pixels[0][3];
        let k = sh.ambient + sh.diffuse * ndv;
        let spec = sh.specular * ndv.powf(sh.shininess);
        for (got, cc) in img.pixels[0].iter().zip(c) {
            let want = (cc * k + spec).min(1.0) * a;
            assert!(
                (got - want).abs() < 2e-4,
                "{deg}°: {:?} vs {want}",
                img.pixels[0]
            );
        }
    }
    // The same function on a constant volume: no gradient, the unshaded colour.
    let flat = store_of(
        &dir.path().join("f"),
        Grid::new(d),
        &vec![100u16; d.iter().product()],
        8,
    );
    let cam = Camera::look_at(
        Vec3::new(40.0, 5.5, 5.5),
        Vec3::new(9.5, 5.5, 5.5),
        Vec3::Z,
        Projection::Orthographic { height: 2.0 },
        [1, 1],
    )
    .unwrap();
    let (img, _) = render(
        &flat,
        &cam,
        &tf,
        &RenderOptions {
            ert: 0.0,
            ..Default::default()
        },
    )
    .unwrap();
    let a = img.pixels[0][3];
    for (got, cc) in img.pixels[0].iter().zip(c) {
        assert!((got - cc * a).abs() < 1e-5);
    }
}
