//! The commands that read a store and write a file (`render`, `iso`, `slice`, `contour`,
//! `histogram`) lose nothing a user holds, never hang on an input, and refuse numbers that would
//! crash them or run for hours, each with the flag (or scene key) and the limit named.

use std::path::{Path, PathBuf};
use std::time::Duration;

use crate::common::*;

fn is_fifo(path: &Path) -> bool {
    use std::os::unix::fs::FileTypeExt;
    std::fs::symlink_metadata(path).is_ok_and(|m| m.file_type().is_fifo())
}

/// A 24³ sphere store with 8³ bricks (three levels).
fn sphere(dir: &Path) -> PathBuf {
    let store = dir.join("s.bvol");
    ok(&[
        "build",
        "synthetic:sphere",
        "--dims",
        "24,24,24",
        "--brick",
        "8",
        "-o",
        s(&store),
    ]);
    store
}

/// `base` followed by `extra`.
fn args<'a>(base: &[&'a str], extra: &[&'a str]) -> Vec<&'a str> {
    base.iter().chain(extra).copied().collect()
}

/// Runs with a time limit: a command that would block or run without end fails the test
/// instead of hanging it.
fn bounded(args: &[&str]) -> Out {
    run_limited(args, None, Duration::from_secs(60), None)
        .unwrap_or_else(|| panic!("brickvol {args:?} did not finish within 60 s"))
}

fn fails_bounded(args: &[&str], hints: &[&str]) -> Out {
    let o = bounded(args);
    assert_eq!(
        o.code,
        Some(2),
        "brickvol {args:?} should fail with 2:\n{o}"
    );
    assert!(o.stderr.starts_with("error:"), "{args:?}:\n{o}");
    assert!(!o.stderr.contains("panicked"), "{args:?}:\n{o}");
    let lower = o.stderr.to_lowercase();
    for h in hints {
        assert!(
            lower.contains(&h.to_lowercase()),
            "brickvol {args:?}: stderr should mention '{h}':\n{o}"
        );
    }
    o
}

/// Item 1: `-o` onto a FIFO, or a symbolic link to one, is refused by every command; the FIFO
/// stays a FIFO (a rename over it would have made it a regular file: over a link to
/// /dev/null, run as root, /dev/null itself).
#[test]
fn outputs_onto_special_files_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let st = sphere(dir.path());
    let fifo = dir.path().join("pipe.png");
    mkfifo(&fifo);
    let link = dir.path().join("link.png");
    std::os::unix::fs::symlink(&fifo, &link).unwrap();
    let x = dir.path().join("x.png");
    for out in [&fifo, &link] {
        let o = s(out);
        for args in [
            vec!["render", s(&st), "-o", o, "--size", "8x8"],
            vec!["slice", s(&st), "-o", o],
            vec!["histogram", s(&st), "-o", o],
            vec![
                "render",
                s(&st),
                "-o",
                s(&x),
                "--size",
                "8x8",
                "--save-scene",
                o,
            ],
        ] {
            fails_bounded(&args, &["FIFO", "regular file"]);
        }
    }
    let mesh = dir.path().join("pipe.ply");
    mkfifo(&mesh);
    fails_bounded(&["iso", s(&st), "--iso", "0", "-o", s(&mesh)], &["FIFO"]);
    let svg = dir.path().join("pipe.svg");
    mkfifo(&svg);
    fails_bounded(&["contour", s(&st), "--iso", "0", "-o", s(&svg)], &["FIFO"]);
    for p in [&fifo, &mesh, &svg] {
        assert!(is_fifo(p), "{} is no longer a FIFO", p.display());
    }
    assert!(
        std::fs::symlink_metadata(&link)
            .unwrap()
            .file_type()
            .is_symlink()
    );
    assert!(!x.exists());
    assert_no_leftovers(dir.path());
}

