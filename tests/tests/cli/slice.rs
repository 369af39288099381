//! `brickvol slice` beyond axis slices: planes (MPR) in world units, colormaps, isolines, JSON,
//! and its errors. (Axis slices' pixels are checked in `synthetic.rs`.)

use crate::common::*;

/// A u8 store of `f` over `dims` in bricks of 8.
fn store_of(
    dir: &std::path::Path,
    name: &str,
    dims: [usize; 3],
    f: impl FnMut(usize, usize, usize) -> f64,
) -> std::path::PathBuf {
    let vol = Vol::from_fn(Ty::U8, dims, f);
    let input = dir.join(format!("{name}.raw"));
    vol.write_raw(&input);
    let store = dir.join(format!("{name}.bvol"));
    let d = format!("{},{},{}", dims[0], dims[1], dims[2]);
    ok(&[
        "build",
        s(&input),
        "--dims",
        &d,
        "--type",
        "u8",
        "-o",
        s(&store),
        "--brick",
        "8",
    ]);
    store
}

fn json(o: &Out) -> serde_json::Value {
    serde_json::from_str(&o.stdout).unwrap_or_else(|e| panic!("not JSON ({e}):\n{o}"))
}

/// `--plane` through a voxel layer with that axis as its normal writes the same PNG as `--axis`
/// (unit spacing, so the plane's square pixels are the voxels), at level 0 and level 1, whose
/// voxel centres sit at 2i + 0.5 in world units.
#[test]
fn plane_on_an_axis_gives_the_axis_png() {
    let dir = tempfile::tempdir().unwrap();
    let store = store_of(dir.path(), "a", [23, 17, 11], |x, y, z| {
        ((x * 7 + y * 13 + z * 29) % 256) as f64
    });
    for (level, axis, index) in [
        (0, "x", 20),
        (0, "y", 0),
        (0, "z", 10),
        (1, "x", 3),
        (1, "y", 8),
        (1, "z", 5),
    ] {
        let by_axis = dir.path().join(format!("axis-{level}-{axis}.png"));
        let by_plane = dir.path().join(format!("plane-{level}-{axis}.png"));
        let lv = level.to_string();
        ok(&[
            "slice",
            s(&store),
            "--level",
            &lv,
            "--axis",
            axis,
            "--index",
            &index.to_string(),
            "-o",
            s(&by_axis),
        ]);
        let a = ["x", "y", "z"].iter().position(|n| *n == axis).unwrap();
        let w = index as f64 * (1 << level) as f64 + ((1 << level) as f64 - 1.0) / 2.0;
        let mut p = [3.0, 4.0, 5.0, 0.0, 0.0, 0.0];
        p[a] = w;
        // The normal's length and sign do not matter.
        p[3 + a] = -4.0;
        let plane = p.map(|v| v.to_string()).join(",");
        ok(&[
            "slice",
            s(&store),
            "--level",
            &lv,
            "--plane",
            &plane,
            "-o",
            s(&by_plane),
        ]);
        let (ia, ib) = (
            image::open(&by_axis).unwrap().to_luma8(),
            image::open(&by_plane).unwrap().to_luma8(),
        );
        assert_eq!(ia.dimensions(), ib.dimensions(), "level {level} {axis}");
        assert!(ia == ib, "level {level} {axis}: the pixels differ");
        assert_eq!(
            std::fs::read(&by_axis).unwrap(),
            std::fs::read(&by_plane).unwrap()
        );
    }
}

/// An oblique plane at 45° between x and z through the centre of a ramp 10·x: columns run along
/// u = (1, 0, −1)/√2 from the corner (0, y, 19), so pixel column i samples x = i/√2 and shows
/// 10·i/√2 under the window 0..190, whatever the row; 27 × 20 pixels.
#[test]
fn oblique_plane_through_a_ramp_gives_the_analytic_grey_levels() {
    let dir = tempfile::tempdir().unwrap();
    let store = store_of(dir.path(), "ramp", [20, 20, 20], |x, _, _| 10.0 * x as f64);
    let png = dir.path().join("oblique.png");
    let o = ok(&[
        "slice",
        s(&store),
        "--plane",
        "9.5,9.5,9.5,1,0,1",
        "--window",
        "95,190",
        "--json",
        "-o",
        s(&png),
    ]);
    let j = json(&o);
    assert_eq!(
        (j["width"].as_u64(), j["height"].as_u64()),
        (Some(27), Some(20)),
        "{j}"
    );
    let img = image::open(&png).unwrap().to_luma8();
    assert_eq!(img.dimensions(), (27, 20));
    for i in [0u32, 1, 5, 13, 20, 26] {
        let want = 10.0 * f64::from(i) / 2f64.sqrt() / 190.0 * 255.0;
        for r in [0u32, 7, 19] {
            let got = f64::from(img.get_pixel(i, r).0[0]);
            assert!(
                (got - want).abs() <= 0.5 + 1e-6,
                "pixel ({i},{r}): {got} vs {want:.2}"
            );
        }
    }
    let u: Vec<f64> = serde_json::from_value(j["frame"]["u"].clone()).unwrap();
    let h = 0.5f64.sqrt();
    assert!(
        (u[0] - h).abs() < 1e-12 && u[1] == 0.0 && (u[2] + h).abs() < 1e-12,
        "{j}"
    );
    let origin: Vec<f64> = serde_json::from_value(j["frame"]["origin"].clone()).unwrap();
    assert!(
        (0..3).all(|k| (origin[k] - [0.0, 0.0, 19.0][k]).abs() < 1e-9),
        "{j}"
    );
    assert!(j["axis"].is_null() && j["seconds"].as_f64().unwrap() >= 0.0);
}

