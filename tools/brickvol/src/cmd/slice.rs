//! `brickvol slice`: a slice of a level as a PNG — axis-aligned (one pixel per voxel) or any plane
//! in world units (MPR) — with window/level, a colormap and isolines drawn over it.
//!
//! A grey slice without isolines is an 8-bit grey PNG (as it always was); a colormap or
//! isolines make it RGB. The sampling, colours and drawing are `brickvol_render::slice`'s.
//!
//! Rows and columns are anatomical, as radiologists read slices and as `render` shows the
//! volume: the patient's right on the left, the head (coronal, sagittal) or the front (axial) up,
//! from the store's orientation (DICOM's LPS when it has none).

use std::path::Path;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use brickvol_render::{
    Colormap, Plane, Polyline, SliceFrame, SliceOptions, Window, draw_polyline, slice,
};
use brickvol_store::StoreOptions;
use brickvol_volume::Orientation;

use crate::cli::{Axis, ColormapArg, SliceArgs};
use crate::output::Output;

pub fn run(args: &SliceArgs) -> Result<ExitCode> {
    write_slice(args)?;
    Ok(ExitCode::SUCCESS)
}

/// An axis slice in grey (what `demo` writes).
pub fn slice_png(
    path: &Path,
    axis: Axis,
    index: Option<usize>,
    level: usize,
    window: Option<(f64, f64)>,
    output: &Path,
) -> Result<()> {
    write_slice(&SliceArgs {
        store: path.to_path_buf(),
        axis: Some(axis),
        index,
        plane: None,
        level,
        window,
        colormap: ColormapArg::Grey,
        iso: Vec::new(),
        output: output.to_path_buf(),
        json: false,
    })
}

/// The isolines of one isovalue and the colour they are drawn in.
struct Isolines {
    value: f64,
    color: [u8; 3],
    lines: Vec<Polyline>,
}

fn write_slice(args: &SliceArgs) -> Result<()> {
    let path = &args.store;
    let out = Output::from_store(&args.output, "-o", path)?;
    let format = super::image_format(&args.output)?;
    let store = super::open_store(path, StoreOptions::default().cache_bytes)?;
    super::check_level(&store, path, args.level)?;
    let layout = store.layout();
    let level = args.level;
    // Anatomical axes, as `render` and `view` show the volume: LPS when the store does not say.
    let orientation = store.orientation().unwrap_or(Orientation::LPS);
    let (plane, opts, axis_index) = match args.plane {
        Some(p) => {
            let plane = Plane::new([p[0], p[1], p[2]], [p[3], p[4], p[5]]);
            let opts = SliceOptions {
                level,
                pixel: None,
                orientation: Some(orientation),
            };
            (plane, opts, None)
        }
        None => {
            let a = args.axis.unwrap_or(Axis::Z).index();
            let d = store.level(level)?.dims;
            let i = args.index.unwrap_or(d[a] / 2);
            if i >= d[a] {
                bail!(
                    "--index {i} is outside 0..{} along {} of level {level}",
                    d[a],
                    brickvol_volume::AXES[a]
                );
            }
            let plane = Plane::axis(layout, level, a, i)?;
            // One pixel per voxel, whatever the spacing, as axis slices have always been.
            let pixel = SliceFrame::voxel_pixels(layout, level, a, Some(orientation));
            let opts = SliceOptions {
                level,
                pixel,
                orientation: Some(orientation),
            };
            (plane, opts, Some((a, i)))
        }
    };
    let window = match args.window {
        Some((c, w)) => Window::new(c, w)?,
        None => Window::of_range(store.manifest().value_range.unwrap_or([0.0, 1.0])),
    };
    let colormap = Colormap::from(args.colormap);

    let t = Instant::now();
    let s = slice(&store, &plane, &opts).with_context(|| match axis_index {
        Some(_) => format!("cannot slice {}", path.display()),
        None => format!("--plane: cannot slice {}", path.display()),
    })?;
    let palette = colormap.line_colors();
    let isolines: Vec<Isolines> = args
        .iso
        .iter()
        .enumerate()
        .map(|(k, &value)| -> Result<Isolines> {
            if value.abs() > f64::from(f32::MAX) {
                bail!("--iso {value:e} is beyond the range of the slice's (f32) values; give a value within ±3.4e38");
            }
            let lines = s
                .isolines(value as f32)
                .with_context(|| format!("--iso {}", crate::limits::num(value)))?;
            Ok(Isolines {
                value,
                color: palette[k % palette.len()],
                lines,
            })
        })
        .collect::<Result<_>>()?;
    let seconds = t.elapsed().as_secs_f64();

    let f = s.frame;
    let (w, h) = (f.width as u32, f.height as u32);
    let bad_size = || anyhow::anyhow!("image buffer of the wrong size (a bug)");
    if colormap == Colormap::Grey && isolines.is_empty() {
        let img = image::GrayImage::from_raw(w, h, s.to_grey8(&window)).ok_or_else(bad_size)?;
        // Written under a temporary name, synced, then renamed over whatever was at -o.
        out.write_with(|o| img.write_to(o, format).map_err(std::io::Error::other))?;
    } else {
        let mut rgb = s.to_rgb8(&window, colormap);
        for iso in &isolines {
            for line in &iso.lines {
                draw_polyline(&mut rgb, f.width, f.height, line, iso.color);
            }
        }
        let img = image::RgbImage::from_raw(w, h, rgb).ok_or_else(bad_size)?;
        out.write_with(|o| img.write_to(o, format).map_err(std::io::Error::other))?;
    }

    let what = match axis_index {
        Some((a, i)) => format!("slice {} = {i}", brickvol_volume::AXES[a]),
        None => format!(
            "plane through ({}) normal ({})",
            join(&plane.point),
            join(&plane.normal)
        ),
    };
    if args.json {
        let j = serde_json::json!({
            "output": args.output,
            "width": f.width,
            "height": f.height,
            "level": level,
            "axis": axis_index.map(|(a, _)| brickvol_volume::AXES[a]),
            "index": axis_index.map(|(_, i)| i),
            "plane": plane,
            "frame": {
                "origin": f.origin,
                "u": f.u,
                "v": f.v,
                "normal": f.normal,
                "pixel": f.pixel,
            },
            "window": { "center": window.center, "width": window.width },
            "colormap": colormap.name(),
            "isolines": isolines.iter().map(|iso| serde_json::json!({
                "value": iso.value,
                "color": iso.color,
                "polylines": iso.lines.len(),
                "closed": iso.lines.iter().filter(|l| l.closed).count(),
                "segments": iso.lines.iter().map(Polyline::segments).sum::<usize>(),
            })).collect::<Vec<_>>(),
            "pixels_in_volume": s.values.iter().filter(|v| !v.is_nan()).count(),
            "bricks_decoded": s.bricks_decoded,
            "seconds": seconds,
        });
        crate::outln!("{}", serde_json::to_string_pretty(&j)?);
    } else {
        let lines: usize = isolines.iter().map(|i| i.lines.len()).sum();
        let iso_note = if isolines.is_empty() {
            String::new()
        } else {
            format!(", {lines} isoline(s) at {}", join(&args.iso))
        };
        eprintln!(
            "wrote {} ({}×{} {what} of level {level}, window {},{}, {}{iso_note}; {} brick(s) decoded)",
            args.output.display(),
            f.width,
            f.height,
            window.center,
            window.width,
            colormap.name(),
            s.bricks_decoded,
        );
    }
    Ok(())
}

fn join(v: &[f64]) -> String {
    v.iter()
        .map(|&x| crate::limits::num(x))
        .collect::<Vec<_>>()
        .join(",")
}
