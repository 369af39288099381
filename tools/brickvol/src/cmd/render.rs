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

use brickvol_render::{Scene, SceneCamera};

use crate::cli::{RenderArgs, RenderMode};
use crate::output::Files;
use crate::{limits, outln};

pub fn run(args: &RenderArgs) -> Result<ExitCode> {
    // Every output and input first: an output that is an input or another output is refused
    // before any work, and nothing is written until the frame is done.
    let mut files = Files::new(&args.store);
    let png = files.output(&args.output, "-o")?;
    let format = super::image_format(&args.output)?;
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
    let mode = match scene.mode.as_deref().unwrap_or("dvr") {
        "dvr" => Mode::Dvr,
        "mip" => Mode::Mip,
        "minip" => Mode::MinIp,
        "avg" => Mode::Average,
        "iso" => Mode::Iso,
        other => anyhow::bail!("mode '{other}': pick one of dvr, mip, minip, avg, iso"),
    };
    let iso = match (mode, scene.iso) {
        (Mode::Iso, None) => {
            anyhow::bail!("--mode iso needs the isovalue: add --iso V (in data units)")
        }
        (Mode::Iso, Some(v)) => {
            let from = limits::source("--iso", args.iso.is_some(), "iso");
            limits::finite(&from, v, "a finite isovalue in data units")?;
            v
        }
        (_, Some(_)) => anyhow::bail!("--iso is the isovalue of --mode iso; add --mode iso"),
        (_, None) => 0.0,
    };
    let store = super::open_store(&args.store, cache_bytes)?;
    let level = scene.level.unwrap_or(0);
    super::check_level(&store, &args.store, level)?;
    let [w, h] = scene.size.unwrap_or([512, 512]);
    check_numbers(args, &scene, &store)?;
    let range = store.manifest().value_range.unwrap_or([0.0, 1.0]);
    let range = [range[0] as f32, range[1] as f32];
    // A --tf or --tf2d file was read and checked into the scene by `resolve`.
    let named = |flag: &Option<std::path::PathBuf>, what: &str| {
        flag.as_ref()
            .map_or(format!("the scene's {what}"), |p| p.display().to_string())
    };
    let tf = match &scene.tf {
        Some(v) => TransferFunction::from_json(&v.to_string(), &named(&args.tf, "tf"))?,
        None => {
            let name = scene.preset.as_deref().unwrap_or("grey");
            TransferFunction::preset(name, range).with_context(
                || "--preset: pick one of ct-bone, ct-soft, mri, grey, or give --tf",
            )?
        }
    };
    let tf2d = match (&scene.tf2d, &scene.preset_2d) {
        (Some(v), _) => Some(brickvol_render::TransferFunction2D::from_json(
            &v.to_string(),
            &named(&args.tf2d, "tf2d"),
        )?),
        (None, Some(name)) => Some(
            brickvol_render::TransferFunction2D::preset(name)
                .with_context(|| "--preset-2d: pick one of ct-bone-surface, ct-skin-bone")?,
        ),
        (None, None) => None,
    };
    let cam_s = scene.camera.clone().unwrap_or_default();
    let projection = if cam_s.ortho.unwrap_or(false) {
        Projection::Orthographic { height: 1.0 }
    } else {
        Projection::Perspective {
            fov_y_deg: cam_s.fov.unwrap_or(30.0),
        }
    };
    let bounds = Aabb::of_grid(store.layout().grid());
    let cam = match (cam_s.eye, cam_s.target) {
        (Some(eye), target) => {
            let projection = match projection {
                // An explicit orthographic camera shows the volume's bounding sphere.
                Projection::Orthographic { .. } => Projection::Orthographic {
                    height: (bounds.max - bounds.min).length() / cam_s.zoom.unwrap_or(1.0),
                },
                p => p,
            };
            Camera::look_at(
                eye.into(),
                target.map_or(bounds.center(), Into::into),
                cam_s.up.map_or(glam::Vec3::Z, Into::into),
                projection,
                [w, h],
            )?
        }
        (None, Some(_)) => anyhow::bail!("the scene's camera has a target but no eye"),
        (None, None) => Camera::orbit(
            &bounds,
            cam_s.azimuth.unwrap_or(0.0),
            cam_s.elevation.unwrap_or(0.0),
            cam_s.zoom.unwrap_or(1.0),
            projection,
            [w, h],
        )?,
    };
    let step = scene.step.unwrap_or(0.5);
    let ert = scene.ert.unwrap_or(0.002);
    let tolerance = scene.tolerance.unwrap_or(1.0);
    let ess = scene.ess.unwrap_or(true);
    let opts = RenderOptions {
        mode,
        iso,
        tolerance,
        level,
        step,
        ert,
        ess,
        background: scene.background.unwrap_or([0.0; 3]),
        tf2d,
        preintegrated: scene.preintegrated.unwrap_or(false),
        shading: scene
            .shading
            .unwrap_or(true)
            .then(brickvol_render::Shading::default),
    };
    let store_bytes = std::fs::metadata(store.path().join(brickvol_store::format::DATA_FILE))
        .map_or(0, |m| m.len());
    let renderer = Renderer::new(Arc::new(store), threads).context("--decode-threads")?;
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
    let (level, step, ert, tolerance) = (opts.level, opts.step, opts.ert, opts.tolerance);
    if args.json {
        let j = serde_json::json!({
            "output": args.output,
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
        });
        outln!("{}", serde_json::to_string_pretty(&j)?);
    } else {
        eprintln!(
            "wrote {} ({}×{}, step {} voxel, ERT ε {}, tolerance {} px): {} bricks drawn ({} \
             skipped, {} outside the view), {} samples in {:.2} s ({:.2} s loading {:.1} MB)",
            args.output.display(),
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
        s.mode = Some(
            match m {
                RenderMode::Dvr => "dvr",
                RenderMode::Mip => "mip",
                RenderMode::Minip => "minip",
                RenderMode::Avg => "avg",
                RenderMode::Iso => "iso",
            }
            .into(),
        );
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

/// Every number of the resolved scene, named as the user gave it (flag or scene key), before any
/// work: the image memory, the ray step and the samples it asks for, ERT, tolerance, camera.
fn check_numbers(args: &RenderArgs, scene: &Scene, store: &brickvol_store::Store) -> Result<()> {
    use limits::{finite, source, within};
    let [w, h] = scene.size.unwrap_or([512, 512]);
    limits::image(&source("--size", args.size.is_some(), "size"), [w, h])?;
    let dims = store.layout().grid().dims.map(|d| d as f64);
    let diagonal = (dims[0] * dims[0] + dims[1] * dims[1] + dims[2] * dims[2]).sqrt();
    limits::step(
        &source("--step", args.step.is_some(), "step"),
        scene.step.unwrap_or(0.5),
        u64::from(w) * u64::from(h),
        diagonal,
    )?;
    if let Some(e) = scene.ert {
        let from = source("--ert", args.ert.is_some(), "ert");
        if !(0.0..1.0).contains(&e) {
            anyhow::bail!(
                "{from} {}: give an early-termination ε in [0, 1) (0 turns it off)",
                limits::num(e)
            );
        }
    }
    if let Some(t) = scene.tolerance {
        let from = source("--tolerance", args.tolerance.is_some(), "tolerance");
        within(
            &from,
            t,
            0.0,
            1e6,
            "a level-of-detail tolerance in pixels (0: every brick at --level)",
        )?;
    }
    if let Some(b) = scene.background {
        for c in b {
            within("the scene's \"background\"", c, 0.0, 1.0, "RGB channels")?;
        }
    }
    let c = scene.camera.clone().unwrap_or_default();
    if let Some(z) = c.zoom {
        within(
            &source("--zoom", args.zoom.is_some(), "camera.zoom"),
            z,
            1e-4,
            1e4,
            "a zoom factor (1 frames the whole volume, 2 shows half as much)",
        )?;
    }
    if let Some(f) = c.fov {
        within(
            &source("--fov", args.fov.is_some(), "camera.fov"),
            f,
            0.01,
            179.0,
            "a vertical field of view in degrees",
        )?;
    }
    if let Some(a) = c.azimuth {
        finite(
            &source("--azimuth", args.azimuth.is_some(), "camera.azimuth"),
            a,
            "an azimuth in degrees",
        )?;
    }
    if let Some(e) = c.elevation {
        within(
            &source("--elevation", args.elevation.is_some(), "camera.elevation"),
            e,
            -89.9,
            89.9,
            "an elevation in degrees (straight above or below leaves no up direction)",
        )?;
    }
    for (key, v) in [
        ("camera.eye", c.eye),
        ("camera.target", c.target),
        ("camera.up", c.up),
    ] {
        if let Some(v) = v
            && v.iter().any(|x| !x.is_finite())
        {
            anyhow::bail!("the scene's \"{key}\" {v:?}: give three finite numbers (world units)");
        }
    }
    Ok(())
}
