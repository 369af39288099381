//! `Store::open` reads only regular files, and only as much as a manifest can be: a FIFO used to
//! hang it, a link to /dev/zero to read until memory ran out.

use std::path::Path;
use std::time::Duration;

use crate::common::*;

/// `info` under a 20 s limit and a 2 GB address-space cap; asserts a clean exit 2 naming `hints`.
fn info_fails_promptly(store: &Path, hints: &[&str]) {
    let o = run_limited(
        &["info", s(store)],
        None,
        Duration::from_secs(20),
        Some("ulimit -v 2000000;"),
    )
    .unwrap_or_else(|| panic!("info {} hung", store.display()));
    assert_eq!(o.code, Some(2), "{o}");
    assert!(o.stderr.starts_with("error:"), "{o}");
    for h in hints {
        assert!(o.stderr.contains(h), "should mention {h}:\n{o}");
    }
}

#[test]
fn store_files_must_be_regular_files() {
    let dir = tempfile::tempdir().unwrap();
    for file in ["manifest.json", "index.bin", "data.bin"] {
        let st = small_store(dir.path(), &format!("fifo-{file}.bvol"));
        std::fs::remove_file(st.join(file)).unwrap();
        mkfifo(&st.join(file));
        info_fails_promptly(&st, &[file, "not a regular file"]);
        // verify reports it as a damaged store.
        let o = run_limited(&["verify", s(&st)], None, Duration::from_secs(20), None)
            .expect("verify hung");
        assert_eq!(o.code, Some(1), "{o}");
        assert!(o.stdout.contains("not a regular file"), "{o}");

        let st = small_store(dir.path(), &format!("dir-{file}.bvol"));
        std::fs::remove_file(st.join(file)).unwrap();
        std::fs::create_dir(st.join(file)).unwrap();
        info_fails_promptly(&st, &[file, "not a regular file"]);
    }
}

#[test]
fn manifest_linked_to_an_endless_device_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let st = small_store(dir.path(), "zero.bvol");
    std::fs::remove_file(st.join("manifest.json")).unwrap();
    std::os::unix::fs::symlink("/dev/zero", st.join("manifest.json")).unwrap();
    info_fails_promptly(&st, &["manifest.json", "not a regular file"]);

    // A link to a regular file is followed (the normal resolution), and a huge one is refused
    // after a bounded read.
    let st = small_store(dir.path(), "big.bvol");
    let big = dir.path().join("big.json");
    let f = std::fs::File::create(&big).unwrap();
    f.set_len(100 << 20).unwrap();
    std::fs::remove_file(st.join("manifest.json")).unwrap();
    std::os::unix::fs::symlink(&big, st.join("manifest.json")).unwrap();
    info_fails_promptly(&st, &["manifest.json", "damaged"]);

    let st2 = small_store(dir.path(), "linked.bvol");
    let real = dir.path().join("real-manifest.json");
    std::fs::rename(st2.join("manifest.json"), &real).unwrap();
    std::os::unix::fs::symlink(&real, st2.join("manifest.json")).unwrap();
    ok(&["info", s(&st2)]);
}
