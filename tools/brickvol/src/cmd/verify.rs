//! `brickvol verify`: every checksum, index bound and brick min/max of a store.

use std::path::Path;
use std::process::ExitCode;

use anyhow::Result;
use brickvol_store::verify;

use crate::outln;
use crate::progress;

pub fn run(store: &Path, sample: usize, json: bool) -> Result<ExitCode> {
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
