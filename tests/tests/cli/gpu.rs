//! `brickvol render --gpu`: the wgpu renderer through the CLI, on every adapter present (Mesa's
//! llvmpipe through GL/EGL and lavapipe through Vulkan run everywhere), held to the CPU
//! renderer's frame; adapters listed; bad input refused with the CPU renderer's words.

use crate::common::{ct_store, fails, ok, run, s};

/// The backends with an adapter here, from `--adapter list` (`… (vulkan) — …`). None found:
/// under `CI=true` that is a failure, else the test says why it skips.
fn backends() -> Vec<&'static str> {
    let o = run(&["render", "--adapter", "list"]);
    let found: Vec<&'static str> = ["vulkan", "gl"]
        .into_iter()
        .filter(|b| o.code == Some(0) && o.stdout.contains(&format!("({b})")))
        .collect();
    if found.is_empty() {
        let why = format!("no GPU adapter (render --adapter list):\n{o}");
        assert!(std::env::var("CI").as_deref() != Ok("true"), "{why}");
        eprintln!("skipped: {why}");
    }
    found
}

/// A PFM's width, height and RGB floats (rows from the bottom, as written).
fn pfm(path: &std::path::Path) -> (usize, usize, Vec<f32>) {
    let b = std::fs::read(path).unwrap();
    let mut lines = 0;
    let mut at = 0;
    while lines < 3 {
        if b[at] == b'\n' {
            lines += 1;
        }
        at += 1;
    }
    let head = std::str::from_utf8(&b[..at]).unwrap();
    let dims: Vec<usize> = head
        .lines()
        .nth(1)
        .unwrap()
        .split(' ')
        .map(|v| v.parse().unwrap())
        .collect();
    let px = b[at..]
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    (dims[0], dims[1], px)
}

/// PSNR (dB, peak 1) and the largest channel difference of two float images.
fn psnr(a: &[f32], b: &[f32]) -> (f64, f32) {
    assert_eq!(a.len(), b.len());
    let mse = a
        .iter()
        .zip(b)
        .map(|(x, y)| f64::from(x - y).powi(2))
        .sum::<f64>()
        / a.len() as f64;
    let max = a
        .iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0f32, f32::max);
    (10.0 * (1.0 / mse.max(1e-20)).log10(), max)
}

/// On each adapter, a shaded DVR frame, a MIP and an isosurface of the CT phantom equal the CPU
/// renderer's (PSNR ≥ 40 dB), and the JSON has every CPU key and the GPU's own.
#[test]
fn gpu_frames_equal_the_cpu_frames_on_every_adapter() {
    let found = backends();
    if found.is_empty() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let store = ct_store(dir.path());
    let (png, cpu_pfm, gpu_pfm) = (
        dir.path().join("r.png"),
        dir.path().join("cpu.pfm"),
        dir.path().join("gpu.pfm"),
    );
    let scenes: [&[&str]; 3] = [
        &[
            "--preset",
            "ct-bone",
            "--azimuth",
            "30",
            "--elevation",
            "10",
        ],
        &["--preset", "ct-bone", "--mode", "mip", "--no-shade"],
        &["--preset", "ct-bone", "--mode", "iso", "--iso", "300"],
    ];
    for backend in found {
        for scene in scenes {
            let base = |gpu: bool| {
                let out = if gpu { s(&gpu_pfm) } else { s(&cpu_pfm) };
                let mut a = vec!["render", s(&store), "-o", s(&png), "--size", "40x32"];
                a.extend(["--tolerance", "0", "--float", out]);
                a.extend(scene);
                a
            };
            ok(&base(false));
            let mut g = base(true);
            g.extend(["--gpu", "--adapter", backend, "--json"]);
            let o = ok(&g);
            let j: serde_json::Value = serde_json::from_str(&o.stdout).unwrap();
            for key in [
                "seconds",
                "samples",
                "bricks_used",
                "bytes_read",
                "error_estimate",
                "progressive",
                "gpu_seconds",
                "gpu_frames",
                "bricks_requested",
                "bricks_uploaded",
                "bytes_uploaded",
                "pool_bytes",
                "pool_slots",
                "adapter",
            ] {
                assert!(j.get(key).is_some(), "{key} missing on {backend}: {j}");
            }
            assert_eq!(j["renderer"], "gpu");
            // Every brick at level 0: the estimate is exactly 0.
            assert_eq!(j["error_estimate"], 0.0, "{j}");
            assert_eq!(j["progressive"], false, "{j}");
            assert!(j["pool_bytes"].as_u64().unwrap() <= j["gpu_budget_bytes"].as_u64().unwrap());
            let (a, b) = (pfm(&cpu_pfm), pfm(&gpu_pfm));
            assert_eq!((a.0, a.1), (b.0, b.1));
            let (db, max) = psnr(&a.2, &b.2);
            assert!(
                db >= 40.0,
                "{backend} {scene:?}: {db:.1} dB, max error {max} against the CPU frame"
            );
        }
    }
}

