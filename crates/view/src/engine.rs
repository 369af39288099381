//! The render worker: one thread that owns the renderer (the wgpu one, or the CPU one) and draws
//! what the UI last asked for, progressively, so the UI thread never waits on a brick load, a
//! decode or a frame. The UI [`Engine::submit`]s a [`Request`] (which cancels the frame in
//! flight) and [`Engine::poll`]s for [`Delivered`] frames; the worker draws a first frame from
//! what is resident and the coarsest level, then draws again each time bricks arrive, until the
//! frame is complete (or, for an interactive request, stops after the first).

use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use brickvol_frame::{
    Camera, Cancel, FrameStats, Image, RenderError, RenderOptions, TransferFunction, Wait,
};
use brickvol_gpu::{Gpu, GpuOptions, GpuRenderOptions, GpuRenderer};
use brickvol_render::Renderer;
use brickvol_store::Store;
use crossbeam_channel::{Receiver, Sender, TryRecvError};

/// Which renderer draws the volume.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Backend {
    /// The CPU ray caster with this many decode threads (`--cpu`).
    Cpu {
        /// Decode threads of its prefetcher.
        decode_threads: usize,
    },
    /// The wgpu renderer on the adapter `adapter` names (None: the best one), with a brick pool
    /// of `budget_bytes`.
    Gpu {
        /// `--adapter NAME`.
        adapter: Option<String>,
        /// The pool's texture bytes (`--gpu-budget`).
        budget_bytes: u64,
    },
}

/// A frame the UI asks for.
#[derive(Clone, Debug)]
pub struct Request {
    /// Increases with every request; a [`Delivered`] frame carries its request's.
    pub id: u64,
    /// The camera (its size is the frame's).
    pub camera: Camera,
    /// The transfer function.
    pub tf: TransferFunction,
    /// The options.
    pub options: RenderOptions,
    /// Drawn while the user moves: one frame of what is resident, no refinement.
    pub interactive: bool,
    /// The size it is shown at: [`Delivered::rgba`] is scaled to it (nearest voxel), off the
    /// UI thread.
    pub display: [u32; 2],
}

/// A frame the worker drew.
#[derive(Clone, Debug)]
pub struct Delivered {
    /// Its request's id.
    pub id: u64,
    /// The image.
    pub image: Image,
    /// What it cost and drew.
    pub stats: FrameStats,
    /// Nothing is missing: later frames of this request would be the same.
    pub complete: bool,
    /// Wall seconds of this frame on the worker.
    pub seconds: f64,
    /// GPU pool occupancy: bricks resident, slots (the wgpu renderer only).
    pub pool: Option<(usize, u32)>,
    /// The image as 8-bit RGBA at the request's display size, rows from the top.
    pub rgba: Vec<u8>,
    /// That size.
    pub display: [u32; 2],
}

/// `image` as 8-bit RGBA (opaque, the background composited as in PNGs) at `display` pixels,
/// each taking its nearest image pixel.
pub fn display_rgba(image: &Image, display: [u32; 2]) -> Vec<u8> {
    let q = |v: f32| (v.clamp(0.0, 1.0) * 255.0).round() as u8;
    let [dw, dh] = display.map(|v| v as usize);
    let (w, h) = (image.width as usize, image.height as usize);
    let mut out = Vec::with_capacity(dw * dh * 4);
    if w == 0 || h == 0 {
        out.resize(dw * dh * 4, 0);
        return out;
    }
    let xs: Vec<usize> = (0..dw).map(|x| (x * w / dw.max(1)).min(w - 1)).collect();
    for y in 0..dh {
        let row = &image.pixels[(y * h / dh.max(1)).min(h - 1) * w..][..w];
        for &x in &xs {
            let p = row[x];
            out.extend_from_slice(&[q(p[0]), q(p[1]), q(p[2]), 255]);
        }
    }
    out
}

/// What the worker says.
#[derive(Debug)]
pub enum Report {
    /// A frame.
    Frame(Box<Delivered>),
    /// A frame that failed (a damaged brick, an option the renderer refuses), with the message.
    Error {
        /// Its request's id.
        id: u64,
        /// What went wrong.
        message: String,
    },
}

/// The UI's handle on the render worker.
pub struct Engine {
    requests: Sender<(Request, Cancel)>,
    reports: Receiver<Report>,
    /// The last request's token, and whether it was interactive.
    cancel: Option<(Cancel, bool)>,
    worker: Option<JoinHandle<()>>,
    label: String,
    store: Arc<Store>,
    wake: Arc<dyn Fn() + Send + Sync>,
}

/// What the worker draws with.
enum Drawer {
    Cpu(Box<Renderer>),
    Gpu(Box<GpuRenderer>),
}

