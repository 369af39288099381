//! The viewer in a window (winit), painted through egui-wgpu on the window's surface. Scripted
//! sessions replay into it as offscreen; a screenshot paints the frame into a [`Target`] as well.

use std::sync::Arc;

use crate::{After, Painter, Player, SessionStats, Target, Viewer, Write, rgba_png};
use winit::application::ApplicationHandler;
use winit::event::WindowEvent;
use winit::event_loop::{ActiveEventLoop, EventLoop};
use winit::window::{Window, WindowId};

use brickvol_gpu::{Gpu, GpuOptions};

/// Makes the viewer once the event loop exists, given the function that wakes the window (the
/// render worker calls it when a frame is ready).
pub type MakeViewer<'a> = dyn FnOnce(Arc<dyn Fn() + Send + Sync>) -> Result<Viewer, String> + 'a;

/// Opens a window of `size` points titled `title` and runs the viewer in it until it is closed
/// (or, with a `script`, until the session is over). `adapter` picks the painting adapter as
/// `--adapter` does. Fails with what to do when there is no window system.
pub fn run<'w>(
    make: Box<MakeViewer<'_>>,
    size: [u32; 2],
    title: &str,
    adapter: Option<&str>,
    script: Option<(Player, &'w mut Write<'w>)>,
) -> Result<SessionStats, String> {
    let event_loop = EventLoop::<()>::with_user_event().build().map_err(|e| {
        format!(
            "cannot open a window ({e}): no window system here (DISPLAY / WAYLAND_DISPLAY); run \
             inside a desktop session or under Xvfb (xvfb-run brickvol view …), or replay a \
             session without a window: --script FILE --offscreen"
        )
    })?;
    let proxy = event_loop.create_proxy();
    let viewer = make(Arc::new(move || {
        let _ = proxy.send_event(());
    }))?;
    let (player, write) = match script {
        Some((p, w)) => (Some(p), Some(w)),
        None => (None, None),
    };
    let mut app = App {
        viewer,
        size,
        title: title.to_owned(),
        adapter: adapter.map(str::to_owned),
        display: event_loop.owned_display_handle(),
        ctx: egui::Context::default(),
        gfx: None,
        player,
        write,
        stats: SessionStats::default(),
        started: std::time::Instant::now(),
        result: Ok(()),
    };
    event_loop
        .run_app(&mut app)
        .map_err(|e| format!("the window's event loop failed: {e}"))?;
    app.result?;
    app.stats.seconds = app.started.elapsed().as_secs_f64();
    app.stats.recorded = app.viewer.recorded();
    app.stats.first_frame_seconds = app.viewer.first_frame_seconds();
    Ok(app.stats)
}

/// The window and what paints into it.
struct Gfx {
    window: Arc<Window>,
    gpu: Gpu,
    surface: wgpu::Surface<'static>,
    config: wgpu::SurfaceConfiguration,
    painter: Painter,
    state: egui_winit::State,
}

struct App<'w> {
    viewer: Viewer,
    size: [u32; 2],
    title: String,
    adapter: Option<String>,
    display: winit::event_loop::OwnedDisplayHandle,
    ctx: egui::Context,
    gfx: Option<Gfx>,
    player: Option<Player>,
    write: Option<&'w mut Write<'w>>,
    stats: SessionStats,
    started: std::time::Instant,
    result: Result<(), String>,
}

