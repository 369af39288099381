//! Frames of the ray caster against closed forms, and what its level of detail, streaming and
//! budgets promise.

mod common;
use common::{store_cached as store_of, tf};

use std::sync::Arc;

use brickvol_render::{
    Aabb, Camera, Cancel, Image, Mode, Projection, RenderError, RenderOptions, Renderer, Wait,
    render,
};
use brickvol_volume::Grid;
use glam::Vec3;

/// A camera looking straight down the z axis at pixel centres on the voxel grid.
fn down_z(size: u32, extent: f32, from_below: bool) -> Camera {
    let c = extent * 0.5;
    let (eye, up) = if from_below {
        (Vec3::new(c, c, -50.0), Vec3::Y)
    } else {
        (Vec3::new(c, c, 80.0), Vec3::Y)
    };
    Camera::look_at(
        eye,
        Vec3::new(c, c, 10.0),
        up,
        Projection::Orthographic { height: extent },
        [size, size],
    )
    .unwrap()
}

/// A homogeneous slab of thickness `d` transmits `exp(−τ·d)`, within `e^{τ·Δt} − 1` relative (the
/// lattice puts `d/Δt ± 1` samples in it), from the front and from the back: the bound shrinks with the
/// step, and opacity correction keeps the result step-invariant within it.
#[test]
fn a_homogeneous_slab_transmits_exp_minus_tau_d_at_any_step_from_either_side() {
    let dir = tempfile::tempdir().unwrap();
    let n = [16usize, 16, 24];
    // Slab voxels z = 8..=15 hold 1000, the rest 0; opacity 0.05 per voxel from value 1 up, so
    // the trilinear ramp at each face adds all but 1/1000 of a voxel: d = 15 − 8 + 2 − 0.002.
    let values: Vec<u16> = (0..n[0] * n[1] * n[2])
        .map(|i| {
            if (8..=15).contains(&(i / 256)) {
                1000
            } else {
                0
            }
        })
        .collect();
    let store = store_of(dir.path(), Grid::new(n), &values, 8, 64 << 20);
    let a = 0.05f32;
    let f = tf(&[
        [0.0, 1.0, 1.0, 1.0, 0.0],
        [1.0, 1.0, 1.0, 1.0, a],
        [1000.0, 1.0, 1.0, 1.0, a],
    ]);
    let tau = -f64::from(1.0 - a).ln();
    let d = 9.0 - 0.002;
    let exact = (-tau * d).exp();
    let mut errors = Vec::new();
    for step in [1.0f32, 0.5, 0.25, 0.1] {
        for from_below in [false, true] {
            let opts = RenderOptions {
                step,
                ert: 0.0,
                shading: None,
                ..Default::default()
            };
            let (img, _) = render(&store, &down_z(8, 15.0, from_below), &f, &opts).unwrap();
            let mut worst = 0f64;
            for p in &img.pixels {
                let t = 1.0 - f64::from(p[3]);
                worst = worst.max((t - exact).abs());
            }
            // |n·Δt − d| ≤ Δt, so T is within a factor e^{±τΔt} of the exact value.
            let bound = exact * ((tau * f64::from(step)).exp() - 1.0) + 1e-5;
            assert!(
                worst <= bound,
                "step {step} from {}: |T − exp(−τd)| = {worst} > {bound}",
                if from_below { "below" } else { "above" }
            );
            errors.push(worst);
        }
    }
    assert!(errors[6].max(errors[7]) < errors[0].max(errors[1]));
}

