//! What the viewer shows, as plain data: the camera as an orbit (azimuth, elevation, zoom) with a
//! pan, the transfer function and the frame's options. It converts to and from the scene file of
//! `brickvol render --scene`, so a viewed frame can be re-rendered offline and a saved view
//! opened again.

use brickvol_frame::{
    Aabb, Mode, PatientAxes, Resolved, Scene, SceneCamera, SceneError, TransferFunction,
    TransferFunction2D,
};
use brickvol_store::Store;
use glam::Vec3;

/// The viewer's state (see the module documentation).
#[derive(Clone, Debug, PartialEq)]
pub struct ViewState {
    /// Degrees about the patient's long axis (0 = from the front), as a scene's orbit.
    pub azimuth: f32,
    /// Degrees towards the head, within ±89.
    pub elevation: f32,
    /// The store's patient axes: where the orbit's front and up are.
    pub axes: PatientAxes,
    /// 1 frames the volume.
    pub zoom: f32,
    /// The point looked at, from the volume's centre, in world units.
    pub pan: [f32; 3],
    /// The scene the state came from: every key the viewer does not edit (projection, step,
    /// ε, level, background, ESS, pre-integration, 2D transfer function) is kept from it.
    pub base: Scene,
    /// The mode drawn.
    pub mode: Mode,
    /// The isovalue of [`Mode::Iso`].
    pub iso: f32,
    /// Blinn–Phong shading.
    pub shading: bool,
    /// The level-of-detail tolerance in pixels when the view is still.
    pub tolerance: f32,
    /// The transfer function.
    pub tf: TransferFunction,
    /// The 2D transfer function over value × gradient magnitude that DVR uses instead, if any.
    pub tf2d: Option<TransferFunction2D>,
    /// The preset `tf` is, while unedited.
    pub preset: Option<String>,
}

/// Elevation limit of the orbit: straight above or below leaves no up direction.
pub const MAX_ELEVATION: f32 = 89.0;

impl ViewState {
    /// The state of `scene` over `store` (its frame size is the window's, not kept here). An
    /// explicit camera (`eye`, `target`) becomes the orbit with the same eye and target.
    pub fn from_scene(scene: &Scene, store: &Store) -> Result<ViewState, SceneError> {
        let resolved = scene.resolve(store)?;
        let cam = scene.camera.clone().unwrap_or_default();
        let bounds = Aabb::of_grid(store.layout().grid());
        let axes = PatientAxes::of(store.orientation());
        let (mut azimuth, mut elevation, mut zoom, mut pan) = (
            cam.azimuth.unwrap_or(0.0),
            cam.elevation.unwrap_or(0.0),
            cam.zoom.unwrap_or(1.0),
            [0.0; 3],
        );
        if let Some(eye) = cam.eye {
            let target = cam.target.map_or(bounds.center(), Vec3::from);
            let back = Vec3::from(eye) - target;
            let dist = back.length().max(f32::MIN_POSITIVE);
            let b = axes.to_patient(back / dist);
            elevation = b.z.clamp(-1.0, 1.0).asin().to_degrees();
            azimuth = b.x.atan2(-b.y).to_degrees();
            // The orbit's distance at zoom 1 (see `Camera::orbit`), for a 1:1 view.
            let size = scene.size.unwrap_or(brickvol_frame::DEFAULT_SIZE);
            let unit = orbit_distance(&bounds, fov(&cam), 1.0, size);
            zoom = if cam.ortho.unwrap_or(false) {
                cam.zoom.unwrap_or(1.0)
            } else {
                (unit / dist).clamp(1e-4, 1e4)
            };
            pan = (target - bounds.center()).to_array();
        }
        let mut base = scene.clone();
        base.size = None;
        Ok(ViewState {
            azimuth,
            axes,
            elevation: elevation.clamp(-MAX_ELEVATION, MAX_ELEVATION),
            zoom,
            pan,
            mode: resolved.options.mode,
            iso: resolved.options.iso,
            shading: resolved.options.shading.is_some(),
            tolerance: resolved.options.tolerance,
            preset: match (&scene.tf, &scene.preset) {
                (None, p) => Some(p.clone().unwrap_or_else(|| "grey".into())),
                (Some(_), _) => None,
            },
            tf: resolved.tf,
            tf2d: resolved.options.tf2d,
            base,
        })
    }

