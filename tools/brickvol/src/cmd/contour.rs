//! `brickvol contour`: the isolines of an axis-aligned slice of a level, in world units, as an SVG
//! drawing or as JSON polylines.
//!
//! The slice is `brickvol_render::slice` of the voxel layer (only the bricks it crosses are
//! decoded; pixel `(x, y)` is voxel `(x, y)` of the layer, exactly), its isolines are
//! [`brickvol_iso::squares`]' (inside = value ≥ iso, asymptotic decider at saddles, nothing across
//! NaN or infinite voxels), and each point is mapped to world units through the slice's frame
//! (the level's spacing and origin). Points are the two in-plane world coordinates: (y, z) for an
//! x-slice, (x, z) for y, (x, y) for z — the columns and rows of `brickvol slice`'s PNG.
//!
//! **SVG**: user units are world units; the first in-plane axis runs right and the second *down*
//! the page, as the rows of the slice's PNG do (so the drawing overlays that image; it shows the
//! slice seen from −x and −z for x- and z-slices, from +y for y-slices). The drawing spans the voxels' squares
//! (half a voxel beyond the voxel centres), one colour per isovalue with a legend below.
//!
//! **JSON**: `{"axis", "index", "level", "units": "world", "point_axes", "position", ...,
//! "isolines": [{"iso", "segments", "length", "polylines": [{"closed", "length", "points"}]}]}`;
//! a closed polyline does not repeat its first point. Points are rounded to the largest power of
//! ten at most 10⁻⁴ of the slice's smallest spacing (far below the f32 positions' own precision);
//! lengths come from the unrounded points.

use std::fmt::Write as _;
use std::io::Write as _;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use brickvol_iso::squares::Polyline;
use brickvol_render::{Colormap, Plane, Slice, SliceFrame, SliceOptions, Window, slice};
use brickvol_store::StoreOptions;
use brickvol_volume::AXES;

use crate::cli::ContourArgs;
use crate::output::Output;

/// Line colours on white paper (Tableau 10 without its grey and olive, which vanish on grey).
const PAPER: [[u8; 3]; 8] = [
    [31, 119, 180],
    [214, 39, 40],
    [44, 160, 44],
    [255, 127, 14],
    [148, 103, 189],
    [140, 86, 75],
    [227, 119, 194],
    [23, 190, 207],
];
/// Pixels along the longer side of the drawing's area, for the SVG's width and height.
const SVG_PIXELS: f64 = 800.0;

/// One polyline in world units.
#[derive(serde::Serialize)]
struct Line {
    closed: bool,
    length: f64,
    points: Vec<[f64; 2]>,
}

/// The isolines of one isovalue.
#[derive(serde::Serialize)]
struct Isolines {
    iso: f64,
    segments: usize,
    length: f64,
    polylines: Vec<Line>,
}

impl Isolines {
    fn closed(&self) -> usize {
        self.polylines.iter().filter(|l| l.closed).count()
    }
}

/// The slice's place: the axis it is normal to, the in-plane axes of its points, and the
/// voxel-centre rectangle in world units.
struct Place {
    axis: usize,
    index: usize,
    level: usize,
    /// World axes of a point's two coordinates.
    uv: [usize; 2],
    /// The world coordinate of the slice along `axis`.
    position: f64,
    /// Lowest and highest voxel centre in the plane, world units.
    lo: [f64; 2],
    hi: [f64; 2],
    /// Voxel spacing along the two in-plane axes.
    spacing: [f64; 2],
    /// Voxels along the two in-plane axes.
    size: [usize; 2],
}

enum Format {
    Svg,
    Json,
}