/// Tolerance 0 draws every brick at the finest level; a coarse tolerance draws coarser levels
/// with a smaller working set; under a mixed cut, images are the same for 1 and 3 threads and
/// empty-space skipping changes no pixel; the frame's error estimate does not under-report the
/// measured error.
#[test]
fn level_of_detail_is_finest_at_tolerance_zero_and_coarser_above_it() {
    let dir = tempfile::tempdir().unwrap();
    let n = [64usize, 64, 64];
    // Blobs over a noisy background (the noise is what coarse levels average away).
    let mut seed = 1u64;
    let values: Vec<u16> = (0..n[0] * n[1] * n[2])
        .map(|i| {
            let (x, y, z) = ((i % 64) as f32, (i / 64 % 64) as f32, (i / 4096) as f32);
            let r = ((x - 30.0).powi(2) + (y - 34.0).powi(2) + (z - 28.0).powi(2)).sqrt();
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1);
            let noise = (seed >> 58) as f32 * 10.0;
            (if r < 18.0 { 900.0 - 20.0 * r } else { 100.0 } + noise) as u16
        })
        .collect();
    let store = store_of(dir.path(), Grid::new(n), &values, 8, 256 << 20);
    let f = tf(&[
        [150.0, 0.9, 0.8, 0.6, 0.0],
        [500.0, 1.0, 0.9, 0.7, 0.08],
        [1000.0, 1.0, 1.0, 1.0, 0.3],
    ]);
    let cam = Camera::orbit(
        &Aabb::of_grid(&Grid::new(n)),
        30.0,
        20.0,
        1.6,
        Projection::Perspective { fov_y_deg: 40.0 },
        [48, 48],
    )
    .unwrap();
    let at = |tolerance: f32, ess: bool| {
        let opts = RenderOptions {
            tolerance,
            ess,
            ert: 0.0,
            ..Default::default()
        };
        render(&store, &cam, &f, &opts).unwrap()
    };
    let (reference, s0) = at(0.0, true);
    assert!(s0.bricks_per_level.iter().skip(1).all(|&c| c == 0));
    assert_eq!(s0.error_estimate, 0.0);
    let (coarse, s4) = at(4.0, true);
    assert!(s4.bricks_per_level[0] < s0.bricks_per_level[0], "{s4:?}");
    assert!(s4.bricks_per_level.iter().skip(1).any(|&c| c > 0));
    assert!(s4.working_set_bytes < s0.working_set_bytes);
    // Mixed levels at 1.5 px.
    let (mixed, s) = at(1.5, true);
    assert!(
        s.bricks_per_level.iter().filter(|&&c| c > 0).count() >= 2,
        "{s:?}"
    );
    let (mixed_all, _) = at(1.5, false);
    for (p, q) in mixed.pixels.iter().zip(&mixed_all.pixels) {
        for k in 0..4 {
            assert!((p[k] - q[k]).abs() <= 1e-6);
        }
    }
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let three = rayon::ThreadPoolBuilder::new()
        .num_threads(3)
        .build()
        .unwrap();
    let (a, _) = one.install(|| at(1.5, true));
    let (b, _) = three.install(|| at(1.5, true));
    assert_eq!(a, b);
    assert_eq!(a, mixed);
    // The estimate against the measured RMS colour error, for both coarser frames.
    for (img, st) in [(&coarse, &s4), (&mixed, &s)] {
        let mut se = 0f64;
        for (p, q) in img.pixels.iter().zip(&reference.pixels) {
            se += (0..3).map(|k| f64::from(p[k] - q[k]).powi(2)).sum::<f64>() / 3.0;
        }
        let rmse = (se / img.pixels.len() as f64).sqrt();
        assert!(rmse > 0.0);
        assert!(
            f64::from(st.error_estimate) >= rmse,
            "estimate {} under-reports the measured RMSE {rmse}",
            st.error_estimate
        );
    }
}

