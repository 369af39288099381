//! `brickvol view`: the interactive viewer over the frame layer (issue 19). The volume view fills
//! the window; the render worker ([`Engine`]) draws with the wgpu renderer where an adapter
//! exists, or the CPU ray caster (`--cpu`), so the UI thread never waits on a brick load, a
//! decode or a frame; frames refine front to back, coarse first, until complete.
//!
//! | item | what it is for |
//! |---|---|
//! | [`Viewer`], [`Action`] | the UI (egui): volume view, panels, transfer function editor over the store's histogram, the frame's figures on screen; actions by name |
//! | [`ViewState`] | the view as plain data (orbit, pan, mode, transfer function), to and from the scene file of `render --scene` |
//! | [`Engine`], [`Backend`], [`Request`], [`Delivered`] | the render worker thread and what passes between it and the UI |
//! | [`Script`], [`Player`] | scripted sessions: input events and actions replayed, screenshots and scenes written |
//! | [`Offscreen`], [`Painter`], [`Target`], [`run_offscreen`] | the UI painted through egui-wgpu headless (tests, scripted demos) |
//! | [`window::run`] | the same viewer in a window (winit) |
#![warn(missing_docs)]

mod app;
mod engine;
pub mod mpr;
mod paint;
mod script;
mod state;
pub mod surface;
pub mod tf2d_edit;
pub mod window;

use std::time::{Duration, Instant};

pub use app::{Action, Blit, Layout, PANEL_FILL, Received, Viewer};
/// The UI toolkit, for callers that drive a [`Viewer`] themselves.
pub use egui;
pub use engine::{Backend, Delivered, Engine, Report, Request, display_rgba};
pub use paint::{Offscreen, Painter, Target};
pub use script::{After, OutputKind, Player, Script, Step, png};
pub use state::ViewState;

/// What a session cost, for `bench view` and the closing line of a scripted run.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SessionStats {
    /// UI frames run.
    pub frames: u64,
    /// Wall seconds of each UI frame (the UI code and painting), in order.
    pub frame_seconds: Vec<f64>,
    /// Wall seconds of the whole session.
    pub seconds: f64,
    /// The session as a script, when the viewer recorded it ([`Viewer::record`]).
    pub recorded: Option<String>,
    /// Seconds from the viewer's making to its first volume frame
    /// ([`Viewer::first_frame_seconds`]).
    pub first_frame_seconds: Option<f64>,
}

/// Output `index` of the session's [`Script::outputs`] with its bytes, written by the caller
/// (who checked every path before the session began).
pub type Write<'a> = dyn FnMut(usize, Vec<u8>) -> Result<(), String> + 'a;

/// The longest pause between idle frames of an offscreen session.
const IDLE_FRAME: Duration = Duration::from_millis(100);

/// Runs `player`'s session on `viewer` painted into `surface`, UI frame after UI frame, until it
/// is over; frames without input come when the UI asks for them (as a window's would), so
/// the render worker keeps the CPU.
pub fn run_offscreen(
    viewer: &mut Viewer,
    player: &mut Player,
    surface: &mut Offscreen,
    write: &mut Write<'_>,
) -> Result<SessionStats, String> {
    let ctx = surface.context().clone();
    let [w, h] = surface.size();
    let started = Instant::now();
    let epoch = surface.epoch();
    let mut stats = SessionStats::default();
    loop {
        let events = player.events();
        let idle = events.is_empty();
        let input = egui::RawInput {
            screen_rect: Some(egui::Rect::from_min_size(
                egui::Pos2::ZERO,
                egui::vec2(w as f32, h as f32),
            )),
            time: Some(epoch.elapsed().as_secs_f64()),
            focused: true,
            events,
            ..Default::default()
        };
        let t = Instant::now();
        let output = ctx.run_ui(input, |ui| viewer.ui(ui));
        // Idle frames come when the UI asks for them, as a window's would (30 ms while a frame
        // refines), not as fast as the loop can paint.
        let delay = output
            .viewport_output
            .get(&egui::ViewportId::ROOT)
            .map_or(IDLE_FRAME, |v| v.repaint_delay)
            .clamp(Duration::from_millis(10), IDLE_FRAME);
        surface.paint(output, viewer.blit());
        stats.frame_seconds.push(t.elapsed().as_secs_f64());
        stats.frames += 1;
        match player.after(viewer, true)? {
            After::Continue => {
                if idle {
                    std::thread::sleep(delay.saturating_sub(t.elapsed()));
                }
            }
            After::Write { index, bytes } => {
                let bytes = match bytes {
                    Some(b) => b,
                    None => rgba_png(&surface.read()?)?,
                };
                write(index, bytes)?;
            }
            After::Done => break,
        }
    }
    stats.seconds = started.elapsed().as_secs_f64();
    stats.recorded = viewer.recorded();
    stats.first_frame_seconds = viewer.first_frame_seconds();
    Ok(stats)
}

/// An RGBA8 image as a PNG (alpha dropped: the window is opaque).
pub fn rgba_png(img: &image::RgbaImage) -> Result<Vec<u8>, String> {
    let rgb = image::DynamicImage::ImageRgba8(img.clone()).to_rgb8();
    let mut out = std::io::Cursor::new(Vec::new());
    rgb.write_to(&mut out, image::ImageFormat::Png)
        .map_err(|e| format!("cannot encode the screenshot: {e}"))?;
    Ok(out.into_inner())
}
