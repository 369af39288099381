//! `brickvol gen`, synthetic inputs and `brickvol slice`.

use crate::common::*;
use image::GenericImageView;

#[test]
fn gen_lists_datasets() {
    let o = ok(&["gen", "--list"]);
    let names: Vec<&str> = o
        .stdout
        .lines()
        .filter_map(|l| l.split_whitespace().next())
        .collect();
    for n in ["ct-phantom", "sphere"] {
        assert!(names.contains(&n), "gen --list lacks {n}:\n{o}");
    }
    assert_eq!(names.len(), brickvol_synthetic::names().len(), "{o}");
}

#[test]
fn gen_then_build() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("x.nrrd");
    ok(&["gen", "sphere", "--dims", "16,16,16", "-o", s(&file)]);
    // The file holds what the library generates.
    let (info, bytes) = read_volume(&file);
    assert_eq!(info.grid.dims, [16, 16, 16]);
    let mut r = brickvol_synthetic::dataset("sphere", Some([16, 16, 16]), 0).unwrap();
    let want = brickvol_volume::read_all(r.as_mut()).unwrap();
    assert_eq!(bytes, want, "gen output differs from the library's dataset");

    let store = dir.path().join("x.bvol");
    ok(&["build", s(&file), "-o", s(&store), "--brick", "8"]);
    let j = info_json(&store);
    assert_eq!(j["dims"], serde_json::json!([16, 16, 16]));
    assert_eq!(j["type"], "f32");
    assert_eq!(j["levels"], 2);
    // A signed distance: negative inside, positive in the corners.
    let [lo, hi] = [
        j["value_range"][0].as_f64().unwrap(),
        j["value_range"][1].as_f64().unwrap(),
    ];
    assert!(lo < 0.0 && hi > 0.0, "{j}");
    let out = dir.path().join("x.raw");
    ok(&["extract", s(&store), "-o", s(&out)]);
    assert_eq!(std::fs::read(&out).unwrap(), want);
}

#[test]
fn build_from_synthetic() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("s.bvol");
    ok(&[
        "build",
        "synthetic:sphere",
        "--dims",
        "20,20,20",
        "-o",
        s(&store),
    ]);
    let j = info_json(&store);
    assert_eq!(j["dims"], serde_json::json!([20, 20, 20]));
    assert_eq!(j["type"], "f32");
    assert_eq!(j["levels"], 1, "20³ fits one 64³ brick");
    assert_eq!(run(&["verify", s(&store)]).code, Some(0));
    let out = dir.path().join("s.raw");
    ok(&["extract", s(&store), "-o", s(&out)]);
    let mut r = brickvol_synthetic::dataset("sphere", Some([20, 20, 20]), 0).unwrap();
    assert_eq!(
        std::fs::read(&out).unwrap(),
        brickvol_volume::read_all(r.as_mut()).unwrap()
    );
}

/// Slices have the right size for each axis and, with a window mapping values 0..255 onto
/// themselves, the voxel values as pixels, in anatomical order: an unoriented store is taken as
/// LPS (columns along +x or +y, rows from the top down along −z for coronal and sagittal slices:
/// z up, as `render` shows it), one built `--orientation LPI` (z towards the feet) has its rows
/// along +z, and `RAS` (x to the patient's right, y to the front) reverses the columns too.
#[test]
fn slice_png_size_and_pixels() {
    let dir = tempfile::tempdir().unwrap();
    let dims = [23, 17, 11];
    let vol = Vol::from_fn(Ty::U8, dims, |x, y, z| {
        ((x * 7 + y * 13 + z * 29) % 256) as f64
    });
    let input = dir.path().join("in.raw");
    vol.write_raw(&input);
    let store = dir.path().join("s.bvol");
    for orientation in [None, Some("LPI"), Some("RAS")] {
        let mut args = vec![
            "build",
            s(&input),
            "--dims",
            "23,17,11",
            "--type",
            "u8",
            "-o",
            s(&store),
            "--brick",
            "8",
            "--force",
        ];
        if let Some(o) = orientation {
            args.extend(["--orientation", o]);
        }
        ok(&args);
        let info = ok(&["info", s(&store)]).stdout;
        match orientation {
            Some(o) => assert!(info.contains(&format!("orientation {o}")), "{info}"),
            None => assert!(info.contains("orientation unknown"), "{info}"),
        }
        let (nx, ny, nz) = (dims[0] - 1, dims[1] - 1, dims[2] - 1);
        for (axis, index, size) in [("z", 4, (23, 17)), ("y", 9, (23, 11)), ("x", 20, (17, 11))] {
            let png = dir.path().join(format!("{axis}.png"));
            ok(&[
                "slice",
                s(&store),
                "--axis",
                axis,
                "--index",
                &index.to_string(),
                "--window",
                "127.5,255",
                "-o",
                s(&png),
            ]);
            let img = image::open(&png).unwrap().to_luma8();
            assert_eq!(img.dimensions(), size, "axis {axis}");
            for (c, r, p) in img.enumerate_pixels() {
                let (c, r) = (c as usize, r as usize);
                let v = match (orientation, axis) {
                    (_, "z") if orientation == Some("RAS") => vol.at(nx - c, ny - r, index),
                    (_, "z") => vol.at(c, r, index),
                    (None, "y") => vol.at(c, index, nz - r),
                    (None, _) => vol.at(index, c, nz - r),
                    (Some("LPI"), "y") => vol.at(c, index, r),
                    (Some("LPI"), _) => vol.at(index, c, r),
                    (_, "y") => vol.at(nx - c, index, nz - r),
                    (_, _) => vol.at(index, ny - c, nz - r),
                };
                assert_eq!(
                    p.0[0] as f64, v,
                    "{orientation:?} axis {axis} pixel ({c},{r})"
                );
            }
        }
    }
    ok(&[
        "build",
        s(&input),
        "--dims",
        "23,17,11",
        "--type",
        "u8",
        "-o",
        s(&store),
        "--brick",
        "8",
        "--force",
    ]);
    fails(
        &[
            "build",
            s(&input),
            "--dims",
            "23,17,11",
            "--type",
            "u8",
            "-o",
            s(&store),
            "--force",
            "--orientation",
            "LRS",
        ],
        &["orientation 'LRS'", "one from each pair R/L, A/P and S/I"],
    );
    // Default: the middle slice of level 0, and a coarser level has the coarser size.
    let png = dir.path().join("mid.png");
    ok(&["slice", s(&store), "-o", s(&png)]);
    assert_eq!(image::open(&png).unwrap().dimensions(), (23, 17));
    ok(&[
        "slice",
        s(&store),
        "--level",
        "1",
        "--axis",
        "y",
        "-o",
        s(&png),
    ]);
    assert_eq!(image::open(&png).unwrap().dimensions(), (12, 6));
}
