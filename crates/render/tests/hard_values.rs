//! The ray caster on hard numbers: outliers, infinite voxels, negative data, NaN slabs; and what
//! its error estimate promises on them.

mod common;
use common::{store_of, tf};

use brickvol_render::{Camera, FrameStats, Image, Mode, Projection, RenderOptions, render};
use brickvol_store::Store;
use brickvol_volume::Grid;
use glam::Vec3;

/// Looking down the z axis, orthographic, one pixel per voxel column (pixel centres on voxel
/// centres) of an `n × n` slice.
fn down_z(n: u32) -> Camera {
    let c = (n - 1) as f32 * 0.5;
    Camera::look_at(
        Vec3::new(c, c, 500.0),
        Vec3::new(c, c, 0.0),
        Vec3::Y,
        Projection::Orthographic {
            height: (n - 1) as f32,
        },
        [n, n],
    )
    .unwrap()
}

fn finite(img: &Image) -> bool {
    img.pixels.iter().all(|p| p.iter().all(|v| v.is_finite()))
}

fn rmse(a: &Image, b: &Image) -> f64 {
    let s: f64 = a
        .pixels
        .iter()
        .zip(&b.pixels)
        .map(|(p, q)| (0..3).map(|k| f64::from(p[k] - q[k]).powi(2)).sum::<f64>() / 3.0)
        .sum();
    (s / a.pixels.len() as f64).sqrt()
}

/// A smooth f32 field over 32³ (a radial ramp, 0 to about 1000).
fn ramp32() -> Vec<f32> {
    (0..32 * 32 * 32)
        .map(|i| {
            let (x, y, z) = ((i % 32) as f32, (i / 32 % 32) as f32, (i / 1024) as f32);
            let r = ((x - 15.5).powi(2) + (y - 15.5).powi(2) + (z - 15.5).powi(2)).sqrt();
            (1000.0 * (1.0 - r / 20.0)).max(0.0)
        })
        .collect()
}

/// Item 11: one voxel of 1e30 in an f32 volume changes no pixel whose ray passes farther than
/// its trilinear reach: the classification table spans the transfer function's domain, not the
/// data's range (before, every ordinary value fell into the first cell of a table over
/// [0, 1e30] and the frame was black). Shaded, so the gradient floor does not depend on the data
/// range either. Tolerance: 1e-6 per channel (the frames are in fact the same bit for bit).
#[test]
fn one_huge_finite_voxel_changes_nothing_away_from_it() {
    let clean = ramp32();
    let mut outlier = clean.clone();
    outlier[0] = 1e30;
    let (d1, d2) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let g = Grid::new([32, 32, 32]);
    let a = store_of(d1.path(), g, &clean, 8);
    let b = store_of(d2.path(), g, &outlier, 8);
    assert_eq!(b.manifest().value_range.unwrap()[1] as f32, 1e30);
    let f = tf(&[
        [200.0, 0.2, 0.4, 1.0, 0.0],
        [500.0, 1.0, 0.6, 0.2, 0.05],
        [900.0, 1.0, 1.0, 1.0, 0.3],
    ]);
    let cam = down_z(32);
    for shading in [None, Some(Default::default())] {
        let opts = RenderOptions {
            shading,
            ert: 0.0,
            ..Default::default()
        };
        let (want, _) = render(&a, &cam, &f, &opts).unwrap();
        let (got, _) = render(&b, &cam, &f, &opts).unwrap();
        assert!(want.pixels.iter().filter(|p| p[3] > 0.1).count() > 200);
        let mut compared = 0;
        for (i, (p, q)) in got.pixels.iter().zip(&want.pixels).enumerate() {
            let (x, y) = (i % 32, i / 32);
            // The voxel (0, 0, 0) reaches the columns x ≤ 1, y ≤ 1 (rows near the bottom or the
            // top, whichever way the camera's rows run) through trilinear samples, and one voxel
            // further through central differences.
            let near = |c: usize| c <= 2 || c >= 29;
            if near(x) && near(y) {
                continue;
            }
            compared += 1;
            for k in 0..4 {
                assert!(
                    (p[k] - q[k]).abs() <= 1e-6,
                    "pixel ({x}, {y}) channel {k}: {} with the outlier, {} without (shading {})",
                    p[k],
                    q[k],
                    shading.is_some()
                );
            }
        }
        assert!(compared > 900);
    }
}

/// A 16³ f32 volume of 0 with the cube 6..=9 (x, y and z) of `inf`.
fn inf_cube(dir: &std::path::Path, inf: f32) -> Store {
    let v: Vec<f32> = (0..4096)
        .map(|i| {
            let inside = [i % 16, i / 16 % 16, i / 256]
                .iter()
                .all(|c| (6..=9).contains(c));
            if inside { inf } else { 0.0 }
        })
        .collect();
    store_of(dir, Grid::new([16, 16, 16]), &v, 8)
}

