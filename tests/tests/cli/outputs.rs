//! Nothing a user holds is lost to `extract`, `slice` or `gen`: outputs are written under
//! temporary names and renamed into place only on success, never inside a store, never over an
//! input.

use crate::common::*;

/// A failing extract leaves a file that was at `-o` (and its sidecar) as it was.
#[test]
fn failed_extract_keeps_an_existing_output() {
    let dir = tempfile::tempdir().unwrap();
    let st = small_store(dir.path(), "s.bvol");
    let keep = dir.path().join("keep.raw");
    let side = dir.path().join("keep.raw.json");
    std::fs::write(&keep, b"the user's data").unwrap();
    std::fs::write(&side, b"{\"the user's\": \"sidecar\"}").unwrap();
    fails(
        &["extract", s(&st), "--level", "99", "-o", s(&keep)],
        &["level 99"],
    );
    assert_file(&keep, b"the user's data");
    assert_file(&side, b"{\"the user's\": \"sidecar\"}");
    assert_no_leftovers(dir.path());
}

/// A bad brick found while writing: the output written so far is dropped, the old one stays.
#[test]
fn extract_failing_midway_keeps_an_existing_output() {
    let dir = tempfile::tempdir().unwrap();
    let vol = crate::roundtrip::test_volume(Ty::U16, [40, 36, 34], 3);
    let input = dir.path().join("in.raw");
    vol.write_raw(&input);
    let st = dir.path().join("s.bvol");
    ok(&[
        "build",
        s(&input),
        "--dims",
        "40,36,34",
        "--type",
        "u16",
        "-o",
        s(&st),
        "--brick",
        "16",
    ]);
    let bad = *index_records(&st)
        .iter()
        .rev()
        .find(|r| r.level == 0 && r.length > 0)
        .unwrap();
    flip_byte(&st.join("data.bin"), bad.offset + bad.length as u64 / 2);
    for name in ["old.raw", "old.nrrd", "old.vtk"] {
        let out = dir.path().join(name);
        std::fs::write(&out, b"previous result").unwrap();
        fails(&["extract", s(&st), "-o", s(&out)], &["checksum"]);
        assert_file(&out, b"previous result");
    }
    assert!(!dir.path().join("old.raw.json").exists());
    assert_no_leftovers(dir.path());
}

/// `-o` inside a store directory is refused before anything is written: a failing extract used to
/// delete the store's own manifest (`-o s.bvol/manifest` and its ".json neighbour"), and
/// `-o s.bvol/data.bin` truncated the file the store had mapped (SIGBUS, store destroyed).
#[test]
fn extract_refuses_outputs_inside_a_store() {
    let dir = tempfile::tempdir().unwrap();
    let st = small_store(dir.path(), "s.bvol");
    let other = small_store(dir.path(), "other.bvol");
    let manifest = std::fs::read(st.join("manifest.json")).unwrap();
    let data = std::fs::read(st.join("data.bin")).unwrap();
    let cases = [
        (st.join("manifest"), vec!["--level", "99"]),
        (st.join("data.bin"), vec![]),
        (st.join("index.bin"), vec![]),
        (st.join("sub/x.raw"), vec![]),
        (st.join(".").join("y.nrrd"), vec![]),
        (other.join("x.vtk"), vec![]),
    ];
    for (out, extra) in &cases {
        let mut args = vec!["extract", s(&st), "-o", s(out)];
        args.extend(extra);
        let o = fails(&args, &["inside", "store"]);
        assert!(o.stderr.contains("-o"), "the message should name -o:\n{o}");
        assert!(!st.join("sub").exists(), "{o}");
    }
    assert_file(&st.join("manifest.json"), &manifest);
    assert_file(&st.join("data.bin"), &data);
    assert_eq!(names_in(&st), store_files());
    assert_eq!(names_in(&other), store_files());
    ok(&["verify", s(&st)]);
    ok(&["verify", s(&other)]);
}

