//! `brickvol render`: a PNG of the right size with the volume in it, JSON stats, clear errors.

use crate::common::*;
use image::GenericImageView;

#[test]
fn render_writes_a_png_of_the_volume() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("s.bvol");
    ok(&[
        "build",
        "synthetic:sphere",
        "--dims",
        "24,24,24",
        "--brick",
        "8",
        "-o",
        s(&store),
    ]);
    let png = dir.path().join("r.png");
    // The same view with and without empty-space skipping, stats as JSON.
    let view = |extra: &[&str]| -> serde_json::Value {
        let mut args = vec!["render", s(&store), "-o", s(&png), "--size", "40x30"];
        args.extend(["--azimuth", "-30", "--elevation", "20", "--json"]);
        args.extend(extra);
        let o = ok(&args);
        serde_json::from_str(&o.stdout).unwrap_or_else(|e| panic!("{e}: {o}"))
    };
    let j2 = view(&["--no-ess"]);
    let j = view(&[]);
    assert!(j["samples"].as_u64().unwrap() > 0, "{j}");
    assert_eq!(j2["samples_skipped"], 0);
    assert_eq!(
        j2["samples"].as_u64(),
        Some(j["samples"].as_u64().unwrap() + j["samples_skipped"].as_u64().unwrap()),
        "every lattice sample is either taken or skipped"
    );
    let img = image::open(&png).unwrap();
    assert_eq!(img.dimensions(), (40, 30));
    // The grey preset over a signed distance: the corners of the image see the black background,
    // the centre sees the volume.
    let px = |x, y| img.get_pixel(x, y).0;
    assert_eq!(px(0, 0), [0, 0, 0, 255]);
    assert!(px(20, 15)[0] > 20, "centre {:?}", px(20, 15));
    // The float image: a PFM header and 12 bytes a pixel; the bottom-left pixel first.
    let pfm = dir.path().join("r.pfm");
    ok(&[
        "render",
        s(&store),
        "-o",
        s(&png),
        "--size",
        "40x30",
        "--float",
        s(&pfm),
    ]);
    let bytes = std::fs::read(&pfm).unwrap();
    let header = b"PF\n40 30\n-1.0\n";
    assert_eq!(&bytes[..header.len()], header);
    assert_eq!(bytes.len(), header.len() + 40 * 30 * 12);
    let first = f32::from_le_bytes(bytes[header.len()..header.len() + 4].try_into().unwrap());
    assert_eq!(first, 0.0, "the bottom-left corner sees the background");
    fails(
        &[
            "render",
            s(&store),
            "-o",
            s(&png),
            "--float",
            s(&dir.path().join("x.exr")),
        ],
        &[".pfm"],
    );
    ok(&[
        "render",
        s(&store),
        "-o",
        s(&png),
        "--size",
        "8x8",
        "--no-shade",
    ]);
    for mode in ["mip", "minip", "avg"] {
        ok(&[
            "render",
            s(&store),
            "-o",
            s(&png),
            "--size",
            "8x8",
            "--mode",
            mode,
        ]);
    }
    fails(
        &["render", s(&store), "-o", s(&png), "--mode", "xray"],
        &["dvr", "mip"],
    );
    // A transfer function file, and one that is wrong.
    let tf = dir.path().join("tf.json");
    std::fs::write(
        &tf,
        r#"{"points": [[-5, 1, 0, 0, 0.5], [5, 0, 0, 1, 0.5]]}"#,
    )
    .unwrap();
    ok(&[
        "render",
        s(&store),
        "-o",
        s(&png),
        "--tf",
        s(&tf),
        "--size",
        "8x8",
    ]);
    std::fs::write(&tf, r#"{"points": [[5, 1, 0, 0, 0.5], [-5, 0, 0, 1, 2]]}"#).unwrap();
    fails(
        &["render", s(&store), "-o", s(&png), "--tf", s(&tf)],
        &["tf.json", "point 1"],
    );
    fails(
        &["render", s(&store), "-o", s(&png), "--size", "0x5"],
        &["WxH"],
    );
    fails(
        &["render", s(&store), "-o", s(&png), "--preset", "bone"],
        &["ct-bone", "grey"],
    );
    fails(
        &["render", s(&store), "-o", s(&png), "--elevation", "90"],
        &["elevation"],
    );
    fails(
        &["render", s(&store), "-o", s(&png), "--level", "7"],
        &["level 7"],
    );
    fails(
        &["render", s(&store), "-o", s(&png), "--step", "0"],
        &["step 0"],
    );
    // Never inside a store.
    fails(
        &["render", s(&store), "-o", s(&store.join("x.png"))],
        &["store"],
    );
}

