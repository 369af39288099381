//! `--memory` is an honest bound: builds of thin, tall, wide and cubic volumes under small
//! budgets, with 2 and with 16 worker threads, either refuse before starting or keep the whole
//! process's peak resident memory under the budget plus a fixed allowance for what the estimate
//! does not cover (the program, its libraries and thread stacks).

use std::path::Path;

use crate::common::*;

/// Writes `bytes` bytes of a smooth field plus noise (neither uniform nor incompressible).
fn raw_file(path: &Path, bytes: usize) {
    let mut rng = Rng::new(7);
    let data: Vec<u8> = (0..bytes)
        .map(|i| ((i / 97) % 200) as u8 + (rng.next() % 16) as u8)
        .collect();
    std::fs::write(path, data).unwrap();
}

struct Built {
    estimate: u64,
    peak_rss: u64,
}

fn build(
    raw: &Path,
    out: &Path,
    dims: &str,
    ty: &str,
    brick: u32,
    mib: u64,
    threads: u32,
) -> Option<Built> {
    let (b, m, t) = (brick.to_string(), mib.to_string(), threads.to_string());
    let args = [
        "build",
        s(raw),
        "--dims",
        dims,
        "--type",
        ty,
        "--brick",
        &b,
        "--memory",
        &m,
        "--threads",
        &t,
        "-o",
        s(out),
        "--force",
        "--json",
    ];
    let o = run(&args);
    if o.code != Some(0) {
        // A refusal is allowed, and says what would fit; anything else is a failure.
        let lower = o.stderr.to_lowercase();
        assert!(
            o.code == Some(2) && lower.contains("memory budget") && lower.contains("at least"),
            "brickvol {args:?}:\n{o}"
        );
        return None;
    }
    let v: serde_json::Value = serde_json::from_str(&o.stdout).unwrap();
    Some(Built {
        estimate: v["estimated_buffer_bytes"].as_u64().unwrap(),
        peak_rss: v["peak_rss_bytes"]
            .as_u64()
            .expect("peak RSS is reported on Linux"),
    })
}

#[test]
fn small_budgets_hold_for_every_shape_and_thread_count() {
    let dir = tempfile::tempdir().unwrap();
    let raw = dir.path().join("v.raw");
    raw_file(&raw, 20 << 20);
    let out = dir.path().join("v.bvol");
    // (dims, type, brick edge, budget in MiB, whether it must build rather than refuse)
    let shapes: [(&str, &str, u32, u64, bool); 9] = [
        // One voxel per slice: a million slices, 125 000 bricks of mostly clamped copies. Before
        // the estimate counted records, histograms and their tables this ran at 43 MiB under a
        // 16 MiB budget.
        ("1,1,1000000", "i16", 16, 16, false),
        ("1,1,1000000", "i16", 16, 48, true),
        ("1,1,300000", "i16", 64, 32, true),
        ("1,1,300000", "i16", 64, 64, true),
        // Tall: 8 000 slices of 40×40.
        ("40,40,8000", "u8", 32, 16, true),
        // Wide: 3 slices of 2048×1365, whose coarse levels' statistics dominate.
        ("2048,1365,3", "i16", 64, 32, false),
        ("2048,1365,3", "i16", 64, 128, true),
        ("160,160,160", "i16", 32, 16, true),
        ("160,160,160", "i16", 32, 32, true),
    ];
    for threads in [2, 16] {
        // What a build needs beyond its buffers: the resident memory of an empty build.
        let empty = build(&raw, &out, "1,1,1", "u8", 16, 512, threads).expect("an empty build");
        // Page and allocator granularity on top (each thread's malloc arena starts a page or so).
        let allowance = empty.peak_rss + (4 << 20);
        for &(dims, ty, brick, mib, must_build) in &shapes {
            let Some(got) = build(&raw, &out, dims, ty, brick, mib, threads) else {
                assert!(
                    !must_build,
                    "{dims} {ty} brick {brick}, {threads} threads: refused under {mib} MiB"
                );
                continue;
            };
            let budget = mib << 20;
            assert!(
                got.estimate <= budget,
                "{dims}: estimate {} over {mib} MiB",
                got.estimate
            );
            assert!(
                got.peak_rss <= budget + allowance,
                "{dims} {ty} brick {brick}, {threads} threads, {mib} MiB: peak RSS {} MiB over \
                 the budget plus {} MiB (estimate {} MiB)",
                got.peak_rss >> 20,
                allowance >> 20,
                got.estimate >> 20
            );
        }
    }
    // Too small a budget is refused before anything is allocated, with what would fit.
    let o = run(&[
        "build",
        s(&raw),
        "--dims",
        "2048,1365,3",
        "--type",
        "i16",
        "--memory",
        "32",
        "-o",
        s(&out),
        "--force",
    ]);
    assert_eq!(o.code, Some(2), "{o}");
    assert!(
        o.stderr.contains("raise the memory budget to at least"),
        "{o}"
    );
}
