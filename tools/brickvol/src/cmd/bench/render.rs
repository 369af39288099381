//! `brickvol bench render`: frame time against image error for the renderer's accelerations, each
//! switched on in turn (baseline, + empty-space skipping, + early ray termination, + level of
//! detail at several tolerances), against a reference frame (finest level, step 0.25 voxel, no
//! early termination), on a warm cache: a markdown table and CSV headed by the machine, and an SVG
//! of time against RMSE. With `--gpu`, every configuration is also drawn by the GPU renderer
//! (complete frames, bricks resident) against the same reference, labelled with its adapter.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Result;
use brickvol_benches::report::{Align, Header, Point, Report, Scatter, Table};
use brickvol_render::{
    Aabb, Camera, FrameStats, Image, Mode, Projection, RenderOptions, TransferFunction, render,
};
use brickvol_store::Store;

use super::{median, min_max};
use crate::outln;

/// What `bench render` is asked.
pub struct RenderBench {
    pub dataset: String,
    pub dims: Option<[usize; 3]>,
    pub store: Option<PathBuf>,
    pub out: PathBuf,
    pub size: (u32, u32),
    pub runs: usize,
    pub preset: String,
    pub tolerances: Vec<f32>,
    pub azimuth: f32,
    pub elevation: f32,
    pub cache_mib: u64,
    /// `cache_mib` in bytes, checked ([`super::cache_bytes`]).
    pub cache_bytes: u64,
    pub mip: bool,
    pub only: Option<String>,
    /// Each configuration also on the GPU renderer.
    pub gpu: bool,
    pub adapter: Option<String>,
}

struct Row {
    name: String,
    /// Drawn by the GPU renderer, which estimates no LOD error yet.
    gpu: bool,
    seconds: Vec<f64>,
    stats: FrameStats,
    rmse: f64,
    max_err: f64,
}

/// RMS and largest per-channel difference of two images' RGB.
pub fn image_error(a: &Image, b: &Image) -> (f64, f64) {
    let (mut se, mut mx) = (0f64, 0f64);
    for (p, q) in a.pixels.iter().zip(&b.pixels) {
        for k in 0..3 {
            let d = f64::from(p[k] - q[k]).abs();
            se += d * d;
            mx = mx.max(d);
        }
    }
    ((se / (3 * a.pixels.len().max(1)) as f64).sqrt(), mx)
}

/// PSNR in dB for a peak of 1 (infinite for identical images).
pub fn psnr(rmse: f64) -> f64 {
    if rmse == 0.0 {
        f64::INFINITY
    } else {
        -20.0 * rmse.log10()
    }
}

fn ensure_store(b: &RenderBench) -> Result<PathBuf> {
    super::ensure_store(b.store.as_deref(), &b.dataset, b.dims, &b.out, "render")
}

pub fn run(b: &RenderBench) -> Result<ExitCode> {
    let path = ensure_store(b)?;
    // Shared by both renderers (one cache).
    let store = std::sync::Arc::new(crate::cmd::open_store(&path, b.cache_bytes)?);
    let range = store.manifest().value_range.unwrap_or([0.0, 1.0]);
    let tf = TransferFunction::preset(&b.preset, [range[0] as f32, range[1] as f32])?;
    let cam = Camera::orbit(
        &Aabb::of_grid(store.layout().grid()),
        b.azimuth,
        b.elevation,
        1.0,
        Projection::Perspective { fov_y_deg: 30.0 },
        [b.size.0, b.size.1],
    )?;
    let mode = if b.mip { Mode::Mip } else { Mode::Dvr };
    let base = RenderOptions {
        mode,
        ..Default::default()
    };
    eprintln!("reference frame (step 0.25, no early termination, finest level) …");
    let (reference, rs) = render(
        &store,
        &cam,
        &tf,
        &RenderOptions {
            step: 0.25,
            ert: 0.0,
            tolerance: 0.0,
            ..base.clone()
        },
    )?;
    let mut configs: Vec<(String, RenderOptions)> = vec![
        (
            "baseline (step 0.5)".into(),
            RenderOptions {
                ess: false,
                ert: 0.0,
                ..base.clone()
            },
        ),
        (
            "+ESS".into(),
            RenderOptions {
                ert: 0.0,
                ..base.clone()
            },
        ),
        ("+ESS +ERT 0.002".into(), base.clone()),
    ];
    for &t in &b.tolerances {
        configs.push((
            format!("+ESS +ERT +LOD {t} px"),
            RenderOptions {
                tolerance: t,
                ..base.clone()
            },
        ));
    }
    if let Some(only) = &b.only {
        configs.retain(|(name, _)| name.contains(only.as_str()));
    }
    let mut gpu = match b.gpu {
        true => {
            let g = brickvol_gpu::Gpu::new(&brickvol_gpu::GpuOptions {
                adapter: b.adapter.clone(),
                ..Default::default()
            })?;
            let label = g.summary().label();
            let r = brickvol_gpu::GpuRenderer::new(
                g,
                store.clone(),
                brickvol_gpu::GpuRenderOptions::default(),
            )?;
            Some((r, label))
        }
        false => None,
    };
    let mut rows = Vec::new();
    for (name, opts) in configs {
        // Warm: the first frame loads its bricks.
        let (_, _) = render(&store, &cam, &tf, &opts)?;
        let mut seconds = Vec::new();
        let mut last = None;
        for _ in 0..b.runs {
            let t = Instant::now();
            let r = render(&store, &cam, &tf, &opts)?;
            seconds.push(t.elapsed().as_secs_f64());
            last = Some(r);
        }
        let (img, stats) = last.expect("runs ≥ 1");
        let (rmse, max_err) = image_error(&img, &reference);
        eprintln!(
            "  {name}: {:.3} s, {:.1} M samples/s, PSNR {:.1} dB",
            median(&mut seconds.clone()),
            stats.samples as f64 / stats.seconds_render.max(1e-9) / 1e6,
            psnr(rmse)
        );
        rows.push(Row {
            name: name.clone(),
            gpu: false,
            seconds,
            stats,
            rmse,
            max_err,
        });
        if let Some((r, label)) = gpu.as_mut() {
            // Warm: the first frame uploads its bricks (and compiles its pipeline).
            r.frame(&cam, &tf, &opts, true)?;
            let mut seconds = Vec::new();
            let mut last = None;
            for _ in 0..b.runs {
                let t = Instant::now();
                let (img, g) = r.frame(&cam, &tf, &opts, true)?;
                seconds.push(t.elapsed().as_secs_f64());
                last = Some((img, g.frame));
            }
            let (img, stats) = last.expect("runs ≥ 1");
            let (rmse, max_err) = image_error(&img, &reference);
            let name = format!("GPU {name} [{label}]");
            eprintln!(
                "  {name}: {:.3} s, PSNR {:.1} dB",
                median(&mut seconds.clone()),
                psnr(rmse)
            );
            rows.push(Row {
                name,
                gpu: true,
                seconds,
                stats,
                rmse,
                max_err,
            });
        }
    }
    report(b, &path, &store, &rs, rows)?;
    Ok(ExitCode::SUCCESS)
}

