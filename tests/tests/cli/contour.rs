//! `brickvol contour`: isolines of axis slices in world units — the sphere's circle, anisotropic
//! spacing and an origin, levels, the JSON and SVG outputs, `--json` stats, and every refusal.

use std::path::{Path, PathBuf};

use crate::common::*;
use brickvol_synthetic::Sphere;

fn json_of(text: &str, what: &str) -> serde_json::Value {
    serde_json::from_str(text).unwrap_or_else(|e| panic!("{what} is not JSON ({e}):\n{text}"))
}

fn read_json(path: &Path) -> serde_json::Value {
    json_of(
        &std::fs::read_to_string(path).unwrap(),
        &path.display().to_string(),
    )
}

/// The `sphere` dataset at 49³ in bricks of 16 (4 × 4 × 4 bricks at level 0): centre (24, 24, 24)
/// and radius 0.35 · 48 = 16.8 in world units (unit spacing, origin 0).
fn sphere_store(dir: &Path) -> PathBuf {
    let store = dir.join("sphere.bvol");
    ok(&[
        "build",
        "synthetic:sphere",
        "--dims",
        "49,49,49",
        "--brick",
        "16",
        "-o",
        s(&store),
    ]);
    store
}

/// Every polyline of an isoline entry of the JSON file, as (closed, length, points).
fn polylines(iso: &serde_json::Value) -> Vec<(bool, f64, Vec<[f64; 2]>)> {
    iso["polylines"]
        .as_array()
        .unwrap()
        .iter()
        .map(|l| {
            let points: Vec<[f64; 2]> = serde_json::from_value(l["points"].clone()).unwrap();
            (
                l["closed"].as_bool().unwrap(),
                l["length"].as_f64().unwrap(),
                points,
            )
        })
        .collect()
}

/// Distances of `points` from `c`: (smallest, largest).
fn radii(points: &[[f64; 2]], c: [f64; 2]) -> (f64, f64) {
    points
        .iter()
        .map(|p| (p[0] - c[0]).hypot(p[1] - c[1]))
        .fold((f64::INFINITY, 0.0), |(a, b), r| (a.min(r), b.max(r)))
}

