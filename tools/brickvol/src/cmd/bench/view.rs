//! `brickvol bench view`: the viewer's responsiveness. A scripted orbit (one drag over N UI
//! frames, offscreen at the window size) from a cold brick cache, then the frames until the
//! full-resolution frame is complete once the camera stops; per renderer, the UI thread's frame
//! times (UI code and painting: p50, p95, max), the frames and seconds until complete, and what
//! the worker delivered and decoded. A markdown table and CSV headed by the machine.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;

use anyhow::{Result, anyhow};
use brickvol_benches::report::{Align, Header, Report, Table};
use brickvol_render::Scene;
use brickvol_view::{Backend, Engine, Offscreen, Player, Script, SessionStats, Viewer};

pub struct ViewBench {
    pub dataset: String,
    pub dims: Option<[usize; 3]>,
    pub store: Option<PathBuf>,
    pub out: PathBuf,
    pub size: (u32, u32),
    pub frames: u32,
    pub preset: String,
    pub cache_bytes: u64,
    pub cache_mib: u64,
    /// Renderers to measure: `cpu`, `gpu`.
    pub renderers: Vec<String>,
    pub adapter: Option<String>,
    pub gpu_budget_mib: u64,
}

struct Row {
    renderer: String,
    /// Seconds from the viewer's making to its first volume frame.
    first_frame: Option<f64>,
    orbit: SessionStats,
    settle: SessionStats,
    delivered: u64,
    decoded_bytes: u64,
}

fn quantile(v: &[f64], p: f64) -> f64 {
    let mut v = v.to_vec();
    v.sort_by(f64::total_cmp);
    v.get(((v.len().max(1) - 1) as f64 * p).round() as usize)
        .copied()
        .unwrap_or(0.0)
}

