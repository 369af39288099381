//! The viewer's slices (multiplanar reformatting): axial, coronal and sagittal planes through a
//! cursor point, and an oblique plane through it facing the 3D view, with window/level.
//!
//! The planes are anatomical: their normals are the patient's axes of the store's orientation
//! (LPS when unknown, as the 3D view takes it), and their pixels follow `brickvol slice`'s
//! convention ([`brickvol_render::slice`]: the patient's right on the left, the head or the front
//! up). Slices are sampled on their own worker thread, so the UI never waits on a brick: each
//! request is drawn first from the coarsest level (a few bricks), then from the finest level whose
//! slice has at most twice its pane's pixels along each side. A newer request abandons the one being drawn.

use std::sync::Arc;
use std::thread::JoinHandle;

use brickvol_frame::PatientAxes;
use brickvol_render::{Plane, SliceFrame, SliceOptions, Window, slice};
use brickvol_store::Store;
use brickvol_volume::Orientation;
use crossbeam_channel::{Receiver, Sender, TryRecvError};

/// The four slice panes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Pane {
    /// Across the patient's long axis.
    Axial,
    /// Across front to back.
    Coronal,
    /// Across left to right.
    Sagittal,
    /// Through the cursor, facing the 3D view.
    Oblique,
}

impl Pane {
    /// Every pane, in their order on screen (left to right, top to bottom).
    pub const ALL: [Pane; 4] = [Pane::Axial, Pane::Coronal, Pane::Sagittal, Pane::Oblique];

    /// Its name on screen.
    pub fn name(self) -> &'static str {
        match self {
            Pane::Axial => "axial",
            Pane::Coronal => "coronal",
            Pane::Sagittal => "sagittal",
            Pane::Oblique => "oblique",
        }
    }

    /// Its plane's normal in world axes (`view` is the 3D view's direction, for the oblique one).
    pub fn normal(self, axes: &PatientAxes, view: glam::Vec3) -> glam::Vec3 {
        match self {
            Pane::Axial => axes.superior,
            Pane::Coronal => axes.posterior,
            Pane::Sagittal => axes.left,
            Pane::Oblique => view,
        }
    }
}

/// The slices the UI asks for.
#[derive(Clone, Debug, PartialEq)]
pub struct SliceRequest {
    /// Increases with every request.
    pub id: u64,
    /// The point all four planes pass through (world units).
    pub cursor: [f64; 3],
    /// The 3D view's direction (towards what it looks at): the oblique plane's normal.
    pub view: [f64; 3],
    /// Window/level.
    pub window: Window,
    /// Each pane's size in pixels, in [`Pane::ALL`]'s order.
    pub sizes: [[u32; 2]; 4],
}

/// One pane's slice as drawn.
#[derive(Clone, Debug)]
pub struct SliceImage {
    /// Its request's id.
    pub id: u64,
    /// Which pane.
    pub pane: Pane,
    /// Where its pixels are in the world.
    pub frame: SliceFrame,
    /// Grey RGBA8 (NaN outside the volume: black), `frame.width × frame.height`.
    pub rgba: Vec<u8>,
    /// The level sampled.
    pub level: usize,
    /// The level wanted has been drawn (not the coarse first pass).
    pub complete: bool,
}

/// What the slice worker sends back.
#[derive(Debug)]
pub enum SliceReport {
    /// A pane's slice.
    Image(Box<SliceImage>),
    /// A pane that could not be drawn (the cursor left the volume, a damaged brick …).
    Error {
        /// Its request.
        id: u64,
        /// Which pane.
        pane: Pane,
        /// What went wrong.
        message: String,
    },
}

/// The slice worker (see the module documentation).
pub struct Slicer {
    tx: Option<Sender<SliceRequest>>,
    rx: Receiver<SliceReport>,
    thread: Option<JoinHandle<()>>,
}

impl Slicer {
    /// A worker slicing `store`; `wake` is called after each image (to repaint the UI).
    pub fn start(store: Arc<Store>, wake: Arc<dyn Fn() + Send + Sync>) -> Slicer {
        let (tx, requests) = crossbeam_channel::unbounded::<SliceRequest>();
        let (reports, rx) = crossbeam_channel::unbounded();
        let thread = std::thread::Builder::new()
            .name("brickvol-slices".into())
            .spawn(move || worker(&store, &requests, &reports, &*wake))
            .expect("spawning the slice thread");
        Slicer {
            tx: Some(tx),
            rx,
            thread: Some(thread),
        }
    }

