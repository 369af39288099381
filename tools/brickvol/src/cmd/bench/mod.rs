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

/// The store a benchmark runs on: `store` when given, else the synthetic `dataset` at `dims` (its
/// default size when none), built with the default options into `out/PREFIX-NAME-XxYxZ.bvol`
/// unless an earlier run left it there.
pub fn ensure_store(
    store: Option<&std::path::Path>,
    dataset: &str,
    dims: Option<[usize; 3]>,
    out: &std::path::Path,
    prefix: &str,
) -> Result<std::path::PathBuf> {
    use anyhow::Context;
    if let Some(s) = store {
        return Ok(s.to_path_buf());
    }
    let dims = dims
        .or_else(|| brickvol_synthetic::default_dims(dataset))
        .with_context(|| format!("unknown dataset {dataset}"))?;
    let path = out.join(format!(
        "{prefix}-{dataset}-{}x{}x{}.bvol",
        dims[0], dims[1], dims[2]
    ));
    if !path.exists() {
        std::fs::create_dir_all(out)?;
        eprintln!("building {} …", path.display());
        let mut reader = brickvol_synthetic::dataset(dataset, Some(dims), 0)?;
        brickvol_store::build(
            reader.as_mut(),
            &path,
            &brickvol_store::BuildOptions::default(),
            &brickvol_store::NoProgress,
        )?;
    }
    Ok(path)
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