pub fn run(b: &ViewBench) -> Result<ExitCode> {
    let path = super::ensure_store(b.store.as_deref(), &b.dataset, b.dims, &b.out, "view")?;
    let (w, h) = b.size;
    // egui hit-tests a press against the last frame's widgets, and the drag must start on the
    // volume view: a few frames first, then a drag across the middle of the view.
    let warm = Script::from_json(
        r#"{"steps": [{"wait": {"frames": 3}}]}"#,
        "the bench's start",
    )
    .map_err(|e| anyhow!(e))?;
    let orbit = |viewer: &Viewer| {
        let ([x, y], [vw, vh]) = viewer.view_rect();
        let (x, y, vw, vh) = (x as f32, y as f32, vw as f32, vh as f32);
        Script::from_json(
            &format!(
                r#"{{"steps": [{{"drag": {{"from": [{}, {}], "to": [{}, {}], "steps": {}}}}}]}}"#,
                x + vw * 0.3,
                y + vh * 0.5,
                x + vw * 0.7,
                y + vh * 0.5,
                b.frames
            ),
            "the bench's orbit",
        )
        .map_err(|e| anyhow!(e))
    };
    let settle = Script::from_json(
        r#"{"steps": [{"wait": {"complete": true, "timeout_s": 600}}]}"#,
        "the bench's wait",
    )
    .map_err(|e| anyhow!(e))?;
    let scene = Scene {
        preset: Some(b.preset.clone()),
        ..Default::default()
    };
    let mut rows = Vec::new();
    let mut painted_on = String::new();
    for r in &b.renderers {
        let backend = match r.as_str() {
            "cpu" => Backend::Cpu {
                decode_threads: crate::limits::cores(),
            },
            "gpu" => Backend::Gpu {
                adapter: b.adapter.clone(),
                budget_bytes: crate::limits::mib("--gpu-budget", b.gpu_budget_mib)?,
            },
            other => anyhow::bail!("--renderers {other}: give cpu, gpu or both (cpu,gpu)"),
        };
        // A cold brick cache: the store opened afresh for each renderer.
        let opening = std::time::Instant::now();
        let store = Arc::new(crate::cmd::open_store(&path, b.cache_bytes)?);
        let engine =
            Engine::start(store.clone(), &backend, Arc::new(|| {})).map_err(|e| anyhow!(e))?;
        let renderer = format!("{r} [{}]", engine.label());
        eprintln!("{renderer}: orbit of {} frames at {w}×{h} …", b.frames);
        let mut viewer = Viewer::new(engine, &scene).map_err(|e| anyhow!(e))?;
        let made = opening.elapsed().as_secs_f64();
        // A fresh UI (egui context) per viewer, as a new window would have.
        let mut surface = Offscreen::new(b.adapter.as_deref(), [w, h]).map_err(|e| anyhow!(e))?;
        painted_on = surface.adapter();
        let mut nothing = |_: usize, _: Vec<u8>| Ok(());
        let azimuth = viewer.state().azimuth;
        let mut o = brickvol_view::run_offscreen(
            &mut viewer,
            &mut Player::new(warm.clone()),
            &mut surface,
            &mut nothing,
        )
        .map_err(|e| anyhow!(e))?;
        let mut turning = Player::new(orbit(&viewer)?);
        let turn =
            brickvol_view::run_offscreen(&mut viewer, &mut turning, &mut surface, &mut nothing)
                .map_err(|e| anyhow!(e))?;
        o.frames += turn.frames;
        o.frame_seconds.extend(turn.frame_seconds);
        o.seconds += turn.seconds;
        if viewer.state().azimuth == azimuth {
            anyhow::bail!("{renderer}: the scripted orbit did not turn the camera");
        }
        let s = brickvol_view::run_offscreen(
            &mut viewer,
            &mut Player::new(settle.clone()),
            &mut surface,
            &mut nothing,
        )
        .map_err(|e| anyhow!(e))?;
        let got = viewer.received();
        rows.push(Row {
            first_frame: viewer.first_frame_seconds().map(|s| made + s),
            renderer,
            orbit: o,
            settle: s,
            delivered: got.frames,
            decoded_bytes: store.cache().stats().inserted_bytes,
        });
    }
    let mut table = Table::new(&[
        ("renderer", Align::Left),
        ("first frame ms", Align::Right),
        ("UI frames", Align::Right),
        ("UI p50 ms", Align::Right),
        ("UI p95 ms", Align::Right),
        ("UI max ms", Align::Right),
        ("max, frames 11+", Align::Right),
        ("frames to complete", Align::Right),
        ("s to complete", Align::Right),
        ("worker frames", Align::Right),
        ("decoded MB", Align::Right),
    ]);
    for r in &rows {
        let all: Vec<f64> = r
            .orbit
            .frame_seconds
            .iter()
            .chain(&r.settle.frame_seconds)
            .copied()
            .collect();
        let ms = |p: f64| format!("{:.1}", quantile(&all, p) * 1e3);
        table.row([
            r.renderer.clone(),
            r.first_frame
                .map_or("–".into(), |s| format!("{:.0}", s * 1e3)),
            all.len().to_string(),
            ms(0.5),
            ms(0.95),
            ms(1.0),
            format!(
                "{:.1}",
                all.iter().skip(1).fold(0f64, |m, v| m.max(*v)) * 1e3
            ),
            r.settle.frames.to_string(),
            format!("{:.2}", r.settle.seconds),
            r.delivered.to_string(),
            format!("{:.1}", r.decoded_bytes as f64 / 1e6),
        ]);
    }
    let dims = brickvol_store::Store::open(&path)?.layout().grid().dims;
    let mut rep = Report::new("Viewer: responsiveness", Header::now(), table);
    rep.intro = format!(
        "Store `{}` ({}×{}×{}), window {w}×{h} offscreen (egui-wgpu on {}), preset {}, cache \
         {} MiB, cold brick cache per renderer (the OS page cache may be warm). A drag orbits \
         the camera over {} UI frames, then the UI runs until the full-resolution frame is \
         complete. First frame: from opening the store (then starting the renderer and the UI) to \
         the first volume frame, drawn from the coarsest level. UI frame: the UI code and painting on the UI thread, which never waits for \
         the renderer (frames arrive from its worker thread). The first frames also compile the \
         UI's pipelines and rasterize its glyphs while the first frame's bricks decode on every \
         core: the max over frames 11 and later is the steady state. Worker frames: frames the \
         renderer delivered (interactive ones at a lower resolution while the camera moves).\n",
        path.display(),
        dims[0],
        dims[1],
        dims[2],
        painted_on,
        b.preset,
        b.cache_mib,
        b.frames,
    );
    print!("{}", rep.markdown());
    let written = rep.write(&b.out, "view")?;
    eprintln!(
        "wrote {} and {}",
        written.md.display(),
        written.csv.display()
    );
    Ok(ExitCode::SUCCESS)
}
