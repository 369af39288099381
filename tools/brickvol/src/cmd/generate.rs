//! `brickvol gen`: write a synthetic dataset to a volume file.

use std::path::Path;
use std::process::ExitCode;

use anyhow::{Context, Result};
use brickvol_volume::WriteFormat;

use crate::cli::GenArgs;
use crate::outln;
use crate::output::{Output, Rules};
use crate::progress;

pub fn run(args: &GenArgs) -> Result<ExitCode> {
    let name = match (&args.name, args.list) {
        (Some(name), false) => name,
        _ => {
            for n in brickvol_synthetic::names() {
                let d = brickvol_synthetic::default_dims(n).unwrap_or([0; 3]);
                outln!(
                    "{n:<22} {:>5}×{}×{}  {}",
                    d[0],
                    d[1],
                    d[2],
                    brickvol_synthetic::describe(n)
                );
            }
            return Ok(ExitCode::SUCCESS);
        }
    };
    let output = args
        .output
        .as_deref()
        .context("gen needs -o FILE (.raw, .nrrd or .vtk)")?;
    gen_file(name, args.dims, args.seed, output, args.force)?;
    Ok(ExitCode::SUCCESS)
}

/// Writes dataset `name` to `output` (the format by its extension) under a temporary name,
/// renamed into place when complete. An existing file (or raw sidecar) is replaced only with
/// `force`; a path inside a store is refused.
pub fn gen_file(
    name: &str,
    dims: Option<[usize; 3]>,
    seed: u64,
    output: &Path,
    force: bool,
) -> Result<()> {
    // Where it may write comes first (a path in a store is refused whatever its name), then
    // the format its name asks for.
    let raw = WriteFormat::from_path(output).is_ok_and(|f| f == WriteFormat::Raw);
    let out = Output::prepare(
        output,
        &Rules {
            flag: "-o",
            replace: force,
            replace_hint: "pass --force to replace it",
            stores: &[],
            neighbours: if raw { &[".json"] } else { &[] },
        },
    )?;
    WriteFormat::from_path(output)?;
    let mut reader = brickvol_synthetic::dataset(name, dims, seed)?;
    let info = reader.info().clone();
    let bar = progress::Bar::bytes("generating", info.grid.checked_bytes(info.scalar, name)?);
    let sb = info.slice_bytes() as u64;
    brickvol_synthetic::write_dataset(reader.as_mut(), out.begin()?, 16, &mut |done, _| {
        bar.set(done as u64 * sb, 0)
    })
    .with_context(|| format!("cannot write {}", output.display()))?;
    out.commit()?;
    bar.finish();
    eprintln!(
        "wrote {} ({}×{}×{} {}, {:.1} MB)",
        output.display(),
        info.grid.dims[0],
        info.grid.dims[1],
        info.grid.dims[2],
        info.scalar,
        info.grid.checked_bytes(info.scalar, name)? as f64 / 1e6
    );
    Ok(())
}