impl App<'_> {
    fn open(&mut self, el: &ActiveEventLoop) -> Result<Gfx, String> {
        let attrs = Window::default_attributes()
            .with_title(self.title.clone())
            .with_inner_size(winit::dpi::LogicalSize::new(self.size[0], self.size[1]));
        let window = Arc::new(
            el.create_window(attrs)
                .map_err(|e| format!("cannot open a window: {e}"))?,
        );
        let w = window.clone();
        let (gpu, surface) = Gpu::for_display(
            &GpuOptions {
                adapter: self.adapter.clone(),
                ..Default::default()
            },
            Box::new(self.display.clone()),
            move |instance| {
                instance
                    .create_surface(w)
                    .map_err(|e| format!("cannot make the window's surface: {e}"))
            },
            |adapter, surface| adapter.is_surface_supported(surface),
        )
        .map_err(|e| format!("cannot paint the window: {e}"))?;
        let caps = surface.get_capabilities(gpu.adapter());
        // egui blends in gamma space: a non-sRGB 8-bit format shows its colours as painted.
        let format = caps
            .formats
            .iter()
            .copied()
            .find(|f| {
                matches!(
                    f,
                    wgpu::TextureFormat::Bgra8Unorm | wgpu::TextureFormat::Rgba8Unorm
                )
            })
            .or_else(|| caps.formats.first().copied())
            .ok_or_else(|| "the window's surface offers no format".to_string())?;
        let px = window.inner_size();
        // Frames are copied into the surface where it takes copies, else drawn by egui.
        let copies = caps.usages.contains(wgpu::TextureUsages::COPY_DST);
        self.viewer.set_blit(copies);
        let mut usage = wgpu::TextureUsages::RENDER_ATTACHMENT;
        if copies {
            usage |= wgpu::TextureUsages::COPY_DST;
        }
        let config = wgpu::SurfaceConfiguration {
            usage,
            format,
            width: px.width.max(1),
            height: px.height.max(1),
            present_mode: wgpu::PresentMode::AutoVsync,
            desired_maximum_frame_latency: 2,
            alpha_mode: caps
                .alpha_modes
                .first()
                .copied()
                .unwrap_or(wgpu::CompositeAlphaMode::Auto),
            view_formats: vec![],
            color_space: wgpu::SurfaceColorSpace::Auto,
        };
        surface.configure(gpu.device(), &config);
        let painter = Painter::new(gpu.device(), format);
        let state = egui_winit::State::new(
            self.ctx.clone(),
            egui::ViewportId::ROOT,
            &window,
            Some(window.scale_factor() as f32),
            None,
            Some(gpu.limits().max_texture_dimension_2d as usize),
        );
        Ok(Gfx {
            window,
            gpu,
            surface,
            config,
            painter,
            state,
        })
    }

    /// One UI frame: input, the viewer, painting; the script's step after it.
    fn redraw(&mut self, el: &ActiveEventLoop) -> Result<(), String> {
        let Some(g) = self.gfx.as_mut() else {
            return Ok(());
        };
        let mut input = g.state.take_egui_input(&g.window);
        if let Some(p) = self.player.as_mut() {
            input.events.extend(p.events());
        }
        let t = std::time::Instant::now();
        let viewer = &mut self.viewer;
        let output = self.ctx.run_ui(input, |ui| viewer.ui(ui));
        g.state
            .handle_platform_output(&g.window, output.platform_output.clone());
        let repaint = output
            .viewport_output
            .get(&egui::ViewportId::ROOT)
            .map(|v| v.repaint_delay);
        let frame = match g.surface.get_current_texture() {
            wgpu::CurrentSurfaceTexture::Success(f)
            | wgpu::CurrentSurfaceTexture::Suboptimal(f) => f,
            wgpu::CurrentSurfaceTexture::Outdated | wgpu::CurrentSurfaceTexture::Lost => {
                g.surface.configure(g.gpu.device(), &g.config);
                g.window.request_redraw();
                return Ok(());
            }
            other => return Err(format!("cannot draw the window: {other:?}")),
        };
        let view = frame.texture.create_view(&Default::default());
        let size = [g.config.width, g.config.height];
        // A screenshot step next: paint into a target beside the surface.
        let wants_shot = self.player.as_ref().is_some_and(Player::screenshot_next);
        let shot = wants_shot.then(|| Target::new(g.gpu.device(), size, g.config.format));
        let mut targets = vec![(&frame.texture, &view)];
        if let Some(s) = &shot {
            targets.push((s.texture(), s.view()));
        }
        g.painter.paint(
            g.gpu.device(),
            g.gpu.queue(),
            &targets,
            size,
            &self.ctx,
            output,
            self.viewer.blit(),
        );
        g.gpu.queue().present(frame);
        self.stats.frame_seconds.push(t.elapsed().as_secs_f64());
        self.stats.frames += 1;
        if let Some(p) = self.player.as_mut() {
            match p.after(&mut self.viewer, shot.is_some())? {
                After::Continue => g.window.request_redraw(),
                After::Write { index, bytes } => {
                    let bytes = match bytes {
                        Some(b) => b,
                        None => match &shot {
                            Some(s) => rgba_png(&s.read(&g.gpu)?)?,
                            None => return Err("no screenshot target".into()),
                        },
                    };
                    if let Some(w) = self.write.as_mut() {
                        w(index, bytes)?;
                    }
                    g.window.request_redraw();
                }
                After::Done => el.exit(),
            }
        } else if let Some(d) = repaint {
            if d.is_zero() {
                g.window.request_redraw();
            } else if d < std::time::Duration::from_secs(3600) {
                el.set_control_flow(winit::event_loop::ControlFlow::WaitUntil(
                    std::time::Instant::now() + d,
                ));
            }
        }
        Ok(())
    }

    fn fail(&mut self, el: &ActiveEventLoop, e: String) {
        if self.result.is_ok() {
            self.result = Err(e);
        }
        el.exit();
    }
}

impl ApplicationHandler<()> for App<'_> {
    fn resumed(&mut self, el: &ActiveEventLoop) {
        if self.gfx.is_some() {
            return;
        }
        match self.open(el) {
            Ok(g) => {
                g.window.request_redraw();
                self.gfx = Some(g);
            }
            Err(e) => self.fail(el, e),
        }
    }

    fn user_event(&mut self, _: &ActiveEventLoop, (): ()) {
        if let Some(g) = &self.gfx {
            g.window.request_redraw();
        }
    }

    fn about_to_wait(&mut self, el: &ActiveEventLoop) {
        // A deadline passed (a repaint egui asked for later): draw.
        if let winit::event_loop::ControlFlow::WaitUntil(t) = el.control_flow()
            && std::time::Instant::now() >= t
        {
            el.set_control_flow(winit::event_loop::ControlFlow::Wait);
            if let Some(g) = &self.gfx {
                g.window.request_redraw();
            }
        }
    }

    fn window_event(&mut self, el: &ActiveEventLoop, _: WindowId, event: WindowEvent) {
        let Some(g) = self.gfx.as_mut() else {
            return;
        };
        let response = g.state.on_window_event(&g.window, &event);
        match event {
            WindowEvent::CloseRequested => el.exit(),
            WindowEvent::Resized(px) => {
                g.config.width = px.width.max(1);
                g.config.height = px.height.max(1);
                g.surface.configure(g.gpu.device(), &g.config);
                g.window.request_redraw();
            }
            WindowEvent::RedrawRequested => {
                if let Err(e) = self.redraw(el) {
                    self.fail(el, e);
                }
                return;
            }
            _ => {}
        }
        if response.repaint {
            g.window.request_redraw();
        }
    }
}
