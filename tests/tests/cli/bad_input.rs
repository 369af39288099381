//! Bad input never panics: exit 2, `error:` first, a message that says what to do.

use std::path::Path;

use crate::common::*;

fn raw_file(dir: &Path, bytes: usize) -> std::path::PathBuf {
    let p = dir.join("in.raw");
    std::fs::write(&p, vec![7u8; bytes]).unwrap();
    p
}

/// A good little store to point queries at.
fn store(dir: &Path) -> std::path::PathBuf {
    let input = raw_file(dir, 20 * 20 * 20);
    let out = dir.join("s.bvol");
    ok(&[
        "build",
        s(&input),
        "--dims",
        "20,20,20",
        "--type",
        "u8",
        "-o",
        s(&out),
        "--brick",
        "8",
    ]);
    out
}

#[test]
fn missing_input_file() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("nope.nrrd");
    let o = fails(
        &["build", s(&missing), "-o", s(&dir.path().join("s.bvol"))],
        &["nope.nrrd", "no such file"],
    );
    assert!(!dir.path().join("s.bvol").exists(), "{o}");
    fails(
        &[
            "build",
            s(&dir.path().join("nope.raw")),
            "--dims",
            "2,2,2",
            "--type",
            "u8",
            "-o",
            s(&dir.path().join("t.bvol")),
        ],
        &["nope.raw", "no such file"],
    );
}

#[test]
fn raw_without_dims() {
    let dir = tempfile::tempdir().unwrap();
    let input = raw_file(dir.path(), 64);
    let out = dir.path().join("s.bvol");
    fails(
        &["build", s(&input), "--type", "u8", "-o", s(&out)],
        &["--dims"],
    );
    // No layout at all: the format is unknown and the message says how to give one.
    fails(&["build", s(&input), "-o", s(&out)], &["--dims", "--type"]);
    fails(
        &["build", s(&input), "--dims", "4,4,4", "-o", s(&out)],
        &["--type"],
    );
    assert!(!out.exists());
}

#[test]
fn dims_that_overflow() {
    let dir = tempfile::tempdir().unwrap();
    let input = raw_file(dir.path(), 64);
    fails(
        &[
            "build",
            s(&input),
            "--dims",
            "4294967296,4294967296,2",
            "--type",
            "u8",
            "-o",
            s(&dir.path().join("s.bvol")),
        ],
        &["overflow"],
    );
    fails(
        &[
            "build",
            s(&input),
            "--dims",
            "4,0,4",
            "--type",
            "u8",
            "-o",
            s(&dir.path().join("s.bvol")),
        ],
        &["at least 1"],
    );
}

#[test]
fn raw_shorter_than_dims() {
    let dir = tempfile::tempdir().unwrap();
    let input = raw_file(dir.path(), 1999);
    fails(
        &[
            "build",
            s(&input),
            "--dims",
            "10,10,10",
            "--type",
            "u16",
            "-o",
            s(&dir.path().join("s.bvol")),
        ],
        &["1999", "2000", "truncated"],
    );
    assert!(!dir.path().join("s.bvol").exists());
    assert!(!dir.path().join("s.bvol.partial").exists());
}

#[test]
fn unknown_type() {
    let dir = tempfile::tempdir().unwrap();
    let input = raw_file(dir.path(), 64);
    fails(
        &[
            "build",
            s(&input),
            "--dims",
            "4,4,4",
            "--type",
            "complex64",
            "-o",
            s(&dir.path().join("s.bvol")),
        ],
        &["complex64", "u16"],
    );
}

#[test]
fn nrrd_with_wrong_magic() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("bad.nrrd");
    let mut bytes =
        b"NRRX0004\ntype: uchar\ndimension: 3\nsizes: 2 2 2\nencoding: raw\n\n".to_vec();
    bytes.extend([0u8; 8]);
    std::fs::write(&p, bytes).unwrap();
    fails(
        &["build", s(&p), "-o", s(&dir.path().join("s.bvol"))],
        &["bad.nrrd", "nrrd"],
    );
}

#[test]
fn nifti_truncated_header() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("t.nii");
    let mut bytes = 348i32.to_le_bytes().to_vec();
    bytes.resize(200, 0);
    std::fs::write(&p, bytes).unwrap();
    fails(
        &["build", s(&p), "-o", s(&dir.path().join("s.bvol"))],
        &["t.nii", "200", "348"],
    );
}

