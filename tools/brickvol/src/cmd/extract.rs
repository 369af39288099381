//! `brickvol extract`: a level (or a region of it) back into a volume file.

use std::process::ExitCode;

use anyhow::{Context, Result};
use brickvol_volume::{Region, create_writer};

use crate::cli::ExtractArgs;
use crate::progress;

pub fn run(args: &ExtractArgs) -> Result<ExitCode> {
    let output = &args.output;
    if let Err(e) = extract(args) {
        // Never leave a partial output (or its sidecar) that looks like a result.
        let _ = std::fs::remove_file(output);
        let mut side = output.clone().into_os_string();
        side.push(".json");
        let _ = std::fs::remove_file(side);
        return Err(e);
    }
    Ok(ExitCode::SUCCESS)
}

fn extract(args: &ExtractArgs) -> Result<()> {
    let (path, level, output) = (&args.store, args.level, &args.output);
    let store = super::open_store(path, 64 << 20)?;
    super::check_level(&store, path, level)?;
    let dims = store.level(level).dims;
    let region = match &args.region {
        Some(r) => {
            let r = Region::parse(r)?;
            r.validate_within(dims)
                .with_context(|| format!("level {level} is {dims:?}"))?;
            r
        }
        None => Region::whole(dims),
    };
    let m = store.manifest();
    let f = (1usize << level) as f64;
    let grid = brickvol_volume::Grid {
        dims: region.dims(),
        spacing: m.spacing.map(|s| s * f),
        // Level-l voxel i sits at level-0 coordinate 2^l·i + (2^l − 1)/2.
        origin: std::array::from_fn(|a| {
            m.origin[a] + ((region.lo[a] as f64) * f + (f - 1.0) / 2.0) * m.spacing[a]
        }),
    };
    let mut writer = create_writer(output, grid, store.scalar())?;
    let bar = progress::Bar::bytes("extracting", grid.checked_bytes(store.scalar(), "extract")?);
    let mut done = 0u64;
    store.for_each_slab(level, region, |_, bytes| {
        writer.write_slices(bytes)?;
        done += bytes.len() as u64;
        bar.set(done, 0);
        Ok(())
    })?;
    writer.finish()?;
    bar.finish();
    eprintln!(
        "wrote {} ({:?} {} of level {level})",
        output.display(),
        region.dims(),
        store.scalar()
    );
    Ok(())
}
