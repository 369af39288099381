//! `brickvol bench`: one module per benchmark; each writes its table (markdown and CSV) and plot
//! through [`brickvol_benches::report`], headed by the machine and the date.

mod build;
mod iso;
pub mod render;

use std::process::ExitCode;

use anyhow::Result;

use crate::cli::BenchCommand;

pub fn run(cmd: BenchCommand) -> Result<ExitCode> {
    match cmd {
        BenchCommand::Build {
            dataset,
            dims,
            out,
            runs,
            sweep,
            cold,
            threads,
        } => build::run(&dataset, dims, &out, runs.max(1), sweep, cold, threads),
        BenchCommand::Iso {
            dataset,
            dims,
            store,
            iso,
            out,
            runs,
            cache,
            sweep,
        } => iso::run(&iso::IsoBench {
            dataset,
            dims,
            store,
            isos: iso,
            out,
            runs: runs.max(1),
            cache_mib: cache,
            sweep,
        }),
        BenchCommand::Render {
            dataset,
            dims,
            store,
            out,
            size,
            runs,
            preset,
            tolerances,
            azimuth,
            elevation,
            cache,
            mip,
            only,
        } => render::run(&render::RenderBench {
            dataset,
            dims,
            store,
            out,
            size,
            runs: runs.max(1),
            preset,
            tolerances,
            azimuth,
            elevation,
            cache_mib: cache,
            mip,
            only,
        }),
    }
}

/// The median of `v` (sorted in place); 0 for an empty slice.
pub fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Minimum and maximum of `v` (`(inf, -inf)` when empty).
pub fn min_max(v: &[f64]) -> (f64, f64) {
    v.iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &x| {
            (lo.min(x), hi.max(x))
        })
}
