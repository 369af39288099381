//! Build flags end to end: `--filter max`, `--no-shuffle`, and `--threads` not changing a byte.

use crate::common::*;

/// A u16 volume with structure and noise over several 8³ bricks, written to `dir/in.raw`.
fn input(dir: &std::path::Path, dims: [usize; 3]) -> (Vol, std::path::PathBuf) {
    let mut rng = Rng::new(42);
    let vol = Vol::from_fn(Ty::U16, dims, |x, y, z| {
        ((x * 37 + y * 11 + z * 5) % 1000) as f64 + (rng.unit() * 3000.0).floor()
    });
    let p = dir.join("in.raw");
    vol.write_raw(&p);
    (vol, p)
}

fn dims_arg(d: [usize; 3]) -> String {
    format!("{},{},{}", d[0], d[1], d[2])
}

/// `--filter max`: every level-1 voxel is the maximum of its (up to 8) level-0 children, read
/// back with `extract`; the manifest records the filter.
#[test]
fn filter_max_takes_the_max_of_the_children() {
    let dir = tempfile::tempdir().unwrap();
    let dims = [21, 18, 17];
    let (vol, raw) = input(dir.path(), dims);
    let st = dir.path().join("max.bvol");
    ok(&[
        "build",
        s(&raw),
        "--dims",
        &dims_arg(dims),
        "--type",
        "u16",
        "-o",
        s(&st),
        "--brick",
        "8",
        "--filter",
        "max",
    ]);
    assert_eq!(info_json(&st)["filter"], "max");
    let l1 = dir.path().join("l1.raw");
    ok(&["extract", s(&st), "--level", "1", "-o", s(&l1)]);
    let nd = dims.map(|d| d.div_ceil(2));
    let got = read_raw(&l1, Ty::U16, nd);
    let want = Vol::from_fn(Ty::U16, nd, |x, y, z| {
        let mut m = f64::NEG_INFINITY;
        for zz in 2 * z..(2 * z + 2).min(dims[2]) {
            for yy in 2 * y..(2 * y + 2).min(dims[1]) {
                for xx in 2 * x..(2 * x + 2).min(dims[0]) {
                    m = m.max(vol.at(xx, yy, zz));
                }
            }
        }
        m
    });
    assert_same(&got, &want, false, "level 1 under --filter max");
    ok(&["verify", s(&st)]);
}

/// `--no-shuffle`: the store opens, verifies, reads back bit for bit and says it is unshuffled.
#[test]
fn no_shuffle_round_trips() {
    let dir = tempfile::tempdir().unwrap();
    let dims = [30, 20, 19];
    let (vol, raw) = input(dir.path(), dims);
    let mut stores = Vec::new();
    for (name, extra) in [("plain.bvol", Some("--no-shuffle")), ("shuf.bvol", None)] {
        let st = dir.path().join(name);
        let mut args = vec![
            "build",
            s(&raw),
            "--dims",
            "30,20,19",
            "--type",
            "u16",
            "-o",
            s(&st),
            "--brick",
            "8",
        ];
        args.extend(extra);
        ok(&args);
        stores.push(st);
    }
    let (plain, shuf) = (&stores[0], &stores[1]);
    assert_eq!(info_json(plain)["shuffle"], false);
    assert_eq!(info_json(shuf)["shuffle"], true);
    let text = ok(&["info", s(plain)]).stdout;
    assert!(!text.contains("byte shuffle"), "{text}");
    ok(&["verify", s(plain)]);
    let out = dir.path().join("l0.raw");
    ok(&["extract", s(plain), "-o", s(&out)]);
    assert_same(
        &read_raw(&out, Ty::U16, dims),
        &vol,
        false,
        "--no-shuffle level 0",
    );
    // The payloads really differ (the flag reached the encoder), the levels do not.
    assert_ne!(
        std::fs::read(plain.join("data.bin")).unwrap(),
        std::fs::read(shuf.join("data.bin")).unwrap()
    );
    for level in ["1", "2"] {
        let (a, b) = (dir.path().join("a.raw"), dir.path().join("b.raw"));
        ok(&["extract", s(plain), "--level", level, "-o", s(&a)]);
        ok(&["extract", s(shuf), "--level", level, "-o", s(&b)]);
        assert!(
            std::fs::read(&a).unwrap() == std::fs::read(&b).unwrap(),
            "level {level}"
        );
    }
}

/// The thread count changes how the work is split, never the store: index.bin and data.bin are
/// byte-identical with `--threads 1` and `--threads 2` (several brick rows, every level).
#[test]
fn threads_do_not_change_the_store() {
    let dir = tempfile::tempdir().unwrap();
    let dims = [70, 45, 40];
    let (_, raw) = input(dir.path(), dims);
    let mut stores = Vec::new();
    for t in ["1", "2"] {
        let st = dir.path().join(format!("t{t}.bvol"));
        ok(&[
            "build",
            s(&raw),
            "--dims",
            &dims_arg(dims),
            "--type",
            "u16",
            "-o",
            s(&st),
            "--brick",
            "8",
            "--threads",
            t,
        ]);
        stores.push(st);
    }
    for f in ["index.bin", "data.bin"] {
        let (a, b) = (
            std::fs::read(stores[0].join(f)).unwrap(),
            std::fs::read(stores[1].join(f)).unwrap(),
        );
        assert!(a == b, "{f} differs between --threads 1 and --threads 2");
    }
}
