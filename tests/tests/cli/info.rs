//! `brickvol info --json` reports the grid, type, levels and value range of what was built.

use crate::common::*;

#[test]
fn info_json_reports_the_input() {
    let dir = tempfile::tempdir().unwrap();
    let dims = [50, 40, 30];
    // Values 100 ..= 100 + 7·(49 + 2·39 + 3·29) = 1598.
    let vol = Vol::from_fn(Ty::U16, dims, |x, y, z| {
        ((x + 2 * y + 3 * z) * 7 + 100) as f64
    });
    let input = dir.path().join("ct.raw");
    vol.write_raw(&input);
    let store = dir.path().join("ct.bvol");
    ok(&[
        "build",
        s(&input),
        "--dims",
        "50,40,30",
        "--type",
        "u16",
        "--spacing",
        "0.5,0.5,2",
        "-o",
        s(&store),
        "--brick",
        "16",
    ]);
    let j = info_json(&store);
    assert_eq!(j["dims"], serde_json::json!([50, 40, 30]), "{j}");
    assert_eq!(j["spacing"], serde_json::json!([0.5, 0.5, 2.0]), "{j}");
    assert_eq!(j["origin"], serde_json::json!([0.0, 0.0, 0.0]), "{j}");
    assert_eq!(j["type"], "u16", "{j}");
    assert_eq!(j["brick"], 16, "{j}");
    assert_eq!(j["apron"], 1, "{j}");
    assert_eq!(j["value_range"], serde_json::json!([100.0, 1598.0]), "{j}");
    assert_eq!(j["nan_voxels"], 0, "{j}");
    // 50×40×30 → 25×20×15 → 13×10×8 (one 16³ brick).
    let shapes = level_dims(dims, 16);
    assert_eq!(shapes, [[50, 40, 30], [25, 20, 15], [13, 10, 8]]);
    assert_eq!(j["levels"], 3, "{j}");
    let table = j["level_table"].as_array().expect("level_table");
    assert_eq!(table.len(), 3);
    for (l, (row, d)) in table.iter().zip(&shapes).enumerate() {
        assert_eq!(row["level"], l, "{row}");
        assert_eq!(row["dims"], serde_json::json!(d), "{row}");
    }
    // 256-bin histogram of level 0 holds every voxel.
    let counts: u64 = j["histogram"]["counts"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c.as_u64().unwrap())
        .sum();
    assert_eq!(counts, 50 * 40 * 30);

    // The text form says the same.
    let text = ok(&["info", s(&store)]).stdout;
    assert!(text.contains("50 × 40 × 30 u16"), "{text}");
    assert!(text.contains("[100, 1598]"), "{text}");
}

#[test]
fn info_json_counts_nan_and_inf() {
    let dir = tempfile::tempdir().unwrap();
    let dims = [9, 8, 7];
    let vol = Vol::from_fn(Ty::F32, dims, |x, y, z| match (x + y + z) % 11 {
        0 => f64::NAN,
        1 if x == 3 => f64::INFINITY,
        2 if x == 4 => f64::NEG_INFINITY,
        _ => x as f64 - 2.5 * y as f64 + z as f64 * 0.125,
    });
    let mut nan = 0;
    let mut inf = 0;
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for z in 0..7 {
        for y in 0..8 {
            for x in 0..9 {
                let v = vol.at(x, y, z);
                if v.is_nan() {
                    nan += 1;
                } else if v.is_infinite() {
                    inf += 1;
                } else {
                    lo = lo.min(v);
                    hi = hi.max(v);
                }
            }
        }
    }
    assert!(nan > 0 && inf > 0);
    let input = dir.path().join("f.raw");
    vol.write_raw(&input);
    let store = dir.path().join("f.bvol");
    ok(&[
        "build",
        s(&input),
        "--dims",
        "9,8,7",
        "--type",
        "f32",
        "-o",
        s(&store),
        "--brick",
        "4",
    ]);
    let j = info_json(&store);
    assert_eq!(j["type"], "f32");
    assert_eq!(j["nan_voxels"], nan, "{j}");
    assert_eq!(j["inf_voxels"], inf, "{j}");
    assert_eq!(j["value_range"], serde_json::json!([lo, hi]), "{j}");
    assert_eq!(j["levels"], level_dims(dims, 4).len(), "{j}");
}