pub fn run(args: &ContourArgs) -> Result<ExitCode> {
    let started = Instant::now();
    let ext = args
        .output
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    let format = match ext.as_deref() {
        Some("svg") => Format::Svg,
        Some("json") => Format::Json,
        _ => bail!(
            "-o {}: name the output .svg (a drawing of the lines) or .json (the polylines)",
            args.output.display()
        ),
    };
    if args.background && matches!(format, Format::Json) {
        bail!(
            "--background draws the slice under the lines of an SVG; -o {} is JSON (name it .svg, or drop --background)",
            args.output.display()
        );
    }
    let path = &args.store;
    let out = Output::from_store(&args.output, "-o", path)?;
    let store = super::open_store(path, StoreOptions::default().cache_bytes)?;
    let level = args.level;
    super::check_level(&store, path, level).with_context(|| format!("--level {level}"))?;
    let layout = store.layout();
    let a = args.axis.index();
    let dims = store.level(level)?.dims;
    let index = args.index.unwrap_or(dims[a] / 2);
    if index >= dims[a] {
        bail!(
            "--index {index} is outside 0..{} along {} of level {level}; give an index in 0..={} (the default is the middle, {})",
            dims[a],
            AXES[a],
            dims[a] - 1,
            dims[a] / 2
        );
    }
    let plane = Plane::axis(layout, level, a, index)?;
    // One pixel per voxel, whatever the spacing: pixel (x, y) is voxel (x, y) of the layer (the
    // world-axis rule, so contour coordinates are the layer's own whatever the orientation).
    let opts = SliceOptions {
        level,
        pixel: SliceFrame::voxel_pixels(layout, level, a, None),
        orientation: None,
    };

    let t = Instant::now();
    let s =
        slice(&store, &plane, &opts).with_context(|| format!("cannot slice {}", path.display()))?;
    let read_seconds = t.elapsed().as_secs_f64();
    let place = place_of(&s.frame, a, index);
    let t = Instant::now();
    let isolines: Vec<Isolines> = args
        .iso
        .iter()
        .map(|&iso| -> Result<Isolines> {
            let lines = s
                .isolines(iso as f32)
                .with_context(|| format!("--iso {iso}"))?;
            Ok(to_world(iso, &lines, &s.frame, &place))
        })
        .collect::<Result<_>>()?;
    let contour_seconds = t.elapsed().as_secs_f64();

    match format {
        Format::Json => {
            let doc = json_document(&place, &isolines);
            out.write_with(|w| {
                serde_json::to_writer(&mut *w, &doc)?;
                w.write_all(b"\n")
            })?;
        }
        Format::Svg => {
            let background = if args.background {
                let range = store.manifest().value_range.unwrap_or([0.0, 1.0]);
                Some(background_png(&s, &Window::of_range(range))?)
            } else {
                None
            };
            let svg = svg_document(
                &place,
                &isolines,
                background.as_deref(),
                &path.display().to_string(),
            );
            out.write_with(|w| w.write_all(svg.as_bytes()))?;
        }
    }
    let seconds = started.elapsed().as_secs_f64();

    let total = |f: &dyn Fn(&Isolines) -> usize| isolines.iter().map(f).sum::<usize>();
    if args.json {
        let j = serde_json::json!({
            "output": args.output,
            "axis": AXES[a],
            "index": index,
            "level": level,
            "size": place.size,
            "point_axes": place.uv.map(|k| AXES[k]),
            "position": place.position,
            "slice_range": s.finite_range(),
            "isolines": isolines.iter().map(|i| serde_json::json!({
                "iso": i.iso,
                "polylines": i.polylines.len(),
                "closed": i.closed(),
                "open": i.polylines.len() - i.closed(),
                "segments": i.segments,
                "length": i.length,
            })).collect::<Vec<_>>(),
            "polylines": total(&|i| i.polylines.len()),
            "closed": total(&|i| i.closed()),
            "open": total(&|i| i.polylines.len() - i.closed()),
            "segments": total(&|i| i.segments),
            "bricks_read": s.bricks_decoded,
            "read_seconds": read_seconds,
            "contour_seconds": contour_seconds,
            "seconds": seconds,
        });
        crate::outln!("{}", serde_json::to_string_pretty(&j)?);
    } else {
        let each: Vec<String> = isolines
            .iter()
            .map(|i| {
                format!(
                    "{}: {} polyline(s), {} closed, length {}",
                    crate::limits::num(i.iso),
                    i.polylines.len(),
                    i.closed(),
                    short(i.length)
                )
            })
            .collect();
        eprintln!(
            "wrote {} ({} = {index} of level {level}, {}×{} voxels; iso {}; {} brick(s) read)",
            args.output.display(),
            AXES[a],
            place.size[0],
            place.size[1],
            each.join("; "),
            s.bricks_decoded,
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// The world axis a unit frame direction runs along (axis slices' directions are unit axes).
fn axis_of(dir: [f64; 3]) -> usize {
    (0..3)
        .max_by(|&i, &j| dir[i].abs().total_cmp(&dir[j].abs()))
        .expect("three axes")
}

fn place_of(f: &SliceFrame, axis: usize, index: usize) -> Place {
    let uv = [axis_of(f.u), axis_of(f.v)];
    let lo3 = f.world(0.0, 0.0);
    let hi3 = f.world((f.width - 1) as f64, (f.height - 1) as f64);
    Place {
        axis,
        index,
        level: f.level,
        uv,
        position: lo3[axis],
        lo: uv.map(|k| lo3[k]),
        hi: uv.map(|k| hi3[k]),
        spacing: f.pixel,
        size: [f.width, f.height],
    }
}

/// Decimals that round world coordinates to the largest power of ten at most 10⁻⁴ of the
/// smallest in-plane spacing (none for spacings of 10⁴ and more; at most 15).
fn decimals(spacing: [f64; 2]) -> i32 {
    let q = spacing[0].min(spacing[1]) * 1e-4;
    (-q.log10().floor()).clamp(0.0, 15.0) as i32
}

fn round_to(v: f64, decimals: i32) -> f64 {
    let p = 10f64.powi(decimals);
    // `round(v·p) / p` is the double nearest the decimal (p is exact), so it prints short.
    let r = (v * p).round() / p;
    if r == 0.0 { 0.0 } else { r }
}

/// The polylines of `iso`, from pixel coordinates to world units.
fn to_world(iso: f64, lines: &[Polyline], frame: &SliceFrame, place: &Place) -> Isolines {
    let d = decimals(place.spacing);
    let polylines: Vec<Line> = lines
        .iter()
        .map(|l| {
            let world: Vec<[f64; 2]> = l
                .points
                .iter()
                .map(|p| {
                    let w = frame.world(f64::from(p[0]), f64::from(p[1]));
                    place.uv.map(|k| w[k])
                })
                .collect();
            let step = |a: [f64; 2], b: [f64; 2]| (b[0] - a[0]).hypot(b[1] - a[1]);
            let mut length: f64 = world.windows(2).map(|w| step(w[0], w[1])).sum();
            if l.closed
                && let (Some(&first), Some(&last)) = (world.first(), world.last())
            {
                length += step(last, first);
            }
            Line {
                closed: l.closed,
                length,
                points: world.iter().map(|p| p.map(|c| round_to(c, d))).collect(),
            }
        })
        .collect();
    Isolines {
        iso,
        segments: lines.iter().map(Polyline::segments).sum(),
        length: polylines.iter().map(|l| l.length).sum(),
        polylines,
    }
}

fn json_document(place: &Place, isolines: &[Isolines]) -> serde_json::Value {
    serde_json::json!({
        "axis": AXES[place.axis],
        "index": place.index,
        "level": place.level,
        "units": "world",
        "point_axes": place.uv.map(|k| AXES[k]),
        "position": place.position,
        "spacing": place.spacing,
        "size": place.size,
        "extent": [place.lo, place.hi],
        "isolines": isolines,
    })
}

/// A number as the SVG text shows it: short, at most six decimals.
fn short(v: f64) -> String {
    let s = format!("{v:.6}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" { "0".into() } else { s.into() }
}

/// Text for SVG character data and attribute values.
fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

fn hex(c: [u8; 3]) -> String {
    format!("#{:02x}{:02x}{:02x}", c[0], c[1], c[2])
}

/// The slice in grey as a PNG (black where it has no value), for `--background`.
fn background_png(s: &Slice, window: &Window) -> Result<Vec<u8>> {
    let f = s.frame;
    let img = image::GrayImage::from_raw(f.width as u32, f.height as u32, s.to_grey8(window))
        .context("slice image of the wrong size (a bug)")?;
    let mut png = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)?;
    Ok(png)
}

/// Standard base64 with padding (RFC 4648), for the background's data URL.
fn base64(bytes: &[u8]) -> String {
    const ABC: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for chunk in bytes.chunks(3) {
        let b = [
            chunk[0],
            *chunk.get(1).unwrap_or(&0),
            *chunk.get(2).unwrap_or(&0),
        ];
        let n = u32::from(b[0]) << 16 | u32::from(b[1]) << 8 | u32::from(b[2]);
        for k in 0..4 {
            if k <= chunk.len() {
                out.push(char::from(ABC[(n >> (18 - 6 * k) & 63) as usize]));
            } else {
                out.push('=');
            }
        }
    }
    out
}

/// The drawing: see the module documentation.
fn svg_document(
    place: &Place,
    isolines: &[Isolines],
    background_png: Option<&[u8]>,
    store: &str,
) -> String {
    let d = decimals(place.spacing);
    let coord = |v: f64| short(round_to(v, d.min(6)));
    // The voxels' squares: half a voxel beyond the centres on every side.
    let x0 = place.lo[0] - place.spacing[0] / 2.0;
    let y0 = place.lo[1] - place.spacing[1] / 2.0;
    let w = place.hi[0] - place.lo[0] + place.spacing[0];
    let h = place.hi[1] - place.lo[1] + place.spacing[1];
    let side = w.max(h);
    // Sizes of strokes and text as fractions of the longer side, so they look the same at any
    // extent: 2 px lines and 14 px text at SVG_PIXELS.
    let px = side / SVG_PIXELS;
    let stroke = 2.0 * px;
    let font = 14.0 * px;
    let row = 1.5 * font;
    let legend = row * (isolines.len() as f64 + 1.5);
    let palette: &[[u8; 3]] = if background_png.is_some() {
        Colormap::Grey.line_colors()
    } else {
        &PAPER
    };
    let (u, v) = (AXES[place.uv[0]], AXES[place.uv[1]]);
    let entries: Vec<String> = isolines
        .iter()
        .map(|iso| {
            format!(
                "iso {}: {} polyline(s), {} closed, length {}",
                crate::limits::num(iso.iso),
                iso.polylines.len(),
                iso.closed(),
                short(iso.length)
            )
        })
        .collect();
    let caption = format!(
        "{} = {} (index {}, level {}); world units, {u} right, {v} down",
        AXES[place.axis],
        short(place.position),
        place.index,
        place.level,
    );
    // Wide enough for the legend's text (about 0.6 em a character in sans-serif) under a
    // narrow slice; the slice stays at the left.
    let chars = entries
        .iter()
        .map(|e| e.chars().count() + 3)
        .chain([caption.chars().count() + 1])
        .max()
        .unwrap_or(0);
    let width = w.max(0.6 * font * chars as f64);
    let mut s = String::new();
    let _ = write!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" version="1.1" viewBox="{} {} {} {}" width="{:.0}" height="{:.0}" font-family="sans-serif" font-size="{}">"#,
        coord(x0),
        coord(y0),
        short(width),
        short(h + legend),
        width / px,
        (h + legend) / px,
        short(font),
    );
    let _ = write!(
        s,
        "\n<title>{} = {} (index {}, level {}) of {}: isolines in world units, {u} right, {v} down</title>",
        AXES[place.axis],
        short(place.position),
        place.index,
        place.level,
        escape(store),
    );
    let _ = write!(
        s,
        "\n<rect x=\"{}\" y=\"{}\" width=\"{}\" height=\"{}\" fill=\"white\"/>",
        coord(x0),
        coord(y0),
        short(width),
        short(h + legend)
    );
    if let Some(png) = background_png {
        let _ = write!(
            s,
            "\n<image x=\"{}\" y=\"{}\" width=\"{}\" height=\"{}\" preserveAspectRatio=\"none\" style=\"image-rendering:pixelated\" href=\"data:image/png;base64,{}\"/>",
            coord(x0),
            coord(y0),
            short(w),
            short(h),
            base64(png)
        );
    }
    // The slice's outline.
    let _ = write!(
        s,
        "\n<rect x=\"{}\" y=\"{}\" width=\"{}\" height=\"{}\" fill=\"none\" stroke=\"#999\" stroke-width=\"{}\"/>",
        coord(x0),
        coord(y0),
        short(w),
        short(h),
        short(px)
    );
    for (k, iso) in isolines.iter().enumerate() {
        let colour = hex(palette[k % palette.len()]);
        let _ = write!(
            s,
            "\n<g class=\"isoline\" data-iso=\"{}\" fill=\"none\" stroke=\"{colour}\" stroke-width=\"{}\" stroke-linejoin=\"round\" stroke-linecap=\"round\">",
            crate::limits::num(iso.iso),
            short(stroke)
        );
        for line in &iso.polylines {
            s.push_str("\n<path d=\"");
            for (i, p) in line.points.iter().enumerate() {
                let _ = write!(
                    s,
                    "{}{} {}",
                    if i == 0 { "M" } else { " L" },
                    coord(p[0]),
                    coord(p[1])
                );
            }
            if line.closed {
                s.push_str(" Z");
            }
            s.push_str("\"/>");
        }
        s.push_str("\n</g>");
    }
    // The legend, below the slice: a swatch and the numbers of each isovalue, then the axes.
    let top = y0 + h + row;
    for (k, entry) in entries.iter().enumerate() {
        let colour = hex(palette[k % palette.len()]);
        let y = top + row * k as f64;
        let _ = write!(
            s,
            "\n<line x1=\"{}\" y1=\"{}\" x2=\"{}\" y2=\"{}\" stroke=\"{colour}\" stroke-width=\"{}\"/><text x=\"{}\" y=\"{}\">{}</text>",
            coord(x0 + font * 0.5),
            coord(y - font * 0.35),
            coord(x0 + font * 2.0),
            coord(y - font * 0.35),
            short(stroke * 1.5),
            coord(x0 + font * 2.5),
            coord(y),
            escape(entry),
        );
    }
    let _ = write!(
        s,
        "\n<text x=\"{}\" y=\"{}\" fill=\"#555\">{}</text>\n</svg>\n",
        coord(x0 + font * 0.5),
        coord(top + row * isolines.len() as f64),
        escape(&caption),
    );
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn base64_matches_rfc_4648() {
        // The test vectors of RFC 4648 §10.
        for (plain, coded) in [
            ("", ""),
            ("f", "Zg=="),
            ("fo", "Zm8="),
            ("foo", "Zm9v"),
            ("foob", "Zm9vYg=="),
            ("fooba", "Zm9vYmE="),
            ("foobar", "Zm9vYmFy"),
        ] {
            assert_eq!(base64(plain.as_bytes()), coded, "{plain}");
        }
        assert_eq!(base64(&[0xff, 0xfe, 0xfd]), "//79");
    }

    #[test]
    fn world_coordinates_round_below_the_spacing() {
        assert_eq!(decimals([1.0, 1.0]), 4);
        assert_eq!(decimals([0.33, 1.0]), 5);
        assert_eq!(decimals([1e6, 1e6]), 0);
        assert_eq!(round_to(12.300000190734863, 4), 12.3);
        assert_eq!(round_to(-0.00001, 4), 0.0);
        assert_eq!(short(2.5), "2.5");
        assert_eq!(short(-0.0000001), "0");
        assert_eq!(short(100.0), "100");
    }
}
