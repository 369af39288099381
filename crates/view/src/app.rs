//! The viewer's UI: the volume view filling the window, a side panel (renderer, mode, shading,
//! isovalue, level of detail, presets, the frame's figures) and the transfer function editor over
//! the store's histogram. One [`Viewer::ui`] call is one UI frame; it never waits: frames come
//! from the render worker ([`crate::Engine`]) when they are ready.
//!
//! **Moving.** While a pointer button is held or the wheel turned in the last 150 ms, frames are
//! asked for as interactive: a lower resolution (chosen from the last interactive frames' cost
//! per pixel so that one takes about 40 ms) drawn from what is resident. When the user stops,
//! the full-resolution frame is asked for and refined until it is complete.
//!
//! **Slices.** The `mpr` layout puts the 3D view on the left and four slices on the right
//! ([`crate::mpr`]): axial, coronal, sagittal and an oblique plane facing the 3D view, all through
//! a cursor point drawn as a crosshair. Clicking or dragging in a slice moves the cursor there, the
//! wheel pages through slices, a right-drag sets window (sideways) and level (up and down).
//!
//! **Surfaces.** The isosurface of the view's isovalue is extracted in the background to a mesh
//! file ([`crate::surface`]), its progress in bricks on screen, cancellable.

use std::sync::Arc;
use std::time::{Duration, Instant};

use brickvol_frame::{
    ControlPoint, Mode, PRESETS, PRESETS_2D, Scene, TransferFunction, TransferFunction2D, Widget,
};
use brickvol_render::Window as SliceWindow;
use brickvol_store::Store;

use crate::engine::{Delivered, Engine, Report, Request};
use crate::mpr::{Pane, SliceImage, SliceReport, SliceRequest, Slicer};
use crate::state::ViewState;
use crate::surface::{Extracted, Extraction};
use crate::tf2d_edit::{Editor2D, Histogram2DTask, new_widget};

/// How long after a wheel turn the view counts as moving.
const MOVING_AFTER_WHEEL: Duration = Duration::from_millis(150);
/// What an interactive frame may take.
const INTERACTIVE_SECONDS: f64 = 0.040;
/// Degrees of orbit per point of drag.
const ORBIT_PER_POINT: f32 = 0.4;

/// What a UI action names (scripts replay them; the panels do the same).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum Action {
    /// Draw `dvr`, `mip`, `minip`, `avg` or `iso`.
    Mode(Mode),
    /// A transfer function preset by name.
    Preset(String),
    /// The isovalue (data units).
    Iso(f32),
    /// Shading on or off.
    Shading(bool),
    /// The level-of-detail tolerance in pixels.
    Tolerance(f32),
    /// Turn the orbit by `[azimuth, elevation]` degrees.
    Orbit([f32; 2]),
    /// Zoom by a factor (> 1 closer).
    Zoom(f32),
    /// Move the target by `[right, up]` fractions of the view's height.
    Pan([f32; 2]),
    /// The scene's camera again.
    ResetView,
    /// Show or hide the panels.
    Panels(bool),
    /// Move control point `index` of the transfer function to `value` and `opacity`.
    MovePoint {
        /// Which point, by value order.
        index: usize,
        /// Its new value (kept between its neighbours).
        value: f32,
        /// Its new opacity in [0, 1].
        opacity: f32,
    },
    /// Set the colour of control point `index`.
    PointColour {
        /// Which point.
        index: usize,
        /// Straight RGB in [0, 1].
        rgb: [f32; 3],
    },
    /// Add a control point at `value` with `opacity`, coloured as the function is there.
    AddPoint {
        /// Where.
        value: f32,
        /// Its opacity in [0, 1].
        opacity: f32,
    },
    /// Remove control point `index` (a function keeps at least one).
    RemovePoint(usize),
    /// Window/level: map the function's domain onto `[center − width/2, center + width/2]`.
    Window {
        /// The new centre (data units).
        center: f32,
        /// The new width (data units, > 0).
        width: f32,
    },
    /// The 3D view alone (`volume`), or beside the four slices (`mpr`).
    Layout(Layout),
    /// Put the slices' cursor at this world point (clamped into the volume).
    Cursor([f64; 3]),
    /// Move the cursor `steps` voxels (of level 0) along a pane's normal: paging through slices.
    Page {
        /// Whose normal.
        pane: Pane,
        /// How far, in voxels (negative: back).
        steps: f64,
    },
    /// Extract the isosurface of the view's isovalue from `level` into `path` (`.ply`, `.obj`,
    /// `.vtk`, `.stl`; never over an existing file) in the background.
    Extract {
        /// The mesh file.
        path: std::path::PathBuf,
        /// The level (0 = finest).
        #[serde(default)]
        level: usize,
    },
    /// Stop the extraction running (nothing is written).
    CancelExtract,
    /// The 2D transfer function (value × gradient magnitude) DVR uses instead of the 1D one, in
    /// its JSON form (`{"kind": "2d", "widgets": [...]}`); `null` goes back to the 1D one.
    Tf2d(Option<serde_json::Value>),
    /// Show the 2D editor (true) or the 1D one in the bottom panel.
    Editor2d(bool),
    /// The slices' window/level (data units; the width positive).
    SliceWindow {
        /// The value shown mid-grey.
        center: f64,
        /// The range from black to white.
        width: f64,
    },
}

/// How the central area is laid out.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Layout {
    /// The 3D view fills it.
    #[default]
    Volume,
    /// The 3D view on the left half, the four slices on the right.
    Mpr,
}

/// A slice on screen.
struct ShownSlice {
    image: SliceImage,
    texture: egui::TextureHandle,
}

/// The slices: what was asked, what is shown, where the panes are.
struct Slices {
    slicer: Slicer,
    asked: Option<SliceRequest>,
    shown: [Option<ShownSlice>; 4],
    errors: [Option<String>; 4],
    rects: [egui::Rect; 4],
    /// The panes' sizes in pixels.
    sizes: [[u32; 2]; 4],
}

/// The frame on screen.
struct Shown {
    id: u64,
    frame: Delivered,
    /// Its egui texture, where the painter cannot copy frames into the target.
    texture: Option<egui::TextureHandle>,
}

/// The volume frame as the painter copies it into the target, beneath the UI: 8-bit RGBA rows
/// of `size` pixels at `origin` (pixels from the top left).
#[derive(Clone, Copy, Debug)]
pub struct Blit<'a> {
    /// The pixels.
    pub rgba: &'a [u8],
    /// Bytes from one row to the next.
    pub stride: u32,
    /// Width and height copied.
    pub size: [u32; 2],
    /// Where the top-left pixel goes.
    pub origin: [u32; 2],
}

/// The colour of the window behind the panels (the painter clears to it; the panels draw no
/// background of their own, which on a software rasterizer costs as much as the rest of the UI).
pub const PANEL_FILL: egui::Color32 = egui::Color32::from_gray(27);

/// The request last sent.
struct Asked {
    id: u64,
    key: String,
    interactive: bool,
    size: [u32; 2],
}

/// The store's histogram over its value range, log counts in [0, 1], for the editor.
struct Histogram {
    range: [f32; 2],
    bins: Vec<f32>,
}

