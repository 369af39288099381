//! `brickvol histogram`: the volume's histogram from the brick histograms, as SVG, PNG and JSON;
//! with `--2d` a level's value × gradient-magnitude histogram as a PNG heat map and JSON.

use crate::common::*;

#[test]
fn histogram_plots_every_voxel_once() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("s.bvol");
    ok(&[
        "build",
        "synthetic:ramp:u16",
        "--dims",
        "20,18,17",
        "--brick",
        "8",
        "-o",
        s(&store),
    ]);
    let svg = dir.path().join("h.svg");
    let o = ok(&[
        "histogram",
        s(&store),
        "-o",
        s(&svg),
        "--preset",
        "grey",
        "--json",
    ]);
    let j: serde_json::Value = serde_json::from_str(&o.stdout).unwrap();
    let bins = j["bins"].as_array().unwrap();
    assert_eq!(bins.len(), 64);
    // Every level-0 voxel once (the bins are f32 sums: within a voxel of the count).
    let voxels = j["voxels"].as_f64().unwrap();
    assert!((voxels - 20.0 * 18.0 * 17.0).abs() < 1.0, "{voxels}");
    let text = std::fs::read_to_string(&svg).unwrap();
    assert!(text.starts_with("<svg") && text.ends_with("</svg>"));
    assert_eq!(
        text.matches("fill=\"#4a78b0\"").count(),
        64,
        "one bar a bin"
    );
    assert!(
        text.contains("<polyline"),
        "the transfer function's opacity"
    );
    fails(
        &["histogram", s(&store), "-o", s(&dir.path().join("h.jpg"))],
        &[".svg or .png"],
    );
    fails(
        &["histogram", s(&store), "-o", s(&svg), "--preset", "bone"],
        &["ct-bone"],
    );
}

/// The colours of the plots, as `crate::plot` in the CLI draws them.
const BAR: [u8; 3] = [74, 120, 176];
const TF_LINE: [u8; 3] = [224, 112, 32];

fn ramp_store(dir: &std::path::Path) -> std::path::PathBuf {
    let store = dir.join("ramp.bvol");
    ok(&[
        "build",
        "synthetic:ramp:u16",
        "--dims",
        "32,24,16",
        "--brick",
        "8",
        "-o",
        s(&store),
    ]);
    store
}

fn has(img: &image::RgbImage, c: [u8; 3]) -> usize {
    img.pixels().filter(|p| p.0 == c).count()
}

#[test]
fn histogram_png_draws_bars_and_the_transfer_function() {
    let dir = tempfile::tempdir().unwrap();
    let store = ramp_store(dir.path());
    let png = dir.path().join("h.png");
    ok(&["histogram", s(&store), "-o", s(&png), "--preset", "grey"]);
    let img = image::open(&png).unwrap().to_rgb8();
    assert_eq!(img.dimensions(), (820, 380));
    assert!(has(&img, BAR) > 10_000, "the bars");
    assert!(has(&img, TF_LINE) > 500, "the opacity line");
    // The colour strip under the plot runs from black to white (the grey preset).
    let strip = |x: u32| img.get_pixel(x, 20 + 300 + 5).0;
    assert!(
        strip(72)[0] < 10 && strip(767)[0] > 245,
        "{:?} {:?}",
        strip(72),
        strip(767)
    );
}

