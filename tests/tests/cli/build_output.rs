//! Where a build writes: `--force` replaces only a store and never the input, leftover working
//! directories are removed only when a build made them, a store is at `-o` at every instant of a
//! replacement, and odd spellings of `-o` either mean the obvious store or are refused.

use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use crate::common::*;

fn raw_input(dir: &Path, name: &str) -> std::path::PathBuf {
    let p = dir.join(name);
    Vol::from_fn(Ty::U8, [12, 12, 12], |x, y, z| (x * y + z) as f64).write_raw(&p);
    p
}

fn build_args<'a>(input: &'a str, out: &'a str, extra: &[&'a str]) -> Vec<&'a str> {
    let mut v = vec![
        "build", input, "--dims", "12,12,12", "--type", "u8", "-o", out, "--brick", "8",
    ];
    v.extend(extra);
    v
}

/// `--force` deleted whatever was at `-o`; now it replaces only what opens as a store.
#[test]
fn force_replaces_only_a_store() {
    let dir = tempfile::tempdir().unwrap();
    let input = raw_input(dir.path(), "in.raw");
    let notes = dir.path().join("notes");
    std::fs::create_dir(&notes).unwrap();
    std::fs::write(notes.join("todo.txt"), b"mine").unwrap();
    fails(
        &build_args(s(&input), s(&notes), &["--force"]),
        &["notes", "not a brickvol store", "refus"],
    );
    assert_file(&notes.join("todo.txt"), b"mine");
    let file = dir.path().join("file.bvol");
    std::fs::write(&file, b"a file").unwrap();
    fails(
        &build_args(s(&input), s(&file), &["--force"]),
        &["file.bvol", "not a brickvol store"],
    );
    assert_file(&file, b"a file");
    // A damaged store does not open either, so it is not replaced: the user decides.
    let st = small_store(dir.path(), "s.bvol");
    flip_byte(&st.join("manifest.json"), 10);
    let damaged = std::fs::read(st.join("manifest.json")).unwrap();
    fails(
        &build_args(s(&input), s(&st), &["--force"]),
        &["s.bvol", "not a brickvol store"],
    );
    assert_file(&st.join("manifest.json"), &damaged);
    assert_no_leftovers(dir.path());
}

/// `-o in.nrrd --force` moved the input away and then failed; `-o` holding the input deleted it.
#[test]
fn force_never_replaces_the_input() {
    let dir = tempfile::tempdir().unwrap();
    let vol = Vol::from_fn(Ty::I16, [10, 9, 8], |x, y, z| (x + y * z) as f64);
    let input = dir.path().join("in.nrrd");
    write_with_library(&vol, &input, [1.0, 1.0, 1.0]);
    let bytes = std::fs::read(&input).unwrap();
    fails(
        &["build", s(&input), "-o", s(&input), "--force"],
        &["in.nrrd", "input"],
    );
    assert_file(&input, &bytes);

    // An input inside the store it would replace.
    let st = small_store(dir.path(), "s.bvol");
    let inner = raw_input(&st, "extra.raw");
    fails(
        &build_args(s(&inner), s(&st), &["--force"]),
        &["s.bvol", "input"],
    );
    assert!(inner.is_file());
    ok(&["verify", s(&st)]);

    // A slice directory given as its own output.
    let stack = dir.path().join("stack");
    std::fs::create_dir(&stack).unwrap();
    for i in 0..2 {
        image::GrayImage::new(4, 4)
            .save(stack.join(format!("s{i}.png")))
            .unwrap();
    }
    fails(
        &["build", s(&stack), "-o", s(&stack), "--force"],
        &["stack", "input"],
    );
    assert_eq!(names_in(&stack), ["s0.png", "s1.png"]);
    assert_no_leftovers(dir.path());
}

