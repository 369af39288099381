//! Error messages: each says once what failed, where and what to do; exit codes follow one rule
//! (2: the command could not run as asked, 1: `verify` found a damaged store); library errors
//! speak of options, the CLI of flags.

use crate::common::*;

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