/// A volume without a single finite value is not "every voxel is NaN": all +Inf, and a mix of
/// NaN and ±Inf, are reported as they are, in the text and in JSON.
#[test]
fn info_reports_a_volume_without_finite_values() {
    let dir = tempfile::tempdir().unwrap();
    let dims = [6, 5, 4];
    let n = 6 * 5 * 4;
    for (name, f, nan, inf) in [
        (
            "inf",
            (|_, _, _| f64::INFINITY) as fn(usize, usize, usize) -> f64,
            0,
            n,
        ),
        (
            "mix",
            |x, _, _| {
                if x % 2 == 0 {
                    f64::NAN
                } else {
                    f64::NEG_INFINITY
                }
            },
            n / 2,
            n / 2,
        ),
        ("nan", |_, _, _| f64::NAN, n, 0),
    ] {
        let vol = Vol::from_fn(Ty::F32, dims, f);
        let input = dir.path().join(format!("{name}.raw"));
        vol.write_raw(&input);
        let store = dir.path().join(format!("{name}.bvol"));
        ok(&[
            "build",
            s(&input),
            "--dims",
            "6,5,4",
            "--type",
            "f32",
            "-o",
            s(&store),
            "--brick",
            "4",
        ]);
        let j = info_json(&store);
        assert_eq!(j["value_range"], serde_json::Value::Null, "{name}: {j}");
        assert_eq!(j["nan_voxels"], nan, "{name}: {j}");
        assert_eq!(j["inf_voxels"], inf, "{name}: {j}");
        assert_eq!(j["finite_voxels"], 0, "{name}: {j}");
        let text = ok(&["info", s(&store)]).stdout;
        let range = text.lines().find(|l| l.starts_with("range")).unwrap();
        assert!(range.contains("no finite value"), "{name}: {range}");
        assert!(
            range.contains(&format!("NaN voxels {nan}")),
            "{name}: {range}"
        );
        assert!(
            range.contains(&format!("Inf voxels {inf}")),
            "{name}: {range}"
        );
        assert_eq!(
            range.contains("every voxel is NaN"),
            nan == n,
            "{name}: {range}"
        );
        ok(&["verify", s(&store)]);
    }
}

/// `brickvol info STORE | head` ends quietly when the reader goes away (no broken-pipe panic).
/// The read end is closed before the child starts, so every write it makes fails with EPIPE:
/// deterministic, where reading a few bytes and then closing raced with the child finishing
/// its output into the pipe buffer.
#[test]
fn info_into_a_closed_pipe_exits_quietly() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("s.bvol");
    ok(&[
        "build",
        "synthetic:sphere",
        "--dims",
        "24,24,24",
        "-o",
        s(&store),
    ]);
    for json in [false, true] {
        let (reader, writer) = std::io::pipe().unwrap();
        drop(reader);
        let mut cmd = std::process::Command::new(bin());
        cmd.args(["info", s(&store)]);
        if json {
            cmd.arg("--json");
        }
        let out = cmd.stdout(writer).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!err.contains("panicked"), "{err}");
        assert!(out.status.success(), "exit {:?}: {err}", out.status);
        assert!(err.is_empty(), "nothing on stderr: {err}");
    }
}

/// `info` reports the per-brick histogram table, and `--brick` one brick's record and histogram:
/// a brick of one value puts all its voxels in that value's bin.
#[test]
fn info_shows_brick_histograms() {
    let dir = tempfile::tempdir().unwrap();
    let dims = [32, 16, 16];
    // x < 16: 100; x ≥ 16: 1000 + x. Brick (0,0,0) of 16³ is all 100.
    let vol = Vol::from_fn(Ty::U16, dims, |x, _, _| {
        if x < 16 { 100.0 } else { 1000.0 + x as f64 }
    });
    let input = dir.path().join("v.raw");
    vol.write_raw(&input);
    let store = dir.path().join("v.bvol");
    ok(&[
        "build",
        s(&input),
        "--dims",
        "32,16,16",
        "--type",
        "u16",
        "-o",
        s(&store),
        "--brick",
        "16",
    ]);
    let j = info_json(&store);
    assert_eq!(j["format_version"], "1.2", "{j}");
    assert_eq!(j["brick_histograms"]["bins"], 64, "{j}");
    assert_eq!(
        j["brick_histograms"]["range"],
        serde_json::json!([100.0, 1031.0])
    );
    let out = ok(&["info", s(&store), "--json", "--brick", "0,0,0,0"]).stdout;
    let b: serde_json::Value = serde_json::from_str(&out).unwrap();
    let h: Vec<f64> = b["selected_brick"]["histogram"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert_eq!(h[0], 4096.0, "all 16³ voxels of value 100 in bin 0: {h:?}");
    assert_eq!(h.iter().sum::<f64>(), 4096.0);
    // The coarse brick holds both halves: 16·16·16 voxels of 100, the rest above 1000.
    let out = ok(&["info", s(&store), "--json", "--brick", "1,0,0,0"]).stdout;
    let b: serde_json::Value = serde_json::from_str(&out).unwrap();
    let h: Vec<f64> = b["selected_brick"]["histogram"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert_eq!((h[0], h.iter().sum::<f64>()), (4096.0, 8192.0), "{h:?}");
    let text = ok(&["info", s(&store), "--brick", "0,1,0,0"]).stdout;
    assert!(
        text.contains("level 0 brick (1,0,0)") && text.contains("histogram"),
        "{text}"
    );
    fails(
        &["info", s(&store), "--brick", "0,2,0,0"],
        &["does not exist", "2×1×1"],
    );
    fails(&["info", s(&store), "--brick", "0,1"], &["LEVEL,X,Y,Z"]);
}