/// A renderer streams: with a cold cache and no wait nothing is drawn (every brick missing); the
/// coarse wait draws everything from the coarsest level (progressive); the complete wait equals
/// the blocking render bit for bit; a small cache keeps the cut within it.
#[test]
fn streaming_frames_refine_from_coarse_to_complete_within_the_cache() {
    let dir = tempfile::tempdir().unwrap();
    let n = [40usize, 36, 32];
    let values: Vec<u16> = (0..n[0] * n[1] * n[2])
        .map(|i| ((i % 40) * 20 + (i / 40 % 36) * 7 + (i / 1440) * 3) as u16)
        .collect();
    let f = tf(&[[0.0, 0.2, 0.5, 1.0, 0.0], [1200.0, 1.0, 0.6, 0.2, 0.2]]);
    let cam = Camera::orbit(
        &Aabb::of_grid(&Grid::new(n)),
        -40.0,
        25.0,
        1.0,
        Projection::Perspective { fov_y_deg: 30.0 },
        [32, 24],
    )
    .unwrap();
    let opts = RenderOptions::default();
    let store = Arc::new(store_of(dir.path(), Grid::new(n), &values, 8, 64 << 20));
    let r = Renderer::new(store.clone(), 2).unwrap();
    let (img, st) = r.frame(&cam, &f, &opts, Wait::Nothing).unwrap();
    assert!(st.progressive && st.bricks_missing == st.bricks_used && st.samples == 0);
    assert!(img.pixels.iter().all(|p| p[3] == 0.0));
    r.store().cache().clear();
    let (img, st) = r.frame(&cam, &f, &opts, Wait::Coarse).unwrap();
    assert!(st.progressive, "{st:?}");
    assert!(img.pixels.iter().any(|p| p[3] > 0.0));
    let (img, st) = r.frame(&cam, &f, &opts, Wait::Complete).unwrap();
    assert!(!st.progressive && st.bricks_missing == 0, "{st:?}");
    let (want, _) = render(&store, &cam, &f, &opts).unwrap();
    assert_eq!(img, want);
    // A warm second frame decodes nothing and reads nothing.
    let (_, st) = r.frame(&cam, &f, &opts, Wait::Complete).unwrap();
    assert_eq!((st.bricks_decoded, st.bytes_read), (0, 0));

    // A cache of 12 bricks: the cut stays within 3/4 of it, coarser than asked.
    let brick_bytes =
        brickvol_store::Brick::payload_resident_bytes(10, brickvol_volume::ScalarType::U16) as u64;
    let dir2 = tempfile::tempdir().unwrap();
    let small = store_of(dir2.path(), Grid::new(n), &values, 8, 12 * brick_bytes);
    let (_, st) = render(&small, &cam, &f, &opts).unwrap();
    assert!(st.budget_limited, "{st:?}");
    assert!(st.working_set_bytes <= 9 * brick_bytes, "{st:?}");
    assert!(small.cache().stats().resident_bytes <= 12 * brick_bytes);
}

/// What a viewer drives: a progressive frame draws what is resident and asks for the rest;
/// [`Renderer::wait_for_bricks`] reports the bricks as they arrive (no polling), and frames drawn
/// again as they do refine until one is complete and equals the blocking render; a frame drawn
/// into the caller's image re-uses its buffer; a cancelled frame stops with `Cancelled`; a new
/// camera after all that draws its own frame (the kept cut is not re-used for it).
#[test]
fn a_viewer_refines_progressive_frames_as_bricks_arrive_and_can_cancel() {
    let dir = tempfile::tempdir().unwrap();
    let n = [40usize, 36, 32];
    let values: Vec<u16> = (0..n[0] * n[1] * n[2])
        .map(|i| ((i % 40) * 20 + (i / 40 % 36) * 7 + (i / 1440) * 3) as u16)
        .collect();
    let f = tf(&[[0.0, 0.2, 0.5, 1.0, 0.0], [1200.0, 1.0, 0.6, 0.2, 0.2]]);
    let bounds = Aabb::of_grid(&Grid::new(n));
    let orbit = |az: f32| {
        Camera::orbit(
            &bounds,
            az,
            25.0,
            1.0,
            Projection::Perspective { fov_y_deg: 30.0 },
            [32, 24],
        )
        .unwrap()
    };
    let cam = orbit(-40.0);
    let opts = RenderOptions::default();
    let store = Arc::new(store_of(dir.path(), Grid::new(n), &values, 8, 64 << 20));
    let r = Renderer::with_threads(store.clone(), 1, 2).unwrap();
    let mut image = Image::default();
    let cancel = Cancel::new();
    let st = r
        .frame_into(&mut image, &cam, &f, &opts, Wait::Nothing, &cancel)
        .unwrap();
    assert!(st.progressive && st.bricks_missing > 0, "{st:?}");
    let buffer = image.pixels.as_ptr();
    let (mut frames, mut arrived, mut missing) = (1, 0, st.bricks_missing);
    loop {
        let got = r.wait_for_bricks(std::time::Duration::from_secs(10));
        arrived += got.len();
        let st = r
            .frame_into(&mut image, &cam, &f, &opts, Wait::Nothing, &cancel)
            .unwrap();
        frames += 1;
        assert!(
            st.bricks_missing <= missing,
            "a later frame is never coarser"
        );
        missing = st.bricks_missing;
        assert_eq!(image.pixels.as_ptr(), buffer, "the image buffer is re-used");
        if !st.progressive {
            break;
        }
        assert!(
            !got.is_empty() || r.pending() > 0,
            "waiting for nothing: {st:?}"
        );
        assert!(frames < 1000, "never complete");
    }
    assert!(arrived > 0 && frames >= 2);
    let (want, _) = render(&store, &cam, &f, &opts).unwrap();
    assert_eq!(image, want, "the refined frame is the complete one");

    // Cancelled before it starts, a frame draws nothing and says so.
    let stop = Cancel::new();
    stop.cancel();
    let e = r
        .frame_into(&mut image, &orbit(60.0), &f, &opts, Wait::Complete, &stop)
        .unwrap_err();
    assert!(matches!(e, RenderError::Cancelled), "{e}");
    // The next camera gets its own cut and frame.
    let other = orbit(60.0);
    let st = r
        .frame_into(&mut image, &other, &f, &opts, Wait::Complete, &cancel)
        .unwrap();
    assert!(!st.progressive);
    assert_eq!(image, render(&store, &other, &f, &opts).unwrap().0);
}

