//! Crash safety: a build that fails midway leaves neither the store nor its work directory.

use std::io::Write;
use std::path::Path;
use std::process::Command;

use crate::common::*;

fn assert_no_store(out: &Path) {
    let partial = brickvol_store::partial_path(out);
    assert!(!partial.exists(), "{} was left behind", partial.display());
    if out.exists() {
        assert!(
            brickvol_store::Store::open(out).is_err(),
            "{} opens as a store after a failed build",
            out.display()
        );
    }
}

/// A gzip NRRD cut in the middle of its data: the reader fails after several brick rows were
/// already written.
#[test]
fn reader_failing_midway_leaves_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let vol = crate::roundtrip::test_volume(Ty::I16, [32, 32, 96], 11);
    let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    gz.write_all(&vol.bytes).unwrap();
    let data = gz.finish().unwrap();
    let header = "NRRD0004\ntype: short\ndimension: 3\nsizes: 32 32 96\nendian: little\n\
                  encoding: gzip\n\n";
    let path = dir.path().join("cut.nrrd");
    let mut bytes = header.as_bytes().to_vec();
    bytes.extend_from_slice(&data[..data.len() * 2 / 3]);
    std::fs::write(&path, &bytes).unwrap();

    // The whole file builds (so the failure below is the cut, not the header).
    let whole = dir.path().join("whole.nrrd");
    let mut all = header.as_bytes().to_vec();
    all.extend_from_slice(&data);
    std::fs::write(&whole, all).unwrap();
    ok(&[
        "build",
        s(&whole),
        "-o",
        s(&dir.path().join("whole.bvol")),
        "--brick",
        "16",
    ]);

    let out = dir.path().join("cut.bvol");
    fails_midway(
        &["build", s(&path), "-o", s(&out), "--brick", "16"],
        &["cut.nrrd"],
    );
    assert!(!out.exists(), "a failed build left {}", out.display());
    assert_no_store(&out);

    // Replacing a good store with a failing build keeps the good one.
    let good = dir.path().join("whole.bvol");
    let before = std::fs::read(good.join("manifest.json")).unwrap();
    fails_midway(
        &[
            "build",
            s(&path),
            "-o",
            s(&good),
            "--brick",
            "16",
            "--force",
        ],
        &["cut.nrrd"],
    );
    assert_eq!(std::fs::read(good.join("manifest.json")).unwrap(), before);
    assert_eq!(run(&["verify", s(&good)]).code, Some(0));
    assert!(!brickvol_store::partial_path(&good).exists());
}

/// Unmounts on drop, so a failing assertion does not leave the tmpfs mounted.
struct Mount<'a>(&'a Path);

impl Drop for Mount<'_> {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(self.0).status();
    }
}

/// A full disk mid-build: the build fails with the I/O error and leaves no store. Needs root to
/// mount a 2 MiB tmpfs; CI runs as root, so it runs there. Elsewhere the mount is refused and the
/// test prints a note and passes without checking anything.
#[test]
fn full_disk_fails_cleanly() {
    let dir = tempfile::tempdir().unwrap();
    let mnt = dir.path().join("small");
    std::fs::create_dir(&mnt).unwrap();
    let mounted = Command::new("mount")
        .args(["-t", "tmpfs", "-o", "size=2m", "tmpfs"])
        .arg(&mnt)
        .stderr(std::process::Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if !mounted {
        eprintln!("not root (or mount not permitted): full-disk test not run");
        return;
    }
    let _guard = Mount(&mnt);
    // 16 MiB of noise: LZ4 cannot shrink it, so the store needs about as much space.
    let mut rng = Rng::new(5);
    let mut bytes = vec![0u8; 256 * 256 * 256];
    for c in bytes.chunks_mut(8) {
        c.copy_from_slice(&rng.next().to_le_bytes()[..c.len()]);
    }
    let input = dir.path().join("noise.raw");
    std::fs::write(&input, &bytes).unwrap();
    drop(bytes);
    let out = mnt.join("s.bvol");
    fails_midway(
        &[
            "build",
            s(&input),
            "--dims",
            "256,256,256",
            "--type",
            "u8",
            "-o",
            s(&out),
        ],
        &["No space left on device"],
    );
    assert_no_store(&out);
}