/// Item 12: ±Inf voxels show in every mode. A sample whose trilinear value is not finite takes
/// its nearest voxel's value (the kernel's rule), so a cube of +Inf in a volume of 0 is a cube of
/// +Inf: MIP, the average and DVR draw it in the transfer function's top colour, MinIP sees the 0
/// around it, the isosurface finds it (unshaded: its gradient is infinite); a cube of −Inf is the
/// bottom colour in MinIP, the average and DVR. No pixel is NaN. (Before: `Inf − Inf` and `Inf · 0`
/// made every sample there NaN, drawn transparent, so every one of these frames was black.)
#[test]
fn infinite_voxels_show_in_every_mode() {
    // 0 lies exactly on a table entry (position 1365 of 4095), so it classifies to 0 exactly.
    let f = tf(&[
        [-1.0, 1.0, 0.0, 0.0, 1.0],
        [0.0, 0.0, 0.0, 0.0, 0.0],
        [2.0, 1.0, 1.0, 1.0, 1.0],
    ]);
    let cam = down_z(16);
    let (white, red, clear) = (
        [1.0f32, 1.0, 1.0, 1.0],
        [1.0f32, 0.0, 0.0, 1.0],
        [0.0f32; 4],
    );
    let grey = [0.25f32, 0.25, 0.25, 1.0];
    let (dp, dn) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let (pos, neg) = (
        inf_cube(dp.path(), f32::INFINITY),
        inf_cube(dn.path(), f32::NEG_INFINITY),
    );
    let cases: Vec<(&Store, Mode, [f32; 4], &str)> = vec![
        (&pos, Mode::Dvr, white, "+Inf DVR"),
        (&pos, Mode::Mip, white, "+Inf MIP"),
        (&pos, Mode::Average, white, "+Inf average"),
        (&pos, Mode::MinIp, clear, "+Inf MinIP"),
        (&pos, Mode::Iso, grey, "+Inf isosurface at 0.5"),
        (&neg, Mode::Dvr, red, "−Inf DVR"),
        (&neg, Mode::MinIp, red, "−Inf MinIP"),
        (&neg, Mode::Average, red, "−Inf average"),
        (&neg, Mode::Mip, clear, "−Inf MIP"),
    ];
    for (store, mode, inside, what) in cases {
        for shading in [None, Some(Default::default())] {
            for ess in [true, false] {
                let opts = RenderOptions {
                    mode,
                    shading,
                    ess,
                    iso: 0.5,
                    ert: 0.0,
                    ..Default::default()
                };
                let (img, _) = render(store, &cam, &f, &opts).unwrap();
                assert!(finite(&img), "{what}: a NaN pixel");
                for (i, p) in img.pixels.iter().enumerate() {
                    let (x, y) = (i % 16, i / 16);
                    let want = if (6..=9).contains(&x) && (6..=9).contains(&y) {
                        inside
                    } else {
                        clear
                    };
                    for k in 0..4 {
                        assert!(
                            (p[k] - want[k]).abs() <= 1e-6,
                            "{what} (shading {}, ess {ess}) pixel ({x}, {y}): {p:?}, want {want:?}",
                            shading.is_some()
                        );
                    }
                }
            }
        }
    }
}

/// An independent sampler of an `n³` f32 grid (spacing 1, origin 0) at world `p`: clamped
/// trilinear interpolation in f64, and the kernel's rule where it is not finite (the nearest
/// voxel, the upper one from a weight of 0.5).
fn sample_ref(v: &[f32], n: usize, p: [f64; 3]) -> f64 {
    let top = (n - 1) as f64;
    let c: [f64; 3] = std::array::from_fn(|a| p[a].clamp(0.0, top));
    let f: [usize; 3] = c.map(|x| x.floor() as usize);
    let t: [f64; 3] = std::array::from_fn(|a| c[a] - f[a] as f64);
    let at = |k: usize| -> f64 {
        let i: [usize; 3] = std::array::from_fn(|a| (f[a] + (k >> a & 1)).min(n - 1));
        f64::from(v[(i[2] * n + i[1]) * n + i[0]])
    };
    let mut s = 0.0;
    for k in 0..8 {
        let w: f64 = (0..3)
            .map(|a| if k >> a & 1 == 1 { t[a] } else { 1.0 - t[a] })
            .product();
        let x = at(k);
        if !x.is_finite() {
            let near = (0..3).map(|a| usize::from(t[a] >= 0.5) << a).sum();
            return at(near);
        }
        s += w * x;
    }
    s
}

