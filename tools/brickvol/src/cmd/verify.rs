//! `brickvol verify`: every checksum, index bound and brick min/max of a store.

use std::path::Path;
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use brickvol_store::verify;

use crate::outln;
use crate::progress;

/// Exit status: 2 (an error) when `store` does not exist or is not a directory: there is nothing
/// to verify, the path is wrong. 1 when it is a directory that is not a good store (damaged,
/// incomplete, unreadable or not a store at all), with every problem on stdout. 0 when every
/// check passes.
pub fn run(store: &Path, sample: usize, json: bool) -> Result<ExitCode> {
    let meta =
        std::fs::metadata(store).with_context(|| format!("cannot verify {}", store.display()))?;
    if !meta.is_dir() {
        bail!(
            "cannot verify {}: not a directory; a store is a directory (NAME.bvol) holding manifest.json, index.bin and data.bin",
            store.display()
        );
    }
    let bar = progress::Bar::count("verifying bricks");
    let report = verify(store, sample, &|done, total| bar.set(done, total));
    bar.finish();
    if json {
        outln!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        for p in &report.problems {
            outln!("BAD  {p}");
        }
        outln!(
            "{}: {} bricks, {} payloads checked, {} min/max checked, {} problem(s)",
            store.display(),
            report.bricks,
            report.payloads_checked,
            report.minmax_checked,
            report.problems.len()
        );
    }
    Ok(if report.ok() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}