/// The slice through the sphere's centre at iso 0 is one closed polyline of length 2πR, its points
/// on the circle. Tolerances: a crossing is the linear interpolation of the distance along a unit
/// cell edge, off the circle by at most the sagitta h²/(8R) = 0.0074 for h = 1; the polygon of
/// chords (at most √2 long) inscribed in the circle is short by at most s²/(24R²) = 3·10⁻⁴ of its
/// length. So 0.01 on each point's radius and 10⁻³ relative on the length, which leaves room for
/// the f32 values (measured: 2.2·10⁻⁴ short). The `--json` stats agree with the file, and only
/// one layer of bricks is read.
#[test]
fn sphere_centre_slice_is_one_circle_of_length_two_pi_r() {
    let dir = tempfile::tempdir().unwrap();
    let store = sphere_store(dir.path());
    let sphere = Sphere::for_dims([49, 49, 49]);
    assert_eq!(sphere.centre, [24.0; 3]);
    let out = dir.path().join("c.json");
    let o = ok(&["contour", s(&store), "--iso", "0", "-o", s(&out), "--json"]);
    assert!(o.stderr.is_empty(), "--json says nothing else:\n{o}");
    let stats = json_of(&o.stdout, "--json");
    let j = read_json(&out);
    // The default slice: z, the middle index of level 0.
    assert_eq!(j["axis"], "z");
    assert_eq!(j["index"], 24);
    assert_eq!(j["level"], 0);
    assert_eq!(j["units"], "world");
    assert_eq!(j["point_axes"], serde_json::json!(["x", "y"]));
    assert_eq!(j["position"], 24.0);
    let isos = j["isolines"].as_array().unwrap();
    assert_eq!(isos.len(), 1);
    assert_eq!(isos[0]["iso"], 0.0);
    let lines = polylines(&isos[0]);
    assert_eq!(lines.len(), 1, "{j}");
    let (closed, length, points) = &lines[0];
    assert!(closed);
    assert_ne!(
        points.first(),
        points.last(),
        "a closed polyline does not repeat its start"
    );
    let r = sphere.radius;
    let (rmin, rmax) = radii(points, [24.0, 24.0]);
    assert!(
        rmin > r - 0.01 && rmax < r + 0.01,
        "radii {rmin}..{rmax} vs {r}"
    );
    let want = 2.0 * std::f64::consts::PI * r;
    assert!(
        (length - want).abs() / want < 1e-3,
        "length {length} vs 2πR = {want}"
    );
    assert_eq!(isos[0]["length"].as_f64(), Some(*length));
    assert_eq!(isos[0]["segments"].as_u64(), Some(points.len() as u64));
    // The stats: totals, per isovalue, bricks.
    for (key, want) in [("polylines", 1), ("closed", 1), ("open", 0)] {
        assert_eq!(stats[key], want, "{key}: {stats}");
        assert_eq!(stats["isolines"][0][key], want, "{key}: {stats}");
    }
    assert_eq!(stats["segments"].as_u64(), Some(points.len() as u64));
    assert_eq!(stats["isolines"][0]["length"].as_f64(), Some(*length));
    assert!(stats["seconds"].as_f64().unwrap() >= 0.0, "{stats}");
    let bricks = stats["bricks_read"].as_u64().unwrap();
    assert!(
        (1..=16).contains(&bricks),
        "the plane crosses one layer of 4 × 4 bricks (of 64); read {bricks}"
    );

    // Along x, the points are (y, z): the same circle.
    let out_x = dir.path().join("x.json");
    ok(&[
        "contour",
        s(&store),
        "--iso",
        "0",
        "--axis",
        "x",
        "-o",
        s(&out_x),
    ]);
    let j = read_json(&out_x);
    assert_eq!(j["point_axes"], serde_json::json!(["y", "z"]));
    let lines = polylines(&j["isolines"][0]);
    assert_eq!(lines.len(), 1);
    let (rmin, rmax) = radii(&lines[0].2, [24.0, 24.0]);
    assert!(
        rmin > r - 0.01 && rmax < r + 0.01,
        "x: radii {rmin}..{rmax} vs {r}"
    );

    // Level 1 (25³, voxel i at world 2i + 0.5): its middle layer, 12, lies at z = 24.5, where the
    // sphere's section has radius √(R² − 0.25); the points are still in world units around
    // (24, 24). The box filter and the 2-unit cells move them by less than 0.1.
    let out_1 = dir.path().join("l1.json");
    ok(&[
        "contour",
        s(&store),
        "--iso",
        "0",
        "--level",
        "1",
        "-o",
        s(&out_1),
    ]);
    let j = read_json(&out_1);
    assert_eq!(
        (j["index"].as_u64(), j["position"].as_f64()),
        (Some(12), Some(24.5))
    );
    let lines = polylines(&j["isolines"][0]);
    assert_eq!(lines.len(), 1);
    assert!(lines[0].0);
    let r1 = (r * r - 0.25).sqrt();
    let (rmin, rmax) = radii(&lines[0].2, [24.0, 24.0]);
    assert!(
        rmin > r1 - 0.1 && rmax < r1 + 0.1,
        "level 1: radii {rmin}..{rmax} vs {r1}"
    );
}