/// The projections of every pixel's ray by the independent sampler: (max, min, mean) over the
/// lattice samples that are numbers.
fn projections_ref(v: &[f32], n: usize, cam: &Camera, dt: f32) -> Vec<Option<[f64; 3]>> {
    let bounds = brickvol_render::Aabb::of_grid(&Grid::new([n; 3]));
    let [w, h] = cam.size();
    let mut out = Vec::new();
    for y in 0..h {
        for x in 0..w {
            let ray = cam.ray(x as f32 + 0.5, y as f32 + 0.5);
            let Some((first, last)) = bounds
                .clip(&ray)
                .and_then(|(t0, t1)| brickvol_render::lattice_range(t0, t1, dt))
            else {
                out.push(None);
                continue;
            };
            let (mut mx, mut mn, mut sum, mut k) = (f64::MIN, f64::MAX, 0.0, 0u64);
            for i in first..=last {
                let t = i as f64 * f64::from(dt);
                let p: [f64; 3] =
                    std::array::from_fn(|a| f64::from(ray.origin[a]) + f64::from(ray.dir[a]) * t);
                let s = sample_ref(v, n, p);
                if s.is_nan() {
                    continue;
                }
                (mx, mn, sum, k) = (mx.max(s), mn.min(s), sum + s, k + 1);
            }
            out.push((k > 0).then(|| [mx, mn, sum / k as f64]));
        }
    }
    out
}

/// Mutation audit: MIP, MinIP and the average of signed data wholly below 0 (a projection that
/// started from 0 rather than the first sample would read 0), and of the same data with a slab of
/// NaN across every ray (NaN samples take no part: an average that counted them would be NaN,
/// drawn transparent), against an independent sampler of the rays: each pixel's opacity is the
/// transfer function's at the projected value, within 1e-5.
#[test]
fn projections_of_negative_data_with_a_nan_slab_are_exact() {
    let n = 16usize;
    let field = |x: usize, y: usize, z: usize| -> f32 {
        -(100.0 + x as f32 + 16.0 * y as f32) - if z >= 8 { 50.0 } else { 0.0 }
    };
    let plain: Vec<f32> = (0..n * n * n)
        .map(|i| field(i % n, i / n % n, i / n / n))
        .collect();
    let slab: Vec<f32> = plain
        .iter()
        .enumerate()
        .map(|(i, &v)| {
            if (4..=5).contains(&(i / n / n)) {
                f32::NAN
            } else {
                v
            }
        })
        .collect();
    assert!(plain.iter().all(|&v| v < -99.0));
    let f = tf(&[[-500.0, 0.0, 0.0, 0.0, 0.0], [0.0, 1.0, 1.0, 1.0, 1.0]]);
    let cam = down_z(n as u32);
    for (values, what) in [(&plain, "negative"), (&slab, "negative with a NaN slab")] {
        let dir = tempfile::tempdir().unwrap();
        let store = store_of(dir.path(), Grid::new([n; 3]), values, 8);
        // A step of 0.4 puts no sample exactly halfway between voxels (where the nearest-voxel rule
        // would turn on rounding).
        let want = projections_ref(values, n, &cam, 0.4);
        for (mode, k) in [(Mode::Mip, 0), (Mode::MinIp, 1), (Mode::Average, 2)] {
            for ess in [true, false] {
                let opts = RenderOptions {
                    mode,
                    ess,
                    step: 0.4,
                    ..Default::default()
                };
                let (img, _) = render(&store, &cam, &f, &opts).unwrap();
                for (i, (p, w)) in img.pixels.iter().zip(&want).enumerate() {
                    let w = w.expect("every ray meets numbers");
                    let a = f.eval(w[k] as f32)[3];
                    assert!(
                        (p[3] - a).abs() <= 1e-5,
                        "{what} {mode:?} (ess {ess}) pixel {i}: opacity {} for the value {}, \
                         want {a}",
                        p[3],
                        w[k]
                    );
                }
            }
        }
    }
}

/// The error estimate of `st` against the measured RMSE of `img` to `reference`: a finite number,
/// not below the measurement, and above 0 where the frame differs.
fn check_estimate(st: &FrameStats, img: &Image, reference: &Image, what: &str) -> (f64, f32) {
    let e = rmse(img, reference);
    assert!(e.is_finite(), "{what}: RMSE {e}");
    assert!(
        st.error_estimate.is_finite() && st.error_estimate <= 1.0,
        "{what}: estimate {}",
        st.error_estimate
    );
    assert!(
        f64::from(st.error_estimate) >= e,
        "{what}: estimate {} under the measured RMSE {e}",
        st.error_estimate
    );
    (e, st.error_estimate)
}