/// Hard cases: the camera inside the volume, a one-voxel-thick volume, NaN voxels, tiny and huge
/// steps, an isosurface.
#[test]
fn hard_cases_render_their_closed_forms() {
    let dir = tempfile::tempdir().unwrap();
    let c = [0.2f32, 0.4, 0.6];
    let f = tf(&[[50.0, c[0], c[1], c[2], 0.1]]);
    let opts = RenderOptions {
        step: 0.5,
        ert: 0.0,
        shading: None,
        ..Default::default()
    };
    let a_step = 1.0 - 0.9f64.powf(0.5);
    let check = |img: &brickvol_render::Image, cam: &Camera, bounds: Aabb, what: &str| {
        for y in 0..img.height {
            for x in 0..img.width {
                let ray = cam.ray(x as f32 + 0.5, y as f32 + 0.5);
                let k = bounds
                    .clip(&ray)
                    .and_then(|(t0, t1)| brickvol_render::lattice_range(t0, t1, 0.5))
                    .map_or(0, |(f, l)| l - f + 1);
                let a = 1.0 - (1.0 - a_step).powi(k as i32);
                let px = img.pixels[(y * img.width + x) as usize];
                assert!(
                    (f64::from(px[3]) - a).abs() < 1e-5,
                    "{what} ({x},{y}) {px:?}"
                );
                assert!(
                    (f64::from(px[0]) - f64::from(c[0]) * a).abs() < 1e-5,
                    "{what}"
                );
            }
        }
    };
    // Inside a constant volume: every ray starts at the eye.
    let n = [20usize, 20, 20];
    let store = store_of(dir.path(), Grid::new(n), &vec![100u16; 8000], 8, 64 << 20);
    let inside = Camera::look_at(
        Vec3::new(9.0, 8.0, 10.0),
        Vec3::new(30.0, 8.0, 10.0),
        Vec3::Z,
        Projection::Perspective { fov_y_deg: 70.0 },
        [12, 10],
    )
    .unwrap();
    let (img, _) = render(&store, &inside, &f, &opts).unwrap();
    check(&img, &inside, Aabb::of_grid(&Grid::new(n)), "inside");

    // One voxel thick: a slab one voxel deep.
    let dir1 = tempfile::tempdir().unwrap();
    let thin = Grid::new([12, 10, 1]);
    let store = store_of(dir1.path(), thin, &vec![100u16; 120], 8, 64 << 20);
    let cam = Camera::look_at(
        Vec3::new(5.5, 4.5, 20.0),
        Vec3::new(5.5, 4.5, 0.0),
        Vec3::Y,
        Projection::Orthographic { height: 8.0 },
        [8, 8],
    )
    .unwrap();
    let (img, _) = render(&store, &cam, &f, &opts).unwrap();
    check(&img, &cam, Aabb::of_grid(&thin), "thin");
    assert!(img.pixels[0][3] > 0.0, "one voxel deep");

    // NaN voxels are transparent in DVR and left out of projections: a half-NaN volume renders
    // like its numeric half.
    let dir2 = tempfile::tempdir().unwrap();
    let g = Grid::new([16, 16, 16]);
    let vals: Vec<f32> = (0..4096)
        .map(|i| if i % 16 < 8 { f32::NAN } else { 100.0 })
        .collect();
    let store = store_of(dir2.path(), g, &vals, 8, 64 << 20);
    let cam = down_z(16, 15.0, false);
    let (img, _) = render(&store, &cam, &f, &opts).unwrap();
    for (i, p) in img.pixels.iter().enumerate() {
        let x = i % 16;
        // Pixel x sees voxel column x (ortho, pixel centres on voxel centres).
        if x <= 6 {
            assert_eq!(p[3], 0.0, "NaN column {x}: {p:?}");
        } else if x >= 9 {
            assert!(p[3] > 0.5, "numeric column {x}: {p:?}");
        }
        assert!(p.iter().all(|v| v.is_finite()));
    }
    let (img, _) = render(
        &store,
        &cam,
        &f,
        &RenderOptions {
            mode: Mode::Mip,
            ..opts.clone()
        },
    )
    .unwrap();
    assert!(img.pixels.iter().all(|p| p.iter().all(|v| v.is_finite())));
    assert!(
        (img.pixels[15][3] - 0.1).abs() < 1e-6,
        "MIP of 100 is its opacity"
    );

    // Tiny and huge steps run and stay in range.
    for step in [0.01f32, 50.0] {
        let (img, st) = render(
            &store,
            &cam,
            &f,
            &RenderOptions {
                step,
                ..opts.clone()
            },
        )
        .unwrap();
        assert!(st.samples > 0 || step > 10.0);
        assert!(
            img.pixels
                .iter()
                .all(|p| p.iter().all(|v| (0.0..=1.0).contains(v)))
        );
    }

    // An isosurface of a sphere: opaque where the ray meets it, the TF's colour, background
    // elsewhere; skipping bricks below the isovalue changes nothing.
    let dir3 = tempfile::tempdir().unwrap();
    let g = Grid::new([32, 32, 32]);
    let sphere: Vec<f32> = (0..32768)
        .map(|i| {
            let (x, y, z) = ((i % 32) as f32, (i / 32 % 32) as f32, (i / 1024) as f32);
            10.0 - ((x - 15.5).powi(2) + (y - 15.5).powi(2) + (z - 15.5).powi(2)).sqrt()
        })
        .collect();
    let store = store_of(dir3.path(), g, &sphere, 8, 64 << 20);
    let cam = down_z(32, 31.0, false);
    let iso = |ess| RenderOptions {
        mode: Mode::Iso,
        iso: 0.0,
        ess,
        ..Default::default()
    };
    let surf = tf(&[[-20.0, 0.9, 0.8, 0.7, 1.0], [20.0, 0.9, 0.8, 0.7, 1.0]]);
    let (img, st) = render(&store, &cam, &surf, &iso(true)).unwrap();
    let (all, _) = render(&store, &cam, &surf, &iso(false)).unwrap();
    assert_eq!(img, all);
    assert!(st.bricks_skipped > 0);
    for (i, p) in img.pixels.iter().enumerate() {
        let (x, y) = ((i % 32) as f32 - 15.5, (i / 32) as f32 - 15.5);
        let r = (x * x + y * y).sqrt();
        if r < 9.0 {
            assert_eq!(p[3], 1.0, "({x},{y}) inside the disc");
            // Facing the light at the centre: full colour plus specular, dimmer at the rim.
            assert!(p[0] > 0.2);
        } else if r > 11.0 {
            assert_eq!(p[3], 0.0, "({x},{y}) outside");
        }
    }
}