/// Item 3: an output that is an input or another output — the same path, or the same inode
/// through a hard or symbolic link — is refused before any work, and both files stay as they
/// were.
#[test]
fn an_output_that_is_an_input_or_another_output_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let st = sphere(dir.path());
    let d = dir.path();
    let tf = d.join("tf.json");
    let tf_text = br#"{"points": [[-1, 1, 1, 1, 0], [1, 1, 1, 1, 0.5]]}"#;
    std::fs::write(&tf, tf_text).unwrap();
    let scene = d.join("s.json");
    std::fs::write(&scene, br#"{"size": [8, 8]}"#).unwrap();
    let png = d.join("t.png");
    std::fs::write(&png, b"the user's picture").unwrap();
    let hard = d.join("hard.json");
    std::fs::hard_link(&tf, &hard).unwrap();
    let soft = d.join("soft.json");
    std::os::unix::fs::symlink(&tf, &soft).unwrap();
    let (o_png, x_pfm) = (d.join("o.png"), d.join("x.pfm"));
    let (o, x) = (s(&o_png), s(&x_pfm));
    let base = ["render", s(&st), "--size", "8x8"];
    macro_rules! r {
        ($($a:expr),*) => { args(&base, &[$($a),*]) };
    }
    let cases: Vec<Vec<&str>> = vec![
        r!("-o", o, "--tf", s(&tf), "--save-scene", s(&tf)),
        r!("-o", s(&png), "--tf", s(&png)),
        r!("-o", s(&png), "--scene", s(&png)),
        r!("-o", s(&png), "--save-scene", s(&png)),
        r!("-o", o, "--float", x, "--save-scene", x),
        r!("-o", o, "--tf", s(&tf), "--save-scene", s(&hard)),
        r!("-o", o, "--tf", s(&soft), "--save-scene", s(&tf)),
        r!("-o", o, "--scene", s(&scene), "--save-scene", s(&scene)),
        r!("-o", o, "--tf2d", s(&tf), "--save-scene", s(&hard)),
        vec!["histogram", s(&st), "-o", s(&png), "--tf", s(&png)],
    ];
    for args in &cases {
        fails_bounded(args, &["same file"]);
    }
    assert_file(&tf, tf_text);
    assert_file(&png, b"the user's picture");
    assert_file(&scene, br#"{"size": [8, 8]}"#);
    assert!(!o_png.exists() && !x_pfm.exists());
    assert_no_leftovers(d);
}

/// Items 2 and 4: a render that fails writes none of its outputs — the scene is saved only with
/// its frame, and the PNG is not replaced when the float image cannot be written.
#[test]
fn a_failing_render_writes_none_of_its_outputs() {
    let dir = tempfile::tempdir().unwrap();
    let st = sphere(dir.path());
    let d = dir.path();
    let view = d.join("view.json");
    std::fs::write(&view, br#"{"size": [8, 8], "step": 0.5}"#).unwrap();
    let saved = d.join("saved.json");
    std::fs::write(&saved, b"the user's scene").unwrap();
    let png = d.join("r.png");
    std::fs::write(&png, b"the user's picture").unwrap();
    // The flag fails the frame: the saved scene (which would say "step": 0) is not written.
    fails(
        &[
            "render",
            s(&st),
            "-o",
            s(&png),
            "--scene",
            s(&view),
            "--save-scene",
            s(&saved),
            "--step",
            "0",
        ],
        &["--step 0"],
    );
    assert_file(&saved, b"the user's scene");
    assert_file(&view, br#"{"size": [8, 8], "step": 0.5}"#);
    assert_file(&png, b"the user's picture");
    // A file-size limit below the float image (96×96×12 bytes) but above the PNG: the float
    // image fails after the PNG was written (the process is killed by SIGXFSZ, or fails), and
    // the PNG at -o is still the user's.
    let pfm = d.join("r.pfm");
    let o = run_limited(
        &[
            "render",
            s(&st),
            "-o",
            s(&png),
            "--size",
            "96x96",
            "--float",
            s(&pfm),
        ],
        None,
        Duration::from_secs(60),
        Some("ulimit -f 64;"),
    )
    .expect("finished");
    assert_ne!(
        o.code,
        Some(0),
        "the float image cannot fit under ulimit -f 64:\n{o}"
    );
    assert_file(&png, b"the user's picture");
    assert!(!pfm.exists());
    // The same command without the limit writes both; the temporaries the killed run left are
    // removed by this next run in the directory.
    ok(&[
        "render",
        s(&st),
        "-o",
        s(&png),
        "--size",
        "96x96",
        "--float",
        s(&pfm),
    ]);
    assert_eq!(image::image_dimensions(&png).unwrap(), (96, 96));
    assert!(std::fs::metadata(&pfm).unwrap().len() > 96 * 96 * 12);
    assert_no_leftovers(d);
}

/// Item 5: an output name near the 255-byte limit works (its hidden temporary is shortened);
/// one over it is refused before the work, naming the limit.
#[test]
fn long_output_names_work_or_are_refused_first() {
    let dir = tempfile::tempdir().unwrap();
    let st = sphere(dir.path());
    let long = dir.path().join(format!("{}.png", "a".repeat(246)));
    assert_eq!(long.file_name().unwrap().len(), 250);
    ok(&["render", s(&st), "-o", s(&long), "--size", "8x8"]);
    assert_eq!(image::image_dimensions(&long).unwrap(), (8, 8));
    let mesh = dir.path().join(format!("{}.ply", "m".repeat(246)));
    ok(&["iso", s(&st), "--iso", "0", "-o", s(&mesh)]);
    assert!(std::fs::metadata(&mesh).unwrap().len() > 100);
    let too_long = dir.path().join(format!("{}.png", "b".repeat(252)));
    fails(
        &["render", s(&st), "-o", s(&too_long), "--size", "8x8"],
        &["256 bytes", "255"],
    );
    assert_no_leftovers(dir.path());
}

/// Temporaries of killed runs (a process that no longer exists) are removed at the next run in
/// that directory; a running process's and the user's own files stay.
#[test]
fn stale_temporaries_of_killed_runs_are_removed() {
    let dir = tempfile::tempdir().unwrap();
    let st = sphere(dir.path());
    let d = dir.path();
    // Beyond Linux's largest PID (2^22), so no process has it.
    let dead = [
        ".brickvol-4294967-0-r.png",
        ".brickvol-4294967-1-mesh.spool.vertices",
        ".brickvol-4294967-1-mesh.spool.triangles",
    ];
    for n in dead {
        std::fs::write(d.join(n), b"left by a killed run").unwrap();
    }
    let alive = format!(".brickvol-{}-0-r.png", std::process::id());
    let keep = [".brickvol-notes", ".brickvol-12-x", alive.as_str()];
    for n in keep {
        std::fs::write(d.join(n), b"keep").unwrap();
    }
    ok(&["render", s(&st), "-o", s(&d.join("r.png")), "--size", "8x8"]);
    for n in dead {
        assert!(!d.join(n).exists(), "{n} was left");
    }
    for n in keep {
        assert_file(&d.join(n), b"keep");
    }
}

/// Item 8: a FIFO (no writer), a device or an oversized file as `--tf`, `--scene` or `--tf2d`
/// is refused at once instead of blocking or being read whole; a byte order mark is fine.
#[test]
fn text_inputs_are_regular_files_of_bounded_size() {
    let dir = tempfile::tempdir().unwrap();
    let st = sphere(dir.path());
    let d = dir.path();
    let fifo = d.join("tf.json");
    mkfifo(&fifo);
    let big = d.join("big.json");
    std::fs::File::create(&big)
        .unwrap()
        .set_len(17 << 20)
        .unwrap();
    let never = d.join("never.png");
    for flag in ["--tf", "--scene", "--tf2d"] {
        let base = ["render", s(&st), "-o", s(&never), "--size", "8x8", flag];
        let with = |p| args(&base, &[p]);
        fails_bounded(&with(s(&fifo)), &[flag, "FIFO"]);
        fails_bounded(&with("/dev/zero"), &[flag, "character device"]);
        fails_bounded(&with(s(&big)), &[flag, "16 MiB"]);
    }
    fails_bounded(
        &[
            "histogram",
            s(&st),
            "-o",
            s(&d.join("never.svg")),
            "--tf",
            s(&fifo),
        ],
        &["--tf", "FIFO"],
    );
    assert!(is_fifo(&fifo));
    let bom = d.join("bom.json");
    std::fs::write(
        &bom,
        "\u{feff}{\"points\": [[-1, 1, 1, 1, 0], [1, 1, 1, 1, 0.5]]}",
    )
    .unwrap();
    ok(&[
        "render",
        s(&st),
        "-o",
        s(&d.join("b.png")),
        "--size",
        "8x8",
        "--tf",
        s(&bom),
    ]);
    // A JSON value of the wrong shape is described, not named by an internal type.
    let list = d.join("list.json");
    std::fs::write(&list, "[]").unwrap();
    for flag in ["--tf", "--tf2d"] {
        let o = fails(
            &[
                "render",
                s(&st),
                "-o",
                s(&never),
                "--size",
                "8x8",
                flag,
                s(&list),
            ],
            &["list.json", "JSON object"],
        );
        assert!(!o.stderr.contains("Json"), "{o}");
    }
    assert!(!never.exists() && !d.join("never.svg").exists());
}

/// Items 6, 7, 10 and 18: thread counts, steps, sizes and camera numbers that would crash, hang
/// or exhaust memory are refused at once, naming the flag or scene key and the limit.
#[test]
fn numbers_that_would_crash_or_hang_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let st = sphere(dir.path());
    let d = dir.path();
    let png = d.join("r.png");
    let base = ["render", s(&st), "-o", s(&png), "--size", "1x1"];
    for (extra, hints) in [
        (
            &["--decode-threads", "18446744073709551615"][..],
            &["--decode-threads", "1024"][..],
        ),
        (
            &["--decode-threads", "40000"],
            &["--decode-threads", "1024"],
        ),
        (&["--decode-threads", "0"], &["--decode-threads 0"]),
        (&["--step", "1e-9"], &["--step 1e-9", "1/64"]),
        (&["--zoom", "1e38"], &["--zoom 1e38", "zoom factor"]),
        (&["--zoom", "1e-38"], &["--zoom 1e-38", "zoom factor"]),
        (&["--zoom", "-1"], &["--zoom -1"]),
        (&["--tolerance", "-1"], &["--tolerance -1"]),
        (&["--fov", "180"], &["--fov 180"]),
        (&["--elevation", "90"], &["--elevation 90"]),
        (&["--frames", "1000000"], &["--frames", "1000"]),
        (&["--cache", "17592186044416"], &["--cache 17592186044416"]),
    ] {
        fails_bounded(&args(&base, extra), hints);
    }
    fails_bounded(
        &["render", s(&st), "-o", s(&png), "--size", "16384x16384"],
        &["--size 16384x16384", "8.2 GiB", "4.0 GiB"],
    );
    // The same limits hold for scene keys, named as keys.
    let scene = d.join("v.json");
    for (text, hints) in [
        (r#"{"step": 1e-9}"#, &["\"step\"", "1/64"][..]),
        (r#"{"camera": {"zoom": 1e38}}"#, &["camera.zoom"]),
        // Beyond f32: the JSON reader says where.
        (
            r#"{"camera": {"eye": [1e39, 0, 0]}}"#,
            &["v.json", "out of range", "column 24"],
        ),
    ] {
        std::fs::write(&scene, text).unwrap();
        fails_bounded(&args(&base, &["--scene", s(&scene)]), hints);
    }
    std::fs::write(&scene, r#"{"size": [16384, 16384]}"#).unwrap();
    fails_bounded(
        &["render", s(&st), "-o", s(&png), "--scene", s(&scene)],
        &["\"size\" 16384x16384", "GiB"],
    );
    for n in ["0", "100000", "18446744073709551615"] {
        fails_bounded(
            &["iso", s(&st), "--iso", "0", "--threads", n],
            &["--threads", "1024"],
        );
    }
    fails_bounded(
        &[
            "build",
            "synthetic:sphere",
            "--dims",
            "8,8,8",
            "-o",
            s(&d.join("t.bvol")),
            "--threads",
            "100000",
        ],
        &["--threads 100000", "1024"],
    );
    assert!(!png.exists());
    // Negative numbers are values, then validated.
    fails(
        &["iso", s(&st), "--iso", "1", "--tolerance", "-1"],
        &["--tolerance -1"],
    );
    fails(
        &["slice", s(&st), "-o", s(&png), "--index", "-1"],
        &["--index", "-1"],
    );
    let o = ok(&["iso", s(&st), "--iso", "-1e-42"]);
    assert!(o.stdout.contains(" at -1e-42 "), "numbers print short: {o}");
}

/// Item 13: a written frame is complete by default: a cold render draws every brick of its cut
/// at the level asked for (no brick missing, none drawn from a coarser ancestor); only
/// `--progressive` may draw a partial frame.
#[test]
fn a_render_writes_the_complete_frame_by_default() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("b.bvol");
    ok(&[
        "build",
        "synthetic:sphere",
        "--dims",
        "64,64,64",
        "--brick",
        "8",
        "-o",
        s(&store),
    ]);
    let png = dir.path().join("r.png");
    let json = |extra: &[&str]| -> serde_json::Value {
        let mut a = vec![
            "render",
            s(&store),
            "-o",
            s(&png),
            "--size",
            "64x64",
            "--json",
        ];
        a.extend(extra);
        let o = ok(&a);
        serde_json::from_str(&o.stdout).unwrap_or_else(|e| panic!("{e}: {o}"))
    };
    let j = json(&["--tolerance", "0", "--decode-threads", "1"]);
    assert_eq!(j["progressive"], false, "{j}");
    assert_eq!(j["bricks_missing"], 0, "{j}");
    let per_level = j["bricks_per_level"].as_array().unwrap();
    assert!(per_level[0].as_u64().unwrap() > 0, "{j}");
    assert!(
        per_level[1..].iter().all(|n| n.as_u64() == Some(0)),
        "tolerance 0 draws level 0 only: {j}"
    );
    // --level 1 draws level 1.
    let j = json(&["--tolerance", "0", "--level", "1"]);
    let per_level = j["bricks_per_level"].as_array().unwrap();
    assert_eq!(per_level[0], 0, "{j}");
    assert!(per_level[1].as_u64().unwrap() > 0, "{j}");
    // --progressive is accepted and reports what it drew.
    let j = json(&["--progressive", "--tolerance", "0"]);
    assert!(j["progressive"].is_boolean(), "{j}");
}

/// Item 18: messages about a mesh say when it is empty rather than "open: 0 boundary edges".
#[test]
fn an_empty_isosurface_says_so() {
    let dir = tempfile::tempdir().unwrap();
    let st = sphere(dir.path());
    let o = ok(&["iso", s(&st), "--iso", "1e30"]);
    assert!(o.stdout.contains("empty"), "{o}");
    assert!(!o.stdout.contains("boundary edges"), "{o}");
}

/// A small file system mounted for one test (tmpfs; needs root), unmounted when dropped.
struct SmallFs(PathBuf);

impl SmallFs {
    fn mount(dir: &Path, kib: u64) -> Option<SmallFs> {
        let at = dir.join("small");
        std::fs::create_dir(&at).unwrap();
        let st = std::process::Command::new("mount")
            .args([
                "-t",
                "tmpfs",
                "-o",
                &format!("size={kib}k"),
                "tmpfs",
                s(&at),
            ])
            .stderr(std::process::Stdio::null())
            .status()
            .ok()?;
        st.success().then_some(SmallFs(at))
    }
}

impl Drop for SmallFs {
    fn drop(&mut self) {
        let _ = std::process::Command::new("umount").arg(&self.0).status();
    }
}

/// Items 4 and 18: a full disk fails the command with the path it could not write, and leaves
/// the files that were there as they were (the PNG is not replaced when the float image fails).
#[test]
fn a_full_disk_names_the_output_and_replaces_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let Some(fs) = SmallFs::mount(dir.path(), 256) else {
        // Mounting needs root and a kernel that lets this process mount: the developer machines
        // and CI run as root and do; say so where they do not.
        eprintln!("a_full_disk_names_the_output_and_replaces_nothing: cannot mount a tmpfs here");
        assert!(
            std::env::var_os("CI").is_none(),
            "CI must be able to mount a tmpfs"
        );
        return;
    };
    let st = dir.path().join("b.bvol");
    ok(&[
        "build",
        "synthetic:sphere",
        "--dims",
        "64,64,64",
        "--brick",
        "16",
        "-o",
        s(&st),
    ]);
    let png = fs.0.join("r.png");
    std::fs::write(&png, b"the user's picture").unwrap();
    let pfm = fs.0.join("r.pfm");
    fails(
        &[
            "render",
            s(&st),
            "-o",
            s(&png),
            "--size",
            "300x300",
            "--float",
            s(&pfm),
        ],
        &["r.pfm", "no space left"],
    );
    assert_file(&png, b"the user's picture");
    let mesh = fs.0.join("m.ply");
    fails(
        &["iso", s(&st), "--iso", "0", "-o", s(&mesh)],
        &["-o", "m.ply", "no space left"],
    );
    assert!(!mesh.exists());
    assert_eq!(names_in(&fs.0), ["r.png"]);
}