/// `OUT.partial` and `OUT.old` that a user made are never deleted; a build's own leftover (from a
/// killed build) is cleaned up by the next build.
#[test]
fn leftover_work_directories_are_removed_only_when_ours() {
    let dir = tempfile::tempdir().unwrap();
    let input = raw_input(dir.path(), "in.raw");
    let out = dir.path().join("s.bvol");
    for leftover in ["s.bvol.partial", "s.bvol.old"] {
        let user = dir.path().join(leftover);
        std::fs::create_dir(&user).unwrap();
        std::fs::write(user.join("keep.txt"), b"mine").unwrap();
        if leftover.ends_with(".old") {
            // .old is in the way only when a store is being replaced.
            ok(&build_args(s(&input), s(&out), &[]));
        }
        fails(
            &build_args(s(&input), s(&out), &["--force"]),
            &[leftover, "not made by a brickvol build", "remove"],
        );
        assert_file(&user.join("keep.txt"), b"mine");
        std::fs::remove_dir_all(&user).unwrap();
    }

    // Kill a real build midway: its working directory stays behind, marked as a build's. The
    // input is large (1000 slices) so that on many cores it is still running when data.bin
    // gets its first 8 MiB chunk; it is killed right then.
    let big = dir.path().join("big.bvol");
    let partial = brickvol_store::partial_path(&big);
    let mut child = std::process::Command::new(bin())
        .args([
            "build",
            "synthetic:ct-phantom",
            "--dims",
            "512,512,1000",
            "-o",
            s(&big),
        ])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let start = std::time::Instant::now();
    while !std::fs::metadata(partial.join("data.bin")).is_ok_and(|m| m.len() > 0) {
        assert!(
            start.elapsed().as_secs() < 60,
            "the build never started writing"
        );
        assert!(child.try_wait().unwrap().is_none(), "the build ended early");
        std::thread::sleep(std::time::Duration::from_millis(2));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    assert!(
        partial.is_dir(),
        "a killed build leaves its working directory"
    );
    assert!(!big.exists());
    ok(&build_args(s(&input), s(&big), &[]));
    assert!(!partial.exists());
    ok(&["verify", s(&big)]);
    assert_no_leftovers(dir.path());
}

/// With `--force` over a store, `OUT` holds a store at every instant (the directories are
/// exchanged atomically); the old two renames left none between them.
#[test]
fn replacing_a_store_always_leaves_one() {
    let dir = tempfile::tempdir().unwrap();
    let input = raw_input(dir.path(), "in.raw");
    let out = dir.path().join("s.bvol");
    ok(&build_args(s(&input), s(&out), &[]));
    let manifest = out.join("manifest.json");
    let stop = AtomicBool::new(false);
    let (looks, misses) = (AtomicU64::new(0), AtomicU64::new(0));
    std::thread::scope(|scope| {
        scope.spawn(|| {
            while !stop.load(Ordering::Relaxed) {
                looks.fetch_add(1, Ordering::Relaxed);
                if std::fs::symlink_metadata(&manifest).is_err() {
                    misses.fetch_add(1, Ordering::Relaxed);
                }
            }
        });
        for _ in 0..40 {
            ok(&build_args(s(&input), s(&out), &["--force"]));
        }
        stop.store(true, Ordering::Relaxed);
    });
    assert!(looks.load(Ordering::Relaxed) > 1000);
    assert_eq!(
        misses.load(Ordering::Relaxed),
        0,
        "{} had no manifest at some instants of a replacement",
        out.display()
    );
    ok(&["verify", s(&out)]);
    assert_no_leftovers(dir.path());
}

/// Spellings of `-o`: a trailing slash or `.` names the same store; names a build reserves for
/// its working directories, and paths without a name, are refused.
#[test]
fn output_path_forms() {
    let dir = tempfile::tempdir().unwrap();
    let input = raw_input(dir.path(), "in.raw");
    let slash = format!("{}/", s(&dir.path().join("a.bvol")));
    ok(&build_args(s(&input), &slash, &[]));
    assert_eq!(names_in(&dir.path().join("a.bvol")), store_files());
    ok(&["verify", s(&dir.path().join("a.bvol"))]);
    let dot = format!("{}/.", s(&dir.path().join("b.bvol")));
    ok(&build_args(s(&input), &dot, &[]));
    ok(&["verify", s(&dir.path().join("b.bvol"))]);
    ok(&build_args(s(&input), &dot, &["--force"]));

    for (out, hint) in [
        ("x.partial", ".partial"),
        ("x.bvol.partial/", ".partial"),
        ("x.old", ".old"),
    ] {
        let o = run_in(dir.path(), &build_args(s(&input), out, &[]));
        assert_eq!(o.code, Some(2), "{out}: {o}");
        assert!(
            o.stderr.starts_with("error:") && o.stderr.contains(hint),
            "{out}: {o}"
        );
        assert!(o.stderr.contains("reserved"), "{out}: {o}");
    }
    for out in [".", "./", "..", "sub/..", "/"] {
        let o = run_in(dir.path(), &build_args(s(&input), out, &["--force"]));
        assert_eq!(o.code, Some(2), "{out}: {o}");
        assert!(o.stderr.contains("name the store"), "{out}: {o}");
    }
    assert_eq!(
        names_in(dir.path()),
        ["a.bvol", "b.bvol", "in.raw"],
        "nothing else was created"
    );
}

/// A store's working directory never opens as a store, however it is named: `X.partial/.`,
/// `X.partial/` or a symbolic link to it.
#[test]
fn partial_directories_never_open() {
    let dir = tempfile::tempdir().unwrap();
    let st = small_store(dir.path(), "t.bvol");
    let partial = dir.path().join("t.bvol.partial");
    std::fs::rename(&st, &partial).unwrap();
    let link = dir.path().join("link.bvol");
    std::os::unix::fs::symlink(&partial, &link).unwrap();
    for p in [
        format!("{}/.", s(&partial)),
        format!("{}/", s(&partial)),
        s(&link).to_string(),
        format!("{}/", s(&link)),
    ] {
        fails(&["info", &p], &["unfinished or failed build"]);
    }
    // A link to a good store opens.
    std::fs::rename(&partial, &st).unwrap();
    std::fs::remove_file(&link).unwrap();
    std::os::unix::fs::symlink(&st, &link).unwrap();
    ok(&["info", s(&link)]);
}