    /// Asks for `request`'s slices (abandoning the request being drawn).
    pub fn submit(&self, request: SliceRequest) {
        if let Some(tx) = &self.tx {
            let _ = tx.send(request);
        }
    }

    /// What has arrived since the last call.
    pub fn poll(&self) -> Vec<SliceReport> {
        self.rx.try_iter().collect()
    }
}

impl Drop for Slicer {
    fn drop(&mut self) {
        self.tx = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The orientation the panes use: the store's, LPS when unknown (as the 3D view takes it).
pub fn orientation_of(store: &Store) -> Orientation {
    store.orientation().unwrap_or(Orientation::LPS)
}

/// The plane of `pane` through `cursor`.
pub fn plane_of(pane: Pane, axes: &PatientAxes, cursor: [f64; 3], view: [f64; 3]) -> Plane {
    let view = glam::Vec3::from(view.map(|c| c as f32));
    let n = pane.normal(axes, view).to_array().map(f64::from);
    Plane::new(cursor, n)
}

/// The finest level whose slice of `plane` has at most twice `size`'s pixels along each side
/// (enough for a sharp pane, a few bricks more than pixel for pixel; else the coarsest), and the
/// coarsest level.
fn levels_for(
    store: &Store,
    plane: &Plane,
    orientation: Orientation,
    size: [u32; 2],
) -> [usize; 2] {
    let layout = store.layout();
    let coarsest = layout.level_count().saturating_sub(1);
    let fits = |level: usize| {
        let opts = SliceOptions {
            level,
            pixel: None,
            orientation: Some(orientation),
        };
        SliceFrame::new(layout, plane, &opts).is_ok_and(|f| {
            f.width as u64 <= 2 * u64::from(size[0]) && f.height as u64 <= 2 * u64::from(size[1])
        })
    };
    let wanted = (0..=coarsest).find(|&l| fits(l)).unwrap_or(coarsest);
    [wanted, coarsest]
}

fn worker(
    store: &Store,
    requests: &Receiver<SliceRequest>,
    reports: &Sender<SliceReport>,
    wake: &(dyn Fn() + Send + Sync),
) {
    let orientation = orientation_of(store);
    let axes = PatientAxes::of(Some(orientation));
    let mut pending: Option<SliceRequest> = None;
    loop {
        let req = match pending.take() {
            Some(r) => r,
            None => match requests.recv() {
                Ok(r) => r,
                Err(_) => return,
            },
        };
        // Only the newest request matters.
        let mut req = req;
        while let Ok(r) = requests.try_recv() {
            req = r;
        }
        // Each pane's plane and levels, once per request.
        let planned: Vec<(Plane, [usize; 2])> = Pane::ALL
            .iter()
            .zip(req.sizes)
            .map(|(&pane, size)| {
                let plane = plane_of(pane, &axes, req.cursor, req.view);
                let levels = levels_for(store, &plane, orientation, size);
                (plane, levels)
            })
            .collect();
        'passes: for pass in 0..2 {
            for (&pane, &(plane, [wanted, coarsest])) in Pane::ALL.iter().zip(&planned) {
                match requests.try_recv() {
                    Ok(newer) => {
                        pending = Some(newer);
                        break 'passes;
                    }
                    Err(TryRecvError::Disconnected) => return,
                    Err(TryRecvError::Empty) => {}
                }
                let level = if pass == 0 { coarsest } else { wanted };
                if pass == 1 && wanted == coarsest {
                    continue;
                }
                let opts = SliceOptions {
                    level,
                    pixel: None,
                    orientation: Some(orientation),
                };
                let report = match slice(store, &plane, &opts) {
                    Ok(s) => {
                        let grey = s.to_grey8(&req.window);
                        let rgba = grey.iter().flat_map(|&g| [g, g, g, 255]).collect();
                        SliceReport::Image(Box::new(SliceImage {
                            id: req.id,
                            pane,
                            frame: s.frame,
                            rgba,
                            level,
                            complete: level == wanted,
                        }))
                    }
                    Err(e) => SliceReport::Error {
                        id: req.id,
                        pane,
                        message: e.to_string(),
                    },
                };
                if reports.send(report).is_err() {
                    return;
                }
                wake();
            }
        }
    }
}