    /// The scene of this state at `size` pixels: an orbit camera, or an explicit eye and target
    /// when panned; the transfer function as its preset while unedited, else inline.
    pub fn scene(&self, store: &Store, size: [u32; 2]) -> Scene {
        let mut s = self.base.clone();
        s.size = Some(size);
        let base_cam = s.camera.clone().unwrap_or_default();
        let mut cam = SceneCamera {
            fov: base_cam.fov,
            ortho: base_cam.ortho,
            zoom: Some(self.zoom),
            ..Default::default()
        };
        if self.pan == [0.0; 3] {
            cam.azimuth = Some(self.azimuth);
            cam.elevation = Some(self.elevation);
        } else {
            let bounds = Aabb::of_grid(store.layout().grid());
            let target = bounds.center() + Vec3::from(self.pan);
            let dist = orbit_distance(&bounds, fov(&base_cam), self.zoom, size);
            let eye = target + self.back() * dist;
            cam.eye = Some(eye.to_array());
            cam.target = Some(target.to_array());
            cam.up = Some(self.axes.superior().to_array());
            if !base_cam.ortho.unwrap_or(false) {
                cam.zoom = None;
            }
        }
        s.camera = Some(cam);
        s.mode = Some(self.mode);
        s.iso = (self.mode == Mode::Iso).then_some(self.iso);
        s.shading = Some(self.shading);
        s.tolerance = Some(self.tolerance);
        match &self.preset {
            Some(p) => {
                s.preset = Some(p.clone());
                s.tf = None;
            }
            None => {
                s.preset = None;
                s.tf = serde_json::from_str(&self.tf.to_json()).ok();
            }
        }
        s.preset_2d = None;
        s.tf2d = self
            .tf2d
            .as_ref()
            .and_then(|t| serde_json::from_str(&t.to_json()).ok());
        s
    }

    /// The frame this state asks for at `size` (the scene resolved against the store).
    pub fn resolve(&self, store: &Store, size: [u32; 2]) -> Result<Resolved, SceneError> {
        self.scene(store, size).resolve(store)
    }

    /// The unit vector from the target to the eye, in world axes.
    pub fn back(&self) -> Vec3 {
        self.axes.to_world(self.patient_back())
    }

    /// The image's right and up, unit vectors in world axes: found in the patient's
    /// (right-handed) frame and then taken to the grid's axes, so they are the camera's own,
    /// mirrored grids included.
    pub fn screen_axes(&self) -> (Vec3, Vec3) {
        let back = self.patient_back();
        let r = Vec3::Z.cross(back).normalize_or_zero();
        let u = back.cross(r).normalize_or_zero();
        (self.axes.to_world(r), self.axes.to_world(u))
    }

    /// The unit vector from the target to the eye in LPS components (the orbit's own frame).
    fn patient_back(&self) -> Vec3 {
        let (az, el) = (self.azimuth.to_radians(), self.elevation.to_radians());
        Vec3::new(az.sin() * el.cos(), -az.cos() * el.cos(), el.sin())
    }

    /// Turns the orbit by `d_azimuth`, `d_elevation` degrees (the elevation kept within
    /// ±[`MAX_ELEVATION`], the azimuth within [0, 360)).
    pub fn orbit(&mut self, d_azimuth: f32, d_elevation: f32) {
        self.azimuth = (self.azimuth + d_azimuth).rem_euclid(360.0);
        self.elevation = (self.elevation + d_elevation).clamp(-MAX_ELEVATION, MAX_ELEVATION);
    }

    /// Zooms by `factor` (> 1 closer), within [1/100, 1000].
    pub fn zoom_by(&mut self, factor: f32) {
        if factor.is_finite() && factor > 0.0 {
            self.zoom = (self.zoom * factor).clamp(0.01, 1000.0);
        }
    }

    /// Moves the target by `right`, `up` in fractions of the view's height (the image follows
    /// the pointer), for a view whose orbit camera shows `view_height` world units at the target.
    pub fn pan_by(&mut self, right: f32, up: f32, view_height: f32) {
        let (r, u) = self.screen_axes();
        let p = Vec3::from(self.pan) - (r * right + u * up) * view_height;
        if p.is_finite() {
            self.pan = p.to_array();
        }
    }

    /// Back to the scene's view: the camera of `initial`, everything else kept.
    pub fn reset_camera(&mut self, initial: &ViewState) {
        self.azimuth = initial.azimuth;
        self.elevation = initial.elevation;
        self.zoom = initial.zoom;
        self.pan = initial.pan;
    }

    /// World units from the target's top to its bottom of the view at `size`, for panning.
    pub fn view_height(&self, store: &Store, size: [u32; 2]) -> f32 {
        let bounds = Aabb::of_grid(store.layout().grid());
        let base_cam = self.base.camera.clone().unwrap_or_default();
        let radius = (bounds.max - bounds.min).length() * 0.5;
        let aspect_min = (size[0].min(size[1]) as f32 / size[1].max(1) as f32).min(1.0);
        if base_cam.ortho.unwrap_or(false) {
            2.0 * radius / aspect_min / self.zoom
        } else {
            let d = orbit_distance(&bounds, fov(&base_cam), self.zoom, size);
            2.0 * d * (fov(&base_cam).to_radians() * 0.5).tan()
        }
    }
}