/// World units with anisotropic spacing and an origin: a sphere of radius 7 world units, sampled
/// as f32 on 61 × 21 × 9 voxels of 0.5 × 1.5 × 2, is a circle in world units (an ellipse in
/// voxels) in z- and y-slices. Tolerances as for the unit sphere, from the slice's cells: with h
/// the longer cell edge and s the cell diagonal, each point is off the circle by at most the
/// sagitta h²/(8r) (0.040 for the z-slice, 0.071 for the y-slice), and the length is short by at
/// most that over r plus s²/(24r²) for the chords (0.8 % and 1.4 %); 10⁻³ more for f32 rounding
/// (measured: 0.032 and 0.043 on the radius, 0.15 % and 0.25 % on the length). Were the spacing
/// ignored, the radius would be off by whole voxels. The same voxels with an origin shift every
/// point by the origin and nothing else.
#[test]
fn points_are_in_world_units_with_spacing_and_origin() {
    let dir = tempfile::tempdir().unwrap();
    let (dims, spacing) = ([61, 21, 9], [0.5, 1.5, 2.0]);
    let (c, r) = ([15.0, 15.0, 8.0], 7.0);
    let vol = Vol::from_fn(Ty::F32, dims, |x, y, z| {
        let p = [
            x as f64 * spacing[0],
            y as f64 * spacing[1],
            z as f64 * spacing[2],
        ];
        (0..3).map(|k| (p[k] - c[k]).powi(2)).sum::<f64>().sqrt() - r
    });
    let raw = dir.path().join("aniso.raw");
    vol.write_raw(&raw);
    let store = dir.path().join("aniso.bvol");
    ok(&[
        "build",
        s(&raw),
        "--dims",
        "61,21,9",
        "--type",
        "f32",
        "--spacing",
        "0.5,1.5,2",
        "--brick",
        "8",
        "-o",
        s(&store),
    ]);
    let contour = |store: &Path, axis: &str, index: &str, name: &str| {
        let out = dir.path().join(name);
        ok(&[
            "contour",
            s(store),
            "--iso",
            "0",
            "--axis",
            axis,
            "--index",
            index,
            "-o",
            s(&out),
        ]);
        read_json(&out)
    };
    let want = 2.0 * std::f64::consts::PI * r;
    // z = 4 is world z 8, through the centre; y = 10 is world y 15.
    for (axis, index, centre, pixel) in [
        ("z", "4", [c[0], c[1]], [0.5f64, 1.5]),
        ("y", "10", [c[0], c[2]], [0.5, 2.0]),
    ] {
        let j = contour(&store, axis, index, &format!("{axis}.json"));
        assert_eq!(j["spacing"], serde_json::json!(pixel), "{axis}");
        let lines = polylines(&j["isolines"][0]);
        assert_eq!(lines.len(), 1, "{axis}: {j}");
        let (closed, length, points) = &lines[0];
        assert!(closed, "{axis}");
        let (h, diagonal) = (pixel[0].max(pixel[1]), pixel[0].hypot(pixel[1]));
        let sagitta = h * h / (8.0 * r);
        let (rmin, rmax) = radii(points, centre);
        let tol = sagitta + 1e-3;
        assert!(
            rmin > r - tol && rmax < r + tol,
            "{axis}: radii {rmin}..{rmax} ± {tol}"
        );
        let tol = sagitta / r + diagonal * diagonal / (24.0 * r * r) + 1e-3;
        assert!(
            (length - want).abs() / want < tol,
            "{axis}: length {length} vs {want} within {tol}"
        );
    }
    let j = contour(&store, "z", "4", "z.json");
    assert_eq!(j["extent"], serde_json::json!([[0.0, 0.0], [30.0, 30.0]]));
    assert_eq!(j["position"], 8.0);

    // The same voxels through a sidecar with an origin.
    let raw2 = dir.path().join("moved.raw");
    vol.write_raw(&raw2);
    std::fs::write(
        dir.path().join("moved.raw.json"),
        r#"{"dims":[61,21,9],"type":"f32","spacing":[0.5,1.5,2],"origin":[-10,100,3]}"#,
    )
    .unwrap();
    let moved = dir.path().join("moved.bvol");
    ok(&["build", s(&raw2), "--brick", "8", "-o", s(&moved)]);
    let m = contour(&moved, "z", "4", "moved.json");
    assert_eq!(m["position"], 11.0);
    assert_eq!(
        m["extent"],
        serde_json::json!([[-10.0, 100.0], [20.0, 130.0]])
    );
    let (a, b) = (polylines(&j["isolines"][0]), polylines(&m["isolines"][0]));
    assert_eq!(a[0].2.len(), b[0].2.len());
    for (p, q) in a[0].2.iter().zip(&b[0].2) {
        assert!(
            (q[0] - p[0] + 10.0).abs() < 2e-4 && (q[1] - p[1] - 100.0).abs() < 2e-4,
            "{p:?} moved to {q:?}"
        );
    }
    assert!((a[0].1 - b[0].1).abs() < 1e-3);
}