/// Item 14: at a coarse level every mode estimates its error (before, MIP, MinIP, the average and
/// isosurfaces reported 0 whatever the level), the estimate is finite and not below the RMSE
/// measured against the level-0 frame, for plain data and for data holding NaN and ±Inf
/// (before: NaN, printed as null). At level 0 it is 0.
#[test]
fn every_mode_estimates_its_error_at_a_coarse_level() {
    let n = 48usize;
    let mut seed = 5u64;
    let blobs: Vec<f32> = (0..n * n * n)
        .map(|i| {
            let (x, y, z) = ((i % n) as f32, (i / n % n) as f32, (i / n / n) as f32);
            let r = ((x - 22.0).powi(2) + (y - 25.0).powi(2) + (z - 21.0).powi(2)).sqrt();
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1);
            let noise = (seed >> 58) as f32 * 12.0;
            (if r < 15.0 { 900.0 - 25.0 * r } else { 100.0 }) + noise
        })
        .collect();
    let mut hard = blobs.clone();
    for (i, v) in hard.iter_mut().enumerate() {
        match i % 997 {
            0 => *v = f32::NAN,
            1 => *v = f32::INFINITY,
            2 => *v = f32::NEG_INFINITY,
            _ => {}
        }
    }
    let f = tf(&[
        [150.0, 0.9, 0.8, 0.6, 0.0],
        [500.0, 1.0, 0.9, 0.7, 0.08],
        [1000.0, 1.0, 1.0, 1.0, 0.3],
    ]);
    let cam = Camera::orbit(
        &brickvol_render::Aabb::of_grid(&Grid::new([n; 3])),
        30.0,
        20.0,
        1.5,
        Projection::Perspective { fov_y_deg: 40.0 },
        [40, 40],
    )
    .unwrap();
    for (values, data) in [(&blobs, "plain"), (&hard, "NaN and ±Inf")] {
        let dir = tempfile::tempdir().unwrap();
        let store = store_of(dir.path(), Grid::new([n; 3]), values, 8);
        for mode in [Mode::Dvr, Mode::Mip, Mode::MinIp, Mode::Average, Mode::Iso] {
            let at = |level: usize| {
                let opts = RenderOptions {
                    mode,
                    level,
                    iso: 500.0,
                    ert: 0.0,
                    ..Default::default()
                };
                render(&store, &cam, &f, &opts).unwrap()
            };
            let (reference, s0) = at(0);
            assert_eq!(s0.error_estimate, 0.0, "{data} {mode:?} at level 0");
            for level in [1, 2] {
                let (img, st) = at(level);
                let what = format!("{data} {mode:?} at level {level}");
                assert!(st.bricks_per_level[level] > 0, "{what}: {st:?}");
                let (e, est) = check_estimate(&st, &img, &reference, &what);
                assert!(est > 0.0, "{what}: estimate 0 at a coarse level (RMSE {e})");
                eprintln!("{what}: RMSE {e:.5}, estimate {est:.5}");
            }
        }
    }
}

/// Item 11 for 2D transfer functions: the table's value axis spans the widgets (clipped to the
/// data) and its gradient axis ends where the widgets stop changing, so one voxel of 1e30 (whose
/// neighbours' gradients reach 1e30) changes no pixel away from it (before, every ordinary value
/// fell into the first column and every ordinary gradient into the first row). Tolerance 1e-6.
#[test]
fn one_huge_finite_voxel_changes_nothing_under_a_2d_function() {
    use brickvol_render::{BoxWidget, TransferFunction2D, Widget};
    let clean = ramp32();
    let mut outlier = clean.clone();
    outlier[0] = 1e30;
    let (d1, d2) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let g = Grid::new([32, 32, 32]);
    let a = store_of(d1.path(), g, &clean, 8);
    let b = store_of(d2.path(), g, &outlier, 8);
    let f1 = tf(&[[0.0, 1.0, 1.0, 1.0, 1.0]]);
    let f2 = TransferFunction2D::new(
        vec![Widget::Box(BoxWidget {
            value: [300.0, 800.0],
            gradient: [30.0, f32::MAX],
            falloff: [50.0, 20.0],
            rgba: [1.0, 0.6, 0.2, 0.05],
        })],
        "test",
    )
    .unwrap();
    let cam = down_z(32);
    let opts = RenderOptions {
        tf2d: Some(f2),
        shading: None,
        ert: 0.0,
        ..Default::default()
    };
    let (want, _) = render(&a, &cam, &f1, &opts).unwrap();
    let (got, _) = render(&b, &cam, &f1, &opts).unwrap();
    assert!(want.pixels.iter().filter(|p| p[3] > 0.05).count() > 100);
    for (i, (p, q)) in got.pixels.iter().zip(&want.pixels).enumerate() {
        let (x, y) = (i % 32, i / 32);
        let near = |c: usize| c <= 2 || c >= 29;
        if near(x) && near(y) {
            continue;
        }
        for k in 0..4 {
            assert!(
                (p[k] - q[k]).abs() <= 1e-6,
                "pixel ({x}, {y}) channel {k}: {} with the outlier, {} without",
                p[k],
                q[k]
            );
        }
    }
}
