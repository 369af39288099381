//! `brickvol demo` end to end on a small phantom.

use crate::common::*;
use image::GenericImageView;

#[test]
fn demo_runs_end_to_end() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demo");
    let o = ok(&["demo", "--out", s(&out), "--dims", "64,64,80"]);
    assert!(o.stdout.contains("0 problem(s)"), "{o}");
    assert!(out.join("ct-phantom.nrrd").is_file());
    let j = info_json(&out.join("ct-phantom.bvol"));
    assert_eq!(j["dims"], serde_json::json!([64, 64, 80]));
    assert_eq!(j["type"], "i16");
    for (name, size) in [("slice-z.png", (64, 64)), ("slice-y.png", (64, 80))] {
        let img = image::open(out.join(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(img.dimensions(), size, "{name}");
        // A CT phantom slice under a soft-tissue window is not one flat grey.
        let l = img.to_luma8();
        let first = l.get_pixel(0, 0).0[0];
        assert!(l.pixels().any(|p| p.0[0] != first), "{name} is flat");
    }
    // The bone rendering: the image size, background corners, bone in it.
    let r = image::open(out.join("render-bone.png")).unwrap().to_rgb8();
    assert_eq!(r.dimensions(), (256, 256));
    assert_eq!(r.get_pixel(0, 0).0, [0, 0, 0]);
    assert!(
        r.pixels().filter(|p| p.0[0] > 100).count() > 50,
        "no bone in the rendering"
    );
    let coarse: Vec<_> = std::fs::read_dir(&out)
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with("slice-y-level"))
        .collect();
    assert_eq!(coarse.len(), 1, "{coarse:?}");
    // The bone surface: a closed mesh in the phantom's world box (mm).
    let mut f = std::io::BufReader::new(std::fs::File::open(out.join("bone.ply")).unwrap());
    let m = brickvol_iso::read_mesh(&mut f, brickvol_iso::MeshFormat::PlyBinary).unwrap();
    assert!(m.triangles.len() > 1000, "{} triangles", m.triangles.len());
    assert!(m.topology().is_closed_manifold());
    assert!(o.stdout.contains("closed, Euler characteristic"), "{o}");
}
