//! `brickvol histogram`: plots for designing transfer functions.
//!
//! - The volume's value histogram (log counts, a transfer function's opacity and, in a PNG, its
//!   colours over it) as SVG or PNG, from the store's per-brick histograms: no voxel is read.
//! - With `--2d`, a level's value × gradient-magnitude histogram (Kindlmann & Durkin) as a PNG heat
//!   map of log counts, value along x, gradient magnitude up from 0, with a 2D transfer function's
//!   widgets outlined and a 1D one's opacity over it; the level is read brick by brick
//!   ([`brickvol_render::histogram_2d_with`]).

use std::fmt::Write as _;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use brickvol_render::{
    Histogram2D, Histogram2DOptions, HistogramError, TransferFunction, TransferFunction2D, Widget,
    coarse_level, histogram_2d_with,
};
use brickvol_store::StoreOptions;
use image::RgbImage;

use crate::cli::HistogramArgs;
use crate::outln;
use crate::output::{Files, Slot};
use crate::plot::{self, BLACK, Canvas, WHITE};

/// The default level of `--2d` is the finest with at most this many voxels (a 256³ level).
const MAX_2D_VOXELS: u64 = 1 << 24;
/// The default bins of `--2d`: value × gradient magnitude.
const BINS_2D: (usize, usize) = (256, 128);
const BAR: plot::Colour = [74, 120, 176];
const TF_LINE: plot::Colour = [224, 112, 32];

pub fn run(args: &HistogramArgs) -> Result<ExitCode> {
    let ext = args
        .output
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    let png = match ext.as_deref() {
        Some("svg") => false,
        Some("png") => true,
        _ => bail!("-o {}: name the plot .svg or .png", args.output.display()),
    };
    if args.two_d {
        if !png {
            bail!(
                "-o {}: the value × gradient histogram is a heat map; name it .png",
                args.output.display()
            );
        }
        return run_2d(args);
    }
    for (flag, given) in [
        ("--level", args.level.is_some()),
        ("--bins", args.bins.is_some()),
        ("--gmax", args.gmax.is_some()),
        ("--tf2d", args.tf2d.is_some()),
        ("--preset-2d", args.preset_2d.is_some()),
    ] {
        if given {
            bail!(
                "{flag} applies to the value × gradient-magnitude histogram; add --2d (the value \
                 histogram comes from the brick histograms, with no level or gradient)"
            );
        }
    }
    let mut files = Files::new(&args.store);
    let out = files.output(&args.output, "-o")?;
    let tf_file = read_tf(args, &mut files)?;
    let store = super::open_store(&args.store, StoreOptions::default().cache_bytes)?;
    let Some(hists) = store.brick_histograms() else {
        bail!(
            "{} has no brick histograms (format 1.0); rebuild it with this version of brickvol",
            args.store.display()
        );
    };
    let bins = store
        .volume_histogram()
        .context("the store's index has no histogram for a brick of its coarsest level")?;
    let [lo, hi] = hists.range();
    let tf = load_tf(tf_file, args, [lo, hi])?;
    if png {
        let img = plot_png(&bins, [lo, hi], tf.as_ref());
        write_png(&files, out, &img)?;
    } else {
        let svg = plot(
            &bins,
            [lo, hi],
            tf.as_ref(),
            &args.store.display().to_string(),
        );
        files.write(out, |w| std::io::Write::write_all(w, svg.as_bytes()))?;
    }
    files.commit()?;
    let voxels: f64 = bins.iter().sum();
    if args.json {
        let j = serde_json::json!({
            "output": args.output,
            "range": [lo, hi],
            "bins": bins,
            "voxels": voxels,
        });
        outln!("{}", serde_json::to_string_pretty(&j)?);
    } else {
        eprintln!(
            "wrote {} ({} bins over [{lo}, {hi}], {voxels:.0} finite voxels)",
            args.output.display(),
            bins.len()
        );
    }
    Ok(ExitCode::SUCCESS)
}

fn write_png(files: &Files, slot: Slot, img: &RgbImage) -> Result<()> {
    files.write(slot, |w| {
        img.write_to(w, image::ImageFormat::Png)
            .map_err(std::io::Error::other)
    })
}