/// The tags of `xml` balance (a minimal well-formedness check: no comments or CDATA are written),
/// and the root is `svg`. Returns the names of the elements opened.
fn check_tags(xml: &str) -> Vec<String> {
    let mut open: Vec<String> = Vec::new();
    let mut seen = Vec::new();
    let mut rest = xml;
    while let Some(i) = rest.find('<') {
        let j = rest[i..].find('>').expect("an unclosed tag") + i;
        let tag = &rest[i + 1..j];
        rest = &rest[j + 1..];
        if let Some(name) = tag.strip_prefix('/') {
            assert_eq!(
                open.pop().as_deref(),
                Some(name),
                "</{name}> closes the wrong element"
            );
        } else {
            let name = tag.split_whitespace().next().unwrap().trim_end_matches('/');
            if open.is_empty() {
                assert!(seen.is_empty(), "one root element");
                assert_eq!(name, "svg", "the root is svg");
            }
            seen.push(name.to_string());
            if !tag.ends_with('/') {
                open.push(name.to_string());
            }
        }
    }
    assert!(open.is_empty(), "unclosed {open:?}");
    seen
}

/// The value of attribute `name` of the first element whose text starts with `start`.
fn attr<'a>(svg: &'a str, start: &str, name: &str) -> &'a str {
    let i = svg.find(start).unwrap_or_else(|| panic!("no {start}"));
    let tag = &svg[i..i + svg[i..].find('>').unwrap()];
    let key = format!(" {name}=\"");
    let k = tag
        .find(&key)
        .unwrap_or_else(|| panic!("{start} has no {name}"))
        + key.len();
    &tag[k..k + tag[k..].find('"').unwrap()]
}

/// The SVG is well formed, its viewBox is the slice's voxel squares in world units (plus the
/// legend below), each isovalue is a group of paths in its own colour with a legend entry, every
/// path point lies in the slice, and `--background` embeds the slice as a PNG.
#[test]
fn svg_draws_each_isovalue_in_its_colour_in_world_units() {
    let dir = tempfile::tempdir().unwrap();
    let store = sphere_store(dir.path());
    let svg_path = dir.path().join("c.svg");
    let o = ok(&["contour", s(&store), "--iso", "-5,0,5", "-o", s(&svg_path)]);
    assert!(o.stderr.contains("wrote"), "{o}");
    let svg = std::fs::read_to_string(&svg_path).unwrap();
    assert!(
        svg.starts_with("<svg xmlns=\"http://www.w3.org/2000/svg\""),
        "{svg}"
    );
    assert!(svg.trim_end().ends_with("</svg>"));
    let elements = check_tags(&svg);
    assert_eq!(elements.iter().filter(|e| *e == "path").count(), 3);
    assert!(elements.iter().any(|e| e == "text"));
    let vb: Vec<f64> = attr(&svg, "<svg", "viewBox")
        .split(' ')
        .map(|v| v.parse().unwrap())
        .collect();
    // From half a voxel before the first voxel centre; 49 voxels wide, taller for the legend.
    assert_eq!(&vb[..3], &[-0.5, -0.5, 49.0]);
    assert!(vb[3] > 49.0);
    let mut colours = Vec::new();
    for (k, iso) in ["-5", "0", "5"].iter().enumerate() {
        let g = format!("<g class=\"isoline\" data-iso=\"{iso}\"");
        colours.push(attr(&svg, &g, "stroke").to_string());
        assert!(
            svg.contains(&format!("iso {iso}: 1 polyline(s), 1 closed")),
            "legend {k}"
        );
    }
    colours.sort();
    colours.dedup();
    assert_eq!(colours.len(), 3, "one colour per isovalue: {colours:?}");
    // Every path is closed (Z) and lies inside the slice's squares.
    for d in svg.split("<path d=\"").skip(1) {
        let d = &d[..d.find('"').unwrap()];
        assert!(d.starts_with('M') && d.ends_with('Z'), "{d}");
        let nums: Vec<f64> = d
            .split([' ', 'M', 'L', 'Z'])
            .filter(|t| !t.is_empty())
            .map(|t| t.parse().unwrap())
            .collect();
        assert!(nums.len() > 10 && nums.len().is_multiple_of(2));
        assert!(nums.iter().all(|v| (-0.5..=48.5).contains(v)), "{d}");
    }
    assert!(!svg.contains("<image"));

    let bg = dir.path().join("bg.svg");
    ok(&[
        "contour",
        s(&store),
        "--iso",
        "0",
        "--background",
        "-o",
        s(&bg),
    ]);
    let svg = std::fs::read_to_string(&bg).unwrap();
    check_tags(&svg);
    // The base64 of a PNG starts with that of its signature, \x89PNG\r\n\x1a\n.
    assert!(attr(&svg, "<image", "href").starts_with("data:image/png;base64,iVBORw0KGgo"));
    assert_eq!(attr(&svg, "<image", "width"), "49");
}

