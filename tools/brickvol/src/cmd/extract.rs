//! `brickvol extract`: a level (or a region of it) back into a volume file.

use std::process::ExitCode;

use anyhow::{Context, Result};
use brickvol_volume::{Region, WriteFormat, create_writer_oriented};

use crate::cli::ExtractArgs;
use crate::output::{Output, Rules};
use crate::progress;

/// Writes the volume under a temporary name and renames it (and a raw file's sidecar) into place
/// only when it is complete: a failure leaves whatever was at `-o` as it was.
pub fn run(args: &ExtractArgs) -> Result<ExitCode> {
    let (path, level, output) = (&args.store, args.level, &args.output);
    // Where it may write comes first (a path in a store is refused whatever its name), then
    // the format its name asks for.
    let raw = WriteFormat::from_path(output).is_ok_and(|f| f == WriteFormat::Raw);
    let out = Output::prepare(
        output,
        &Rules {
            flag: "-o",
            replace: true,
            replace_hint: "",
            stores: &[path.as_path()],
            neighbours: if raw { &[".json"] } else { &[] },
        },
    )?;
    WriteFormat::from_path(output)?;
    let store = super::open_store(path, 64 << 20)?;
    super::check_level(&store, path, level)?;
    let dims = store.level(level)?.dims;
    let region = match &args.region {
        Some(r) => {
            let r = Region::parse(r)?;
            r.validate_within(dims)
                .with_context(|| format!("level {level} is {dims:?}"))?;
            r
        }
        None => Region::whole(dims),
    };
    // Level-l voxel i sits at level-0 coordinate 2^l·i + (2^l − 1)/2 (the layout's transform).
    let grid = store
        .layout()
        .region_grid(level, region)
        .context("the level was checked")?;
    let mut writer =
        create_writer_oriented(out.begin()?, grid, store.scalar(), store.orientation())?;
    let bar = progress::Bar::bytes("extracting", grid.checked_bytes(store.scalar(), "extract")?);
    let mut done = 0u64;
    store.for_each_slab(level, region, |_, bytes| {
        writer.write_slices(bytes)?;
        done += bytes.len() as u64;
        bar.set(done, 0);
        Ok(())
    })?;
    writer.finish()?;
    out.commit()?;
    bar.finish();
    eprintln!(
        "wrote {} ({:?} {} of level {level})",
        output.display(),
        region.dims(),
        store.scalar()
    );
    Ok(ExitCode::SUCCESS)
}
