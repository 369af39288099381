//! `brickvol render`: a frame of the CPU ray caster to a PNG: the cut for this view and tolerance,
//! streamed through a bounded cache by decode threads, drawn with empty-space skipping, early ray
//! termination and level of detail (`--no-ess`, `--ert 0`, `--tolerance 0` turn them off).

use std::process::ExitCode;
use std::time::Instant;

use anyhow::{Context, Result};
use std::sync::Arc;

use brickvol_render::{Renderer, Resolved, Scene, SceneCamera, TransferFunction, Wait};

use crate::cli::RenderArgs;
use crate::output::Files;
use crate::{limits, outln};

pub fn run(args: &RenderArgs) -> Result<ExitCode> {
    if args.adapter.as_deref() == Some("list") {
        return list_adapters();
    }
    let (Some(store_path), Some(output)) = (&args.store, &args.output) else {
        anyhow::bail!("render needs a STORE and -o OUT.png (only --adapter list goes without)");
    };
    if args.adapter.is_some() && !args.gpu {
        anyhow::bail!("--adapter picks the GPU of --gpu; add --gpu (or drop --adapter)");
    }
    // Every output and input first: an output that is an input or another output is refused
    // before any work, and nothing is written until the frame is done.
    let mut files = Files::new(store_path);
    let png = files.output(output, "-o")?;
    let format = super::image_format(output)?;
    let float = match &args.float {
        Some(path) => {
            if path.extension().and_then(|e| e.to_str()) != Some("pfm") {
                anyhow::bail!("--float {}: name the float image .pfm", path.display());
            }
            Some(files.output(path, "--float")?)
        }
        None => None,
    };
    let save_scene = match &args.save_scene {
        Some(path) => Some(files.output(path, "--save-scene")?),
        None => None,
    };
    let cache_bytes = limits::mib("--cache", args.cache)?;
    let frames = limits::repeat("--frames", args.frames)?;
    let threads = match args.decode_threads {
        Some(n) => limits::threads("--decode-threads", n)?,
        None => limits::cores(),
    };
    let scene = match &args.scene {
        Some(p) => {
            let text = files.read_text("--scene", p, "scene")?;
            Scene::from_json(&text, &p.display().to_string())?
        }
        None => Scene::default(),
    };
    let scene = resolve(args, scene, &mut files)?;
    let store = super::open_store(store_path, cache_bytes)?;
    // One resolution for every renderer: each number is named as the user gave it.
    let Resolved {
        camera: cam,
        tf,
        options: opts,
    } = scene.resolve_named(&store, &|key| name(args, key))?;
    let store_bytes = std::fs::metadata(store.path().join(brickvol_store::format::DATA_FILE))
        .map_or(0, |m| m.len());
    let store = Arc::new(store);
    let mut gpu_json = None;
    let (img, stats, seconds, warm) = if args.gpu {
        let gpu_budget = limits::mib("--gpu-budget", args.gpu_budget)?;
        let gpu_upload = limits::mib("--gpu-upload", args.gpu_upload)?;
        let gpu = brickvol_gpu::Gpu::new(&brickvol_gpu::GpuOptions {
            adapter: args.adapter.clone(),
            ..Default::default()
        })?;
        let mut r = brickvol_gpu::GpuRenderer::new(
            gpu,
            store.clone(),
            brickvol_gpu::GpuRenderOptions {
                budget_bytes: gpu_budget,
                upload_bytes_per_frame: gpu_upload,
            },
        )?;
        let complete = !args.progressive;
        let t = Instant::now();
        let (mut img, mut g) = r.frame(&cam, &tf, &opts, complete)?;
        let seconds = t.elapsed().as_secs_f64();
        let mut warm = Vec::new();
        for _ in 1..frames {
            let t = Instant::now();
            (img, g) = r.frame(&cam, &tf, &opts, complete)?;
            warm.push(t.elapsed().as_secs_f64());
        }
        gpu_json = Some(serde_json::json!({
            "gpu_seconds": g.gpu_seconds,
            "gpu_frames": g.frames,
            "bricks_requested": g.bricks_requested,
            "bricks_uploaded": g.bricks_uploaded,
            "bytes_uploaded": g.bytes_uploaded,
            "pool_bytes": g.pool_bytes,
            "pool_slots": g.pool_slots,
            "gpu_budget_bytes": gpu_budget,
            "adapter": g.adapter,
        }));
        (img, g.frame, seconds, warm)
    } else {
        let renderer = Renderer::new(store.clone(), threads).context("--decode-threads")?;
        // A written frame is the one asked for: complete, unless a progressive one is asked for.
        let wait = if args.progressive {
            Wait::Coarse
        } else {
            Wait::Complete
        };
        let t = Instant::now();
        let (mut img, mut stats) = renderer.frame(&cam, &tf, &opts, wait)?;
        let seconds = t.elapsed().as_secs_f64();
        let mut warm = Vec::new();
        for _ in 1..frames {
            let t = Instant::now();
            (img, stats) = renderer.frame(&cam, &tf, &opts, wait)?;
            warm.push(t.elapsed().as_secs_f64());
        }
        (img, stats, seconds, warm)
    };
    let warm_median = {
        let mut w = warm.clone();
        w.sort_by(f64::total_cmp);
        w.get(w.len() / 2).copied()
    };
    let rgb = image::RgbImage::from_raw(img.width, img.height, img.to_rgb8())
        .context("image buffer of the wrong size (a bug)")?;
    files.write(png, |w| {
        rgb.write_to(w, format).map_err(std::io::Error::other)
    })?;
    if let Some(f) = float {
        files.write(f, |w| std::io::Write::write_all(w, &img.to_pfm()))?;
    }
    // The scene is saved only with the frame it rendered, so a failing render never changes it.
    if let Some(sc) = save_scene {
        let text = scene.to_json();
        files.write(sc, |w| std::io::Write::write_all(w, text.as_bytes()))?;
    }
    files.commit()?;
    let (level, step, ert, tolerance, ess) =
        (opts.level, opts.step, opts.ert, opts.tolerance, opts.ess);
    if args.json {
        let mut j = serde_json::json!({
            "output": output,
            "seconds": seconds,
            "frames": frames,
            "warm_seconds": warm_median,
            "warm_seconds_all": warm,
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
            "samples_merged": stats.samples_merged,
            "empty_space_skipping": ess,
            "tolerance_px": tolerance,
            "width": img.width,
            "height": img.height,
            "level": level,
            "step": step,
            "ert_epsilon": ert,
            "renderer": if args.gpu { "gpu" } else { "cpu" },
        });
        if let (Some(serde_json::Value::Object(g)), Some(o)) = (gpu_json, j.as_object_mut()) {
            o.extend(g);
            // The GPU renderer does not estimate its error yet: 0 is exact only where every
            // brick drawn is level 0; over coarser ones the estimate is unknown, not 0.
            if stats.bricks_per_level.iter().skip(1).any(|&n| n > 0) {
                o.insert("error_estimate".into(), serde_json::Value::Null);
                o.insert("error_estimate_max".into(), serde_json::Value::Null);
            }
        }
        outln!("{}", serde_json::to_string_pretty(&j)?);
    } else {
        eprintln!(
            "wrote {} ({}×{}, step {} voxel, ERT ε {}, tolerance {} px): {} bricks drawn ({} \
             skipped, {} outside the view), {} samples in {:.2} s ({:.2} s loading {:.1} MB)",
            output.display(),
            img.width,
            img.height,
            step,
            ert,
            tolerance,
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
            "progressive frame (--progressive): {} bricks drawn from coarser ancestors while \
             they load; without --progressive the frame waits for all of them",
            stats.bricks_missing
        );
    }
    if stats.budget_limited {
        eprintln!(
            "the frame is coarser than --tolerance {} asks: its bricks would not fit in 3/4 of \
             the {} MiB cache (raise --cache)",
            tolerance, args.cache
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// The scene with the flags given on the command line written over its keys.
fn resolve(args: &RenderArgs, mut s: Scene, files: &mut Files) -> Result<Scene> {
    if let Some(m) = args.mode {
        s.mode = Some(m.mode());
    }
    if args.iso.is_some() {
        s.iso = args.iso;
    }
    if let Some(p) = &args.preset {
        s.preset = Some(p.clone());
        s.tf = None;
    }
    if let Some(p) = &args.tf {
        let text = files.read_text("--tf", p, "transfer function")?;
        // Checked here, with the file's name in any error, and kept in the scene's form.
        let tf = TransferFunction::from_json(&text, &p.display().to_string())?;
        s.tf = Some(serde_json::from_str(&tf.to_json())?);
    }
    if let Some(p) = &args.tf2d {
        let text = files.read_text("--tf2d", p, "2D transfer function")?;
        let tf2d = brickvol_render::TransferFunction2D::from_json(&text, &p.display().to_string())?;
        s.tf2d = Some(serde_json::from_str(&tf2d.to_json())?);
        s.preset_2d = None;
    }
    if let Some(p) = &args.preset_2d {
        s.preset_2d = Some(p.clone());
        s.tf2d = None;
    }
    if let Some((w, h)) = args.size {
        s.size = Some([w, h]);
    }
    macro_rules! over {
        ($($field:ident),*) => { $( if args.$field.is_some() { s.$field = args.$field; } )* };
    }
    over!(step, ert, level, tolerance);
    if args.no_shade {
        s.shading = Some(false);
    }
    if args.no_ess {
        s.ess = Some(false);
    }
    if args.preintegrate {
        s.preintegrated = Some(true);
    }
    let mut c = s.camera.take().unwrap_or_default();
    let orbit_flag = args.azimuth.is_some() || args.elevation.is_some();
    if orbit_flag {
        // Orbit flags replace an explicit eye.
        (c.eye, c.target, c.up) = (None, None, None);
    }
    if args.azimuth.is_some() {
        c.azimuth = args.azimuth;
    }
    if args.elevation.is_some() {
        c.elevation = args.elevation;
    }
    if args.zoom.is_some() {
        c.zoom = args.zoom;
    }
    if args.fov.is_some() {
        c.fov = args.fov;
    }
    if args.ortho {
        c.ortho = Some(true);
    }
    if c != SceneCamera::default() {
        s.camera = Some(c);
    }
    Ok(s)
}

/// Where a scene key came from, for messages: its flag when the flag was given (for `tf` and
/// `tf2d`, the file), else the scene's key.
fn name(args: &RenderArgs, key: &str) -> String {
    let flag = |given: bool, flag: &str| limits::source(flag, given, key);
    let c = |v: &Option<f32>| v.is_some();
    let file = |p: &Option<std::path::PathBuf>| p.as_ref().map(|p| p.display().to_string());
    match key {
        "size" => flag(args.size.is_some(), "--size"),
        "step" => flag(c(&args.step), "--step"),
        "ert" => flag(c(&args.ert), "--ert"),
        "tolerance" => flag(c(&args.tolerance), "--tolerance"),
        "level" => flag(args.level.is_some(), "--level"),
        "mode" => flag(args.mode.is_some(), "--mode"),
        "iso" => flag(c(&args.iso), "--iso"),
        "preset" => flag(args.preset.is_some(), "--preset"),
        "preset_2d" => flag(args.preset_2d.is_some(), "--preset-2d"),
        "tf" => file(&args.tf).unwrap_or_else(|| flag(false, "--tf")),
        "tf2d" => file(&args.tf2d).unwrap_or_else(|| flag(false, "--tf2d")),
        "camera.zoom" => flag(c(&args.zoom), "--zoom"),
        "camera.fov" => flag(c(&args.fov), "--fov"),
        "camera.azimuth" => flag(c(&args.azimuth), "--azimuth"),
        "camera.elevation" => flag(c(&args.elevation), "--elevation"),
        _ => flag(false, ""),
    }
}

/// `--adapter list`: every adapter wgpu finds (under WGPU_BACKEND), with what it offers.
fn list_adapters() -> Result<ExitCode> {
    let all = brickvol_gpu::list_adapters(&brickvol_gpu::GpuOptions::default());
    if all.is_empty() {
        // The device's own error: no adapter, with the fix.
        brickvol_gpu::Gpu::new(&brickvol_gpu::GpuOptions::default())?;
    }
    for a in all {
        outln!("{}", a.describe());
    }
    Ok(ExitCode::SUCCESS)
}