#[test]
fn vtk_claiming_more_data_than_present() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("v.vtk");
    let mut bytes = b"# vtk DataFile Version 3.0\nshort\nBINARY\nDATASET STRUCTURED_POINTS\n\
        DIMENSIONS 10 10 10\nSPACING 1 1 1\nORIGIN 0 0 0\nPOINT_DATA 1000\n\
        SCALARS v unsigned_short 1\nLOOKUP_TABLE default\n"
        .to_vec();
    bytes.extend(vec![1u8; 1500]);
    std::fs::write(&p, bytes).unwrap();
    fails(
        &["build", s(&p), "-o", s(&dir.path().join("s.bvol"))],
        &["v.vtk", "2000", "truncated"],
    );
}

#[test]
fn slice_directory_with_mismatched_sizes() {
    let dir = tempfile::tempdir().unwrap();
    let slices = dir.path().join("stack");
    std::fs::create_dir(&slices).unwrap();
    image::GrayImage::new(8, 8)
        .save(slices.join("s000.png"))
        .unwrap();
    image::GrayImage::new(10, 8)
        .save(slices.join("s001.png"))
        .unwrap();
    fails(
        &["build", s(&slices), "-o", s(&dir.path().join("s.bvol"))],
        &["s001.png"],
    );
    // The same stack with equal sizes builds (so the failure above is about the sizes).
    std::fs::remove_file(slices.join("s001.png")).unwrap();
    image::GrayImage::new(8, 8)
        .save(slices.join("s001.png"))
        .unwrap();
    ok(&["build", s(&slices), "-o", s(&dir.path().join("s.bvol"))]);
    assert_eq!(
        info_json(&dir.path().join("s.bvol"))["dims"],
        serde_json::json!([8, 8, 2])
    );
}

#[test]
fn bad_brick_and_apron() {
    let dir = tempfile::tempdir().unwrap();
    let input = raw_file(dir.path(), 512);
    let out = dir.path().join("s.bvol");
    let base = [
        "build",
        s(&input),
        "--dims",
        "8,8,8",
        "--type",
        "u8",
        "-o",
        s(&out),
    ];
    let with = |extra: &[&'static str]| -> Vec<&str> {
        base.iter().copied().chain(extra.iter().copied()).collect()
    };
    fails(&with(&["--brick", "48"]), &["--brick 48", "power of two"]);
    fails(&with(&["--brick", "2"]), &["power of two"]);
    fails(&with(&["--apron", "40"]), &["--apron 40", "half"]);
    fails(&with(&["--levels", "0"]), &["--levels"]);
    assert!(!out.exists());
    assert!(!dir.path().join("s.bvol.partial").exists());
}

#[test]
fn extract_level_and_region_out_of_range() {
    let dir = tempfile::tempdir().unwrap();
    let st = store(dir.path());
    let out = dir.path().join("o.raw");
    // 20³ at brick 8: levels 0..=2.
    fails(
        &["extract", s(&st), "--level", "99", "-o", s(&out)],
        &["level 99", "0..=2"],
    );
    fails(
        &[
            "slice",
            s(&st),
            "--level",
            "3",
            "-o",
            s(&dir.path().join("o.png")),
        ],
        &["level 3", "0..=2"],
    );
    fails(
        &["extract", s(&st), "--region", "0,0,0:21,5,5", "-o", s(&out)],
        &["outside", "[20, 20, 20]"],
    );
    fails(
        &[
            "extract",
            s(&st),
            "--level",
            "1",
            "--region",
            "0,0,0:11,5,5",
            "-o",
            s(&out),
        ],
        &["outside", "[10, 10, 10]"],
    );
    fails(
        &["extract", s(&st), "--region", "5,5,5:5,6,6", "-o", s(&out)],
        &["empty"],
    );
    fails(
        &["extract", s(&st), "--region", "1,2:3,4", "-o", s(&out)],
        &["x0,y0,z0:x1,y1,z1"],
    );
    fails(
        &[
            "slice",
            s(&st),
            "--index",
            "20",
            "-o",
            s(&dir.path().join("o.png")),
        ],
        &["--index 20"],
    );
    fails(
        &["extract", s(&st), "-o", s(&dir.path().join("o.xyz"))],
        &[".raw, .nrrd or .vtk"],
    );
}

#[test]
fn existing_store_needs_force() {
    let dir = tempfile::tempdir().unwrap();
    let st = store(dir.path());
    let before = std::fs::read(st.join("manifest.json")).unwrap();
    let input = dir.path().join("in.raw");
    fails(
        &[
            "build",
            s(&input),
            "--dims",
            "20,20,20",
            "--type",
            "u8",
            "-o",
            s(&st),
            "--brick",
            "4",
        ],
        &["already exists", "--force"],
    );
    assert_eq!(std::fs::read(st.join("manifest.json")).unwrap(), before);
    ok(&[
        "build",
        s(&input),
        "--dims",
        "20,20,20",
        "--type",
        "u8",
        "-o",
        s(&st),
        "--brick",
        "4",
        "--force",
    ]);
    assert_eq!(info_json(&st)["brick"], 4);
    assert!(!dir.path().join("s.bvol.old").exists());
    assert!(!dir.path().join("s.bvol.partial").exists());
}

