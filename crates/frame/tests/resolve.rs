//! `Scene::resolve`: the one resolution of a scene against a store, for every renderer.

use brickvol_frame::{Mode, Projection, Scene, SceneError, TransferFunction};
use brickvol_store::{BuildOptions, NoProgress, Store, build};
use brickvol_volume::{Grid, MemoryReader};

fn store(dir: &std::path::Path) -> Store {
    let n = 24usize;
    let values: Vec<u16> = (0..n * n * n).map(|i| (i % 997) as u16).collect();
    let out = dir.join("s.bvol");
    let mut r = MemoryReader::new(Grid::new([n; 3]), &values);
    let opts = BuildOptions {
        brick: 8,
        ..Default::default()
    };
    build(&mut r, &out, &opts, &NoProgress).unwrap();
    Store::open(&out).unwrap()
}

/// An empty scene resolves to the renderer's defaults: a 512² orbit from −y with a 30° field of
/// view, the grey preset over the store's range, DVR, step ½, ε 0.002, tolerance 1, shading on.
#[test]
fn an_empty_scene_takes_the_defaults() {
    let dir = tempfile::tempdir().unwrap();
    let s = store(dir.path());
    let r = Scene::default().resolve(&s).unwrap();
    assert_eq!(r.camera.size(), [512, 512]);
    assert_eq!(
        r.camera.projection(),
        Projection::Perspective { fov_y_deg: 30.0 }
    );
    let range = s.manifest().value_range.unwrap();
    assert_eq!(
        r.tf,
        TransferFunction::preset("grey", [range[0] as f32, range[1] as f32]).unwrap()
    );
    let o = &r.options;
    assert_eq!(o.mode, Mode::Dvr);
    assert_eq!((o.step, o.ert, o.tolerance, o.level), (0.5, 0.002, 1.0, 0));
    assert!(o.shading.is_some() && o.ess && !o.preintegrated && o.tf2d.is_none());
    // The camera sits on −y of the volume's centre, looking at it.
    let eye = r.camera.eye();
    assert!(eye.y < 0.0 && (eye.x - 11.5).abs() < 1e-3 && (eye.z - 11.5).abs() < 1e-3);
}

/// Every bad value is refused before any work, named as the caller named it (a flag, or the
/// scene's key), with the limit.
#[test]
fn bad_values_are_named_as_their_caller_named_them() {
    let dir = tempfile::tempdir().unwrap();
    let s = store(dir.path());
    let scene = |json: &str| Scene::from_json(json, "v.json").unwrap();
    let err = |sc: Scene| sc.resolve(&s).unwrap_err().to_string();
    let e = err(scene(r#"{"step": 1e-9}"#));
    assert!(
        e.starts_with("the scene's \"step\" 1e-9") && e.contains("1/64"),
        "{e}"
    );
    let e = err(scene(r#"{"ert": 1.5}"#));
    assert!(e.contains("\"ert\" 1.5") && e.contains("[0, 1)"), "{e}");
    let e = err(scene(r#"{"size": [0, 8]}"#));
    assert!(e.contains("at least 1 pixel"), "{e}");
    let e = err(scene(r#"{"level": 9}"#));
    assert!(
        e.contains("level 9 does not exist") && e.contains("levels 0..="),
        "{e}"
    );
    let e = err(scene(r#"{"mode": "iso"}"#));
    assert!(e.contains("needs the isovalue"), "{e}");
    let e = err(scene(r#"{"iso": 3}"#));
    assert!(e.contains("isovalue of mode iso"), "{e}");
    let e = err(scene(r#"{"camera": {"elevation": 90}}"#));
    assert!(e.contains("camera.elevation") && e.contains("89.9"), "{e}");
    let e = err(scene(r#"{"camera": {"target": [1, 2, 3]}}"#));
    assert!(e.contains("target but no eye"), "{e}");
    let e = err(scene(r#"{"preset": "ct-bones"}"#));
    assert!(e.contains("pick one of ct-bone"), "{e}");
    assert!(matches!(
        scene(r#"{"preset": "ct-bones"}"#).resolve(&s),
        Err(SceneError::Tf { .. })
    ));
    // A caller that took the step from a flag names the flag.
    let e = scene(r#"{"step": 0}"#)
        .resolve_named(&s, &|k| {
            if k == "step" {
                "--step".into()
            } else {
                format!("the scene's \"{k}\"")
            }
        })
        .unwrap_err()
        .to_string();
    assert!(e.starts_with("--step 0: give a positive ray step"), "{e}");
    // An unknown mode is an error of the file itself.
    let e = Scene::from_json(r#"{"mode": "xray"}"#, "v.json")
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("v.json") && e.contains("pick one of dvr, mip, minip, avg, iso"),
        "{e}"
    );
}

/// Modes and cameras resolve as asked: an explicit orthographic eye shows the bounding sphere.
#[test]
fn explicit_cameras_and_modes_resolve() {
    let dir = tempfile::tempdir().unwrap();
    let s = store(dir.path());
    let sc = Scene::from_json(
        r#"{"size": [64, 32], "mode": "iso", "iso": 400, "shading": false,
            "camera": {"eye": [11.5, 11.5, 100], "up": [0, 1, 0], "ortho": true}}"#,
        "v.json",
    )
    .unwrap();
    let r = sc.resolve(&s).unwrap();
    assert_eq!((r.options.mode, r.options.iso), (Mode::Iso, 400.0));
    assert!(r.options.shading.is_none());
    assert_eq!(r.camera.size(), [64, 32]);
    let diagonal = (23.0f32 * 23.0 * 3.0).sqrt();
    assert_eq!(
        r.camera.projection(),
        Projection::Orthographic { height: diagonal }
    );
    assert_eq!(Scene::from_json(&sc.to_json(), "again").unwrap(), sc);
}
