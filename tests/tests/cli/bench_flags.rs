//! `brickvol bench render|iso|build`: the flags are checked before any work — the cache budget
//! in checked arithmetic (0 and a budget that wraps through `<< 20` are refused), `--out`
//! neither a file nor inside a store, and a folder that cannot take the reports fails before the
//! run, named — an empty mesh is reported as unknown ("—", never NaN or a distance of 0), and
//! reports are named after the store given with `--store`.

use std::path::{Path, PathBuf};

use crate::common::*;

/// A 16³ sphere in bricks of 8 (two levels), `NAME.bvol` in `dir`.
fn tiny_store(dir: &Path, name: &str) -> PathBuf {
    let store = dir.join(format!("{name}.bvol"));
    ok(&[
        "build",
        "synthetic:sphere",
        "--dims",
        "16,16,16",
        "--brick",
        "8",
        "-o",
        s(&store),
    ]);
    store
}

/// `bench render` on `store`, 8×8, one run, one tolerance, the flags after.
fn render_args<'a>(store: &'a str, out: &'a str, more: &[&'a str]) -> Vec<&'a str> {
    let mut a = vec![
        "bench",
        "render",
        "--store",
        store,
        "--out",
        out,
        "--size",
        "8x8",
        "--runs",
        "1",
        "--tolerances",
        "1",
    ];
    a.extend_from_slice(more);
    a
}

/// `bench iso` on `store`, one run, no sweep, the flags after.
fn iso_args<'a>(store: &'a str, out: &'a str, more: &[&'a str]) -> Vec<&'a str> {
    let mut a = vec![
        "bench", "iso", "--store", store, "--out", out, "--runs", "1", "--sweep", "0",
    ];
    a.extend_from_slice(more);
    a
}

#[test]
fn a_cache_of_zero_or_one_that_wraps_is_refused_naming_the_flag() {
    let dir = tempfile::tempdir().unwrap();
    let store = tiny_store(dir.path(), "sphere");
    let out = dir.path().join("reports");
    // 2^44 MiB is 2^64 bytes: `<< 20` wrapped it to a budget of 0.
    for cache in ["0", "17592186044416", "18446744073709551615"] {
        for args in [
            render_args(s(&store), s(&out), &["--cache", cache]),
            iso_args(s(&store), s(&out), &["--cache", cache]),
        ] {
            let o = fails(&args, &["--cache", cache]);
            assert!(
                !o.stderr.contains("reference frame") && !o.stderr.contains("iso "),
                "refused before any work:\n{o}"
            );
        }
    }
    // The largest budget that fits is accepted (the cache only holds what is loaded).
    ok(&iso_args(
        s(&store),
        s(&out),
        &["--cache", "17592186044415"],
    ));
}

#[test]
fn out_inside_a_store_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let store = tiny_store(dir.path(), "sphere");
    let inside = store.join("reports");
    for out in [&store, &inside] {
        fails(
            &render_args(s(&store), s(out), &[]),
            &["--out", "is a store"],
        );
        fails(&iso_args(s(&store), s(out), &[]), &["--out", "is a store"]);
        fails(
            &[
                "bench",
                "build",
                "--dims",
                "8,8,8",
                "--runs",
                "1",
                "--out",
                s(out),
            ],
            &["--out", "is a store"],
        );
    }
    assert!(!inside.exists(), "nothing was written into the store");
    let names: Vec<String> = std::fs::read_dir(&store)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".md") || n.ends_with(".csv") || n.ends_with(".svg"))
        .collect();
    assert!(
        names.is_empty(),
        "reports written into the store: {names:?}"
    );
}

#[test]
fn out_that_is_a_file_fails_before_the_run_naming_the_path() {
    let dir = tempfile::tempdir().unwrap();
    let store = tiny_store(dir.path(), "sphere");
    let file = dir.path().join("existing.txt");
    std::fs::write(&file, "keep me").unwrap();
    let o = fails(&render_args(s(&store), s(&file), &[]), &[s(&file)]);
    assert!(
        !o.stderr.contains("reference frame"),
        "refused before the run:\n{o}"
    );
    let o = fails(&iso_args(s(&store), s(&file), &[]), &[s(&file)]);
    assert!(!o.stderr.contains("iso "), "refused before the run:\n{o}");
    assert_eq!(std::fs::read_to_string(&file).unwrap(), "keep me");
}

#[test]
fn reports_are_named_after_the_store() {
    let dir = tempfile::tempdir().unwrap();
    let a = tiny_store(dir.path(), "alpha");
    let b = tiny_store(dir.path(), "beta");
    let out = dir.path().join("reports");
    for st in [&a, &b] {
        ok(&render_args(s(st), s(&out), &["--cache", "64"]));
        ok(&iso_args(s(st), s(&out), &["--cache", "64"]));
    }
    for name in [
        "render-alpha-8x8.md",
        "render-beta-8x8.md",
        "iso-alpha.md",
        "iso-beta.md",
    ] {
        assert!(out.join(name).is_file(), "{name} missing in {out:?}");
    }
    let alpha = std::fs::read_to_string(out.join("render-alpha-8x8.md")).unwrap();
    assert!(alpha.contains("alpha.bvol"), "{alpha}");
}

#[test]
fn an_empty_mesh_reports_unknown_error_not_nan_or_zero() {
    let dir = tempfile::tempdir().unwrap();
    let store = tiny_store(dir.path(), "sphere");
    let out = dir.path().join("reports");
    // The sphere's distance field lies in about [-5.3, 8.3]: no surface at 1000.
    let o = ok(&iso_args(s(&store), s(&out), &["--iso", "1000"]));
    let md = std::fs::read_to_string(out.join("iso-sphere.md")).unwrap();
    for text in [&o.stdout, &md] {
        assert!(!text.contains("NaN"), "no NaN in the report:\n{text}");
        assert!(
            text.contains("no surface at this isovalue"),
            "the empty mesh is said:\n{text}"
        );
    }
    // Every row at level ≥ 1: triangles 0, Hausdorff and area error unknown.
    let rows: Vec<&str> = md
        .lines()
        .filter(|l| l.starts_with("| 1000 |") && l.contains("level 1"))
        .collect();
    assert!(!rows.is_empty(), "a level-1 row:\n{md}");
    for r in rows {
        let cells: Vec<&str> = r.split('|').map(str::trim).collect();
        // | iso | configuration | median | min–max | Mvox/s | Mtri/s | triangles | bricks |
        // cells | Hausdorff | mean | area error | bound |
        assert_eq!(cells[7], "0", "{r}");
        assert_eq!(cells[10], "—", "Hausdorff of an empty mesh: {r}");
        assert_eq!(cells[11], "—", "mean distance of an empty mesh: {r}");
        assert_eq!(cells[12], "—", "area error of an empty mesh: {r}");
    }
}