fn fov(cam: &SceneCamera) -> f32 {
    cam.fov.unwrap_or(30.0)
}

/// The distance from the target of `Camera::orbit` at `zoom` for a view of `size` (the shorter
/// side fits the bounding sphere).
fn orbit_distance(bounds: &Aabb, fov_deg: f32, zoom: f32, size: [u32; 2]) -> f32 {
    let radius = ((bounds.max - bounds.min).length() * 0.5).max(f32::MIN_POSITIVE.sqrt());
    let aspect_min = (size[0].min(size[1]) as f32 / size[1].max(1) as f32).min(1.0);
    let half = ((fov_deg.to_radians() * 0.5).tan() * aspect_min).atan();
    radius / half.sin().max(1e-6) / zoom
}

#[cfg(test)]
mod tests {
    use super::*;
    use brickvol_store::{BuildOptions, NoProgress, build};

    fn store(dir: &std::path::Path, orientation: Option<&str>) -> Store {
        let mut r = brickvol_synthetic::dataset("sphere", Some([16, 16, 24]), 0).unwrap();
        let out = dir.join(format!("s{}.bvol", orientation.unwrap_or("")));
        let opts = BuildOptions {
            brick: 8,
            orientation: orientation.map(|o| brickvol_volume::Orientation::parse(o).unwrap()),
            ..Default::default()
        };
        build(r.as_mut(), &out, &opts, &NoProgress).unwrap();
        Store::open(&out).unwrap()
    }

    fn close(a: Vec3, b: Vec3, what: &str) {
        assert!(
            (a - b).length() < 1e-3 * (1.0 + a.length()),
            "{what}: {a} vs {b}"
        );
    }

    /// A state's scene opens as the same state, and both draw the same camera: orbiting,
    /// zoomed and panned (an explicit eye), on a wide and a tall view, whatever the store's
    /// orientation (mirrored grids included); a pan moves the image with the pointer.
    #[test]
    fn scenes_of_a_state_open_as_the_same_view() {
        let dir = tempfile::tempdir().unwrap();
        for orientation in [None, Some("LPI"), Some("ASL")] {
            same_view(&store(dir.path(), orientation));
        }
    }

    fn same_view(store: &Store) {
        let mut s = ViewState::from_scene(&Scene::default(), store).unwrap();
        assert_eq!(
            (s.azimuth, s.elevation, s.zoom, s.pan),
            (0.0, 0.0, 1.0, [0.0; 3])
        );
        for size in [[320, 200], [200, 320]] {
            s.pan = [0.0; 3];
            s.orbit(40.0, 25.0);
            s.zoom_by(1.5);
            let orbiting = s.scene(store, size);
            assert!(orbiting.camera.as_ref().unwrap().eye.is_none());
            let before = s.resolve(store, size).unwrap().camera;
            let target = Aabb::of_grid(store.layout().grid()).center();
            let ([x0, y0], _) = before.project(target).unwrap();
            s.pan_by(0.1, -0.05, s.view_height(store, size));
            let after = s.resolve(store, size).unwrap().camera;
            let ([x1, y1], _) = after.project(target).unwrap();
            let h = size[1] as f32;
            assert!((x1 - x0 - 0.1 * h).abs() < 0.5, "pan right: {x0} → {x1}");
            assert!((y1 - y0 - 0.05 * h).abs() < 0.5, "pan down: {y0} → {y1}");
            let panned = s.scene(store, size);
            assert!(panned.camera.as_ref().unwrap().eye.is_some());
            let back = ViewState::from_scene(&panned, store).unwrap();
            assert!((back.azimuth - s.azimuth).abs() < 1e-2, "{back:?} vs {s:?}");
            assert!((back.elevation - s.elevation).abs() < 1e-2);
            assert!((back.zoom - s.zoom).abs() < 1e-3 * s.zoom);
            close(back.pan.into(), s.pan.into(), "pan");
            let (a, b) = (
                s.resolve(store, size).unwrap().camera,
                back.resolve(store, size).unwrap().camera,
            );
            close(a.eye(), b.eye(), "eye");
            let (ra, rb) = (a.ray(10.0, 20.0), b.ray(10.0, 20.0));
            close(ra.dir, rb.dir, "a pixel's ray");
        }
        // The elevation stays within the orbit's limits; zoom and pan refuse non-finite input.
        s.orbit(0.0, 500.0);
        assert_eq!(s.elevation, MAX_ELEVATION);
        let (z, p) = (s.zoom, s.pan);
        s.zoom_by(f32::NAN);
        s.pan_by(f32::INFINITY, 0.0, 1.0);
        assert_eq!((s.zoom, s.pan), (z, p));
    }
}