/// The viewer (see the module documentation).
pub struct Viewer {
    engine: Engine,
    state: ViewState,
    initial: ViewState,
    panels: bool,
    shown: Option<Shown>,
    asked: Option<Asked>,
    next_id: u64,
    last_wheel: Option<Instant>,
    error: Option<String>,
    px_cost: Option<f64>,
    histogram: Option<Histogram>,
    selected: Option<usize>,
    view_px: [u32; 2],
    view_origin: [u32; 2],
    range: [f32; 2],
    received: Received,
    blit: bool,
    layout: Layout,
    cursor: [f64; 3],
    slice_window: SliceWindow,
    slices: Option<Slices>,
    extraction: Option<Extraction>,
    /// The last extraction's outcome.
    extracted: Option<Result<Extracted, String>>,
    /// The path and level the extraction fields hold.
    extract_path: String,
    extract_level: usize,
    /// The actions of the session so far, when recording ([`Viewer::record`]).
    recording: Option<Vec<Action>>,
    /// The UI's size in points (as of the last UI frame).
    screen: [u32; 2],
    /// When the viewer was made, and how long after it the first volume frame came.
    opened: Instant,
    first_frame: Option<f64>,
    /// The bottom panel shows the 2D editor.
    tab_2d: bool,
    histogram_2d: Histogram2DTask,
    editor_2d: Editor2D,
}

/// What the viewer received from the worker over its life.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Received {
    /// Frames delivered (shown or superseded).
    pub frames: u64,
    /// Stored bytes read by those frames.
    pub bytes_read: u64,
    /// Bricks decoded by those frames.
    pub bricks_decoded: u64,
}

impl Viewer {
    /// A viewer of `engine`'s store starting from `scene`.
    pub fn new(engine: Engine, scene: &Scene) -> Result<Viewer, String> {
        let store = engine.store().clone();
        let state = ViewState::from_scene(scene, &store).map_err(|e| e.to_string())?;
        let r = store.manifest().value_range.unwrap_or([0.0, 1.0]);
        let centre = brickvol_frame::Aabb::of_grid(store.layout().grid()).center();
        Ok(Viewer {
            layout: Layout::Volume,
            cursor: centre.to_array().map(f64::from),
            slice_window: SliceWindow::of_range(r),
            slices: None,
            extraction: None,
            extracted: None,
            extract_path: "surface.ply".into(),
            extract_level: 0,
            recording: None,
            screen: [0, 0],
            opened: Instant::now(),
            first_frame: None,
            tab_2d: false,
            histogram_2d: Histogram2DTask::default(),
            editor_2d: Editor2D::default(),
            histogram: histogram(&store),
            range: [r[0] as f32, r[1] as f32],
            engine,
            initial: state.clone(),
            state,
            panels: true,
            shown: None,
            asked: None,
            next_id: 1,
            last_wheel: None,
            error: None,
            px_cost: None,
            selected: None,
            view_px: [0, 0],
            view_origin: [0, 0],
            received: Received::default(),
            blit: true,
        })
    }

    fn store(&self) -> &Arc<Store> {
        self.engine.store()
    }

    /// The state shown.
    pub fn state(&self) -> &ViewState {
        &self.state
    }

    /// The renderer's label.
    pub fn renderer(&self) -> &str {
        self.engine.label()
    }

    /// The scene of the view at its full resolution (what `render --scene` redraws).
    pub fn scene(&self) -> Scene {
        self.state.scene(self.store(), self.full_size())
    }

    /// The volume view: its top-left corner and size in pixels (as of the last UI frame).
    pub fn view_rect(&self) -> ([u32; 2], [u32; 2]) {
        (self.view_origin, self.full_size())
    }

    /// The volume view's size in pixels (at least 1×1).
    pub fn full_size(&self) -> [u32; 2] {
        [self.view_px[0].max(1), self.view_px[1].max(1)]
    }

    /// The last frame's error, if it failed.
    pub fn error(&self) -> Option<&str> {
        self.error.as_deref()
    }

    /// The complete full-resolution frame of the view as it is now, once drawn.
    pub fn settled(&self) -> Option<&Delivered> {
        let (asked, shown) = (self.asked.as_ref()?, self.shown.as_ref()?);
        (!asked.interactive
            && shown.id == asked.id
            && shown.frame.complete
            && asked.size == self.full_size()
            && asked.key == self.key()
            && self.slices_settled()
            && self.extraction.is_none()
            && (!self.tab_2d || self.histogram_2d.get().is_some()))
        .then_some(&shown.frame)
    }

    /// Whether every slice of the `mpr` layout shows its request at the level wanted (true in
    /// the `volume` layout).
    pub fn slices_settled(&self) -> bool {
        if self.layout != Layout::Mpr {
            return true;
        }
        let Some(sl) = &self.slices else {
            return false;
        };
        let Some(asked) = &sl.asked else {
            return false;
        };
        (0..4).all(|i| {
            sl.errors[i].is_some()
                || sl.shown[i]
                    .as_ref()
                    .is_some_and(|s| s.image.id == asked.id && s.image.complete)
        })
    }

    /// The slice a pane shows, once drawn.
    pub fn slice_image(&self, pane: Pane) -> Option<&SliceImage> {
        let i = Pane::ALL.iter().position(|p| *p == pane)?;
        self.slices.as_ref()?.shown[i].as_ref().map(|s| &s.image)
    }

    /// A pane's rectangle on screen, in pixels: top-left corner and size (as of the last UI
    /// frame; `None` outside the `mpr` layout).
    pub fn pane_rect(&self, pane: Pane, pixels_per_point: f32) -> Option<([f32; 2], [f32; 2])> {
        let i = Pane::ALL.iter().position(|p| *p == pane)?;
        let r = self
            .slices
            .as_ref()
            .filter(|_| self.layout == Layout::Mpr)?
            .rects[i];
        Some((
            [r.left() * pixels_per_point, r.top() * pixels_per_point],
            [r.width() * pixels_per_point, r.height() * pixels_per_point],
        ))
    }

    /// Starts (or stops) recording the session: every change of the view, from the mouse, the
    /// keys or the panels, as the [`Action`] it amounts to (a drag's many small turns as one).
    pub fn record(&mut self, on: bool) {
        self.recording = on.then(Vec::new);
    }

    /// The session recorded so far as a script ([`crate::Script`]): the window's size, the
    /// actions in order, then a wait for the complete frame; `None` when not recording. Replayed
    /// with `--script`, it ends on the same view.
    pub fn recorded(&self) -> Option<String> {
        let actions = self.recording.as_ref()?;
        let mut steps: Vec<serde_json::Value> = actions
            .iter()
            .map(|a| serde_json::json!({ "action": a }))
            .collect();
        steps.push(serde_json::json!({ "wait": "complete" }));
        let script = serde_json::json!({ "size": self.screen, "steps": steps });
        Some(serde_json::to_string_pretty(&script).expect("a script serializes") + "\n")
    }

    /// Adds `action` to the recording, merged with the last one when both are the same kind of
    /// move (turns, zooms and pans of one gesture add up).
    fn log(&mut self, action: &Action) {
        let Some(log) = self.recording.as_mut() else {
            return;
        };
        match (log.last_mut(), action) {
            (Some(Action::Orbit([a, e])), Action::Orbit([da, de])) => {
                *a += da;
                *e += de;
            }
            (Some(Action::Zoom(f)), Action::Zoom(g)) => *f *= g,
            (Some(Action::Pan([r, u])), Action::Pan([dr, du])) => {
                *r += dr;
                *u += du;
            }
            (Some(Action::Cursor(p)), Action::Cursor(q)) => *p = *q,
            (Some(Action::Tf2d(a)), Action::Tf2d(b)) => *a = b.clone(),
            (Some(Action::MovePoint { index: i, .. }), Action::MovePoint { index: j, .. })
                if i == j =>
            {
                *log.last_mut().expect("a last action") = action.clone();
            }
            _ => log.push(action.clone()),
        }
    }