/// A 2D transfer function: one box over every gradient is the 1D function that is constant over
/// its values; a gradient floor hides homogeneous regions and shows boundaries; empty-space
/// skipping changes no pixel.
#[test]
fn two_dimensional_transfer_functions_select_by_gradient() {
    use brickvol_render::{BoxWidget, TransferFunction2D, Widget};
    let dir = tempfile::tempdir().unwrap();
    let n = [24usize, 24, 24];
    // A cube of 1000 in a field of 0, with a 100 plateau around it.
    let values: Vec<u16> = (0..n[0] * n[1] * n[2])
        .map(|i| {
            let (x, y, z) = (i % 24, i / 24 % 24, i / 576);
            let inside =
                |lo, hi| (lo..hi).contains(&x) && (lo..hi).contains(&y) && (lo..hi).contains(&z);
            if inside(8, 16) {
                1000
            } else if inside(4, 20) {
                100
            } else {
                0
            }
        })
        .collect();
    let store = store_of(dir.path(), Grid::new(n), &values, 8, 64 << 20);
    let cam = Camera::orbit(
        &Aabb::of_grid(&Grid::new(n)),
        25.0,
        20.0,
        1.2,
        Projection::Perspective { fov_y_deg: 35.0 },
        [32, 32],
    )
    .unwrap();
    let rgba = [0.8, 0.5, 0.3, 0.05];
    let two_d = |glo: f32| {
        TransferFunction2D::new(
            vec![Widget::Box(BoxWidget {
                value: [50.0, 1100.0],
                gradient: [glo, f32::MAX],
                falloff: [0.0, 0.0],
                rgba,
            })],
            "test",
        )
        .unwrap()
    };
    let one_d = tf(&[
        [49.999, 0.8, 0.5, 0.3, 0.0],
        [50.0, 0.8, 0.5, 0.3, 0.05],
        [1100.0, 0.8, 0.5, 0.3, 0.05],
        [1100.001, 0.8, 0.5, 0.3, 0.0],
    ]);
    let opts = |tf2d: Option<TransferFunction2D>, ess| RenderOptions {
        tf2d,
        ess,
        shading: None,
        ert: 0.0,
        ..Default::default()
    };
    let (a, _) = render(&store, &cam, &one_d, &opts(None, true)).unwrap();
    let (b, _) = render(&store, &cam, &one_d, &opts(Some(two_d(0.0)), true)).unwrap();
    let worst = a
        .pixels
        .iter()
        .zip(&b.pixels)
        .flat_map(|(p, q)| (0..4).map(move |k| (p[k] - q[k]).abs()))
        .fold(0.0, f32::max);
    // The tables differ only in the cells at the box's value edges (512 columns in 2D against
    // 4096 in 1D), which samples on the trilinear ramps from 0 to 100 meet.
    let mean = a
        .pixels
        .iter()
        .zip(&b.pixels)
        .map(|(p, q)| (0..4).map(|k| (p[k] - q[k]).abs()).sum::<f32>() / 4.0)
        .sum::<f32>()
        / a.pixels.len() as f32;
    assert!(
        worst < 0.05 && mean < 0.003,
        "1D and all-gradient 2D differ by {worst} (mean {mean})"
    );
    assert!(a.pixels.iter().any(|p| p[3] > 0.2));
    // A gradient floor far above the plateaus' (0) but below the faces' (≥ 45 a voxel): only
    // boundaries show, so the image is fainter, yet not empty.
    let (c, _) = render(&store, &cam, &one_d, &opts(Some(two_d(20.0)), true)).unwrap();
    let (c_all, _) = render(&store, &cam, &one_d, &opts(Some(two_d(20.0)), false)).unwrap();
    assert_eq!(c, c_all, "empty-space skipping under a 2D function");
    let sum = |i: &brickvol_render::Image| i.pixels.iter().map(|p| p[3]).sum::<f32>();
    assert!(
        sum(&c) > 0.0 && sum(&c) < 0.8 * sum(&b),
        "{} vs {}",
        sum(&c),
        sum(&b)
    );
}

