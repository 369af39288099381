//! `brickvol view STORE`: the interactive viewer (crate `brickvol-view`) in a window, or a
//! scripted session replayed in a window or offscreen.

use std::path::Path;
use std::process::ExitCode;
use std::sync::Arc;

use anyhow::{Context, Result, anyhow, bail};
use brickvol_render::Scene;
use brickvol_view::{Backend, Engine, OutputKind, Player, Script, SessionStats, Viewer};

use crate::cli::ViewArgs;
use crate::limits;
use crate::output::Files;

/// The window's size when neither `--size` nor the session names one.
const DEFAULT_WINDOW: [u32; 2] = [1280, 800];

pub fn run(args: &ViewArgs) -> Result<ExitCode> {
    let mut files = Files::new(&args.store);
    let mut scene = match &args.scene {
        Some(p) => {
            let text = files.read_text("--scene", p, "scene")?;
            Scene::from_json(&text, &p.display().to_string())?
        }
        None => Scene::default(),
    };
    if let Some(p) = &args.preset {
        scene.preset = Some(p.clone());
        scene.tf = None;
    }
    if let Some(m) = args.mode {
        scene.mode = Some(m.mode());
    }
    let script = match &args.script {
        Some(p) => {
            let text = files.read_text("--script", p, "viewer session")?;
            Some(Script::from_json(&text, &p.display().to_string()).map_err(|e| anyhow!(e))?)
        }
        None => None,
    };
    // Every file the session writes is checked before the viewer opens; all are moved into
    // place when it is over.
    let mut slots = Vec::new();
    if let Some(s) = &script {
        for (path, kind) in s.outputs() {
            let flag = match kind {
                OutputKind::Screenshot => "screenshot",
                OutputKind::FrameShot => "frame_shot",
                OutputKind::Scene => "save_scene",
            };
            if kind == OutputKind::Scene
                && path.extension().and_then(|e| e.to_str()) != Some("json")
            {
                bail!(
                    "the session's {flag} {}: name the scene .json",
                    path.display()
                );
            }
            if kind != OutputKind::Scene {
                super::image_format(&path)?;
            }
            slots.push(files.output(&path, &format!("the session's {flag}"))?);
        }
    }
    let record = match &args.record {
        Some(p) => {
            if p.extension().and_then(|e| e.to_str()) != Some("json") {
                bail!("--record {}: name the session .json", p.display());
            }
            Some(files.output(p, "--record")?)
        }
        None => None,
    };
    let size = match (args.size, script.as_ref().and_then(|s| s.size)) {
        (Some((w, h)), _) => [w, h],
        (None, Some(s)) => s,
        (None, None) => DEFAULT_WINDOW,
    };
    if !(16..=16384).contains(&size[0]) || !(16..=16384).contains(&size[1]) {
        bail!(
            "--size {}x{}: give each side within 16..=16384 points",
            size[0],
            size[1]
        );
    }
    let cache_bytes = limits::mib("--cache", args.cache)?;
    let threads = match args.decode_threads {
        Some(n) => limits::threads("--decode-threads", n)?,
        None => limits::cores(),
    };
    let gpu_budget = limits::mib("--gpu-budget", args.gpu_budget)?;
    let store = Arc::new(super::open_store(&args.store, cache_bytes)?);
    // The scene is checked against the store before anything opens.
    scene
        .resolve(&store)
        .with_context(|| "the starting view".to_string())?;
    let backend = choose_backend(args, threads, gpu_budget);
    let title = format!("brickvol view — {}", args.store.display());
    let make = |wake: Arc<dyn Fn() + Send + Sync>| -> std::result::Result<Viewer, String> {
        let engine = Engine::start(store.clone(), &backend, wake)?;
        let mut viewer = Viewer::new(engine, &scene)?;
        viewer.record(record.is_some());
        Ok(viewer)
    };
    let mut write = |index: usize, bytes: Vec<u8>| -> std::result::Result<(), String> {
        let slot = slots[index];
        files
            .write(slot, |w| std::io::Write::write_all(w, &bytes))
            .map_err(|e| format!("{e:#}"))
    };
    let stats = match script {
        Some(script) if args.offscreen => {
            let mut viewer = make(Arc::new(|| {})).map_err(|e| anyhow!(e))?;
            let mut surface = brickvol_view::Offscreen::new(args.adapter.as_deref(), size)
                .map_err(|e| anyhow!(e))?;
            let mut player = Player::new(script);
            brickvol_view::run_offscreen(&mut viewer, &mut player, &mut surface, &mut write)
                .map_err(|e| anyhow!(e))?
        }
        script => brickvol_view::window::run(
            Box::new(make),
            size,
            &title,
            args.adapter.as_deref(),
            script.map(|s| (Player::new(s), &mut write as &mut brickvol_view::Write<'_>)),
        )
        .map_err(|e| anyhow!(e))?,
    };
    if let (Some(slot), Some(text)) = (record, stats.recorded.as_ref()) {
        files.write(slot, |w| std::io::Write::write_all(w, text.as_bytes()))?;
    }
    files.commit()?;
    if args.script.is_some() {
        report(&stats, &args.store);
    }
    Ok(ExitCode::SUCCESS)
}

/// `--cpu`, `--gpu`, or the default: the wgpu renderer on a real GPU, the CPU ray caster where
/// the only adapters are software ones (on Mesa's llvmpipe the CPU renderer is 2–4× faster:
/// benches/README, "GPU renderer vs VTK's GPU mapper").
fn choose_backend(args: &ViewArgs, threads: usize, gpu_budget: u64) -> Backend {
    let gpu = Backend::Gpu {
        adapter: args.adapter.clone(),
        budget_bytes: gpu_budget,
    };
    let cpu = Backend::Cpu {
        decode_threads: threads,
    };
    if args.cpu {
        return cpu;
    }
    if args.gpu {
        return gpu;
    }
    let options = brickvol_gpu::GpuOptions {
        adapter: args.adapter.clone(),
        ..Default::default()
    };
    let real = brickvol_gpu::list_adapters(&options)
        .into_iter()
        .filter(|a| args.adapter.as_deref().is_none_or(|sel| a.matches(sel)))
        .any(|a| !a.is_software());
    if real { gpu } else { cpu }
}

fn report(stats: &SessionStats, store: &Path) {
    let mut f = stats.frame_seconds.clone();
    f.sort_by(f64::total_cmp);
    let q = |p: f64| {
        f.get(((f.len() as f64 - 1.0) * p).round() as usize)
            .copied()
    };
    let first = stats
        .first_frame_seconds
        .map_or("none".into(), |s| format!("{:.0} ms", s * 1e3));
    eprintln!(
        "session over: {} UI frames in {:.1} s on {} (first frame after {first}; UI frame p50 \
         {:.1} ms, max {:.1} ms)",
        stats.frames,
        stats.seconds,
        store.display(),
        q(0.5).unwrap_or(0.0) * 1e3,
        q(1.0).unwrap_or(0.0) * 1e3,
    );
}