#[test]
fn histogram_2d_counts_every_voxel_of_a_level_once() {
    let dir = tempfile::tempdir().unwrap();
    let store = ramp_store(dir.path());
    let tf2d = dir.path().join("tf2d.json");
    std::fs::write(
        &tf2d,
        r#"{"kind": "2d", "widgets": [
            {"type": "box", "value": [20, 60], "gradient": [1, 3], "falloff": [5, 0.5], "rgba": [1, 0, 0, 0.5]},
            {"type": "triangle", "value": 80, "width": 40, "gradient": [0.5, 3.5], "rgba": [0, 1, 0, 0.5]}]}"#,
    )
    .unwrap();
    let png = dir.path().join("h2.png");
    for level in ["0", "1"] {
        let o = ok(&[
            "histogram",
            s(&store),
            "-o",
            s(&png),
            "--2d",
            "--level",
            level,
            "--bins",
            "64x32",
            "--tf2d",
            s(&tf2d),
            "--preset",
            "grey",
            "--json",
        ]);
        let j: serde_json::Value = serde_json::from_str(&o.stdout).unwrap();
        let voxels = (32 * 24 * 16) >> (3 * level.parse::<u32>().unwrap());
        assert_eq!(j["voxels"], voxels, "{level}");
        assert_eq!(j["bins"], serde_json::json!([64, 32]));
        let rows = j["counts"].as_array().unwrap();
        assert_eq!(rows.len(), 32);
        // The ramp's gradient is √14 everywhere (one-sided at the border): all in one row, the
        // top one, since the axis ends at the largest gradient.
        let sums: Vec<u64> = rows
            .iter()
            .map(|r| {
                r.as_array()
                    .unwrap()
                    .iter()
                    .map(|c| c.as_u64().unwrap())
                    .sum()
            })
            .collect();
        assert_eq!(sums[31], voxels, "{sums:?}");
        let g = j["gradient_range"][1].as_f64().unwrap();
        assert!((g - 14f64.sqrt()).abs() < 1e-5, "{g}");
        let img = image::open(&png).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), (960, 470));
        let heat = img
            .pixels()
            .filter(|p| p.0[0] < 120 && p.0[2] > 60 && p.0[1] > 0)
            .count();
        assert!(heat > 1000, "heat-map pixels: {heat}");
        assert!(has(&img, [255, 0, 0]) > 100, "the box's outline");
        assert!(has(&img, [0, 255, 0]) > 100, "the triangle's outline");
        assert!(has(&img, TF_LINE) > 500, "the 1D opacity line");
    }
    // The default level of a small store is 0, and a preset outlines itself.
    let o = ok(&[
        "histogram",
        s(&store),
        "-o",
        s(&png),
        "--2d",
        "--preset-2d",
        "ct-bone-surface",
        "--json",
    ]);
    let j: serde_json::Value = serde_json::from_str(&o.stdout).unwrap();
    assert_eq!(j["level"], 0);
    assert_eq!(j["bins"], serde_json::json!([256, 128]));
}

#[test]
fn histogram_2d_errors_say_what_to_do() {
    let dir = tempfile::tempdir().unwrap();
    let store = ramp_store(dir.path());
    let png = dir.path().join("h.png");
    let h = |extra: &[&str], hints: &[&str]| {
        let mut args = vec!["histogram", s(&store), "-o", s(&png)];
        args.extend_from_slice(extra);
        fails(&args, hints);
    };
    let svg = dir.path().join("h.svg");
    fails(
        &["histogram", s(&store), "-o", s(&svg), "--2d"],
        &["h.svg", "heat map", ".png"],
    );
    h(&["--tf2d", "x.json"], &["--tf2d", "add --2d"]);
    h(&["--level", "1"], &["--level", "add --2d"]);
    h(&["--2d", "--level", "9"], &["level 9", "levels 0..=2"]);
    h(&["--2d", "--bins", "0x5"], &["VxG"]);
    h(
        &["--2d", "--preset-2d", "bone"],
        &["ct-bone-surface", "ct-skin-bone"],
    );
    h(&["--2d", "--gmax=0"], &["gradient maximum 0", "positive"]);
    h(
        &["--2d", "--tf2d", s(&dir.path().join("missing.json"))],
        &["cannot read the 2D transfer function", "missing.json"],
    );
    let bad = dir.path().join("bad.json");
    std::fs::write(
        &bad,
        r#"{"kind": "2d", "widgets": [{"type": "triangle", "value": 0, "width": -1, "gradient": [0, 1], "rgba": [1, 1, 1, 1]}]}"#,
    )
    .unwrap();
    h(
        &["--2d", "--tf2d", s(&bad)],
        &["bad.json", "widget 0 (triangle)", "width -1"],
    );
    let one_d = dir.path().join("tf.json");
    std::fs::write(&one_d, r#"{"points": [[0, 0, 0, 0, 0], [10, 1, 1, 1, 1]]}"#).unwrap();
    h(
        &["--2d", "--tf2d", s(&one_d)],
        &["tf.json", "1D transfer function", "--tf"],
    );
    h(
        &["--2d", "--tf2d", s(&bad), "--preset-2d", "ct-bone-surface"],
        &["cannot be used with"],
    );
    assert!(!png.exists(), "no plot from a failed run");
}
