//! `brickvol verify` and reads of damaged stores: every flipped byte is found and named.

use std::path::{Path, PathBuf};

use crate::common::*;
use crate::roundtrip::test_volume;

/// A small u16 store with several non-uniform bricks on every level; returns (dir, store, input).
fn make_store() -> (tempfile::TempDir, PathBuf, Vol) {
    let dir = tempfile::tempdir().unwrap();
    let vol = test_volume(Ty::U16, [40, 36, 34], 3);
    let input = dir.path().join("in.raw");
    vol.write_raw(&input);
    let store = dir.path().join("s.bvol");
    ok(&[
        "build",
        s(&input),
        "--dims",
        "40,36,34",
        "--type",
        "u16",
        "-o",
        s(&store),
        "--brick",
        "16",
    ]);
    (dir, store, vol)
}

fn verify_out(store: &Path) -> Out {
    let o = run(&["verify", s(store)]);
    assert!(!o.stderr.contains("panicked"), "{o}");
    o
}

#[test]
fn good_store_verifies() {
    let (_dir, store, _) = make_store();
    let o = verify_out(&store);
    assert_eq!(o.code, Some(0), "{o}");
    assert!(o.stdout.contains("0 problem(s)"), "{o}");
    assert!(!o.stdout.contains("BAD"), "{o}");
    let recs = index_records(&store);
    assert!(
        o.stdout.contains(&format!("{} bricks", recs.len())),
        "verify should count every brick:\n{o}"
    );
    let j = run(&["verify", s(&store), "--json"]);
    assert_eq!(j.code, Some(0), "{j}");
    let v: serde_json::Value = serde_json::from_str(&j.stdout).unwrap();
    assert_eq!(v["problems"], serde_json::json!([]));
    assert_eq!(v["bricks"], recs.len());
}

#[test]
fn flipped_payload_byte_names_the_brick() {
    let (dir, store, vol) = make_store();
    let recs = index_records(&store);
    // The last level-0 brick with a payload (not brick (0,0,0), so coords are really checked).
    let bad = *recs
        .iter()
        .rev()
        .find(|r| r.level == 0 && r.length > 0 && r.coord != [0, 0, 0])
        .expect("a level-0 brick with a payload");
    flip_byte(&store.join("data.bin"), bad.offset + bad.length as u64 / 2);

    let o = verify_out(&store);
    assert_eq!(o.code, Some(1), "{o}");
    let name = format!(
        "level {} brick ({},{},{})",
        bad.level, bad.coord[0], bad.coord[1], bad.coord[2]
    );
    let line = o
        .stdout
        .lines()
        .find(|l| l.starts_with("BAD") && l.contains(&name))
        .unwrap_or_else(|| panic!("verify should name {name}:\n{o}"));
    assert!(line.contains("checksum"), "{line}");
    // Only that brick is bad (plus the whole-file checksum of data.bin).
    let bad_lines: Vec<&str> = o.stdout.lines().filter(|l| l.starts_with("BAD")).collect();
    assert!(
        bad_lines
            .iter()
            .all(|l| l.contains(&name) || l.contains("data.bin")),
        "{o}"
    );
    let j = run(&["verify", s(&store), "--json"]);
    assert_eq!(j.code, Some(1), "{j}");
    let v: serde_json::Value = serde_json::from_str(&j.stdout).unwrap();
    assert!(
        v["problems"]
            .as_array()
            .unwrap()
            .iter()
            .any(|p| p["level"] == bad.level && p["brick"] == serde_json::json!(bad.coord)),
        "{v}"
    );

    // Reading through the bad brick fails cleanly and claims no success.
    let out = dir.path().join("out.raw");
    let e = fails(
        &["extract", s(&store), "--level", "0", "-o", s(&out)],
        &["checksum", "brickvol verify", &name],
    );
    assert!(!e.stderr.contains("wrote"), "{e}");
    // ... and leaves no partial output behind that could pass for a result.
    assert!(!out.exists(), "a failed extract left {}", out.display());
    assert!(
        !dir.path().join("out.raw.json").exists(),
        "a failed extract left its sidecar"
    );
    let png = dir.path().join("z.png");
    let z = (bad.coord[2] * 16).to_string();
    fails(
        &["slice", s(&store), "--index", &z, "-o", s(&png)],
        &["checksum"],
    );
    assert!(!png.exists(), "slice wrote a PNG from a bad brick");

    // A region that does not touch the bad brick still reads, and correctly.
    let (lo, hi) = ([0, 0, 0], [16, 16, 16]);
    assert_ne!(bad.coord, [0, 0, 0]);
    let rout = dir.path().join("good.raw");
    ok(&[
        "extract",
        s(&store),
        "--region",
        "0,0,0:16,16,16",
        "-o",
        s(&rout),
    ]);
    assert_same(
        &read_raw(&rout, Ty::U16, [16, 16, 16]),
        &vol.sub(lo, hi),
        false,
        "region beside a bad brick",
    );
}

#[test]
fn flipped_index_byte_is_reported() {
    let (_dir, store, _) = make_store();
    let n = index_records(&store).len() as u64;
    // The min field of a record in the middle of the index.
    flip_byte(&store.join("index.bin"), 64 + 64 * (n / 2) + 24);
    let o = verify_out(&store);
    assert_ne!(o.code, Some(0), "{o}");
    assert!(o.both().contains("index.bin"), "{o}");
    fails(&["info", s(&store)], &["index.bin"]);
    fails(
        &["extract", s(&store), "-o", s(&store.with_extension("raw"))],
        &["index.bin"],
    );
}

#[test]
fn flipped_manifest_byte_is_reported() {
    let (_dir, store, _) = make_store();
    let m = store.join("manifest.json");
    let text = std::fs::read_to_string(&m).unwrap();
    // Once in a value (stays valid JSON, caught by the self-checksum), once anywhere.
    let at = text.find("\"apron\": 1").expect("apron in the manifest") + 9;
    let mut b = text.clone().into_bytes();
    b[at] = b'2';
    std::fs::write(&m, &b).unwrap();
    let o = verify_out(&store);
    assert_ne!(o.code, Some(0), "{o}");
    assert!(o.both().contains("manifest.json"), "{o}");
    fails(&["info", s(&store)], &["manifest.json"]);

    std::fs::write(&m, &text).unwrap();
    assert_eq!(verify_out(&store).code, Some(0), "restored manifest");
    flip_byte(&m, text.len() as u64 / 2);
    let o = verify_out(&store);
    assert_ne!(o.code, Some(0), "{o}");
    assert!(o.both().contains("manifest.json"), "{o}");
    fails(&["info", s(&store)], &["manifest.json"]);
}

#[test]
fn truncated_data_file_is_reported() {
    let (_dir, store, _) = make_store();
    let d = store.join("data.bin");
    let len = std::fs::metadata(&d).unwrap().len();
    let f = std::fs::OpenOptions::new().write(true).open(&d).unwrap();
    f.set_len(len - 10).unwrap();
    let o = verify_out(&store);
    assert_ne!(o.code, Some(0), "{o}");
    assert!(o.both().contains("data.bin"), "{o}");
    fails(&["info", s(&store)], &["data.bin", "truncated"]);
}
