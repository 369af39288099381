//! `brickvol render`: a frame of the CPU ray caster to a PNG: the cut for this view and tolerance,
//! streamed through a bounded cache by decode threads, drawn with empty-space skipping, early ray
//! termination and level of detail (`--no-ess`, `--ert 0`, `--tolerance 0` turn them off).

use std::process::ExitCode;
use std::time::Instant;

use anyhow::{Context, Result};
use std::sync::Arc;

use brickvol_render::{
    Aabb, Camera, Mode, Projection, RenderOptions, Renderer, TransferFunction, Wait,
};

use crate::cli::{RenderArgs, RenderMode};
use crate::output::Output;

pub fn run(args: &RenderArgs) -> Result<ExitCode> {
    let out = Output::from_store(&args.output, "-o", &args.store)?;
    let float = match &args.float {
        Some(path) => {
            if path.extension().and_then(|e| e.to_str()) != Some("pfm") {
                anyhow::bail!("--float {}: name the float image .pfm", path.display());
            }
            Some(Output::from_store(path, "--float", &args.store)?)
        }
        None => None,
    };
    let format = super::image_format(&args.output)?;
    let cache_bytes = args
        .cache
        .checked_mul(1 << 20)
        .filter(|&b| b > 0)
        .with_context(|| format!("--cache {}: give a positive number of MiB", args.cache))?;
    let iso = match (args.mode, args.iso) {
        (RenderMode::Iso, None) => {
            anyhow::bail!("--mode iso needs the isovalue: add --iso V (in data units)")
        }
        (RenderMode::Iso, Some(v)) => v,
        (_, Some(_)) => anyhow::bail!("--iso is the isovalue of --mode iso; add --mode iso"),
        (_, None) => 0.0,
    };
    let store = super::open_store(&args.store, cache_bytes)?;
    super::check_level(&store, &args.store, args.level)?;
    let range = store.manifest().value_range.unwrap_or([0.0, 1.0]);
    let range = [range[0] as f32, range[1] as f32];
    let tf = match &args.tf {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("cannot read the transfer function {}", path.display()))?;
            TransferFunction::from_json(&text, &path.display().to_string())?
        }
        None => TransferFunction::preset(&args.preset, range)
            .with_context(|| "--preset: pick one of ct-bone, ct-soft, mri, grey, or give --tf")?,
    };
    let projection = if args.ortho {
        Projection::Orthographic { height: 1.0 }
    } else {
        Projection::Perspective {
            fov_y_deg: args.fov,
        }
    };
    let bounds = Aabb::of_grid(store.layout().grid());
    let cam = Camera::orbit(
        &bounds,
        args.azimuth,
        args.elevation,
        args.zoom,
        projection,
        [args.size.0, args.size.1],
    )?;
    let opts = RenderOptions {
        mode: match args.mode {
            RenderMode::Dvr => Mode::Dvr,
            RenderMode::Mip => Mode::Mip,
            RenderMode::Minip => Mode::MinIp,
            RenderMode::Avg => Mode::Average,
            RenderMode::Iso => Mode::Iso,
        },
        iso,
        tolerance: args.tolerance,
        level: args.level,
        step: args.step,
        ert: args.ert,
        ess: !args.no_ess,
        shading: (!args.no_shade).then(brickvol_render::Shading::default),
        ..Default::default()
    };
    let threads = args.decode_threads.unwrap_or_else(|| {
        std::thread::available_parallelism().map_or(2, std::num::NonZeroUsize::get)
    });
    if threads == 0 {
        anyhow::bail!("--decode-threads 0: give at least one thread");
    }
    let store_bytes = std::fs::metadata(store.path().join(brickvol_store::format::DATA_FILE))
        .map_or(0, |m| m.len());
    let renderer = Renderer::new(Arc::new(store), threads);
    let wait = if args.until_complete {
        Wait::Complete
    } else {
        Wait::Coarse
    };
    let t = Instant::now();
    let (img, stats) = renderer.frame(&cam, &tf, &opts, wait)?;
    let seconds = t.elapsed().as_secs_f64();
    let rgb = image::RgbImage::from_raw(img.width, img.height, img.to_rgb8())
        .context("image buffer of the wrong size (a bug)")?;
    out.write_with(|w| rgb.write_to(w, format).map_err(std::io::Error::other))?;
    if let Some(f) = float {
        f.write_with(|w| std::io::Write::write_all(w, &img.to_pfm()))?;
    }
    if args.json {
        let j = serde_json::json!({
            "output": args.output,
            "seconds": seconds,
            "seconds_plan": stats.seconds_plan,
            "seconds_load": stats.seconds_load,
            "seconds_render": stats.seconds_render,
            "samples": stats.samples,
            "samples_per_second": stats.samples as f64 / stats.seconds_render.max(1e-9),
            "rays_in_volume": stats.rays_in_volume,
            "samples_skipped": stats.samples_skipped,
            "bricks_in_cut": stats.bricks_in_cut,
            "bricks_used": stats.bricks_used,
            "bricks_skipped": stats.bricks_skipped,
            "bricks_culled": stats.bricks_culled,
            "bricks_missing": stats.bricks_missing,
            "bricks_decoded": stats.bricks_decoded,
            "bricks_per_level": stats.bricks_per_level,
            "bytes_read": stats.bytes_read,
            "store_bytes": store_bytes,
            "working_set_bytes": stats.working_set_bytes,
            "cache_budget_bytes": cache_bytes,
            "cache_hit_rate": stats.cache_hit_rate,
            "error_estimate": stats.error_estimate,
            "error_estimate_max": stats.error_estimate_max,
            "ert_bound": stats.ert_bound,
            "progressive": stats.progressive,
            "budget_limited": stats.budget_limited,
            "empty_space_skipping": !args.no_ess,
            "tolerance_px": args.tolerance,
            "width": img.width,
            "height": img.height,
            "level": args.level,
            "step": args.step,
            "ert_epsilon": args.ert,
        });
        println!("{}", serde_json::to_string_pretty(&j)?);
    } else {
        eprintln!(
            "wrote {} ({}×{}, step {} voxel, ERT ε {}, tolerance {} px): {} bricks drawn ({} \
             skipped, {} outside the view), {} samples in {:.2} s ({:.2} s loading {:.1} MB)",
            args.output.display(),
            img.width,
            img.height,
            args.step,
            args.ert,
            args.tolerance,
            stats.bricks_used,
            stats.bricks_skipped,
            stats.bricks_culled,
            stats.samples,
            seconds,
            stats.seconds_load,
            stats.bytes_read as f64 / 1e6,
        );
    }
    if stats.progressive {
        eprintln!(
            "progressive frame: {} bricks drawn from coarser ancestors while they load; \
             --until-complete waits for all of them",
            stats.bricks_missing
        );
    }
    if stats.budget_limited {
        eprintln!(
            "the frame is coarser than --tolerance {} asks: its bricks would not fit in 3/4 of \
             the {} MiB cache (raise --cache)",
            args.tolerance, args.cache
        );
    }
    Ok(ExitCode::SUCCESS)
}
