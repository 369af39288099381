//! `brickvol histogram`: the volume's histogram from the brick histograms, as SVG and JSON.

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
        &["histogram", s(&store), "-o", s(&dir.path().join("h.png"))],
        &[".svg"],
    );
    fails(
        &["histogram", s(&store), "-o", s(&svg), "--preset", "bone"],
        &["ct-bone"],
    );
}
