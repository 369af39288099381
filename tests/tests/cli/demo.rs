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
    // The bone surface: an edge-manifold, consistently wound mesh, open only where the bones
    // leave the phantom's box (both ends of a boundary edge on one face of the mesh's box).
    let mut f = std::io::BufReader::new(std::fs::File::open(out.join("bone.ply")).unwrap());
    let m = brickvol_iso::read_mesh(&mut f, brickvol_iso::MeshFormat::PlyBinary).unwrap();
    assert!(m.triangles.len() > 1000, "{} triangles", m.triangles.len());
    let t = m.topology();
    assert_eq!(
        (t.non_manifold_edges, t.misoriented_edges, t.degenerate),
        (0, 0, 0),
        "{t:?}"
    );
    let (lo, hi) = m
        .positions
        .iter()
        .fold(([f32::MAX; 3], [f32::MIN; 3]), |(l, h), p| {
            (
                std::array::from_fn(|a| l[a].min(p[a])),
                std::array::from_fn(|a| h[a].max(p[a])),
            )
        });
    let mut uses = std::collections::HashMap::new();
    for tri in &m.triangles {
        for k in 0..3 {
            let (a, b) = (tri[k], tri[(k + 1) % 3]);
            *uses.entry((a.min(b), a.max(b))).or_insert(0) += 1;
        }
    }
    for ((a, b), n) in uses {
        if n == 1 {
            let (p, q) = (m.positions[a as usize], m.positions[b as usize]);
            let on_box = (0..3)
                .any(|x| (p[x] == lo[x] && q[x] == lo[x]) || (p[x] == hi[x] && q[x] == hi[x]));
            assert!(on_box, "an open edge inside the box: {p:?} {q:?}");
        }
    }
    assert!(o.stdout.contains("bone.ply"), "{o}");
}
