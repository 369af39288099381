//! A tiny bench, not a test (ignored; no timing is asserted): a 32² DVR frame under a 2D transfer
//! function of many box widgets. Run with
//! `cargo test -p brickvol-render --test bench_tf2d -- --ignored --nocapture`.

use std::time::Instant;

use brickvol_render::{
    Aabb, BoxWidget, Camera, ControlPoint, Projection, RenderOptions, TransferFunction,
    TransferFunction2D, Widget, render,
};
use brickvol_store::{BuildOptions, NoProgress, Store, build};
use brickvol_volume::{Grid, MemoryReader};

#[test]
#[ignore]
fn many_2d_widgets() {
    let dir = tempfile::tempdir().unwrap();
    let n = [32usize, 32, 32];
    let values: Vec<u16> = (0..n[0] * n[1] * n[2])
        .map(|i| ((i % 32) * 30 + (i / 32 % 32) * 3) as u16)
        .collect();
    let out = dir.path().join("b.bvol");
    let mut r = MemoryReader::new(Grid::new(n), &values);
    build(
        &mut r,
        &out,
        &BuildOptions {
            brick: 8,
            ..Default::default()
        },
        &NoProgress,
    )
    .unwrap();
    let store = Store::open(&out).unwrap();
    let tf = TransferFunction::new(
        vec![ControlPoint {
            value: 0.0,
            rgba: [1.0; 4],
        }],
        "one",
    )
    .unwrap();
    let cam = Camera::orbit(
        &Aabb::of_grid(&Grid::new(n)),
        30.0,
        20.0,
        1.3,
        Projection::Perspective { fov_y_deg: 40.0 },
        [32, 32],
    )
    .unwrap();
    for count in [1usize, 200, 2000] {
        let widgets: Vec<Widget> = (0..count)
            .map(|k| {
                let v = (k % 1000) as f32;
                Widget::Box(BoxWidget {
                    value: [v, v + 5.0],
                    gradient: [(k / 1000) as f32 * 10.0, f32::MAX],
                    falloff: [2.0, 1.0],
                    rgba: [0.9, 0.6, 0.3, 0.02],
                })
            })
            .collect();
        let t2 = TransferFunction2D::new(widgets, "bench").unwrap();
        let opts = RenderOptions {
            tf2d: Some(t2),
            ..Default::default()
        };
        render(&store, &cam, &tf, &opts).unwrap();
        let start = Instant::now();
        let reps = 3;
        for _ in 0..reps {
            render(&store, &cam, &tf, &opts).unwrap();
        }
        let ms = start.elapsed().as_secs_f64() * 1e3 / reps as f64;
        eprintln!("{count} box widgets: {ms:.1} ms per 32² frame");
    }
}