impl Drawer {
    fn frame(
        &mut self,
        r: &Request,
        wait: Wait,
        cancel: &Cancel,
        image: &mut Image,
    ) -> Result<(FrameStats, Option<(usize, u32)>), String> {
        match self {
            Drawer::Cpu(cpu) => cpu
                .frame_into(image, &r.camera, &r.tf, &r.options, wait, cancel)
                .map(|s| (s, None))
                .map_err(|e| match e {
                    RenderError::Cancelled => String::new(),
                    e => e.to_string(),
                }),
            Drawer::Gpu(gpu) => {
                let (img, s) = gpu
                    .frame(&r.camera, &r.tf, &r.options, wait == Wait::Complete)
                    .map_err(|e| e.to_string())?;
                *image = img;
                let pool = (gpu.pool().resident_count(), gpu.pool().slot_count());
                Ok((s.frame, Some(pool)))
            }
        }
    }

    /// Waits up to `timeout` for bricks to arrive; whether any did (the GPU renderer loads in
    /// its frames: always true).
    fn wait_for_bricks(&self, timeout: Duration) -> bool {
        match self {
            Drawer::Cpu(cpu) => !cpu.wait_for_bricks(timeout).is_empty(),
            Drawer::Gpu(_) => true,
        }
    }

    fn pending(&self) -> usize {
        match self {
            Drawer::Cpu(cpu) => cpu.pending(),
            Drawer::Gpu(_) => 0,
        }
    }
}

impl Engine {
    /// Starts the worker over `store` on `backend`; `wake` is called after each report (a window
    /// asks for a repaint). Fails with the renderer's message when it cannot start (no adapter,
    /// no threads).
    pub fn start(
        store: Arc<Store>,
        backend: &Backend,
        wake: Arc<dyn Fn() + Send + Sync>,
    ) -> Result<Engine, String> {
        let (req_tx, req_rx) = crossbeam_channel::unbounded::<(Request, Cancel)>();
        let (rep_tx, rep_rx) = crossbeam_channel::unbounded::<Report>();
        let (ready_tx, ready_rx) = crossbeam_channel::bounded::<Result<String, String>>(1);
        let backend = backend.clone();
        let worker_store = store.clone();
        let waker = wake.clone();
        let worker = std::thread::Builder::new()
            .name("brickvol-view-render".into())
            .spawn(move || {
                let drawer = match &backend {
                    Backend::Cpu { decode_threads } => Renderer::new(worker_store, *decode_threads)
                        .map(|r| (Drawer::Cpu(Box::new(r)), "CPU".to_string()))
                        .map_err(|e| e.to_string()),
                    Backend::Gpu {
                        adapter,
                        budget_bytes,
                    } => Gpu::new(&GpuOptions {
                        adapter: adapter.clone(),
                        ..Default::default()
                    })
                    .and_then(|gpu| {
                        let label = gpu.summary().label();
                        GpuRenderer::new(
                            gpu,
                            worker_store,
                            GpuRenderOptions {
                                budget_bytes: *budget_bytes,
                                ..Default::default()
                            },
                        )
                        .map(|r| (Drawer::Gpu(Box::new(r)), label))
                    })
                    .map_err(|e| format!("{e}; or view with --cpu")),
                };
                match drawer {
                    Ok((drawer, label)) => {
                        let _ = ready_tx.send(Ok(label));
                        work(drawer, &req_rx, &rep_tx, &*wake);
                    }
                    Err(e) => {
                        let _ = ready_tx.send(Err(e));
                    }
                }
            })
            .map_err(|e| format!("cannot start the render thread: {e}"))?;
        let label = ready_rx
            .recv()
            .map_err(|_| "the render thread stopped while starting".to_string())??;
        Ok(Engine {
            requests: req_tx,
            reports: rep_rx,
            cancel: None,
            worker: Some(worker),
            label,
            store,
            wake: waker,
        })
    }

    /// What wakes the UI (for other workers that report to it, such as the slices').
    pub fn waker(&self) -> Arc<dyn Fn() + Send + Sync> {
        self.wake.clone()
    }

    /// The renderer: `CPU`, or the adapter's label.
    pub fn label(&self) -> &str {
        &self.label
    }

    /// The store.
    pub fn store(&self) -> &Arc<Store> {
        &self.store
    }

    /// Asks for a frame. A refining frame in flight is cancelled; an interactive one finishes
    /// (cancelling each for the next would starve a moving view of frames), and the worker then
    /// takes the newest request.
    pub fn submit(&mut self, request: Request) {
        if let Some((c, interactive)) = self.cancel.take()
            && !interactive
        {
            c.cancel();
        }
        let cancel = Cancel::new();
        self.cancel = Some((cancel.clone(), request.interactive));
        // A send fails only when the worker has stopped; poll reports nothing more then.
        let _ = self.requests.send((request, cancel));
    }