fn report(
    b: &RenderBench,
    path: &Path,
    store: &Store,
    reference: &FrameStats,
    rows: Vec<Row>,
) -> Result<()> {
    let mut table = Table::new(&[
        ("configuration", Align::Left),
        ("seconds (median)", Align::Right),
        ("min–max", Align::Right),
        ("samples", Align::Right),
        ("M samples/s", Align::Right),
        ("RMSE", Align::Right),
        ("PSNR dB", Align::Right),
        ("max error", Align::Right),
        ("estimate", Align::Right),
        ("bricks drawn (per level)", Align::Right),
        ("working set MB", Align::Right),
    ]);
    let mut plot = Scatter::new(
        "seconds per frame",
        "RMSE against the reference",
        &format!("render {}×{}: time against error", b.size.0, b.size.1),
    );
    for r in &rows {
        let mut s = r.seconds.clone();
        let med = median(&mut s);
        let (lo, hi) = min_max(&r.seconds);
        let per_level: Vec<String> = r
            .stats
            .bricks_per_level
            .iter()
            .enumerate()
            .filter(|(_, c)| **c > 0)
            .map(|(l, c)| format!("L{l}:{c}"))
            .collect();
        table.row([
            r.name.clone(),
            format!("{med:.3}"),
            format!("{lo:.3}–{hi:.3}"),
            r.stats.samples.to_string(),
            format!(
                "{:.1}",
                r.stats.samples as f64 / r.stats.seconds_render.max(1e-9) / 1e6
            ),
            format!("{:.5}", r.rmse),
            format!("{:.1}", psnr(r.rmse)),
            format!("{:.4}", r.max_err),
            if r.gpu {
                "–".to_owned()
            } else {
                format!("{:.5}", r.stats.error_estimate)
            },
            per_level.join(" "),
            format!("{:.1}", r.stats.working_set_bytes as f64 / 1e6),
        ]);
        let mut p = Point::new(r.name.clone(), med, r.rmse);
        (p.x_lo, p.x_hi) = (lo, hi);
        plot.points.push(p);
    }
    let dims = store.layout().grid().dims;
    let mut rep = Report::new("Renderer: speed against error", Header::now(), table);
    rep.intro = format!(
        "Store `{}` ({}×{}×{} {}), {}×{} pixels, preset {}, azimuth {}°, elevation {}°, \
         perspective 30°, warm cache of {} MiB, {} timed runs after a warm-up. Reference: finest \
         level, step 0.25 voxel, no early termination ({} samples, {:.2} s). Error is per RGB \
         channel in [0, 1]; the estimate is the renderer's own first-order LOD estimate.\n",
        path.display(),
        dims[0],
        dims[1],
        dims[2],
        store.scalar().name(),
        b.size.0,
        b.size.1,
        b.preset,
        b.azimuth,
        b.elevation,
        b.cache_mib,
        b.runs,
        reference.samples,
        reference.seconds_render,
    );
    rep.plot = Some(plot);
    // Named after the store when one is given, so runs on different stores keep their reports.
    let name = match &b.store {
        Some(s) => super::store_name(s),
        None => b.dataset.clone(),
    };
    let stem = format!("render-{name}-{}x{}", b.size.0, b.size.1);
    let written = rep.write(&b.out, &stem)?;
    outln!("{}", rep.markdown());
    eprintln!(
        "wrote {}, {}{}",
        written.md.display(),
        written.csv.display(),
        written
            .svg
            .map(|s| format!(", {}", s.display()))
            .unwrap_or_default()
    );
    Ok(())
}