#[test]
fn partial_directory_is_not_a_store() {
    let dir = tempfile::tempdir().unwrap();
    let st = store(dir.path());
    // A complete store renamed to NAME.bvol.partial still must not open: it is a build's work dir.
    let partial = dir.path().join("t.bvol.partial");
    std::fs::rename(&st, &partial).unwrap();
    for args in [
        vec!["info", s(&partial)],
        vec!["extract", s(&partial), "-o", s(&dir.path().join("o.raw"))],
        vec!["slice", s(&partial), "-o", s(&dir.path().join("o.png"))],
    ] {
        fails(&args, &["unfinished or failed build"]);
    }
    let o = run(&["verify", s(&partial)]);
    assert_eq!(o.code, Some(1), "{o}");
    assert!(o.stdout.contains("unfinished or failed build"), "{o}");
    // A directory without a manifest is not a store either.
    let empty = dir.path().join("empty.bvol");
    std::fs::create_dir(&empty).unwrap();
    fails(
        &["info", s(&empty)],
        &["manifest.json", "not a brickvol store"],
    );
    fails(
        &["info", s(&dir.path().join("missing.bvol"))],
        &["missing.bvol"],
    );
}

#[test]
fn unknown_synthetic_dataset() {
    let dir = tempfile::tempdir().unwrap();
    fails(
        &[
            "build",
            "synthetic:nonesuch",
            "-o",
            s(&dir.path().join("s.bvol")),
        ],
        &["nonesuch", "ct-phantom"],
    );
    fails(
        &["gen", "nonesuch", "-o", s(&dir.path().join("x.nrrd"))],
        &["nonesuch", "sphere"],
    );
}

/// A gzip NRRD whose voxels decompress fine but whose trailer does not match them: the build
/// must fail (the CRC-32 and ISIZE are checked after the last voxel) and leave no store.
#[test]
fn gzip_with_a_wrong_trailer_fails_the_build() {
    use std::io::Write;
    let dir = tempfile::tempdir().unwrap();
    let voxels: Vec<u8> = (0..16 * 16 * 16).map(|i| (i % 251) as u8).collect();
    let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    e.write_all(&voxels).unwrap();
    let good = e.finish().unwrap();
    let n = good.len();
    let head = b"NRRD0004\ntype: uchar\ndimension: 3\nsizes: 16 16 16\nencoding: gzip\n\n";
    for (what, gz, says) in [
        (
            "crc",
            [&good[..n - 8], &[good[n - 8] ^ 1], &good[n - 7..]].concat(),
            "CRC-32",
        ),
        (
            "isize",
            [&good[..n - 1], &[good[n - 1] ^ 1]].concat(),
            "ISIZE",
        ),
        ("cut", good[..n - 4].to_vec(), "trailer"),
        ("junk", [&good[..], b"junk"].concat(), "not a gzip member"),
        ("plain", voxels.clone(), "not gzip"),
    ] {
        let p = dir.path().join(format!("{what}.nrrd"));
        std::fs::write(&p, [&head[..], &gz].concat()).unwrap();
        let out = dir.path().join(format!("{what}.bvol"));
        fails_midway(
            &["build", s(&p), "-o", s(&out), "--brick", "8"],
            &[&format!("{what}.nrrd"), says],
        );
        assert!(!out.exists(), "{what}: a store was left");
        assert!(!dir.path().join(format!("{what}.bvol.partial")).exists());
    }
}

/// Huge dims for `gen`: exit 2 with what a slice needs and what to do, never an abort on the
/// allocation, and no output file.
#[test]
fn gen_with_dims_whose_slice_cannot_fit_in_memory() {
    let dir = tempfile::tempdir().unwrap();
    for dims in ["1000000,1000000,1", "100000,100000,100000"] {
        let out = dir.path().join("x.raw");
        let xy = dims.rsplit_once(',').unwrap().0.replace(',', "x");
        fails(
            &["gen", "ct-phantom", "--dims", dims, "-o", s(&out)],
            &[&xy, "memory", "smaller x and y"],
        );
        assert!(!out.exists() && !dir.path().join("x.raw.json").exists());
    }
}