/// Streaming, level of detail, scenes and the other modes through the CLI: the JSON keys the
/// issue names, a scene file that flags override, clear errors.
#[test]
fn render_streams_levels_of_detail_and_scene_files() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("ct.bvol");
    ok(&[
        "build",
        "synthetic:ct-phantom",
        "--dims",
        "64,64,96",
        "--brick",
        "16",
        "-o",
        s(&store),
    ]);
    let png = dir.path().join("r.png");
    let json = |extra: &[&str]| -> serde_json::Value {
        let mut args = vec!["render", s(&store), "-o", s(&png), "--size", "48x64"];
        args.extend(["--preset", "ct-bone", "--json"]);
        args.extend(extra);
        let o = ok(&args);
        serde_json::from_str(&o.stdout).unwrap_or_else(|e| panic!("{e}: {o}"))
    };
    let full = json(&["--until-complete", "--tolerance", "0"]);
    for key in [
        "seconds",
        "samples",
        "bricks_used",
        "bricks_skipped",
        "bytes_read",
        "error_estimate",
        "bricks_decoded",
        "cache_hit_rate",
        "seconds_load",
    ] {
        assert!(full.get(key).is_some(), "{key} missing: {full}");
    }
    assert_eq!(full["progressive"], false);
    assert_eq!(full["bricks_missing"], 0);
    assert!(full["bytes_read"].as_u64().unwrap() > 0);
    assert!(
        full["bricks_skipped"].as_u64().unwrap() > 0,
        "air is skipped: {full}"
    );
    // A coarse tolerance draws coarser levels; the estimate is then above 0.
    let coarse = json(&["--until-complete", "--tolerance", "6"]);
    let levels = coarse["bricks_per_level"].as_array().unwrap();
    assert!(
        levels.iter().skip(1).any(|c| c.as_u64().unwrap() > 0),
        "{coarse}"
    );
    assert!(coarse["error_estimate"].as_f64().unwrap() > 0.0);
    // Warm frames in one process decode nothing more.
    let warm = json(&["--until-complete", "--frames", "3"]);
    assert_eq!(warm["warm_seconds_all"].as_array().unwrap().len(), 2);
    // A scene file, saved and rendered again, gives the same image; a flag overrides it.
    let scene = dir.path().join("view.json");
    let a = dir.path().join("a.png");
    let b = dir.path().join("b.png");
    ok(&[
        "render",
        s(&store),
        "-o",
        s(&a),
        "--size",
        "40x30",
        "--azimuth",
        "40",
        "--elevation",
        "20",
        "--preset",
        "ct-bone",
        "--until-complete",
        "--save-scene",
        s(&scene),
    ]);
    ok(&[
        "render",
        s(&store),
        "-o",
        s(&b),
        "--scene",
        s(&scene),
        "--until-complete",
    ]);
    assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
    let wide = dir.path().join("w.png");
    ok(&[
        "render",
        s(&store),
        "-o",
        s(&wide),
        "--scene",
        s(&scene),
        "--size",
        "20x10",
        "--until-complete",
    ]);
    assert_eq!(image::image_dimensions(&wide).unwrap(), (20, 10));
    std::fs::write(&scene, r#"{"sise": [1, 2]}"#).unwrap();
    fails(
        &["render", s(&store), "-o", s(&png), "--scene", s(&scene)],
        &["view.json", "sise"],
    );
    // Isosurfaces, pre-integration and 2D functions run; their mistakes are clear.
    ok(&[
        "render",
        s(&store),
        "-o",
        s(&png),
        "--size",
        "16x16",
        "--mode",
        "iso",
        "--iso",
        "300",
    ]);
    ok(&[
        "render",
        s(&store),
        "-o",
        s(&png),
        "--size",
        "16x16",
        "--preintegrate",
        "--step",
        "2",
    ]);
    ok(&[
        "render",
        s(&store),
        "-o",
        s(&png),
        "--size",
        "16x16",
        "--preset-2d",
        "ct-bone-surface",
    ]);
    fails(
        &["render", s(&store), "-o", s(&png), "--mode", "iso"],
        &["--iso"],
    );
    fails(
        &["render", s(&store), "-o", s(&png), "--iso", "3"],
        &["--mode iso"],
    );
    fails(
        &["render", s(&store), "-o", s(&png), "--tolerance", "-1"],
        &["tolerance"],
    );
    fails(
        &["render", s(&store), "-o", s(&png), "--cache", "0"],
        &["--cache"],
    );
    fails(
        &["render", s(&store), "-o", s(&png), "--frames", "0"],
        &["--frames"],
    );
    fails(
        &["render", s(&store), "-o", s(&png), "--preset-2d", "bones"],
        &["ct-bone-surface"],
    );
}
