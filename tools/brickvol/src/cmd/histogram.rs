//! `brickvol histogram`: the volume's value histogram as an SVG plot (log counts, with a transfer
//! function's opacity over it), from the store's per-brick histograms — no voxel is read.

use std::fmt::Write as _;
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use brickvol_render::TransferFunction;
use brickvol_store::StoreOptions;

use crate::cli::HistogramArgs;
use crate::output::Output;

pub fn run(args: &HistogramArgs) -> Result<ExitCode> {
    if args.output.extension().and_then(|e| e.to_str()) != Some("svg") {
        bail!("-o {}: name the plot .svg", args.output.display());
    }
    let out = Output::from_store(&args.output, "-o", &args.store)?;
    let store = super::open_store(&args.store, StoreOptions::default().cache_bytes)?;
    let Some(hists) = store.brick_histograms() else {
        bail!(
            "{} has no brick histograms (format 1.0); rebuild it with this version of brickvol",
            args.store.display()
        );
    };
    // Every level-0 voxel is counted once in each level (coarse bricks sum their children), so
    // the coarsest level's bricks sum to the volume's histogram.
    let top = store.level_count() - 1;
    let mut bins = vec![0f64; hists.bins()];
    for rec in store.level_table(top)?.iter() {
        let key = brickvol_store::BrickKey::new(top as u32, rec.coord);
        let row = store
            .histogram(key)
            .with_context(|| format!("no histogram for brick {key:?}"))?;
        for (b, &c) in bins.iter_mut().zip(row) {
            *b += f64::from(c);
        }
    }
    let [lo, hi] = hists.range();
    let tf = match (&args.tf, &args.preset) {
        (Some(path), _) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("cannot read the transfer function {}", path.display()))?;
            Some(TransferFunction::from_json(
                &text,
                &path.display().to_string(),
            )?)
        }
        (None, Some(name)) => Some(TransferFunction::preset(name, [lo as f32, hi as f32])?),
        (None, None) => None,
    };
    let svg = plot(
        &bins,
        [lo, hi],
        tf.as_ref(),
        &args.store.display().to_string(),
    );
    out.write_with(|w| std::io::Write::write_all(w, svg.as_bytes()))?;
    let voxels: f64 = bins.iter().sum();
    if args.json {
        let j = serde_json::json!({
            "output": args.output,
            "range": [lo, hi],
            "bins": bins,
            "voxels": voxels,
        });
        println!("{}", serde_json::to_string_pretty(&j)?);
    } else {
        eprintln!(
            "wrote {} ({} bins over [{lo}, {hi}], {voxels:.0} finite voxels)",
            args.output.display(),
            bins.len()
        );
    }
    Ok(ExitCode::SUCCESS)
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