/// `--iso` draws 1-pixel lines in the line colour on an RGB PNG: on the ramp 10·x the isoline
/// at 100 is the column x = 10, one pixel per row; a second isovalue gets the second colour.
/// JSON reports each isovalue's lines, and an axis slice decodes one layer of bricks.
#[test]
fn iso_draws_lines_in_the_line_colour() {
    let dir = tempfile::tempdir().unwrap();
    let store = store_of(dir.path(), "ramp", [20, 20, 20], |x, _, _| 10.0 * x as f64);
    let png = dir.path().join("iso.png");
    let o = ok(&[
        "slice",
        s(&store),
        "--axis",
        "z",
        "--index",
        "12",
        "--iso",
        "100,155",
        "--json",
        "-o",
        s(&png),
    ]);
    let img = image::open(&png).unwrap();
    assert_eq!(img.color(), image::ColorType::Rgb8);
    let img = img.to_rgb8();
    let yellow: Vec<(u32, u32)> = img
        .enumerate_pixels()
        .filter(|(_, _, p)| p.0 == [255, 255, 0])
        .map(|(x, y, _)| (x, y))
        .collect();
    assert_eq!(yellow.len(), 20, "{yellow:?}");
    assert!(yellow.iter().all(|&(x, _)| x == 10), "{yellow:?}");
    // 155 lies between x = 15 and 16: drawn at the nearer pixel, 16 (15.5 rounds up).
    let cyan = img.pixels().filter(|p| p.0 == [0, 255, 255]).count();
    assert_eq!(cyan, 20);
    // Elsewhere the ramp in grey.
    assert_eq!(img.get_pixel(0, 0).0, [0, 0, 0]);
    assert_eq!(img.get_pixel(19, 3).0, [255, 255, 255]);
    let j = json(&o);
    assert_eq!(j["isolines"][0]["value"], 100.0);
    assert_eq!(j["isolines"][0]["polylines"], 1);
    assert_eq!(j["isolines"][0]["segments"], 19);
    assert_eq!(j["isolines"][0]["color"], serde_json::json!([255, 255, 0]));
    assert_eq!(j["isolines"][1]["color"], serde_json::json!([0, 255, 255]));
    assert_eq!(
        (j["axis"].as_str(), j["index"].as_u64()),
        (Some("z"), Some(12))
    );
    // z = 12 is in brick row 1 of 3 × 3 × 3 bricks.
    assert_eq!(j["bricks_decoded"], 9, "{j}");
    // A colormap: RGB without lines, the ends of hot.
    let hot = dir.path().join("hot.png");
    ok(&["slice", s(&store), "--colormap", "hot", "-o", s(&hot)]);
    let img = image::open(&hot).unwrap().to_rgb8();
    assert_eq!(img.get_pixel(0, 0).0, [0, 0, 0]);
    assert_eq!(img.get_pixel(19, 0).0, [255, 255, 255]);
    assert_eq!(
        img.get_pixel(9, 0).0[2],
        0,
        "hot is red to yellow in the middle"
    );
}

/// What is wrong, where, and what to do: a zero normal, a plane beside the volume, --plane with
/// --axis or --index, malformed numbers; hyphenated values are numbers, not flags.
#[test]
fn slice_errors_say_what_to_do() {
    let dir = tempfile::tempdir().unwrap();
    let store = small_store(dir.path(), "s.bvol");
    let png = dir.path().join("o.png");
    let o = s(&png);
    let st = s(&store);
    fails(
        &["slice", st, "--plane", "5,5,5,0,0,0", "-o", o],
        &["normal (0,0,0)", "not all zero"],
    );
    fails(
        &["slice", st, "--plane", "5,5,40,0,0,1", "-o", o],
        &[
            "misses the volume",
            "(0,0,0) to (19,19,19)",
            "choose a point inside",
        ],
    );
    fails(
        &[
            "slice",
            st,
            "--plane",
            "5,5,5,0,0,1",
            "--axis",
            "x",
            "-o",
            o,
        ],
        &["--plane", "cannot be used with", "--axis"],
    );
    fails(
        &[
            "slice",
            st,
            "--index",
            "3",
            "--plane",
            "5,5,5,0,0,1",
            "-o",
            o,
        ],
        &["cannot be used with"],
    );
    fails(
        &["slice", st, "--plane", "1,2,3", "-o", o],
        &["PX,PY,PZ,NX,NY,NZ"],
    );
    fails(
        &["slice", st, "--plane", "1,2,3,0,0,nan", "-o", o],
        &["PX,PY,PZ,NX,NY,NZ"],
    );
    fails(
        &["slice", st, "--iso", "abc", "-o", o],
        &["not a finite number"],
    );
    fails(
        &["slice", st, "--iso", "1e40", "-o", o],
        &["--iso 1e40", "within"],
    );
    fails(&["slice", st, "--colormap", "jet", "-o", o], &["viridis"]);
    fails(
        &["slice", st, "--axis", "y", "--index", "20", "-o", o],
        &["--index 20", "0..20"],
    );
    fails(
        &[
            "slice",
            st,
            "--level",
            "1",
            "--plane",
            "19,19,19,1,1,1",
            "-o",
            o,
        ],
        &["misses the volume", "level 1"],
    );
    assert!(!png.exists());
    assert_no_leftovers(dir.path());
    // Negative numbers after --plane, --window and --iso are values.
    ok(&[
        "slice",
        st,
        "--plane",
        "-1,5,5,1,1,0",
        "--window",
        "-100,500",
        "--iso",
        "-3,50",
        "-o",
        o,
    ]);
    assert!(png.exists());
}