/// Pre-integration keeps a large step close to a fine one where a thin opacity peak lies between
/// samples, agrees with point sampling at a small step, and empty-space skipping changes no
/// pixel under it.
#[test]
fn pre_integration_holds_up_at_large_steps() {
    let dir = tempfile::tempdir().unwrap();
    let n = [32usize, 32, 32];
    // A smooth radial ramp 0..1000 with empty corners.
    let values: Vec<u16> = (0..n[0] * n[1] * n[2])
        .map(|i| {
            let (x, y, z) = ((i % 32) as f32, (i / 32 % 32) as f32, (i / 1024) as f32);
            let r = ((x - 15.5).powi(2) + (y - 15.5).powi(2) + (z - 15.5).powi(2)).sqrt();
            (1000.0 * (1.0 - r / 16.0)).max(0.0) as u16
        })
        .collect();
    let store = store_of(dir.path(), Grid::new(n), &values, 8, 64 << 20);
    // A narrow opacity peak at 500: a shell that steps of 4 voxels jump over.
    let f = tf(&[
        [470.0, 1.0, 0.6, 0.2, 0.0],
        [500.0, 1.0, 0.6, 0.2, 0.6],
        [530.0, 1.0, 0.6, 0.2, 0.0],
    ]);
    let cam = Camera::orbit(
        &Aabb::of_grid(&Grid::new(n)),
        20.0,
        15.0,
        1.3,
        Projection::Perspective { fov_y_deg: 35.0 },
        [40, 40],
    )
    .unwrap();
    let at = |step: f32, preintegrated: bool, ess: bool| {
        let opts = RenderOptions {
            step,
            preintegrated,
            ess,
            ert: 0.0,
            shading: None,
            ..Default::default()
        };
        render(&store, &cam, &f, &opts).unwrap().0
    };
    let rmse = |a: &brickvol_render::Image, b: &brickvol_render::Image| {
        let s: f64 = a
            .pixels
            .iter()
            .zip(&b.pixels)
            .map(|(p, q)| (0..3).map(|k| f64::from(p[k] - q[k]).powi(2)).sum::<f64>())
            .sum();
        (s / (3 * a.pixels.len()) as f64).sqrt()
    };
    let reference = at(0.05, false, true);
    let (plain, pre) = (at(4.0, false, true), at(4.0, true, true));
    let (e_plain, e_pre) = (rmse(&plain, &reference), rmse(&pre, &reference));
    assert!(
        e_pre < 0.5 * e_plain,
        "pre-integrated {e_pre} vs point sampling {e_plain}"
    );
    assert!(rmse(&at(0.1, true, true), &at(0.1, false, true)) < 0.01);
    assert_eq!(pre, at(4.0, true, false), "skipping under pre-integration");
}