    /// Everything the worker reported since the last call (never waits).
    pub fn poll(&self) -> Vec<Report> {
        self.reports.try_iter().collect()
    }

    /// Waits up to `timeout` for one report (for scripts and tests, never the UI thread).
    pub fn wait(&self, timeout: Duration) -> Option<Report> {
        self.reports.recv_timeout(timeout).ok()
    }
}

impl Drop for Engine {
    fn drop(&mut self) {
        if let Some((c, _)) = self.cancel.take() {
            c.cancel();
        }
        // Closing the request channel stops the worker at its next look.
        let (tx, _) = crossbeam_channel::unbounded();
        self.requests = tx;
        if let Some(w) = self.worker.take() {
            let _ = w.join();
        }
    }
}

/// The frame drawn into `image` for `req`, scaled to its display (`image` is taken).
fn delivered(
    req: &Request,
    image: &mut Image,
    stats: FrameStats,
    pool: Option<(usize, u32)>,
    complete: bool,
    seconds: f64,
) -> Delivered {
    Delivered {
        id: req.id,
        rgba: display_rgba(image, req.display),
        display: req.display,
        image: std::mem::take(image),
        stats,
        complete,
        seconds,
        pool,
    }
}

/// The side of the session's first frame, the preview, as a fraction of the view's: a 25th of
/// its pixels.
const PREVIEW_SIDE: f32 = 0.2;

/// The worker's loop: the newest request, drawn until complete or replaced.
fn work(
    mut drawer: Drawer,
    requests: &Receiver<(Request, Cancel)>,
    reports: &Sender<Report>,
    wake: &(dyn Fn() + Send + Sync),
) {
    let mut next: Option<(Request, Cancel)> = None;
    let mut image = Image::default();
    // Nothing is on screen until the first frame: it comes as a preview first.
    let mut shown_any = false;
    loop {
        let (mut req, mut cancel) = match next.take() {
            Some(r) => r,
            None => match requests.recv() {
                Ok(r) => r,
                Err(_) => return,
            },
        };
        // Only the newest request matters.
        for r in requests.try_iter() {
            (req, cancel) = r;
        }
        let mut wait = if req.interactive {
            Wait::Nothing
        } else {
            Wait::Coarse
        };
        if !shown_any && !req.interactive {
            // The first frame of a session: a preview at a 25th of the pixels from the coarsest
            // level, so the store shows at once (a full frame of a large view takes seconds on a
            // CPU), then the frame asked for.
            let [w, h] = req.camera.size();
            let small = [
                (w as f32 * PREVIEW_SIDE) as u32,
                (h as f32 * PREVIEW_SIDE) as u32,
            ];
            if let Ok(camera) = req.camera.with_size(small.map(|v| v.max(16))) {
                let preview = Request {
                    camera,
                    ..req.clone()
                };
                let started = Instant::now();
                if let Ok((stats, pool)) = drawer.frame(&preview, Wait::Coarse, &cancel, &mut image)
                {
                    let seconds = started.elapsed().as_secs_f64();
                    let frame = delivered(&req, &mut image, stats, pool, false, seconds);
                    if reports.send(Report::Frame(Box::new(frame))).is_err() {
                        return;
                    }
                    wake();
                }
            }
        }
        loop {
            let started = Instant::now();
            let drawn = drawer.frame(&req, wait, &cancel, &mut image);
            let seconds = started.elapsed().as_secs_f64();
            let complete = match drawn {
                Ok((stats, pool)) => {
                    shown_any = true;
                    let complete = !stats.progressive;
                    let frame = delivered(&req, &mut image, stats, pool, complete, seconds);
                    if reports.send(Report::Frame(Box::new(frame))).is_err() {
                        return;
                    }
                    wake();
                    complete
                }
                // Cancelled: a newer request is waiting.
                Err(m) if m.is_empty() => break,
                Err(message) => {
                    let _ = reports.send(Report::Error {
                        id: req.id,
                        message,
                    });
                    wake();
                    break;
                }
            };
            if complete || req.interactive {
                break;
            }
            // Draw again when bricks arrive, unless a newer request comes first; when nothing is
            // pending any more, the last frame waits for the rest.
            wait = Wait::Nothing;
            loop {
                match requests.try_recv() {
                    Ok(r) => {
                        next = Some(r);
                        break;
                    }
                    Err(TryRecvError::Disconnected) => return,
                    Err(TryRecvError::Empty) => {}
                }
                if drawer.wait_for_bricks(Duration::from_millis(30)) {
                    break;
                }
                if drawer.pending() == 0 {
                    wait = Wait::Complete;
                    break;
                }
            }
            if next.is_some() {
                break;
            }
        }
    }
}