/// Every refusal is one `error:` line naming the flag and what would be accepted, with exit 2;
/// none leaves a file behind or changes the one at -o.
#[test]
fn contour_errors_name_the_flag_and_the_valid_range() {
    let dir = tempfile::tempdir().unwrap();
    let store = small_store(dir.path(), "s.bvol"); // 20³, three levels
    let st = s(&store);
    let out = dir.path().join("o.svg");
    std::fs::write(&out, b"mine").unwrap();
    let o = s(&out);
    fails(
        &["contour", st, "--iso", "50", "--index", "20", "-o", o],
        &["--index 20", "0..20", "along z", "0..=19"],
    );
    fails(
        &[
            "contour", st, "--iso", "50", "--axis", "y", "--level", "1", "--index", "10", "-o", o,
        ],
        &["--index 10", "along y of level 1", "0..=9"],
    );
    fails(
        &["contour", st, "--iso", "50", "--axis", "w", "-o", o],
        &["--axis", "possible values: x, y, z"],
    );
    fails(
        &["contour", st, "--iso", "50", "--level", "3", "-o", o],
        &["--level 3", "levels 0..=2"],
    );
    fails(&["contour", st, "-o", o], &["--iso", "required"]);
    fails(
        &["contour", st, "-o", o, "--iso"],
        &["--iso", "a value is required"],
    );
    for bad in ["nan", "0,nan", "inf", "x"] {
        fails(
            &["contour", st, "--iso", bad, "-o", o],
            &["--iso", "not a finite number", "--iso 0"],
        );
    }
    fails(
        &["contour", st, "--iso", "1e40", "-o", o],
        &["--iso", "within ±3.4e38"],
    );
    fails(
        &[
            "contour",
            st,
            "--iso",
            "50",
            "-o",
            s(&dir.path().join("o.png")),
        ],
        &["o.png", ".svg", ".json"],
    );
    fails(
        &[
            "contour",
            st,
            "--iso",
            "50",
            "--background",
            "-o",
            s(&dir.path().join("o.json")),
        ],
        &["--background", "name it .svg"],
    );
    fails(
        &["contour", st, "--iso", "50", "-o", s(&store.join("o.svg"))],
        &["inside the store"],
    );
    fails(
        &[
            "contour",
            s(&dir.path().join("none.bvol")),
            "--iso",
            "50",
            "-o",
            o,
        ],
        &["cannot open", "none.bvol"],
    );
    assert_file(&out, b"mine");
    assert!(!dir.path().join("o.json").exists() && !dir.path().join("o.png").exists());
    assert_eq!(store_files(), names_in(&store));
    assert_no_leftovers(dir.path());
    // Negative isovalues are values, not flags; an existing output is replaced on success.
    ok(&["contour", st, "--iso", "-3,50", "-o", o]);
    assert!(std::fs::read_to_string(&out).unwrap().starts_with("<svg"));
    assert_no_leftovers(dir.path());
}
