//! `brickvol slice`: an axis-aligned slice of a level as an 8-bit PNG with window/level.

use std::path::Path;
use std::process::ExitCode;

use anyhow::{Result, bail};
use brickvol_store::StoreOptions;
use brickvol_volume::Region;

use crate::cli::{Axis, SliceArgs};
use crate::output::Output;

pub fn run(args: &SliceArgs) -> Result<ExitCode> {
    slice_png(
        &args.store,
        args.axis,
        args.index,
        args.level,
        args.window,
        &args.output,
    )?;
    Ok(ExitCode::SUCCESS)
}

pub fn slice_png(
    path: &Path,
    axis: Axis,
    index: Option<usize>,
    level: usize,
    window: Option<(f64, f64)>,
    output: &Path,
) -> Result<()> {
    let out = Output::from_store(output, "-o", path)?;
    let format = super::image_format(output)?;

    let store = super::open_store(path, StoreOptions::default().cache_bytes)?;
    super::check_level(&store, path, level)?;
    let d = store.level(level)?.dims;
    let a = axis.index();
    let i = index.unwrap_or(d[a] / 2);
    if i >= d[a] {
        bail!(
            "--index {i} is outside 0..{} along {}",
            d[a],
            brickvol_volume::AXES[a]
        );
    }
    let mut lo = [0; 3];
    let mut hi = d;
    lo[a] = i;
    hi[a] = i + 1;
    let region = Region::new(lo, hi);
    let mut bytes = vec![0u8; region.dims().iter().product::<usize>() * store.scalar().size()];
    store.read_region_into(level, region, &mut bytes, false)?;
    let values: Vec<f64> = brickvol_volume::with_scalar!(store.scalar(), T => {
        cast::<T>(&bytes).iter().map(|v| brickvol_volume::Scalar::to_f64(*v)).collect()
    });
    let (w, h) = match a {
        0 => (d[1], d[2]),
        1 => (d[0], d[2]),
        _ => (d[0], d[1]),
    };
    let (c, width) = window.unwrap_or_else(|| {
        let [lo, hi] = store.manifest().value_range.unwrap_or([0.0, 1.0]);
        ((lo + hi) / 2.0, (hi - lo).max(1e-12))
    });
    let mut img = image::GrayImage::new(w as u32, h as u32);
    for (n, v) in values.iter().enumerate() {
        let (x, y) = (n % w, n / w);
        let g = if v.is_nan() {
            0.0
        } else {
            ((v - (c - width / 2.0)) / width).clamp(0.0, 1.0) * 255.0
        };
        // Row r of the image is index r of the slice's second axis (y for z-slices, z otherwise),
        // the index-space convention of DICOM viewers.
        img.put_pixel(x as u32, y as u32, image::Luma([g.round() as u8]));
    }
    // Written under a temporary name, synced, then renamed over whatever was at -o.
    out.write_with(|w| img.write_to(w, format).map_err(std::io::Error::other))?;
    eprintln!(
        "wrote {} ({}×{} slice {} = {i} of level {level}, window {c},{width})",
        output.display(),
        w,
        h,
        brickvol_volume::AXES[a]
    );
    Ok(())
}

fn cast<T: brickvol_volume::Scalar>(bytes: &[u8]) -> Vec<T> {
    bytes
        .chunks_exact(std::mem::size_of::<T>())
        .map(bytemuck::pod_read_unaligned)
        .collect()
}
