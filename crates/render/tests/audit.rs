//! Tests a mutation audit of the ray caster asked for: each fails on a plausible one-line bug that
//! every other test let pass.

mod common;
use common::{store_of, tf};

use brickvol_render::{Aabb, Camera, Projection, RenderOptions, render};
use brickvol_volume::Grid;
use glam::Vec3;

/// Empty-space skipping leaves out only what is exactly transparent: under a transfer function
/// whose opacity is 1e-4 per voxel (every table entry far below any "nearly empty" threshold)
/// the frame with skipping equals the frame without, bit for bit, and is not empty.
#[test]
fn skipping_keeps_faint_voxels() {
    let dir = tempfile::tempdir().unwrap();
    let n = [32usize, 32, 32];
    // Blobs of 600 in a field of 0: bricks of only 0 are invisible, the others faintly visible.
    let values: Vec<u16> = (0..n[0] * n[1] * n[2])
        .map(|i| {
            let (x, y, z) = ((i % 32) as f32, (i / 32 % 32) as f32, (i / 1024) as f32);
            let r = ((x - 12.0).powi(2) + (y - 18.0).powi(2) + (z - 15.0).powi(2)).sqrt();
            if r < 9.0 { 600 } else { 0 }
        })
        .collect();
    let store = store_of(dir.path(), Grid::new(n), &values, 8);
    let f = tf(&[
        [100.0, 1.0, 0.8, 0.6, 0.0],
        [200.0, 1.0, 0.8, 0.6, 1e-4],
        [1000.0, 1.0, 0.8, 0.6, 1e-4],
    ]);
    let cam = Camera::orbit(
        &Aabb::of_grid(&Grid::new(n)),
        30.0,
        20.0,
        1.4,
        Projection::Perspective { fov_y_deg: 40.0 },
        [32, 32],
    )
    .unwrap();
    let at = |ess| {
        let opts = RenderOptions {
            ess,
            ert: 0.0,
            ..Default::default()
        };
        render(&store, &cam, &f, &opts).unwrap()
    };
    let ((fast, st), (all, _)) = (at(true), at(false));
    assert!(st.bricks_skipped > 0, "{st:?}");
    assert!(
        fast.pixels.iter().filter(|p| p[3] > 1e-4).count() > 50,
        "the faint blob shows"
    );
    assert_eq!(fast, all, "skipping changed a pixel");
}

fn rmse(a: &brickvol_render::Image, b: &brickvol_render::Image) -> f64 {
    let s: f64 = a
        .pixels
        .iter()
        .zip(&b.pixels)
        .map(|(p, q)| (0..3).map(|k| f64::from(p[k] - q[k]).powi(2)).sum::<f64>())
        .sum();
    (s / (3 * a.pixels.len()) as f64).sqrt()
}

/// Pre-integration takes each segment's front value as its front: along a colour ramp (red at
/// low values to blue at high, constant opacity 0.3 a voxel) a step of 4 voxels stays within
/// 0.005 RMSE of a fine point-sampled frame from either side of the ramp (measured 0.0007; point
/// sampling at that step: 0.04), where a table read back to front, which weights the far colour
/// first, misses by 0.025.
#[test]
fn pre_integration_sees_the_front_first_on_a_colour_ramp() {
    let dir = tempfile::tempdir().unwrap();
    let n = [16usize, 16, 32];
    // The value rises with z, 50 a voxel.
    let values: Vec<u16> = (0..n[0] * n[1] * n[2])
        .map(|i| (50 * (i / 256)) as u16)
        .collect();
    let store = store_of(dir.path(), Grid::new(n), &values, 8);
    let f = tf(&[[0.0, 1.0, 0.0, 0.0, 0.3], [1550.0, 0.0, 0.0, 1.0, 0.3]]);
    for from_below in [false, true] {
        // Eyes a multiple of the step from the faces: a ray's first sample lies on the face, as
        // the fine frame's does.
        let (eye, target) = if from_below {
            (Vec3::new(7.5, 7.5, -60.0), Vec3::new(7.5, 7.5, 0.0))
        } else {
            (Vec3::new(7.5, 7.5, 91.0), Vec3::new(7.5, 7.5, 31.0))
        };
        let cam = Camera::look_at(
            eye,
            target,
            Vec3::Y,
            Projection::Orthographic { height: 14.0 },
            [12, 12],
        )
        .unwrap();
        let at = |step: f32, preintegrated: bool| {
            let opts = RenderOptions {
                step,
                preintegrated,
                ert: 0.0,
                shading: None,
                ..Default::default()
            };
            render(&store, &cam, &f, &opts).unwrap().0
        };
        let reference = at(0.05, false);
        let (pre, plain) = (
            rmse(&at(4.0, true), &reference),
            rmse(&at(4.0, false), &reference),
        );
        let side = if from_below { "below" } else { "above" };
        assert!(
            pre < 0.005,
            "from {side}: pre-integrated at step 4: RMSE {pre}"
        );
        assert!(
            pre < 0.5 * plain,
            "from {side}: {pre} vs point sampling {plain}"
        );
    }
}