/// Maximum and minimum projections leave out what lies beyond the transfer function's opacity
/// floor (ceiling) and what cannot change the ray's value, without changing a pixel.
#[test]
fn projections_skip_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let n = [40usize, 40, 40];
    let mut seed = 9u64;
    let values: Vec<u16> = (0..n[0] * n[1] * n[2])
        .map(|i| {
            let (x, y, z) = ((i % 40) as f32, (i / 40 % 40) as f32, (i / 1600) as f32);
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1);
            let r = ((x - 20.0).powi(2) + (y - 18.0).powi(2) + (z - 22.0).powi(2)).sqrt();
            (if r < 9.0 { 800.0 } else { 100.0 } + (seed >> 61) as f32 * 20.0) as u16
        })
        .collect();
    let store = store_of(dir.path(), Grid::new(n), &values, 8, 64 << 20);
    // Opacity 0 up to 400 and from 1000 on: a floor and a ceiling.
    let f = tf(&[
        [400.0, 0.2, 0.2, 0.2, 0.0],
        [700.0, 1.0, 0.9, 0.8, 1.0],
        [900.0, 1.0, 1.0, 1.0, 1.0],
        [1000.0, 1.0, 1.0, 1.0, 0.0],
    ]);
    assert_eq!(
        (f.opacity_floor(), f.opacity_ceiling()),
        (Some(400.0), Some(1000.0))
    );
    let cam = Camera::orbit(
        &Aabb::of_grid(&Grid::new(n)),
        -20.0,
        30.0,
        1.2,
        Projection::Perspective { fov_y_deg: 35.0 },
        [40, 40],
    )
    .unwrap();
    for mode in [Mode::Mip, Mode::MinIp] {
        let at = |ess| {
            let opts = RenderOptions {
                mode,
                ess,
                ..Default::default()
            };
            render(&store, &cam, &f, &opts).unwrap()
        };
        let ((fast, st), (all, _)) = (at(true), at(false));
        assert_eq!(fast, all, "{mode:?}");
        assert!(st.samples_skipped > 0, "{mode:?}: {st:?}");
        if mode == Mode::Mip {
            // The background (100–240) lies under the floor: its bricks are never loaded.
            assert!(st.bricks_skipped > 0, "{st:?}");
            assert!(fast.pixels.iter().any(|p| p[3] > 0.5), "the sphere shows");
        }
    }
}