    /// Seconds from the viewer's making to its first volume frame (from what was resident and
    /// the coarsest level), once it came.
    pub fn first_frame_seconds(&self) -> Option<f64> {
        self.first_frame
    }

    /// The 2D editor (where its plot is, for scripted drags).
    pub fn editor_2d(&self) -> &crate::tf2d_edit::Editor2D {
        &self.editor_2d
    }

    /// The last extraction's outcome (`None` before one has finished).
    pub fn extracted(&self) -> Option<&Result<Extracted, String>> {
        self.extracted.as_ref()
    }

    /// The slices' cursor (world units).
    pub fn cursor(&self) -> [f64; 3] {
        self.cursor
    }

    /// Whether the painter copies frames into its target ([`Viewer::blit`]; the default), or
    /// the UI draws them as an egui texture (for targets that take no copies).
    pub fn set_blit(&mut self, on: bool) {
        self.blit = on;
        if !on {
            self.shown = None;
        }
    }

    /// The frame to copy beneath the UI, clipped to the volume view (None before the first
    /// frame, or when the UI draws frames itself).
    pub fn blit(&self) -> Option<Blit<'_>> {
        let s = self.shown.as_ref().filter(|_| self.blit)?;
        let [w, h] = s.frame.display;
        let [vw, vh] = self.full_size();
        let size = [w.min(vw), h.min(vh)];
        let stride = w as usize * 4;
        (size[0] > 0 && size[1] > 0 && s.frame.rgba.len() >= stride * h as usize).then(|| Blit {
            rgba: &s.frame.rgba,
            stride: w * 4,
            size,
            origin: self.view_origin,
        })
    }

    /// What the worker delivered so far.
    pub fn received(&self) -> Received {
        self.received
    }

    /// The frame on screen (the last one drawn).
    pub fn last_frame(&self) -> Option<&Delivered> {
        self.shown.as_ref().map(|s| &s.frame)
    }

    /// Does what `action` says (and records it, when recording).
    pub fn act(&mut self, action: &Action) -> Result<(), String> {
        self.apply(action)?;
        // Paging is recorded as the cursor it moves to (the one action that calls another);
        // extractions write files, which a replay must not repeat.
        if !matches!(
            action,
            Action::Page { .. } | Action::Extract { .. } | Action::CancelExtract
        ) {
            self.log(action);
        }
        Ok(())
    }

    fn apply(&mut self, action: &Action) -> Result<(), String> {
        let s = &mut self.state;
        match action {
            Action::Mode(m) => {
                s.mode = *m;
                if *m == Mode::Iso && !(self.range[0]..=self.range[1]).contains(&s.iso) {
                    s.iso = 0.5 * (self.range[0] + self.range[1]);
                }
            }
            Action::Preset(p) => {
                s.tf = TransferFunction::preset(p, self.range).map_err(|e| e.to_string())?;
                s.preset = Some(p.clone());
                self.selected = None;
            }
            Action::Iso(v) => {
                if !v.is_finite() {
                    return Err(format!("isovalue {v}: give a finite value"));
                }
                s.iso = *v;
            }
            Action::Shading(on) => s.shading = *on,
            Action::Tolerance(t) => {
                if !(t.is_finite() && (0.0..=1e6).contains(t)) {
                    return Err(format!("tolerance {t}: give pixels in [0, 1e6]"));
                }
                s.tolerance = *t;
            }
            Action::Orbit([a, e]) => s.orbit(*a, *e),
            Action::Zoom(f) => s.zoom_by(*f),
            Action::Pan([r, u]) => {
                let size = [self.view_px[0].max(1), self.view_px[1].max(1)];
                let h = s.view_height(self.engine.store(), size);
                s.pan_by(*r, *u, h);
            }
            Action::ResetView => s.reset_camera(&self.initial),
            Action::Panels(on) => self.panels = *on,
            Action::MovePoint {
                index,
                value,
                opacity,
            } => {
                let mut pts = s.tf.points().to_vec();
                let n = pts.len();
                let i = check_index(*index, n)?;
                let lo = if i > 0 { pts[i - 1].value } else { f32::MIN };
                let hi = if i + 1 < n {
                    pts[i + 1].value
                } else {
                    f32::MAX
                };
                if value.is_finite() {
                    pts[i].value = value.clamp(lo, hi);
                }
                pts[i].rgba[3] = opacity.clamp(0.0, 1.0);
                self.set_points(pts)?;
            }
            Action::PointColour { index, rgb } => {
                let mut pts = s.tf.points().to_vec();
                let i = check_index(*index, pts.len())?;
                for (c, v) in pts[i].rgba.iter_mut().zip(rgb) {
                    *c = v.clamp(0.0, 1.0);
                }
                self.set_points(pts)?;
            }
            Action::AddPoint { value, opacity } => {
                if !value.is_finite() {
                    return Err(format!("control point value {value}: give a finite value"));
                }
                let mut pts = s.tf.points().to_vec();
                let c = s.tf.eval(*value);
                let at = pts.partition_point(|p| p.value < *value);
                pts.insert(
                    at,
                    ControlPoint {
                        value: *value,
                        rgba: [c[0], c[1], c[2], opacity.clamp(0.0, 1.0)],
                    },
                );
                self.set_points(pts)?;
                self.selected = Some(at);
            }
            Action::RemovePoint(index) => {
                let mut pts = s.tf.points().to_vec();
                let i = check_index(*index, pts.len())?;
                if pts.len() > 1 {
                    pts.remove(i);
                    self.set_points(pts)?;
                    self.selected = None;
                }
            }
            Action::Window { center, width } => {
                if !(center.is_finite() && width.is_finite() && *width > 0.0) {
                    return Err(format!(
                        "window center {center}, width {width}: give a finite centre and a positive width"
                    ));
                }
                let pts = s.tf.points().to_vec();
                let (lo, hi) = (pts[0].value, pts[pts.len() - 1].value);
                let (nlo, nhi) = (center - width / 2.0, center + width / 2.0);
                let map = |v: f32| {
                    if hi > lo {
                        nlo + (v - lo) / (hi - lo) * (nhi - nlo)
                    } else {
                        *center
                    }
                };
                let pts = pts
                    .into_iter()
                    .map(|p| ControlPoint {
                        value: map(p.value),
                        ..p
                    })
                    .collect();
                self.set_points(pts)?;
            }
            Action::Layout(l) => self.layout = *l,
            Action::Cursor(p) => {
                if !p.iter().all(|c| c.is_finite()) {
                    return Err(format!("cursor {p:?}: give a finite world point"));
                }
                let b = brickvol_frame::Aabb::of_grid(self.store().layout().grid());
                self.cursor =
                    std::array::from_fn(|a| p[a].clamp(f64::from(b.min[a]), f64::from(b.max[a])));
            }
            Action::Page { pane, steps } => {
                if !steps.is_finite() {
                    return Err(format!("page by {steps}: give a finite number of voxels"));
                }
                let axes = self.state.axes;
                let n = pane.normal(&axes, -self.state.back()).normalize_or_zero();
                let spacing = self.store().layout().grid().spacing;
                // One voxel along the normal: the spacing of the axis it runs most along.
                let a = (0..3)
                    .max_by(|&a, &b| n[a].abs().total_cmp(&n[b].abs()))
                    .unwrap_or(2);
                let step = spacing[a] * steps;
                let p: [f64; 3] = std::array::from_fn(|k| self.cursor[k] + f64::from(n[k]) * step);
                return self.act(&Action::Cursor(p));
            }
            Action::Extract { path, level } => {
                if self.extraction.is_some() {
                    return Err("an extraction is running: cancel it or wait for it".into());
                }
                let e = Extraction::start(
                    self.store().clone(),
                    self.state.iso,
                    *level,
                    path,
                    self.engine.waker(),
                )?;
                self.extracted = None;
                self.extraction = Some(e);
            }
            Action::CancelExtract => {
                if let Some(e) = &self.extraction {
                    e.cancel();
                }
            }
            Action::Editor2d(on) => self.tab_2d = *on,
            Action::Tf2d(v) => {
                s.tf2d = match v {
                    None => None,
                    Some(v) => Some(
                        TransferFunction2D::from_json(&v.to_string(), "the 2D transfer function")
                            .map_err(|e| e.to_string())?,
                    ),
                };
                let n = s.tf2d.as_ref().map_or(0, |t| t.widgets().len());
                if self.editor_2d.selected.is_some_and(|i| i >= n) {
                    self.editor_2d.selected = None;
                }
            }
            Action::SliceWindow { center, width } => {
                self.slice_window = SliceWindow::new(*center, *width).map_err(|e| e.to_string())?;
            }
        }
        Ok(())
    }

    fn set_points(&mut self, pts: Vec<ControlPoint>) -> Result<(), String> {
        self.state.tf = TransferFunction::new(pts, "the edited transfer function")
            .map_err(|e| e.to_string())?;
        self.state.preset = None;
        Ok(())
    }

    /// The request key of the view now: its scene at full resolution.
    fn key(&self) -> String {
        self.scene().to_json()
    }

    /// One UI frame.
    pub fn ui(&mut self, ui: &mut egui::Ui) {
        let r = ui.ctx().content_rect();
        self.screen = [r.width().round() as u32, r.height().round() as u32];
        self.take_reports(ui.ctx());
        let ctx = ui.ctx().clone();
        self.keys(&ctx);
        if self.panels {
            let frame = egui::Frame::side_top_panel(ui.style()).fill(egui::Color32::TRANSPARENT);
            egui::Panel::right("controls")
                .resizable(false)
                .default_size(270.0)
                .frame(frame)
                .show(ui, |ui| self.controls(ui));
            egui::Panel::bottom("tf")
                .resizable(false)
                .default_size(150.0)
                .frame(frame)
                .show(ui, |ui| self.tf_editor(ui));
        }
        egui::CentralPanel::default()
            .frame(egui::Frame::NONE)
            .show(ui, |ui| self.volume(ui));
        self.ask(&ctx);
    }

    fn take_slices(&mut self, ctx: &egui::Context) {
        let Some(sl) = &mut self.slices else {
            return;
        };
        for report in sl.slicer.poll() {
            match report {
                SliceReport::Image(image) => {
                    let i = Pane::ALL.iter().position(|p| *p == image.pane).unwrap_or(0);
                    if sl.asked.as_ref().is_some_and(|a| image.id < a.id) && sl.shown[i].is_some() {
                        continue;
                    }
                    let colour = egui::ColorImage::from_rgba_unmultiplied(
                        [image.frame.width, image.frame.height],
                        &image.rgba,
                    );
                    let texture = match sl.shown[i].take() {
                        Some(mut s) => {
                            s.texture.set(colour, egui::TextureOptions::NEAREST);
                            s.texture
                        }
                        None => ctx.load_texture(
                            format!("slice-{}", image.pane.name()),
                            colour,
                            egui::TextureOptions::NEAREST,
                        ),
                    };
                    sl.errors[i] = None;
                    sl.shown[i] = Some(ShownSlice {
                        image: *image,
                        texture,
                    });
                }
                SliceReport::Error { id, pane, message } => {
                    let i = Pane::ALL.iter().position(|p| *p == pane).unwrap_or(0);
                    if sl.asked.as_ref().is_some_and(|a| a.id == id) {
                        sl.errors[i] = Some(message);
                    }
                }
            }
        }
    }

    fn take_reports(&mut self, ctx: &egui::Context) {
        self.take_slices(ctx);
        if let Some(r) = self.extraction.as_mut().and_then(Extraction::finished) {
            self.extraction = None;
            self.extracted = Some(r);
        }
        for report in self.engine.poll() {
            match report {
                Report::Frame(frame) => {
                    self.received.frames += 1;
                    self.first_frame
                        .get_or_insert_with(|| self.opened.elapsed().as_secs_f64());
                    self.received.bytes_read += frame.stats.bytes_read;
                    self.received.bricks_decoded += frame.stats.bricks_decoded;
                    if self.shown.as_ref().is_some_and(|s| s.id > frame.id) {
                        continue;
                    }
                    let asked_interactive = self
                        .asked
                        .as_ref()
                        .is_some_and(|a| a.id == frame.id && a.interactive);
                    if asked_interactive {
                        let px = f64::from(frame.image.width) * f64::from(frame.image.height);
                        let c = frame.seconds / px.max(1.0);
                        self.px_cost = Some(self.px_cost.map_or(c, |p| 0.5 * (p + c)));
                    }
                    let texture = if self.blit {
                        None
                    } else {
                        let colour = egui::ColorImage::from_rgba_unmultiplied(
                            frame.display.map(|v| v as usize),
                            &frame.rgba,
                        );
                        Some(match self.shown.take().and_then(|s| s.texture) {
                            Some(mut t) => {
                                t.set(colour, egui::TextureOptions::NEAREST);
                                t
                            }
                            None => {
                                ctx.load_texture("volume", colour, egui::TextureOptions::NEAREST)
                            }
                        })
                    };
                    self.error = None;
                    self.shown = Some(Shown {
                        id: frame.id,
                        frame: *frame,
                        texture,
                    });
                }
                Report::Error { id, message } => {
                    if self.asked.as_ref().is_some_and(|a| a.id == id) {
                        self.error = Some(message);
                    }
                }
            }
        }
    }

    fn keys(&mut self, ctx: &egui::Context) {
        if ctx.egui_wants_keyboard_input() {
            return;
        }
        let mut acts = Vec::new();
        ctx.input(|i| {
            use egui::Key;
            for (key, act) in [
                (Key::R, Action::ResetView),
                (Key::H, Action::Panels(!self.panels)),
                (
                    Key::M,
                    Action::Layout(match self.layout {
                        Layout::Volume => Layout::Mpr,
                        Layout::Mpr => Layout::Volume,
                    }),
                ),
                (Key::ArrowLeft, Action::Orbit([-5.0, 0.0])),
                (Key::ArrowRight, Action::Orbit([5.0, 0.0])),
                (Key::ArrowUp, Action::Orbit([0.0, 5.0])),
                (Key::ArrowDown, Action::Orbit([0.0, -5.0])),
                (Key::Plus, Action::Zoom(1.1)),
                (Key::Equals, Action::Zoom(1.1)),
                (Key::Minus, Action::Zoom(1.0 / 1.1)),
            ] {
                if i.key_pressed(key) {
                    acts.push(act);
                }
            }
        });
        for a in acts {
            let _ = self.act(&a);
        }
    }

    fn volume(&mut self, ui: &mut egui::Ui) {
        let mut rect = ui.max_rect();
        if self.layout == Layout::Mpr {
            let (left, right) = rect.split_left_right_at_fraction(0.5);
            rect = left;
            self.slice_panes(ui, right);
        }
        let ppp = ui.ctx().pixels_per_point();
        self.view_px = [
            (rect.width() * ppp).round().max(1.0) as u32,
            (rect.height() * ppp).round().max(1.0) as u32,
        ];
        let response = ui.allocate_rect(rect, egui::Sense::click_and_drag());
        self.view_origin = [
            (rect.left() * ppp).round().max(0.0) as u32,
            (rect.top() * ppp).round().max(0.0) as u32,
        ];
        match self.shown.as_ref().and_then(|s| s.texture.as_ref()) {
            Some(t) => {
                let uv = egui::Rect::from_min_max(egui::pos2(0.0, 0.0), egui::pos2(1.0, 1.0));
                ui.painter().image(t.id(), rect, uv, egui::Color32::WHITE);
            }
            None if self.shown.is_none() => {
                ui.painter().rect_filled(rect, 0.0, egui::Color32::BLACK);
            }
            None => {}
        }
        // Orbit with the primary button, pan with the secondary or middle one (or shift).
        let d = response.drag_delta();
        if d != egui::Vec2::ZERO {
            let shift = ui.input(|i| i.modifiers.shift);
            if response.dragged_by(egui::PointerButton::Primary) && !shift {
                let _ = self.act(&Action::Orbit([
                    -d.x * ORBIT_PER_POINT,
                    d.y * ORBIT_PER_POINT,
                ]));
            } else {
                let h = rect.height().max(1.0);
                let _ = self.act(&Action::Pan([d.x / h, -d.y / h]));
            }
        }
        if response.hovered() {
            let scroll = wheel(ui);
            if scroll != 0.0 {
                let _ = self.act(&Action::Zoom((scroll / 200.0).exp()));
                self.last_wheel = Some(Instant::now());
            }
        }
        if response.double_clicked() {
            let _ = self.act(&Action::ResetView);
        }
        self.overlay(ui, rect);
    }

    fn overlay(&self, ui: &egui::Ui, rect: egui::Rect) {
        let mut lines = Vec::new();
        if let Some(e) = &self.error {
            lines.push(format!("error: {e}"));
        }
        match &self.shown {
            None => lines.push("opening…".into()),
            Some(s) => {
                let f = &s.frame;
                let st = &f.stats;
                let mix: Vec<String> = st
                    .bricks_per_level
                    .iter()
                    .enumerate()
                    .filter(|(_, n)| **n > 0)
                    .map(|(l, n)| format!("L{l}:{n}"))
                    .collect();
                lines.push(format!(
                    "{}×{}  {:.0} ms  {}",
                    f.image.width,
                    f.image.height,
                    f.seconds * 1e3,
                    if f.complete {
                        "complete"
                    } else {
                        "refining…"
                    }
                ));
                lines.push(format!(
                    "levels {}  missing {}  read {:.1} MB",
                    if mix.is_empty() {
                        "–".into()
                    } else {
                        mix.join(" ")
                    },
                    st.bricks_missing,
                    st.bytes_read as f64 / 1e6
                ));
                let cache = self.store().cache().stats();
                let mut l = format!(
                    "cache {:.0}/{:.0} MiB",
                    cache.resident_bytes as f64 / 1048576.0,
                    cache.budget_bytes as f64 / 1048576.0
                );
                if let Some((resident, slots)) = f.pool {
                    l += &format!("  GPU pool {resident}/{slots} slots");
                }
                l += &format!("  error ≈ {:.4}", st.error_estimate);
                lines.push(l);
                if st.bricks_damaged > 0 {
                    lines.push(format!(
                        "{} damaged brick(s) drawn as missing: {}",
                        st.bricks_damaged,
                        st.damage.as_deref().unwrap_or("")
                    ));
                }
            }
        }
        let axes = self.state.axes;
        if axes.orientation.is_none() {
            lines.push("orientation unknown: axes taken as LPS".into());
        }
        self.labels(ui, rect);
        let font = egui::FontId::monospace(12.0);
        let mut y = rect.top() + 6.0;
        for l in lines {
            ui.painter().text(
                egui::pos2(rect.left() + 8.0, y),
                egui::Align2::LEFT_TOP,
                l,
                font.clone(),
                egui::Color32::from_rgb(230, 230, 160),
            );
            y += 15.0;
        }
    }

    /// The four slice panes in `area` (2 × 2): each slice fitted with its aspect, the cursor's
    /// crosshair and the anatomical labels; clicks move the cursor, the wheel pages, a right-drag
    /// sets window/level.
    fn slice_panes(&mut self, ui: &mut egui::Ui, area: egui::Rect) {
        if self.slices.is_none() {
            self.slices = Some(Slices {
                slicer: Slicer::start(self.store().clone(), self.engine.waker()),
                asked: None,
                shown: [None, None, None, None],
                errors: [None, None, None, None],
                rects: [egui::Rect::NOTHING; 4],
                sizes: [[1, 1]; 4],
            });
        }
        let (top, bottom) = area.split_top_bottom_at_fraction(0.5);
        let (a, b) = top.split_left_right_at_fraction(0.5);
        let (c, d) = bottom.split_left_right_at_fraction(0.5);
        let axes = self.state.axes;
        let mut acts = Vec::new();
        for (i, rect) in [a, b, c, d].into_iter().enumerate() {
            let rect = rect.shrink(1.0);
            let pane = Pane::ALL[i];
            let response = ui.allocate_rect(rect, egui::Sense::click_and_drag());
            let sl = self.slices.as_mut().expect("made above");
            sl.rects[i] = rect;
            let ppp = ui.ctx().pixels_per_point();
            sl.sizes[i] = [
                (rect.width() * ppp).round().max(1.0) as u32,
                (rect.height() * ppp).round().max(1.0) as u32,
            ];
            let painter = ui.painter_at(rect);
            painter.rect_filled(rect, 0.0, egui::Color32::BLACK);
            let text = egui::Color32::from_rgb(255, 210, 90);
            let font = egui::FontId::proportional(14.0);
            let mut title = pane.name().to_string();
            if let Some(s) = &sl.shown[i] {
                let f = &s.image.frame;
                // Fit the slice's world rectangle into the pane.
                let (ww, wh) = (f.width as f64 * f.pixel[0], f.height as f64 * f.pixel[1]);
                let scale =
                    (f64::from(rect.width()) / ww).min(f64::from(rect.height()) / wh) as f32;
                let size = egui::vec2(ww as f32 * scale, wh as f32 * scale);
                let img = egui::Rect::from_center_size(rect.center(), size);
                let uv = egui::Rect::from_min_max(egui::pos2(0.0, 0.0), egui::pos2(1.0, 1.0));
                painter.image(s.texture.id(), img, uv, egui::Color32::WHITE);
                // The cursor in the slice's pixels, then on screen.
                let d: [f64; 3] = std::array::from_fn(|k| self.cursor[k] - f.origin[k]);
                let dot = |u: [f64; 3]| d[0] * u[0] + d[1] * u[1] + d[2] * u[2];
                let (cx, cy) = (
                    (dot(f.u) / f.pixel[0] + 0.5) / f.width as f64,
                    (dot(f.v) / f.pixel[1] + 0.5) / f.height as f64,
                );
                let at = img.min + egui::vec2(cx as f32 * img.width(), cy as f32 * img.height());
                let line =
                    egui::Stroke::new(1.0, egui::Color32::from_rgba_unmultiplied(80, 220, 80, 160));
                painter.hline(rect.x_range(), at.y, line);
                painter.vline(at.x, rect.y_range(), line);
                let (u, v) = (
                    glam::Vec3::from(f.u.map(|c| c as f32)),
                    glam::Vec3::from(f.v.map(|c| c as f32)),
                );
                let c = rect.center();
                for (dir, pos, align) in [
                    (
                        -u,
                        egui::pos2(rect.left() + 4.0, c.y),
                        egui::Align2::LEFT_CENTER,
                    ),
                    (
                        u,
                        egui::pos2(rect.right() - 4.0, c.y),
                        egui::Align2::RIGHT_CENTER,
                    ),
                    (
                        -v,
                        egui::pos2(c.x, rect.top() + 4.0),
                        egui::Align2::CENTER_TOP,
                    ),
                    (
                        v,
                        egui::pos2(c.x, rect.bottom() - 4.0),
                        egui::Align2::CENTER_BOTTOM,
                    ),
                ] {
                    painter.text(pos, align, axes.label(dir), font.clone(), text);
                }
                title += &format!("  L{}", s.image.level);
                if !s.image.complete {
                    title += " …";
                }
                // Clicks and drags put the cursor under the pointer.
                if (response.clicked() || response.dragged_by(egui::PointerButton::Primary))
                    && let Some(p) = response.interact_pointer_pos()
                {
                    let x = f64::from((p.x - img.left()) / img.width()) * f.width as f64 - 0.5;
                    let y = f64::from((p.y - img.top()) / img.height()) * f.height as f64 - 0.5;
                    acts.push(Action::Cursor(f.world(x, y)));
                }
            }
            if let Some(e) = &sl.errors[i] {
                painter.text(
                    rect.center(),
                    egui::Align2::CENTER_CENTER,
                    e,
                    egui::FontId::proportional(12.0),
                    egui::Color32::from_rgb(255, 120, 120),
                );
            }
            painter.text(
                rect.left_top() + egui::vec2(4.0, 4.0),
                egui::Align2::LEFT_TOP,
                title,
                egui::FontId::monospace(11.0),
                text,
            );
            if response.dragged_by(egui::PointerButton::Secondary) {
                let dl = response.drag_delta();
                let w = self.slice_window;
                let k = w.width / f64::from(rect.height().max(1.0));
                acts.push(Action::SliceWindow {
                    center: w.center - f64::from(dl.y) * k,
                    width: (w.width * (f64::from(dl.x) / 200.0).exp()).max(1e-9),
                });
            }
            if response.hovered() {
                // One slice per frame the wheel turns, whichever way.
                let scroll = wheel(ui);
                if scroll != 0.0 {
                    acts.push(Action::Page {
                        pane,
                        steps: f64::from(scroll.signum()),
                    });
                }
            }
        }
        for a in acts {
            if let Err(e) = self.act(&a) {
                self.error = Some(e);
            }
        }
    }

    /// The anatomical labels at the view's edges: where the image's left, right, top and bottom
    /// point in the patient (R/L, A/P, S/I; two letters for an edge between two).
    fn labels(&self, ui: &egui::Ui, rect: egui::Rect) {
        let axes = self.state.axes;
        let (right, up) = self.state.screen_axes();
        let colour = if axes.orientation.is_some() {
            egui::Color32::from_rgb(255, 210, 90)
        } else {
            egui::Color32::from_rgb(150, 140, 110)
        };
        let font = egui::FontId::proportional(18.0);
        let c = rect.center();
        for (dir, pos, align) in [
            (
                -right,
                egui::pos2(rect.left() + 8.0, c.y),
                egui::Align2::LEFT_CENTER,
            ),
            (
                right,
                egui::pos2(rect.right() - 8.0, c.y),
                egui::Align2::RIGHT_CENTER,
            ),
            (
                up,
                egui::pos2(c.x, rect.top() + 6.0),
                egui::Align2::CENTER_TOP,
            ),
            (
                -up,
                egui::pos2(c.x, rect.bottom() - 6.0),
                egui::Align2::CENTER_BOTTOM,
            ),
        ] {
            ui.painter()
                .text(pos, align, axes.label(dir), font.clone(), colour);
        }
    }

    fn controls(&mut self, ui: &mut egui::Ui) {
        let mut acts = Vec::new();
        ui.heading("brickvol view");
        ui.label(format!("renderer: {}", self.engine.label()));
        ui.label(format!("store: {}", self.store().path().display()));
        ui.separator();
        let mut mode = self.state.mode;
        egui::ComboBox::from_label("mode")
            .selected_text(mode.name())
            .show_ui(ui, |ui| {
                for m in Mode::ALL {
                    ui.selectable_value(&mut mode, m, m.name());
                }
            });
        if mode != self.state.mode {
            acts.push(Action::Mode(mode));
        }
        let mut shading = self.state.shading;
        if ui.checkbox(&mut shading, "shading").changed() {
            acts.push(Action::Shading(shading));
        }
        if self.state.mode == Mode::Iso {
            let mut iso = self.state.iso;
            if ui
                .add(egui::Slider::new(&mut iso, self.range[0]..=self.range[1]).text("isovalue"))
                .changed()
            {
                acts.push(Action::Iso(iso));
            }
        }
        let mut tol = self.state.tolerance;
        if ui
            .add(egui::Slider::new(&mut tol, 0.0..=8.0).text("LOD tolerance px"))
            .changed()
        {
            acts.push(Action::Tolerance(tol));
        }
        let mut preset = self.state.preset.clone().unwrap_or_else(|| "edited".into());
        let before = preset.clone();
        egui::ComboBox::from_label("preset")
            .selected_text(preset.clone())
            .show_ui(ui, |ui| {
                for (name, _) in PRESETS {
                    ui.selectable_value(&mut preset, (*name).to_string(), *name);
                }
            });
        if preset != before {
            acts.push(Action::Preset(preset));
        }
        let pts = self.state.tf.points();
        let (lo, hi) = (pts[0].value, pts[pts.len() - 1].value);
        let (mut c, mut w) = (
            f64::from(0.5 * (lo + hi)),
            f64::from((hi - lo).max(f32::MIN_POSITIVE)),
        );
        let span = f64::from((self.range[1] - self.range[0]).abs()).max(1e-3);
        if level_width(ui, "window", &mut c, &mut w, span) {
            acts.push(Action::Window {
                center: c as f32,
                width: w as f32,
            });
        }
        if let Some(i) = self.selected.filter(|i| *i < pts.len()) {
            let p = pts[i];
            let mut rgb = [p.rgba[0], p.rgba[1], p.rgba[2]];
            ui.horizontal(|ui| {
                ui.label(format!("point {i} at {:.4}", p.value));
                if ui.color_edit_button_rgb(&mut rgb).changed() {
                    acts.push(Action::PointColour { index: i, rgb });
                }
                if ui.button("delete").clicked() {
                    acts.push(Action::RemovePoint(i));
                }
            });
        }
        ui.separator();
        let mut layout = self.layout;
        ui.horizontal(|ui| {
            ui.selectable_value(&mut layout, Layout::Volume, "3D");
            ui.selectable_value(&mut layout, Layout::Mpr, "3D + slices (M)");
        });
        if layout != self.layout {
            acts.push(Action::Layout(layout));
        }
        if self.layout == Layout::Mpr {
            let sw = self.slice_window;
            let (mut c, mut w) = (sw.center, sw.width);
            let span = f64::from((self.range[1] - self.range[0]).abs()).max(1e-3);
            if level_width(ui, "slices", &mut c, &mut w, span) {
                acts.push(Action::SliceWindow {
                    center: c,
                    width: w,
                });
            }
            let p = self.cursor;
            ui.label(format!("cursor ({:.1}, {:.1}, {:.1})", p[0], p[1], p[2]));
        }
        self.extract_controls(ui, &mut acts);
        ui.separator();
        if ui.button("reset view (R)").clicked() {
            acts.push(Action::ResetView);
        }
        ui.label("drag: orbit · shift/right drag: pan · wheel: zoom · H: hide panels");
        for a in acts {
            if let Err(e) = self.act(&a) {
                self.error = Some(e);
            }
        }
    }

    /// Extraction of the isovalue's surface: file, level, start; progress and cancel while it
    /// runs; what it wrote, or why not.
    fn extract_controls(&mut self, ui: &mut egui::Ui, acts: &mut Vec<Action>) {
        ui.separator();
        ui.label(format!("surface at isovalue {:.4}", self.state.iso));
        match &self.extraction {
            Some(e) => {
                let (done, total) = e.progress();
                let f = if total > 0 {
                    done as f32 / total as f32
                } else {
                    0.0
                };
                ui.add(egui::ProgressBar::new(f).text(format!("{done}/{total} bricks")));
                if ui.button("cancel").clicked() {
                    acts.push(Action::CancelExtract);
                }
            }
            None => {
                ui.horizontal(|ui| {
                    ui.add(egui::TextEdit::singleline(&mut self.extract_path).desired_width(120.0));
                    let max = self.store().level_count().saturating_sub(1);
                    ui.add(
                        egui::DragValue::new(&mut self.extract_level)
                            .range(0..=max)
                            .prefix("level "),
                    );
                    if ui.button("extract").clicked() {
                        acts.push(Action::Extract {
                            path: self.extract_path.clone().into(),
                            level: self.extract_level,
                        });
                    }
                });
            }
        }
        match &self.extracted {
            Some(Ok(x)) => {
                ui.label(format!(
                    "wrote {} ({} triangles, {:.1} MB, {:.1} s)",
                    x.path.display(),
                    x.triangles,
                    x.bytes as f64 / 1e6,
                    x.seconds
                ));
            }
            Some(Err(e)) => {
                ui.colored_label(egui::Color32::from_rgb(255, 120, 120), e);
            }
            None => {}
        }
    }

    fn tf_editor(&mut self, ui: &mut egui::Ui) {
        // The panel's width before any control can stretch it.
        let width = ui.max_rect().width();
        let mut tab = self.tab_2d;
        ui.horizontal_wrapped(|ui| {
            ui.selectable_value(&mut tab, false, "1D transfer function");
            ui.selectable_value(&mut tab, true, "2D (value × gradient)");
        });
        if tab != self.tab_2d {
            let _ = self.act(&Action::Editor2d(tab));
        }
        if self.tab_2d {
            self.tf2d_editor(ui, width);
            return;
        }
        self.tf1d_editor(ui);
    }

    /// The 2D editor: its toolbar (add a box or a triangle, presets, back to 1D; the selected
    /// widget's colour, opacity, delete), then the widgets over the histogram.
    fn tf2d_editor(&mut self, ui: &mut egui::Ui, width: f32) {
        let store = self.store().clone();
        self.histogram_2d.start(&store, self.engine.waker());
        let hist = self.histogram_2d.get();
        let (value, gmax) = match hist {
            Some(Ok(h)) => (h.value, h.gradient_max),
            _ => (self.range, 1.0),
        };
        let json = |t: &TransferFunction2D| serde_json::from_str(&t.to_json()).ok();
        // The function of `ws`, or the 1D one again when none is left.
        let of = |ws: Vec<Widget>| -> Option<Action> {
            if ws.is_empty() {
                return Some(Action::Tf2d(None));
            }
            TransferFunction2D::new(ws, "the 2D editor")
                .ok()
                .map(|t| Action::Tf2d(json(&t)))
        };
        let mut act = None;
        let current = self.state.tf2d.clone();
        let widgets: Vec<Widget> = current
            .as_ref()
            .map_or(Vec::new(), |t| t.widgets().to_vec());
        // Wrapped, so a narrow panel keeps its width and the plot stays inside it.
        ui.horizontal_wrapped(|ui| {
            for (label, triangle) in [("add box", false), ("add triangle", true)] {
                if ui.button(label).clicked() {
                    let mut ws = widgets.clone();
                    ws.push(new_widget(triangle, value, gmax));
                    act = of(ws);
                }
            }
            for (name, _) in PRESETS_2D {
                if ui.button(*name).clicked() {
                    act = TransferFunction2D::preset(name)
                        .ok()
                        .map(|t| Action::Tf2d(json(&t)));
                }
            }
            if current.is_some() && ui.button("use 1D").clicked() {
                act = Some(Action::Tf2d(None));
            }
            if let Some(i) = self.editor_2d.selected.filter(|i| *i < widgets.len()) {
                let rgba = widgets[i].rgba();
                let (mut rgb, mut a) = ([rgba[0], rgba[1], rgba[2]], rgba[3]);
                let c = ui.color_edit_button_rgb(&mut rgb).changed();
                let o = ui
                    .add(egui::Slider::new(&mut a, 0.0..=1.0).text("opacity"))
                    .changed();
                if c || o {
                    let mut ws = widgets.clone();
                    let new = [rgb[0], rgb[1], rgb[2], a];
                    match &mut ws[i] {
                        Widget::Box(b) => b.rgba = new,
                        Widget::Triangle(t) => t.rgba = new,
                    }
                    act = of(ws);
                }
                if ui.button("delete").clicked() {
                    let mut ws = widgets.clone();
                    ws.remove(i);
                    act = of(ws);
                }
            }
        });
        if let Some(ws) = self.editor_2d.ui(ui, width, &widgets, hist, self.range) {
            act = of(ws);
        }
        if let Some(a) = act
            && let Err(e) = self.act(&a)
        {
            self.error = Some(e);
        }
    }

    fn tf1d_editor(&mut self, ui: &mut egui::Ui) {
        let (rect, response) = ui.allocate_exact_size(
            egui::vec2(ui.available_width(), ui.available_height().max(60.0)),
            egui::Sense::click_and_drag(),
        );
        let painter = ui.painter_at(rect);
        let pts = self.state.tf.points().to_vec();
        // The editor spans the store's range and the function's domain.
        let lo = self.range[0].min(pts[0].value);
        let hi = self.range[1].max(pts[pts.len() - 1].value);
        let hi = if hi > lo { hi } else { lo + 1.0 };
        let strip = 12.0;
        let plot = egui::Rect::from_min_max(rect.min, egui::pos2(rect.max.x, rect.max.y - strip));
        let x_of = |v: f32| plot.left() + (v - lo) / (hi - lo) * plot.width();
        let v_of = |x: f32| lo + (x - plot.left()) / plot.width().max(1.0) * (hi - lo);
        let y_of = |a: f32| plot.bottom() - a * plot.height();
        if let Some(h) = &self.histogram {
            let n = h.bins.len() as f32;
            for (j, c) in h.bins.iter().enumerate() {
                let v0 = h.range[0] + (h.range[1] - h.range[0]) * j as f32 / n;
                let v1 = h.range[0] + (h.range[1] - h.range[0]) * (j + 1) as f32 / n;
                let r = egui::Rect::from_min_max(
                    egui::pos2(x_of(v0), y_of(*c)),
                    egui::pos2(x_of(v1).max(x_of(v0) + 1.0), plot.bottom()),
                );
                painter.rect_filled(r, 0.0, egui::Color32::from_gray(70));
            }
        }
        // The colour strip.
        let steps = (rect.width() as usize / 2).max(2);
        for k in 0..steps {
            let x0 = rect.left() + rect.width() * k as f32 / steps as f32;
            let x1 = rect.left() + rect.width() * (k + 1) as f32 / steps as f32;
            let c = self.state.tf.eval(v_of(0.5 * (x0 + x1)));
            painter.rect_filled(
                egui::Rect::from_min_max(
                    egui::pos2(x0, plot.bottom()),
                    egui::pos2(x1, rect.bottom()),
                ),
                0.0,
                rgb(c),
            );
        }
        let line: Vec<egui::Pos2> = std::iter::once(egui::pos2(plot.left(), y_of(pts[0].rgba[3])))
            .chain(
                pts.iter()
                    .map(|p| egui::pos2(x_of(p.value), y_of(p.rgba[3]))),
            )
            .chain(std::iter::once(egui::pos2(
                plot.right(),
                y_of(pts[pts.len() - 1].rgba[3]),
            )))
            .collect();
        painter.add(egui::Shape::line(
            line,
            egui::Stroke::new(1.5, egui::Color32::from_gray(220)),
        ));
        for (i, p) in pts.iter().enumerate() {
            let at = egui::pos2(x_of(p.value), y_of(p.rgba[3]));
            let stroke = if self.selected == Some(i) {
                egui::Stroke::new(2.0, egui::Color32::YELLOW)
            } else {
                egui::Stroke::new(1.0, egui::Color32::WHITE)
            };
            painter.circle(at, 5.0, rgb(p.rgba), stroke);
        }
        // Editing: drag a point, click to select or add, right-click to delete.
        let near = |pos: egui::Pos2| {
            pts.iter()
                .enumerate()
                .map(|(i, p)| (i, egui::pos2(x_of(p.value), y_of(p.rgba[3])).distance(pos)))
                .filter(|(_, d)| *d <= 8.0)
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .map(|(i, _)| i)
        };
        let opacity_at = |y: f32| ((plot.bottom() - y) / plot.height().max(1.0)).clamp(0.0, 1.0);
        let mut act = None;
        if let Some(pos) = response.interact_pointer_pos() {
            if response.drag_started() {
                self.selected = near(pos);
            }
            if response.dragged()
                && let Some(i) = self.selected
            {
                act = Some(Action::MovePoint {
                    index: i,
                    value: v_of(pos.x),
                    opacity: opacity_at(pos.y),
                });
            }
            if response.clicked() {
                match near(pos) {
                    Some(i) => self.selected = Some(i),
                    None => {
                        act = Some(Action::AddPoint {
                            value: v_of(pos.x),
                            opacity: opacity_at(pos.y),
                        })
                    }
                }
            }
            if response.secondary_clicked()
                && let Some(i) = near(pos)
            {
                act = Some(Action::RemovePoint(i));
            }
        }
        if let Some(a) = act
            && let Err(e) = self.act(&a)
        {
            self.error = Some(e);
        }
    }

    /// Sends the slices the panes need now, if they differ from the last ones.
    fn ask_slices(&mut self) {
        let view = (-self.state.back()).to_array().map(f64::from);
        let (cursor, window) = (self.cursor, self.slice_window);
        let Some(sl) = self.slices.as_mut().filter(|_| self.layout == Layout::Mpr) else {
            return;
        };
        let sizes = sl.sizes;
        let same = sl.asked.as_ref().is_some_and(|a| {
            a.cursor == cursor && a.view == view && a.window == window && a.sizes == sizes
        });
        if same {
            return;
        }
        let id = sl.asked.as_ref().map_or(1, |a| a.id + 1);
        let req = SliceRequest {
            id,
            cursor,
            view,
            window,
            sizes,
        };
        sl.slicer.submit(req.clone());
        sl.asked = Some(req);
    }

    /// Sends the request the view needs now, if it differs from the last one.
    fn ask(&mut self, ctx: &egui::Context) {
        self.ask_slices();
        let counting = self.tab_2d && self.histogram_2d.get().is_none();
        if !self.slices_settled() || self.extraction.is_some() || counting {
            ctx.request_repaint_after(Duration::from_millis(30));
        }
        let full = self.full_size();
        let moving = ctx.input(|i| i.pointer.any_down())
            || self
                .last_wheel
                .is_some_and(|t| t.elapsed() < MOVING_AFTER_WHEEL);
        let key = self.key();
        // Ask again when the view changed, or when it stopped after interactive frames.
        let again = match &self.asked {
            None => true,
            Some(a) => a.key != key || (a.interactive && !moving),
        };
        if !again {
            if self.settled().is_none() || moving {
                ctx.request_repaint_after(Duration::from_millis(30));
            }
            return;
        }
        let interactive = moving;
        let size = if interactive {
            let px = f64::from(full[0]) * f64::from(full[1]);
            let s = self
                .px_cost
                .map_or(0.5, |c| (INTERACTIVE_SECONDS / (c * px)).sqrt())
                .clamp(0.125, 1.0);
            [
                ((f64::from(full[0]) * s).round() as u32).max(16),
                ((f64::from(full[1]) * s).round() as u32).max(16),
            ]
        } else {
            full
        };
        let resolved = match self.state.resolve(self.store(), size) {
            Ok(r) => r,
            Err(e) => {
                self.error = Some(e.to_string());
                return;
            }
        };
        let id = self.next_id;
        self.next_id += 1;
        // A damaged brick is shown as missing, its error on screen, rather than failing frames.
        let options = brickvol_frame::RenderOptions {
            damaged_as_missing: true,
            ..resolved.options
        };
        self.engine.submit(Request {
            id,
            camera: resolved.camera,
            tf: resolved.tf,
            options,
            interactive,
            display: full,
        });
        self.asked = Some(Asked {
            id,
            key,
            interactive,
            size: full,
        });
        ctx.request_repaint_after(Duration::from_millis(30));
    }
}