/// Over coarser bricks the GPU frame's error is unknown (it estimates none yet): null, not 0.
#[test]
fn a_coarse_gpu_frame_reports_its_error_as_unknown() {
    let Some(backend) = backends().first().copied() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let store = ct_store(dir.path());
    let png = dir.path().join("r.png");
    let o = ok(&[
        "render",
        s(&store),
        "-o",
        s(&png),
        "--size",
        "40x32",
        "--tolerance",
        "8",
        "--gpu",
        "--adapter",
        backend,
        "--json",
    ]);
    let j: serde_json::Value = serde_json::from_str(&o.stdout).unwrap();
    let coarse: u64 = j["bricks_per_level"].as_array().unwrap()[1..]
        .iter()
        .map(|v| v.as_u64().unwrap())
        .sum();
    assert!(coarse > 0, "a coarse cut: {j}");
    assert!(
        j["error_estimate"].is_null() && j["error_estimate_max"].is_null(),
        "{j}"
    );
}

/// Adapters are listed; a bad scene gets the CPU renderer's error word for word; an unknown
/// adapter lists those there; --adapter without --gpu says what to add.
#[test]
fn gpu_flags_and_bad_input_are_clear() {
    let found = backends();
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("s.bvol");
    ok(&[
        "build",
        "synthetic:sphere",
        "--dims",
        "16,16,16",
        "-o",
        s(&store),
    ]);
    let png = dir.path().join("r.png");
    fails(
        &["render", s(&store), "-o", s(&png), "--adapter", "gl"],
        &["add --gpu"],
    );
    fails(&["render", s(&store)], &["-o"]);
    if found.is_empty() {
        return;
    }
    let o = ok(&["render", "--adapter", "list"]);
    assert!(o.stdout.contains("3D textures up to"), "{o}");
    fails(
        &[
            "render",
            s(&store),
            "-o",
            s(&png),
            "--gpu",
            "--adapter",
            "no-such-gpu",
        ],
        &["no GPU adapter matches", "no-such-gpu"],
    );
    for bad in [
        &["--step", "0"][..],
        &["--mode", "iso"],
        &["--size", "20000x20000"],
        &["--preset", "bones"],
    ] {
        let mut cpu = vec!["render", s(&store), "-o", s(&png)];
        cpu.extend(bad);
        let mut gpu = cpu.clone();
        gpu.push("--gpu");
        let (c, g) = (fails(&cpu, &[]), fails(&gpu, &[]));
        assert_eq!(c.stderr, g.stderr, "{bad:?}: the GPU's words differ");
    }
}

/// `bench render --gpu`: every configuration has a GPU row, labelled with its adapter, and its
/// error against the shared reference is the CPU row's (the CSV's RMSE within 1e-3 of it and
/// within 0.5 dB).
#[test]
fn bench_render_gpu_rows_match_the_cpu_rows_against_one_reference() {
    let found = backends();
    if found.is_empty() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let store = ct_store(dir.path());
    for backend in found {
        let out = dir.path().join(format!("bench-{backend}"));
        ok(&[
            "bench",
            "render",
            "--store",
            s(&store),
            "--out",
            s(&out),
            "--size",
            "32x24",
            "--runs",
            "1",
            "--tolerances",
            "1",
            "--gpu",
            "--adapter",
            backend,
        ]);
        let csv = std::fs::read_dir(&out)
            .unwrap()
            .map(|e| e.unwrap().path())
            .find(|p| p.extension().is_some_and(|x| x == "csv"))
            .expect("a CSV report");
        let text = std::fs::read_to_string(&csv).unwrap();
        let mut lines = text.lines().filter(|l| !l.starts_with('#'));
        let head = csv_fields(lines.next().unwrap());
        let col = |name: &str| head.iter().position(|h| h.contains(name)).unwrap();
        let (name_c, rmse_c) = (col("configuration"), col("RMSE"));
        let rows: Vec<Vec<String>> = lines.map(csv_fields).collect();
        let cpu: Vec<&Vec<String>> = rows
            .iter()
            .filter(|r| !r[name_c].starts_with("GPU"))
            .collect();
        assert!(cpu.len() >= 4, "{text}");
        for c in cpu {
            let g = rows
                .iter()
                .find(|r| r[name_c].starts_with(&format!("GPU {} [", c[name_c])))
                .unwrap_or_else(|| panic!("no GPU row for {}:\n{text}", c[name_c]));
            assert!(g[name_c].contains(&format!("({backend})")), "{}", g[name_c]);
            let (a, b): (f64, f64) = (c[rmse_c].parse().unwrap(), g[rmse_c].parse().unwrap());
            let db = 20.0 * (a.max(1e-9) / b.max(1e-9)).log10();
            assert!(
                (a - b).abs() <= 1e-3 && db.abs() <= 0.5,
                "{}: CPU RMSE {a}, GPU {b}\n{text}",
                c[name_c]
            );
        }
    }
}

/// The fields of one CSV line (double quotes around fields with commas).
fn csv_fields(line: &str) -> Vec<String> {
    let (mut out, mut cur, mut quoted) = (Vec::new(), String::new(), false);
    for ch in line.chars() {
        match ch {
            '"' => quoted = !quoted,
            ',' if !quoted => out.push(std::mem::take(&mut cur)),
            _ => cur.push(ch),
        }
    }
    out.push(cur);
    out
}
