//! Tests a mutation audit of the ray caster asked for: each fails on a plausible one-line bug that
//! every other test let pass.

use brickvol_render::{
    Aabb, Camera, ControlPoint, Projection, RenderOptions, TransferFunction, render,
};
use brickvol_store::{BuildOptions, NoProgress, Store, StoreOptions, build};
use brickvol_volume::{Grid, MemoryReader, Scalar};

fn store_of<T: Scalar>(dir: &std::path::Path, grid: Grid, values: &[T], brick: usize) -> Store {
    let out = dir.join("v.bvol");
    let mut r = MemoryReader::new(grid, values);
    let opts = BuildOptions {
        brick,
        ..Default::default()
    };
    build(&mut r, &out, &opts, &NoProgress).expect("build");
    Store::open_with(
        &out,
        &StoreOptions {
            cache_bytes: 64 << 20,
        },
    )
    .expect("open")
}

fn tf(points: &[[f32; 5]]) -> TransferFunction {
    TransferFunction::new(
        points
            .iter()
            .map(|p| ControlPoint {
                value: p[0],
                rgba: [p[1], p[2], p[3], p[4]],
            })
            .collect(),
        "test",
    )
    .unwrap()
}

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
