//! `brickvol render`: direct volume rendering of a store level to a PNG with the CPU ray caster
//! (brick-level empty-space skipping; `--no-ess` samples everything).

use std::process::ExitCode;
use std::time::Instant;

use anyhow::{Context, Result};
use brickvol_render::{Aabb, Camera, Mode, Projection, RenderOptions, TransferFunction, render};
use brickvol_store::StoreOptions;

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
    let store = super::open_store(&args.store, StoreOptions::default().cache_bytes)?;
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
        },
        level: args.level,
        step: args.step,
        ert: args.ert,
        ess: !args.no_ess,
        shading: (!args.no_shade).then(brickvol_render::Shading::default),
        ..Default::default()
    };
    let t = Instant::now();
    let (img, stats) = render(&store, &cam, &tf, &opts)?;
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
            "samples": stats.samples,
            "rays_in_volume": stats.rays_in_volume,
            "samples_skipped": stats.samples_skipped,
            "empty_space_skipping": !args.no_ess,
            "width": img.width,
            "height": img.height,
            "level": args.level,
            "step": args.step,
            "ert_epsilon": args.ert,
            "samples_per_second": stats.samples as f64 / seconds.max(1e-9),
        });
        println!("{}", serde_json::to_string_pretty(&j)?);
    } else {
        eprintln!(
            "wrote {} ({}×{}, level {}, step {} voxel, ERT ε {}): {} samples in {:.2} s ({:.1} M samples/s)",
            args.output.display(),
            img.width,
            img.height,
            args.level,
            args.step,
            args.ert,
            stats.samples,
            seconds,
            stats.samples as f64 / seconds.max(1e-9) / 1e6
        );
    }
    Ok(ExitCode::SUCCESS)
}
