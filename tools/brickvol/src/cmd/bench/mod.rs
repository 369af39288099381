//! `brickvol bench`: one module per benchmark; each writes its table (markdown and CSV) and plot
//! through [`brickvol_benches::report`], headed by the machine and the date.

mod build;
mod iso;
pub mod render;
mod view;

use std::process::ExitCode;

use std::path::Path;

use anyhow::{Context, Result, bail};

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
        } => {
            if let Some(n) = threads {
                crate::limits::threads("--threads", n)?;
            }
            check_out(&out)?;
            build::run(&dataset, dims, &out, runs.max(1), sweep, cold, threads)
        }
        BenchCommand::Iso {
            dataset,
            dims,
            store,
            iso,
            out,
            runs,
            cache,
            sweep,
        } => {
            check_out(&out)?;
            iso::run(&iso::IsoBench {
                cache_bytes: cache_bytes(cache)?,
                dataset,
                dims,
                store,
                isos: iso,
                out,
                runs: runs.max(1),
                sweep,
            })
        }
        BenchCommand::View {
            dataset,
            dims,
            store,
            out,
            size,
            frames,
            preset,
            cache,
            renderers,
            adapter,
            gpu_budget,
        } => {
            check_out(&out)?;
            if !(16..=16384).contains(&size.0) || !(16..=16384).contains(&size.1) {
                bail!(
                    "--size {}x{}: give each side within 16..=16384",
                    size.0,
                    size.1
                );
            }
            if frames == 0 {
                bail!("--frames 0: the orbit takes at least 1 frame");
            }
            view::run(&view::ViewBench {
                cache_bytes: cache_bytes(cache)?,
                dataset,
                dims,
                store,
                out,
                size,
                frames,
                preset,
                cache_mib: cache,
                renderers,
                adapter,
                gpu_budget_mib: gpu_budget,
            })
        }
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
            gpu,
            adapter,
        } => {
            check_out(&out)?;
            render::run(&render::RenderBench {
                cache_bytes: cache_bytes(cache)?,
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
                gpu,
                adapter,
            })
        }
    }
}

/// `--cache MIB` in bytes: at least 1 MiB, and no more than a u64 holds (`MIB << 20` would wrap,
/// so 2^44 MiB became a budget of 0).
pub fn cache_bytes(mib: u64) -> Result<u64> {
    if mib == 0 {
        bail!("--cache 0: the cache budget must be at least 1 MiB");
    }
    mib.checked_mul(1 << 20).with_context(|| {
        format!(
            "--cache {mib}: {mib} MiB does not fit in 64 bits of bytes (at most {} MiB)",
            u64::MAX >> 20
        )
    })
}

/// Refuses an `--out` folder before any work: one that exists and is not a folder, and one that
/// is a store or lies inside one; then creates it and checks that it takes a file, so that a
/// folder that cannot be written fails here, named, and not after the whole run.
pub fn check_out(out: &Path) -> Result<()> {
    if let Ok(m) = std::fs::metadata(out)
        && !m.is_dir()
    {
        bail!(
            "--out {}: exists and is not a folder (the reports are written into a folder)",
            out.display()
        );
    }
    // The nearest existing ancestor, resolved, stands for the folder while it does not exist.
    let mut probe = out.to_path_buf();
    let resolved = loop {
        if let Ok(p) = probe.canonicalize() {
            break Some(p);
        }
        if !probe.pop() || probe.as_os_str().is_empty() {
            break std::env::current_dir().ok();
        }
    };
    if let Some(inside) = resolved
        .as_deref()
        .and_then(|r| r.ancestors().find(|a| crate::output::is_store_dir(a)))
    {
        bail!(
            "--out {}: {} is a store; write the reports outside it",
            out.display(),
            inside.display()
        );
    }
    std::fs::create_dir_all(out)
        .with_context(|| format!("--out {}: cannot create the folder", out.display()))?;
    let probe = out.join(format!(".brickvol-bench-{}", std::process::id()));
    std::fs::write(&probe, b"")
        .with_context(|| format!("--out {}: cannot write into the folder", out.display()))?;
    std::fs::remove_file(&probe).ok();
    Ok(())
}

/// The name a store's reports carry: its directory name without `.bvol` (`head.bvol` → `head`),
/// so runs on different stores do not overwrite each other's reports.
pub fn store_name(path: &Path) -> String {
    let p = path.canonicalize().unwrap_or_else(|_| path.to_path_buf());
    p.file_stem()
        .or_else(|| p.file_name())
        .map_or_else(|| "store".into(), |s| s.to_string_lossy().into_owned())
}

/// The store a benchmark runs on: `store` when given, else the synthetic `dataset` at `dims` (its
/// default size when none), built with the default options into `out/PREFIX-NAME-XxYxZ.bvol`
/// unless an earlier run left it there.
pub fn ensure_store(
    store: Option<&Path>,
    dataset: &str,
    dims: Option<[usize; 3]>,
    out: &Path,
    prefix: &str,
) -> Result<std::path::PathBuf> {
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