/// The points the wheel turned this frame (positive: away from the user), from the wheel's own
/// events rather than egui's smoothed scroll, so a session's zoom is exact.
fn wheel(ui: &egui::Ui) -> f32 {
    ui.input(|i| {
        i.raw
            .events
            .iter()
            .map(|e| match e {
                egui::Event::MouseWheel { unit, delta, .. } => {
                    delta.y
                        * match unit {
                            egui::MouseWheelUnit::Point => 1.0,
                            egui::MouseWheelUnit::Line => 40.0,
                            egui::MouseWheelUnit::Page => 400.0,
                        }
                }
                _ => 0.0,
            })
            .sum()
    })
}

/// Level and width fields for a window over values spanning `span`; true when either changed.
fn level_width(ui: &mut egui::Ui, label: &str, c: &mut f64, w: &mut f64, span: f64) -> bool {
    ui.horizontal(|ui| {
        ui.label(label);
        let a = ui.add(egui::DragValue::new(c).speed(span / 500.0).prefix("level "));
        let b = ui.add(
            egui::DragValue::new(w)
                .speed(span / 500.0)
                .range(span * 1e-4..=span * 100.0)
                .prefix("width "),
        );
        a.changed() || b.changed()
    })
    .inner
}

fn check_index(i: usize, n: usize) -> Result<usize, String> {
    if i < n {
        Ok(i)
    } else {
        Err(format!(
            "control point {i}: the transfer function has points 0..{n}"
        ))
    }
}

fn rgb(c: [f32; 4]) -> egui::Color32 {
    let q = |v: f32| (v.clamp(0.0, 1.0) * 255.0).round() as u8;
    egui::Color32::from_rgb(q(c[0]), q(c[1]), q(c[2]))
}

/// The whole volume's histogram from the coarsest level's brick histograms (each counts the
/// level-0 voxels under its brick), log-scaled to [0, 1]; None for stores without histograms.
fn histogram(store: &Store) -> Option<Histogram> {
    let h = store.brick_histograms()?;
    let bins = store.volume_histogram()?;
    let max = bins.iter().fold(0f64, |m, v| m.max(v.ln_1p()));
    let [lo, hi] = h.range();
    Some(Histogram {
        range: [lo as f32, hi as f32],
        bins: bins
            .iter()
            .map(|v| {
                if max > 0.0 {
                    (v.ln_1p() / max) as f32
                } else {
                    0.0
                }
            })
            .collect(),
    })
}