/// The 1D transfer function of `--tf` (read before any work) or else of `--preset` (relative
/// presets span `range`, known only once the histogram is counted).
fn load_tf(
    file: Option<TransferFunction>,
    args: &HistogramArgs,
    [lo, hi]: [f64; 2],
) -> Result<Option<TransferFunction>> {
    Ok(match (file, &args.preset) {
        (Some(tf), _) => Some(tf),
        (None, Some(name)) => Some(TransferFunction::preset(name, [lo as f32, hi as f32])?),
        (None, None) => None,
    })
}

/// The transfer function of `--tf`, if given.
fn read_tf(args: &HistogramArgs, files: &mut Files) -> Result<Option<TransferFunction>> {
    let Some(path) = &args.tf else {
        return Ok(None);
    };
    let text = files.read_text("--tf", path, "transfer function")?;
    Ok(Some(TransferFunction::from_json(
        &text,
        &path.display().to_string(),
    )?))
}

fn run_2d(args: &HistogramArgs) -> Result<ExitCode> {
    let mut files = Files::new(&args.store);
    let out = files.output(&args.output, "-o")?;
    let store = super::open_store(&args.store, StoreOptions::default().cache_bytes)?;
    let level = match args.level {
        Some(l) => {
            super::check_level(&store, &args.store, l)?;
            l
        }
        None => coarse_level(&store, MAX_2D_VOXELS),
    };
    // Read the transfer functions before the level, so that a bad file fails at once.
    let tf_file = read_tf(args, &mut files)?;
    let tf2d = match (&args.tf2d, &args.preset_2d) {
        (Some(path), _) => {
            let text = files.read_text("--tf2d", path, "2D transfer function")?;
            Some(TransferFunction2D::from_json(
                &text,
                &path.display().to_string(),
            )?)
        }
        (None, Some(name)) => Some(TransferFunction2D::preset(name)?),
        (None, None) => None,
    };
    let (bv, bg) = args.bins.unwrap_or(BINS_2D);
    let t = Instant::now();
    let h = histogram_2d_with(
        &store,
        &Histogram2DOptions {
            level,
            bins: [bv, bg],
            value_range: None,
            gradient_max: args.gmax,
        },
    )
    // A store error stands alone in the chain, so that its hints apply.
    .map_err(|e| match e {
        HistogramError::Store(s) => anyhow::Error::new(s),
        other => anyhow::Error::new(other),
    })
    .with_context(|| format!("cannot count level {level} of {}", args.store.display()))?;
    let seconds = t.elapsed().as_secs_f64();
    let tf = load_tf(tf_file, args, h.value_range)?;
    let img = plot_2d(&h, tf.as_ref(), tf2d.as_ref());
    write_png(&files, out, &img)?;
    files.commit()?;
    let dims = store.layout().level(level).map(|l| l.dims);
    if args.json {
        let rows: Vec<&[u64]> = h.counts.chunks(bv).collect();
        let j = serde_json::json!({
            "output": args.output,
            "level": level,
            "dims": dims,
            "bins": h.bins,
            "value_range": h.value_range,
            "gradient_range": h.gradient_range,
            "gradient_units": "data units per world unit",
            "voxels": h.voxels(),
            "counted": h.counted,
            "skipped": h.skipped,
            "clamped": h.clamped,
            "seconds": seconds,
            "counts": rows,
        });
        outln!("{}", serde_json::to_string_pretty(&j)?);
    } else {
        let [vlo, vhi] = h.value_range;
        eprintln!(
            "wrote {} (level {level}, {} voxels in {:.2} s: {bv}×{bg} bins over values [{vlo}, \
             {vhi}] and gradients [0, {:.4}] per world unit; {} not finite, {} beyond the axes)",
            args.output.display(),
            h.voxels(),
            seconds,
            h.gradient_range[1],
            h.skipped,
            h.clamped,
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// Plot geometry: the plot area `[x0, x0 + w) × [y0, y0 + h)` in pixels and the data it spans.
struct Frame {
    x0: f64,
    y0: f64,
    w: f64,
    h: f64,
    x_range: [f64; 2],
    y_range: [f64; 2],
}

impl Frame {
    fn x(&self, v: f64) -> f64 {
        self.x0 + self.w * (v - self.x_range[0]) / (self.x_range[1] - self.x_range[0])
    }

    fn y(&self, v: f64) -> f64 {
        self.y0 + self.h * (1.0 - (v - self.y_range[0]) / (self.y_range[1] - self.y_range[0]))
    }

    fn bottom(&self) -> i64 {
        (self.y0 + self.h) as i64
    }

    fn clip(&self, c: &mut Canvas) {
        c.clip_to(
            self.x0 as i64,
            self.y0 as i64,
            (self.x0 + self.w) as i64,
            (self.y0 + self.h) as i64,
        );
    }

    /// A frame around the plot area, value ticks with labels below `below` (the strip's bottom or
    /// the plot's), and the left axis's ticks with their labels.
    fn axes(&self, c: &mut Canvas, below: i64, y_ticks: &[(f64, String)]) {
        c.unclip();
        let (x0, y0) = (self.x0 - 1.0, self.y0 - 1.0);
        let (x1, y1) = (self.x0 + self.w, self.y0 + self.h);
        for (a, b) in [
            ([x0, y0], [x1, y0]),
            ([x1, y0], [x1, y1]),
            ([x1, y1], [x0, y1]),
            ([x0, y1], [x0, y0]),
        ] {
            c.line(a, b, 1.0, BLACK);
        }
        for v in plot::nice_ticks(self.x_range[0], self.x_range[1], 8) {
            let x = self.x(v).round();
            c.line([x, below as f64 + 1.0], [x, below as f64 + 6.0], 1.0, BLACK);
            let label = plot::tick_label(v);
            let w = plot::text_width(&label, 2);
            c.text(x as i64 - w / 2, below + 10, &label, 2, BLACK);
        }
        for (v, label) in y_ticks {
            let y = self.y(*v).round();
            c.line([x0 - 6.0, y], [x0 - 1.0, y], 1.0, BLACK);
            let w = plot::text_width(label, 2);
            c.text(x0 as i64 - 10 - w, y as i64 - 5, label, 2, BLACK);
        }
    }
}

/// The transfer function's opacity over the frame (0 at the bottom, 1 at the top), orange on a
/// black halo, and its colours as a strip under the plot; returns the strip's bottom.
fn draw_tf(c: &mut Canvas, f: &Frame, tf: &TransferFunction) -> i64 {
    let [lo, hi] = f.x_range;
    let n = f.w as usize;
    let pts: Vec<[f64; 2]> = (0..=n)
        .map(|k| {
            let v = lo + (hi - lo) * k as f64 / n as f64;
            let a = f64::from(tf.eval(v as f32)[3]);
            [f.x0 + k as f64, f.y0 + f.h * (1.0 - a)]
        })
        .collect();
    f.clip(c);
    for (width, colour) in [(4.0, BLACK), (2.0, TF_LINE)] {
        for p in pts.windows(2) {
            c.line(p[0], p[1], width, colour);
        }
    }
    c.unclip();
    let top = f.bottom() + 3;
    for k in 0..n {
        let v = lo + (hi - lo) * (k as f64 + 0.5) / n as f64;
        let e = tf.eval(v as f32);
        let x = f.x0 as i64 + k as i64;
        c.fill(x, top, x + 1, top + 10, plot::rgb8([e[0], e[1], e[2]]));
    }
    // The opacity scale on the right.
    for a in [0.0, 0.5, 1.0] {
        let y = (f.y0 + f.h * (1.0 - a)).round();
        let x = f.x0 + f.w;
        c.line([x, y], [x + 5.0, y], 1.0, TF_LINE);
        c.text(x as i64 + 8, y as i64 - 5, &plot::tick_label(a), 2, TF_LINE);
    }
    top + 10
}

/// Decade ticks of a log10(1 + count) axis up to `top`.
fn decade_ticks(top: f64) -> Vec<(f64, String)> {
    (0..=top.floor() as i32)
        .map(|k| {
            let label = if k <= 3 {
                format!("{}", 10i64.pow(k as u32))
            } else {
                format!("1e{k}")
            };
            (f64::from(k), label)
        })
        .collect()
}

/// The value histogram as bars of log10(1 + count), with the transfer function's opacity and
/// colour strip over it; ticks on the value axis and at decades of counts.
fn plot_png(bins: &[f64], [lo, hi]: [f64; 2], tf: Option<&TransferFunction>) -> RgbImage {
    let top = bins.iter().map(|c| (1.0 + c).log10()).fold(1.0, f64::max);
    let f = Frame {
        x0: 70.0,
        y0: 20.0,
        w: 700.0,
        h: 300.0,
        x_range: [lo, hi],
        y_range: [0.0, top],
    };
    let mut c = Canvas::new(820, 380, WHITE);
    let n = bins.len().max(1) as f64;
    for (i, &count) in bins.iter().enumerate() {
        let x0 = (f.x0 + f.w * i as f64 / n).round() as i64;
        let x1 = (f.x0 + f.w * (i + 1) as f64 / n).round() as i64;
        let y = f.y((1.0 + count).log10()).round() as i64;
        // A gap of one pixel between bars wider than three.
        let x1 = if x1 - x0 > 3 { x1 - 1 } else { x1 };
        c.fill(x0, y, x1, f.bottom(), BAR);
    }
    let below = match tf {
        Some(tf) => draw_tf(&mut c, &f, tf),
        None => f.bottom(),
    };
    f.axes(&mut c, below, &decade_ticks(top));
    c.into_image()
}

/// The 2D histogram as a heat map of log counts (viridis; white where a bin is empty), value on
/// x, gradient magnitude up from 0, a colour bar of counts on the right, the 2D transfer
/// function's widgets outlined (solid: full opacity, dashed: the falloff's reach or a triangle's
/// cut-away apex) and the 1D one's opacity and colours.
fn plot_2d(
    h: &Histogram2D,
    tf: Option<&TransferFunction>,
    tf2d: Option<&TransferFunction2D>,
) -> RgbImage {
    let [bv, bg] = h.bins;
    let f = Frame {
        x0: 80.0,
        y0: 20.0,
        w: 768.0,
        h: 384.0,
        x_range: h.value_range,
        y_range: h.gradient_range,
    };
    let mut c = Canvas::new(960, 470, WHITE);
    let scale = (1.0 + h.max_count() as f64).ln().max(f64::MIN_POSITIVE);
    let (pw, ph) = (f.w as usize, f.h as usize);
    for py in 0..ph {
        // Row 0 of the histogram (gradient 0) at the bottom.
        let j = ((ph - 1 - py) * bg / ph).min(bg - 1);
        for px in 0..pw {
            let i = (px * bv / pw).min(bv - 1);
            let n = h.count(i, j);
            let colour = if n == 0 {
                WHITE
            } else {
                plot::viridis((1.0 + n as f64).ln() / scale)
            };
            c.put(f.x0 as i64 + px as i64, f.y0 as i64 + py as i64, colour);
        }
    }
    if let Some(t) = tf2d {
        f.clip(&mut c);
        for w in t.widgets() {
            outline_widget(&mut c, &f, w);
        }
        c.unclip();
    }
    let below = match tf {
        Some(tf) => draw_tf(&mut c, &f, tf),
        None => f.bottom(),
    };
    let y_ticks: Vec<(f64, String)> = plot::nice_ticks(0.0, h.gradient_range[1], 6)
        .into_iter()
        .map(|v| (v, plot::tick_label(v)))
        .collect();
    f.axes(&mut c, below, &y_ticks);
    // The colour bar: log counts from 1 (bottom) to the largest (top), decades ticked.
    let (bx, top) = (
        f.x0 as i64 + pw as i64 + 44,
        (1.0 + h.max_count() as f64).log10(),
    );
    for py in 0..ph {
        let t = 1.0 - py as f64 / (ph - 1) as f64;
        c.fill(
            bx,
            f.y0 as i64 + py as i64,
            bx + 14,
            f.y0 as i64 + py as i64 + 1,
            plot::viridis(t),
        );
    }
    let bar = Frame {
        x0: bx as f64,
        y0: f.y0,
        w: 14.0,
        h: f.h,
        x_range: [0.0, 1.0],
        y_range: [0.0, top.max(f64::MIN_POSITIVE)],
    };
    for (v, label) in decade_ticks(top) {
        let y = bar.y(v).round();
        c.line([bx as f64 + 14.0, y], [bx as f64 + 19.0, y], 1.0, BLACK);
        c.text(bx + 22, y as i64 - 5, &label, 2, BLACK);
    }
    c.into_image()
}

/// A widget's outline in the frame (see [`plot_2d`]).
fn outline_widget(c: &mut Canvas, f: &Frame, w: &Widget) {
    let p = |v: f32, g: f32| [f.x(f64::from(v)), f.y(f64::from(g))];
    let colour = plot::rgb8({
        let [r, g, b, _] = w.rgba();
        [r, g, b]
    });
    match w {
        Widget::Box(b) => {
            let [[v0, v1], [g0, g1]] = [b.value, b.gradient];
            c.outline(&[p(v0, g0), p(v1, g0), p(v1, g1), p(v0, g1)], colour, None);
            if b.falloff.iter().any(|&x| x > 0.0) {
                let [[s0, s1], [t0, t1]] = w.support();
                c.outline(
                    &[p(s0, t0), p(s1, t0), p(s1, t1), p(s0, t1)],
                    colour,
                    Some(6.0),
                );
            }
        }
        Widget::Triangle(t) => {
            let [g0, g1] = t.gradient;
            let half = |g: f32| t.width / 2.0 * g / g1;
            let pts = [
                p(t.value - half(g0), g0),
                p(t.value + half(g0), g0),
                p(t.value + half(g1), g1),
                p(t.value - half(g1), g1),
            ];
            c.outline(&pts, colour, None);
            if g0 > 0.0 {
                let apex = p(t.value, 0.0);
                for (width, col) in [(4.0, BLACK), (2.0, colour)] {
                    c.dashed(apex, pts[0], width, col, Some(6.0));
                    c.dashed(apex, pts[1], width, col, Some(6.0));
                }
            }
        }
    }
}

/// Bars of log10(1 + count) over the value axis, and the transfer function's opacity (0 to 1
/// over the plot's height) as a line coloured by the function.
fn plot(bins: &[f64], [lo, hi]: [f64; 2], tf: Option<&TransferFunction>, title: &str) -> String {
    let (w, h, ml, mr, mt, mb) = (720.0, 360.0, 70.0, 20.0, 30.0, 50.0);
    let (pw, ph) = (w - ml - mr, h - mt - mb);
    let top = bins.iter().map(|c| (1.0 + c).log10()).fold(1.0, f64::max);
    let mut s = String::new();
    let _ = write!(
        s,
        r##"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" font-family="sans-serif" font-size="12"><rect width="100%" height="100%" fill="white"/><text x="{ml}" y="18">{}</text>"##,
        escape(&format!("{title}: value histogram (log scale)"))
    );
    let bw = pw / bins.len().max(1) as f64;
    for (i, c) in bins.iter().enumerate() {
        let bh = ph * (1.0 + c).log10() / top;
        let _ = write!(
            s,
            r##"<rect x="{:.2}" y="{:.2}" width="{:.2}" height="{:.2}" fill="#4a78b0"><title>{:.1} – {:.1}: {c}</title></rect>"##,
            ml + i as f64 * bw,
            mt + ph - bh,
            bw.max(0.5),
            bh,
            lo + (hi - lo) * i as f64 / bins.len() as f64,
            lo + (hi - lo) * (i + 1) as f64 / bins.len() as f64,
        );
    }
    if let Some(tf) = tf {
        let pts: Vec<String> = (0..=400)
            .map(|k| {
                let v = lo + (hi - lo) * k as f64 / 400.0;
                let a = f64::from(tf.eval(v as f32)[3]);
                format!(
                    "{:.2},{:.2}",
                    ml + pw * k as f64 / 400.0,
                    mt + ph * (1.0 - a)
                )
            })
            .collect();
        let _ = write!(
            s,
            r##"<polyline points="{}" fill="none" stroke="#e07020" stroke-width="2"/><text x="{}" y="{}" fill="#e07020" text-anchor="end">transfer function opacity (0–1)</text>"##,
            pts.join(" "),
            ml + pw,
            mt + 14.0
        );
    }
    // Axes and labels.
    let _ = write!(
        s,
        r##"<line x1="{ml}" y1="{y}" x2="{x2}" y2="{y}" stroke="black"/><line x1="{ml}" y1="{mt}" x2="{ml}" y2="{y}" stroke="black"/><text x="{ml}" y="{ty}">{lo}</text><text x="{xm}" y="{ty}" text-anchor="middle">{mid}</text><text x="{x2}" y="{ty}" text-anchor="end">{hi}</text><text x="{xm}" y="{tl}" text-anchor="middle">value</text><text x="14" y="{ym}" transform="rotate(-90 14 {ym})" text-anchor="middle">voxels, log10(1 + count) up to {top:.1}</text></svg>"##,
        y = mt + ph,
        x2 = ml + pw,
        ty = mt + ph + 16.0,
        tl = mt + ph + 36.0,
        xm = ml + pw / 2.0,
        ym = mt + ph / 2.0,
        mid = (lo + hi) / 2.0,
    );
    s
}

fn escape(t: &str) -> String {
    t.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}