/// An output that is the same file as one of the store's (a hard link elsewhere) is refused:
/// writing it would rewrite the mapped store file.
#[test]
fn extract_refuses_an_output_that_is_a_store_file() {
    let dir = tempfile::tempdir().unwrap();
    let st = small_store(dir.path(), "s.bvol");
    let link = dir.path().join("linked.bin");
    std::fs::hard_link(st.join("data.bin"), &link).unwrap();
    let data = std::fs::read(&link).unwrap();
    fails(
        &["extract", s(&st), "-o", s(&link)],
        &["linked.bin", "same file"],
    );
    assert_file(&st.join("data.bin"), &data);
    ok(&["verify", s(&st)]);
}

/// `extract` creates the output's parent directories, as `build` does.
#[test]
fn extract_creates_parent_directories() {
    let dir = tempfile::tempdir().unwrap();
    let st = small_store(dir.path(), "s.bvol");
    let out = dir.path().join("new/deeper/l1.raw");
    ok(&["extract", s(&st), "--level", "1", "-o", s(&out)]);
    let got = read_raw(&out, Ty::U8, [10, 10, 10]);
    assert_eq!(got.dims, [10, 10, 10]);
    assert!(dir.path().join("new/deeper/l1.raw.json").is_file());
    assert_no_leftovers(&dir.path().join("new/deeper"));
    // And over an existing output, the result replaces it.
    std::fs::write(&out, b"old").unwrap();
    ok(&["extract", s(&st), "--level", "2", "-o", s(&out)]);
    assert_eq!(std::fs::metadata(&out).unwrap().len(), 125);
    assert_no_leftovers(&dir.path().join("new/deeper"));
}

/// `slice`: never inside a store, an existing PNG survives a failure, no temporaries are left.
#[test]
fn slice_output_is_safe() {
    let dir = tempfile::tempdir().unwrap();
    let st = small_store(dir.path(), "s.bvol");
    fails(
        &["slice", s(&st), "-o", s(&st.join("z.png"))],
        &["inside", "store"],
    );
    assert_eq!(names_in(&st), store_files());
    let keep = dir.path().join("keep.png");
    std::fs::write(&keep, b"not really a png").unwrap();
    fails(
        &["slice", s(&st), "--level", "7", "-o", s(&keep)],
        &["level 7"],
    );
    assert_file(&keep, b"not really a png");
    ok(&["slice", s(&st), "-o", s(&keep)]);
    assert_eq!(image::open(&keep).unwrap().width(), 20);
    ok(&["slice", s(&st), "-o", s(&dir.path().join("a/b/c.png"))]);
    assert_no_leftovers(dir.path());
}

/// `gen` refuses to replace an existing file unless `--force`, and never writes inside a store.
#[test]
fn gen_refuses_to_overwrite_without_force() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("x.nrrd");
    std::fs::write(&out, b"precious").unwrap();
    fails(
        &["gen", "sphere", "--dims", "8,8,8", "-o", s(&out)],
        &["x.nrrd", "exists", "--force"],
    );
    assert_file(&out, b"precious");
    ok(&["gen", "sphere", "--dims", "8,8,8", "-o", s(&out), "--force"]);
    assert_eq!(read_volume(&out).0.grid.dims, [8, 8, 8]);

    // A raw output is the file and its sidecar: either one existing is a file the user holds.
    let raw = dir.path().join("y.raw");
    std::fs::write(dir.path().join("y.raw.json"), b"{}").unwrap();
    fails(
        &["gen", "sphere", "--dims", "8,8,8", "-o", s(&raw)],
        &["y.raw.json", "--force"],
    );
    assert!(!raw.exists());
    assert_file(&dir.path().join("y.raw.json"), b"{}");

    let st = small_store(dir.path(), "s.bvol");
    fails(
        &["gen", "sphere", "-o", s(&st.join("g.raw")), "--force"],
        &["inside", "store"],
    );
    assert_eq!(names_in(&st), store_files());
    assert_no_leftovers(dir.path());
}
