//! The build's memory budget holds: `--memory` is enforced before anything is allocated, and the
//! measured peak resident memory of the whole process stays under it.
//!
//! The build's estimate grows with its worker threads (a chunk of bricks in flight per thread),
//! so the test fixes `--threads 2`: with the default of one thread per core a 16-core machine
//! needs more than 64 MiB and the build rightly refuses to start.

use crate::common::*;

#[test]
fn peak_memory_stays_under_the_budget() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("m.bvol");
    // 512×512 i16 slices: the level-0 ring alone would be 68 slices × 512 KiB = 34 MiB, so under a
    // 64 MiB budget it must go to a scratch file.
    let common = [
        "build",
        "synthetic:ct-phantom",
        "--dims",
        "512,512,160",
        "-o",
        s(&store),
        "--force",
        "--json",
        "--threads",
        "2",
    ];
    let o = ok(&[&common[..], &["--memory", "64"]].concat());
    let v: serde_json::Value = serde_json::from_str(&o.stdout).unwrap();
    let budget = 64u64 << 20;
    let est = v["estimated_buffer_bytes"].as_u64().unwrap();
    let rss = v["peak_rss_bytes"]
        .as_u64()
        .expect("peak RSS is reported on Linux");
    assert!(est <= budget, "estimate {est} over the budget");
    // The whole process (binary, libraries, thread stacks and buffers) stays under the budget.
    assert!(
        rss <= budget,
        "peak RSS {} MiB over the 64 MiB budget",
        rss >> 20
    );
    ok(&["verify", s(&store)]);

    // Keeping the ring in memory cannot fit that budget, and the build says so before starting.
    fails(
        &[&common[..], &["--memory", "64", "--spill", "off"]].concat(),
        &["memory budget", "MiB"],
    );
}
