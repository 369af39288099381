//! Error messages: each says once what failed, where and what to do; exit codes follow one rule
//! (2: the command could not run as asked, 1: `verify` found a damaged store); library errors
//! speak of options, the CLI of flags.

use crate::common::*;

fn count(hay: &str, needle: &str) -> usize {
    hay.matches(needle).count()
}

/// An OS error used to print twice (`path: No such file or directory (os error 2): No such file
/// or directory (os error 2)`), often with the path twice too.
#[test]
fn os_errors_print_once() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("nope.nrrd");
    let file = dir.path().join("plain-file");
    std::fs::write(&file, b"x").unwrap();
    let st = small_store(dir.path(), "s.bvol");
    let under_file = file.join("x.raw");
    let missing_store = dir.path().join("missing.bvol");
    let o_bvol = dir.path().join("o.bvol");
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (vec!["build", s(&missing), "-o", s(&o_bvol)], s(&missing)),
        (vec!["extract", s(&st), "-o", s(&under_file)], s(&file)),
        (
            vec!["gen", "sphere", "--dims", "4,4,4", "-o", s(&under_file)],
            s(&file),
        ),
        (
            vec![
                "build",
                "synthetic:sphere",
                "--dims",
                "4,4,4",
                "-o",
                s(&under_file),
            ],
            s(&file),
        ),
        (vec!["info", s(&missing_store)], s(&missing_store)),
        (
            vec!["slice", s(&missing_store), "-o", "x.png"],
            s(&missing_store),
        ),
    ];
    for (args, path) in cases {
        let o = fails(&args, &[]);
        let line = o.stderr.trim_end();
        assert_eq!(line.lines().count(), 1, "{args:?}: one line of error:\n{o}");
        assert!(
            count(line, "os error") <= 1,
            "{args:?}: the OS error once:\n{o}"
        );
        assert_eq!(count(line, path), 1, "{args:?}: the path once:\n{o}");
    }
    // The missing input says so, once, with what to check.
    let o = fails(
        &["build", s(&missing), "-o", s(&dir.path().join("o.bvol"))],
        &["no such file", "check the path"],
    );
    assert_eq!(count(&o.stderr, "os error 2"), 1, "{o}");
}

/// The exit-code rule: a path that is not there (or not a directory) is a usage error, 2, with
/// `error:`; a store that is there but damaged or incomplete is 1, with the problems on stdout.
#[test]
fn verify_exit_codes() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("missing.bvol");
    fails(&["verify", s(&missing)], &["missing.bvol", "no such file"]);
    fails(&["verify", s(&missing), "--json"], &["missing.bvol"]);
    let file = dir.path().join("file.bvol");
    std::fs::write(&file, b"x").unwrap();
    fails(&["verify", s(&file)], &["file.bvol", "not a directory"]);

    let st = small_store(dir.path(), "s.bvol");
    assert_eq!(run(&["verify", s(&st)]).code, Some(0));
    std::fs::remove_file(st.join("index.bin")).unwrap();
    let o = run(&["verify", s(&st)]);
    assert_eq!(o.code, Some(1), "{o}");
    assert!(o.stdout.contains("index.bin"), "{o}");
    let empty = dir.path().join("empty.bvol");
    std::fs::create_dir(&empty).unwrap();
    let o = run(&["verify", s(&empty)]);
    assert_eq!(o.code, Some(1), "{o}");
    assert!(o.stdout.contains("manifest.json"), "{o}");
}

/// `check_options` and the memory check said `--brick`, `--apron`, `--levels`, `--threads` and
/// `--memory`, flags of one front end. The library's errors are typed and speak of options.
#[test]
fn library_errors_name_options_not_flags() {
    use brickvol_store::{BuildOptions, NoProgress, StoreError, build};
    let dir = tempfile::tempdir().unwrap();
    let values = vec![0u16; 16 * 16 * 16];
    let cases: Vec<(BuildOptions, &str, &str)> = vec![
        (
            BuildOptions {
                brick: 48,
                ..Default::default()
            },
            "brick",
            "brick edge 48",
        ),
        (
            BuildOptions {
                brick: 8,
                apron: 5,
                ..Default::default()
            },
            "apron",
            "apron 5",
        ),
        (
            BuildOptions {
                max_levels: Some(0),
                ..Default::default()
            },
            "max_levels",
            "levels 0",
        ),
        (
            BuildOptions {
                threads: Some(0),
                ..Default::default()
            },
            "threads",
            "threads 0",
        ),
        (
            BuildOptions {
                memory: 1 << 20,
                ..Default::default()
            },
            "memory",
            "memory budget",
        ),
    ];
    for (opts, option, phrase) in cases {
        let mut reader =
            brickvol_volume::MemoryReader::new(brickvol_volume::Grid::new([16, 16, 16]), &values);
        let e = build(&mut reader, &dir.path().join("s.bvol"), &opts, &NoProgress).unwrap_err();
        let msg = e.to_string();
        assert!(
            !msg.contains("--"),
            "{option}: a flag in a library error: {msg}"
        );
        assert!(msg.contains(phrase), "{option}: {msg}");
        match e {
            StoreError::InvalidOption { option: o, .. } => assert_eq!(o, option, "{msg}"),
            other => panic!("{option}: not InvalidOption: {other:?}"),
        }
    }
    assert_no_leftovers(dir.path());
    // The CLI names its flags.
    let input = dir.path().join("in.raw");
    std::fs::write(&input, vec![0u8; 512]).unwrap();
    let base = ["build", s(&input), "--dims", "8,8,8", "--type", "u8", "-o"];
    let out = dir.path().join("c.bvol");
    for (flag, value, hint) in [
        ("--brick", "48", "--brick 48"),
        ("--apron", "40", "--apron 40"),
        ("--levels", "0", "--levels 0"),
        ("--threads", "0", "--threads 0"),
        ("--memory", "1", "--memory 1"),
    ] {
        let mut args = base.to_vec();
        args.extend([s(&out), flag, value]);
        fails(&args, &[hint]);
    }
    // Exists without --force: the CLI says how to replace it.
    let st = small_store(dir.path(), "s2.bvol");
    let mut args = base.to_vec();
    args.push(s(&st));
    fails(&args, &["already exists", "--force"]);
    let mut reader =
        brickvol_volume::MemoryReader::new(brickvol_volume::Grid::new([16, 16, 16]), &values);
    let e = build(&mut reader, &st, &BuildOptions::default(), &NoProgress).unwrap_err();
    assert!(!e.to_string().contains("--"), "{e}");
}
