//! Cameras and rays in world units (millimetres for medical data: the grid's spacing and origin).
//!
//! Image pixel `(i, j)` covers `[i, i + 1) × [j, j + 1)` with `j` growing downwards; its centre ray
//! is `ray(i + 0.5, j + 0.5)`. The view looks from `eye` to `target`; `up` fixes the roll.
//!
//! **The patient.** Orbits are anatomical ([`Camera::orbit_in`]): azimuth 0 looks at the patient's
//! front, the head up, the patient's right on the image's left, whichever way the voxel axes run
//! ([`PatientAxes`] from the store's orientation; unknown is taken as DICOM's LPS, where this is
//! the plain +z-up orbit about z it always was).

use brickvol_volume::{Direction, Grid, Orientation};
use glam::Vec3;

/// How the camera projects.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Projection {
    /// A pinhole with this vertical field of view, in degrees (0 < fov < 180).
    Perspective {
        /// Vertical field of view in degrees.
        fov_y_deg: f32,
    },
    /// Parallel rays; the image spans this many world units vertically.
    Orthographic {
        /// Height of the view in world units.
        height: f32,
    },
}

/// A ray `origin + t · dir` with `dir` of unit length.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ray {
    /// Where the ray starts (the eye, or the image plane of an orthographic camera).
    pub origin: Vec3,
    /// Unit direction.
    pub dir: Vec3,
}

impl Ray {
    /// The point at parameter `t` (world units along the ray).
    pub fn at(&self, t: f32) -> Vec3 {
        self.origin + self.dir * t
    }
}

/// An axis-aligned box in world units.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Aabb {
    /// The low corner.
    pub min: Vec3,
    /// The high corner.
    pub max: Vec3,
}

impl Aabb {
    /// The box of a grid's voxel centres, `origin` to `origin + spacing · (dims − 1)`: where a
    /// volume is sampled. A one-voxel axis gets half a voxel on either side, so a single slice
    /// renders as a slab one voxel thick (its samples clamp to the one layer) rather than as a
    /// flat box that rays cross without a sample.
    pub fn of_grid(grid: &Grid) -> Aabb {
        let pad = |a: usize| {
            if grid.dims[a] <= 1 {
                0.5 * grid.spacing[a]
            } else {
                0.0
            }
        };
        let lo: [f32; 3] = std::array::from_fn(|a| (grid.origin[a] - pad(a)) as f32);
        let hi: [f32; 3] = std::array::from_fn(|a| {
            (grid.origin[a] + grid.spacing[a] * grid.dims[a].saturating_sub(1) as f64 + pad(a))
                as f32
        });
        Aabb {
            min: Vec3::from(lo),
            max: Vec3::from(hi),
        }
    }

    /// The centre.
    pub fn center(&self) -> Vec3 {
        (self.min + self.max) * 0.5
    }

    /// The parameter interval `[t0, t1]` (with `t0 ≥ 0`) where `ray` is inside the box, closed
    /// faces included (a ray along a face or through an edge enters); `None` if it misses, or if
    /// the ray is not finite. Slab method with IEEE infinities for axes the ray runs parallel to.
    pub fn clip(&self, ray: &Ray) -> Option<(f32, f32)> {
        if !(ray.origin.is_finite() && ray.dir.is_finite()) {
            return None;
        }
        let (mut t0, mut t1) = (0.0f32, f32::INFINITY);
        for a in 0..3 {
            let (o, d) = (ray.origin[a], ray.dir[a]);
            let (lo, hi) = (self.min[a], self.max[a]);
            if d == 0.0 {
                // Parallel to this slab: inside it or never.
                if o < lo || o > hi {
                    return None;
                }
                continue;
            }
            let inv = 1.0 / d;
            let (mut ta, mut tb) = ((lo - o) * inv, (hi - o) * inv);
            if ta > tb {
                std::mem::swap(&mut ta, &mut tb);
            }
            t0 = t0.max(ta);
            t1 = t1.min(tb);
            if t0 > t1 {
                return None;
            }
        }
        Some((t0, t1))
    }
}

/// The patient's axes in a grid's world axes: unit vectors towards the patient's left, posterior
/// and superior (the head), from a store's [`Orientation`]. A store without one is taken as DICOM's
/// LPS ([`PatientAxes::LPS`]: x left, y posterior, z up), the convention the renderers always had.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PatientAxes {
    /// Towards the patient's left.
    pub left: Vec3,
    /// Towards the patient's back.
    pub posterior: Vec3,
    /// Towards the head.
    pub superior: Vec3,
    /// Whether (left, posterior, superior) in grid axes is right-handed; a left-handed grid
    /// renders mirrored back ([`Camera::look_at_in`]).
    pub right_handed: bool,
    /// The orientation these come from; `None`: unknown, LPS assumed.
    pub orientation: Option<Orientation>,
}

impl PatientAxes {
    /// Grid axes that are DICOM's LPS (also what an unknown orientation is taken as).
    pub const LPS: PatientAxes = PatientAxes {
        left: Vec3::X,
        posterior: Vec3::Y,
        superior: Vec3::Z,
        right_handed: true,
        orientation: None,
    };

    /// The axes of `orientation`; [`PatientAxes::LPS`] when it is unknown.
    pub fn of(orientation: Option<Orientation>) -> PatientAxes {
        let Some(o) = orientation else {
            return PatientAxes::LPS;
        };
        let v = |d: Direction| Vec3::from(o.toward(d).map(|c| c as f32));
        PatientAxes {
            left: v(Direction::Left),
            posterior: v(Direction::Posterior),
            superior: v(Direction::Superior),
            right_handed: o.right_handed(),
            orientation: Some(o),
        }
    }

    /// Towards the head, in grid axes.
    pub fn superior(&self) -> Vec3 {
        self.superior
    }

    /// A vector of LPS components (left, posterior, superior) in grid axes.
    pub fn to_world(&self, lps: Vec3) -> Vec3 {
        self.left * lps.x + self.posterior * lps.y + self.superior * lps.z
    }

    /// A grid-axes vector in LPS components.
    pub fn to_patient(&self, world: Vec3) -> Vec3 {
        Vec3::new(
            world.dot(self.left),
            world.dot(self.posterior),
            world.dot(self.superior),
        )
    }

    /// The anatomical label of a grid-axes direction: the letter it points to most (R, L, A, P, S
    /// or I), followed by the second one when that makes up more than sin 22.5° of it (e.g. "LA"
    /// for a view edge halfway between left and anterior); empty for the zero vector.
    pub fn label(&self, world: Vec3) -> String {
        let p = self.to_patient(world).normalize_or_zero();
        let letter = |a: usize| {
            let (pos, neg) = [('L', 'R'), ('P', 'A'), ('S', 'I')][a];
            if p[a] >= 0.0 { pos } else { neg }
        };
        let mut order = [0usize, 1, 2];
        order.sort_by(|&a, &b| p[b].abs().total_cmp(&p[a].abs()));
        if p[order[0]] == 0.0 {
            return String::new();
        }
        let mut out = letter(order[0]).to_string();
        if p[order[1]].abs() > std::f32::consts::FRAC_PI_8.sin() {
            out.push(letter(order[1]));
        }
        out
    }
}

/// What is wrong with a camera, and what would be accepted.
#[derive(Debug, thiserror::Error)]
#[error("camera: {0}")]
pub struct CameraError(String);

/// The most pixels an image may have (16384² = 2^28): enough for any screen or poster, and a size
/// whose buffers (16 bytes a pixel in f32 RGBA) are checked before anything is allocated.
pub const MAX_PIXELS: u64 = 1 << 28;

/// A camera: position, orientation, projection and image size.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    eye: Vec3,
    /// Unit vectors: forward (to the target), right and up of the image.
    forward: Vec3,
    right: Vec3,
    up: Vec3,
    projection: Projection,
    size: [u32; 2],
    /// Half the image height on the plane at distance 1 (perspective) or in world units
    /// (orthographic).
    half_h: f32,
}

impl Camera {
    /// A camera at `eye` looking at `target`, `up` giving the roll (any vector not along the view),
    /// with an image of `size = [width, height]` pixels.
    pub fn look_at(
        eye: Vec3,
        target: Vec3,
        up: Vec3,
        projection: Projection,
        size: [u32; 2],
    ) -> Result<Camera, CameraError> {
        let err = |m: String| Err(CameraError(m));
        if !(eye.is_finite() && target.is_finite() && up.is_finite()) {
            return err(format!(
                "eye {eye}, target {target} and up {up} must be finite"
            ));
        }
        let view = target - eye;
        if view.length() <= f32::EPSILON * eye.length().max(target.length()).max(1.0) {
            return err(format!(
                "eye {eye} and target {target} coincide; place the eye away from what it looks at"
            ));
        }
        let forward = view.normalize();
        let right = forward.cross(up);
        if right.length() <= 1e-6 * up.length() || up.length() == 0.0 {
            return err(format!(
                "up {up} is along the view direction {forward}; give an up vector across it"
            ));
        }
        let right = right.normalize();
        let up = right.cross(forward);
        let [w, h] = size;
        if w == 0 || h == 0 || u64::from(w) * u64::from(h) > MAX_PIXELS {
            return err(format!(
                "image {w}×{h}: width and height must be at least 1 and the image at most \
                 {MAX_PIXELS} pixels (16384×16384)"
            ));
        }
        let half_h = match projection {
            Projection::Perspective { fov_y_deg } => {
                if !(fov_y_deg > 0.0 && fov_y_deg < 180.0) {
                    return err(format!(
                        "field of view {fov_y_deg}°: must be between 0 and 180 degrees"
                    ));
                }
                (fov_y_deg.to_radians() * 0.5).tan()
            }
            Projection::Orthographic { height } => {
                if !(height > 0.0 && height.is_finite()) {
                    return err(format!(
                        "orthographic height {height}: must be a positive number of world units"
                    ));
                }
                height * 0.5
            }
        };
        Ok(Camera {
            eye,
            forward,
            right,
            up,
            projection,
            size,
            half_h,
        })
    }

    /// A camera orbiting `bounds` in DICOM's LPS axes: [`Camera::orbit_in`] with
    /// [`PatientAxes::LPS`] (x left, y posterior, z up), for volumes whose orientation is unknown.
    pub fn orbit(
        bounds: &Aabb,
        azimuth_deg: f32,
        elevation_deg: f32,
        zoom: f32,
        projection: Projection,
        size: [u32; 2],
    ) -> Result<Camera, CameraError> {
        Camera::orbit_in(
            &PatientAxes::LPS,
            bounds,
            azimuth_deg,
            elevation_deg,
            zoom,
            projection,
            size,
        )
    }

    /// A camera orbiting `bounds`, looking at its centre from azimuth `azimuth_deg` (about the
    /// patient's long axis, 0 = from the front, 90 = from the patient's left) and elevation
    /// `elevation_deg` (towards the head, within ±89.9°), the head up; far enough that the box's
    /// bounding sphere fills the view's shorter side at `zoom` 1 (2 shows half as much). A
    /// left-handed grid is shown mirrored back ([`Camera::look_at_in`]), so the patient's right is
    /// on the left of a front view whatever the voxel order.
    pub fn orbit_in(
        axes: &PatientAxes,
        bounds: &Aabb,
        azimuth_deg: f32,
        elevation_deg: f32,
        zoom: f32,
        projection: Projection,
        size: [u32; 2],
    ) -> Result<Camera, CameraError> {
        if !(azimuth_deg.is_finite() && elevation_deg.abs() <= 89.9) {
            return Err(CameraError(format!(
                "azimuth {azimuth_deg}°, elevation {elevation_deg}°: the azimuth must be finite and \
                 the elevation within ±89.9° (straight above or below leaves no up direction)"
            )));
        }
        if !(zoom > 0.0 && zoom.is_finite()) {
            return Err(CameraError(format!(
                "zoom {zoom}: must be a positive number (1 frames the volume)"
            )));
        }
        let center = bounds.center();
        let radius = ((bounds.max - bounds.min).length() * 0.5).max(f32::MIN_POSITIVE.sqrt());
        let (az, el) = (azimuth_deg.to_radians(), elevation_deg.to_radians());
        // Unit vector from the centre to the eye, in LPS components, then in the grid's axes.
        let back = axes.to_world(Vec3::new(
            az.sin() * el.cos(),
            -az.cos() * el.cos(),
            el.sin(),
        ));
        let [w, h] = size;
        let aspect_min = (w.min(h) as f32 / h.max(1) as f32).min(1.0);
        let (eye, projection) = match projection {
            Projection::Perspective { fov_y_deg } => {
                // The sphere fits the shorter side's half-angle.
                let half = ((fov_y_deg.to_radians() * 0.5).tan() * aspect_min).atan();
                let dist = radius / half.sin().max(1e-6) / zoom;
                (center + back * dist, projection)
            }
            Projection::Orthographic { .. } => {
                let height = 2.0 * radius / aspect_min / zoom;
                (
                    center + back * (2.0 * radius + 1.0),
                    Projection::Orthographic { height },
                )
            }
        };
        Camera::look_at_in(axes, eye, center, axes.superior(), projection, size)
    }

    /// [`Camera::look_at`] for a grid whose axes are `axes`: when they are left-handed (e.g. LPI,
    /// slices numbered from the head) the image's right vector is reversed, so the picture shows
    /// the patient rather than its mirror image.
    pub fn look_at_in(
        axes: &PatientAxes,
        eye: Vec3,
        target: Vec3,
        up: Vec3,
        projection: Projection,
        size: [u32; 2],
    ) -> Result<Camera, CameraError> {
        let mut camera = Camera::look_at(eye, target, up, projection, size)?;
        if !axes.right_handed {
            camera.right = -camera.right;
        }
        Ok(camera)
    }

    /// The same view in an image of `size` pixels: the eye, the directions and the vertical
    /// field unchanged (a preview of the frame at a lower resolution, for one).
    pub fn with_size(&self, size: [u32; 2]) -> Result<Camera, CameraError> {
        let [w, h] = size;
        if w == 0 || h == 0 || u64::from(w) * u64::from(h) > MAX_PIXELS {
            return Err(CameraError(format!(
                "image {w}×{h}: width and height must be at least 1 and the image at most \
                 {MAX_PIXELS} pixels (16384×16384)"
            )));
        }
        Ok(Camera { size, ..*self })
    }

    /// The image size, `[width, height]`.
    pub fn size(&self) -> [u32; 2] {
        self.size
    }

    /// The eye (for an orthographic camera, the centre of its image plane).
    pub fn eye(&self) -> Vec3 {
        self.eye
    }

    /// The projection.
    pub fn projection(&self) -> Projection {
        self.projection
    }

    /// The ray through image point `(x, y)` in pixels (`(0, 0)` the top-left corner of the image).
    pub fn ray(&self, x: f32, y: f32) -> Ray {
        let [w, h] = self.size.map(|v| v as f32);
        // Image-plane coordinates in [−aspect, aspect] × [−1, 1], y up.
        let u = (2.0 * x - w) / h;
        let v = (h - 2.0 * y) / h;
        let (sx, sy) = (self.right * (u * self.half_h), self.up * (v * self.half_h));
        match self.projection {
            Projection::Perspective { .. } => Ray {
                origin: self.eye,
                dir: (self.forward + sx + sy).normalize(),
            },
            Projection::Orthographic { .. } => Ray {
                origin: self.eye + sx + sy,
                dir: self.forward,
            },
        }
    }

    /// The camera as plain numbers for a shader that makes the same rays as [`Camera::ray`]:
    /// `[eye, forward, right, up]` (unit vectors after the eye) and half the image height on
    /// the plane at distance 1 (perspective) or in world units (orthographic).
    pub fn frame(&self) -> ([Vec3; 4], f32) {
        ([self.eye, self.forward, self.right, self.up], self.half_h)
    }

    /// The side of one pixel in world units at distance `d` along the view (the same at every
    /// distance for an orthographic camera).
    pub fn pixel_size_at(&self, d: f32) -> f32 {
        let h = self.size[1] as f32;
        match self.projection {
            Projection::Perspective { .. } => 2.0 * self.half_h * d.max(0.0) / h,
            Projection::Orthographic { .. } => 2.0 * self.half_h / h,
        }
    }

    /// Whether any part of the box `[min, max]` can be in the image (conservative: `false` only
    /// when the box's projected corners all lie beyond one side of the image, with a pixel's
    /// margin, or the whole box is behind a perspective camera).
    pub fn may_see(&self, min: Vec3, max: Vec3) -> bool {
        let [w, h] = self.size.map(|v| v as f32);
        let (mut lo, mut hi) = ([f32::INFINITY; 2], [f32::NEG_INFINITY; 2]);
        let mut behind = 0;
        for n in 0..8 {
            let p = Vec3::new(
                if n & 1 == 0 { min.x } else { max.x },
                if n & 2 == 0 { min.y } else { max.y },
                if n & 4 == 0 { min.z } else { max.z },
            );
            match self.project(p) {
                Some((xy, _)) => {
                    for a in 0..2 {
                        lo[a] = lo[a].min(xy[a]);
                        hi[a] = hi[a].max(xy[a]);
                    }
                }
                None => behind += 1,
            }
        }
        if behind == 8 {
            return false;
        }
        if behind > 0 {
            // The box reaches behind the eye: its projection is unbounded.
            return true;
        }
        !(hi[0] < -1.0 || lo[0] > w + 1.0 || hi[1] < -1.0 || lo[1] > h + 1.0)
    }

    /// Where world point `p` lands in the image, in pixels, with its distance along the view; `None`
    /// behind a perspective camera.
    pub fn project(&self, p: Vec3) -> Option<([f32; 2], f32)> {
        let d = p - self.eye;
        let z = d.dot(self.forward);
        let (mut u, mut v) = (d.dot(self.right), d.dot(self.up));
        if let Projection::Perspective { .. } = self.projection {
            if z <= 0.0 {
                return None;
            }
            u /= z;
            v /= z;
        }
        let [w, h] = self.size.map(|v| v as f32);
        let (u, v) = (u / self.half_h, v / self.half_h);
        Some(([(u * h + w) * 0.5, (h - v * h) * 0.5], z))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: Vec3, b: Vec3, eps: f32) -> bool {
        (a - b).length() <= eps
    }

    /// Every orientation's front view shows the head up and the patient's right on the left; a
    /// view from the left shows the front on the left; LPS is the orbit it always was.
    #[test]
    fn orbits_are_anatomical_in_every_orientation() {
        let bounds = Aabb {
            min: Vec3::splat(-10.0),
            max: Vec3::splat(10.0),
        };
        let persp = Projection::Perspective { fov_y_deg: 30.0 };
        let size = [64, 64];
        for code in ["LPS", "RAS", "LPI", "RAI", "ASL", "IRP", "SLA"] {
            let axes = PatientAxes::of(Some(Orientation::parse(code).unwrap()));
            let at = |cam: &Camera, d: Direction| {
                let p = axes.to_world(Vec3::from(
                    Orientation::LPS.toward(d).map(|c| c as f32 * 5.0),
                ));
                cam.project(p).unwrap().0
            };
            let front = Camera::orbit_in(&axes, &bounds, 0.0, 0.0, 1.0, persp, size).unwrap();
            assert!(at(&front, Direction::Superior)[1] < 32.0, "{code}: head up");
            assert!(at(&front, Direction::Inferior)[1] > 32.0, "{code}");
            assert!(
                at(&front, Direction::Right)[0] < 32.0,
                "{code}: right on the left"
            );
            assert!(at(&front, Direction::Left)[0] > 32.0, "{code}");
            assert_eq!(axes.label(front.right), "L", "{code}");
            assert_eq!(axes.label(front.up), "S", "{code}");
            assert_eq!(axes.label(-front.right), "R", "{code}");
            let side = Camera::orbit_in(&axes, &bounds, 90.0, 0.0, 1.0, persp, size).unwrap();
            assert!(
                at(&side, Direction::Anterior)[0] < 32.0,
                "{code}: from the left"
            );
            assert!(at(&side, Direction::Superior)[1] < 32.0, "{code}");
            let oblique = Camera::orbit_in(&axes, &bounds, 45.0, 0.0, 1.0, persp, size).unwrap();
            assert_eq!(axes.label(oblique.right), "LP", "{code}");
        }
        let plain = Camera::orbit(&bounds, 30.0, 20.0, 1.3, persp, size).unwrap();
        let lps = PatientAxes::of(Some(Orientation::LPS));
        assert_eq!(
            Camera::orbit_in(&lps, &bounds, 30.0, 20.0, 1.3, persp, size).unwrap(),
            plain
        );
    }

    #[test]
    fn the_centre_ray_hits_the_target_and_corners_open_the_field_of_view() {
        let (eye, target) = (Vec3::new(1.0, -50.0, 3.0), Vec3::new(1.0, 0.0, 3.0));
        let cam = Camera::look_at(
            eye,
            target,
            Vec3::Z,
            Projection::Perspective { fov_y_deg: 60.0 },
            [640, 480],
        )
        .unwrap();
        let c = cam.ray(320.0, 240.0);
        assert!(close(c.dir, Vec3::Y, 1e-6) && c.origin == eye);
        assert!((c.dir.length() - 1.0).abs() < 1e-6);
        // Top-centre: 30° above the view; right-centre: atan(tan 30° · 4/3) to the right (+x).
        let top = cam.ray(320.0, 0.0);
        assert!((top.dir.angle_between(Vec3::Y).to_degrees() - 30.0).abs() < 1e-4);
        assert!(top.dir.z > 0.0);
        let right = cam.ray(640.0, 240.0);
        let want = ((30f32).to_radians().tan() * 4.0 / 3.0).atan().to_degrees();
        assert!((right.dir.angle_between(Vec3::Y).to_degrees() - want).abs() < 1e-4);
        assert!(right.dir.x > 0.0);
        // project() inverts ray().
        for (x, y) in [(0.5, 0.5), (100.25, 400.75), (639.5, 479.5)] {
            let r = cam.ray(x, y);
            let (px, _) = cam.project(r.at(37.0)).unwrap();
            assert!(
                (px[0] - x).abs() < 1e-3 && (px[1] - y).abs() < 1e-3,
                "{px:?}"
            );
        }
        assert!(cam.project(eye - Vec3::Y).is_none(), "behind the eye");
    }

    #[test]
    fn orthographic_rays_are_parallel_and_span_the_height() {
        let cam = Camera::look_at(
            Vec3::new(0.0, 0.0, 10.0),
            Vec3::ZERO,
            Vec3::Y,
            Projection::Orthographic { height: 8.0 },
            [200, 100],
        )
        .unwrap();
        let (a, b) = (cam.ray(0.0, 0.0), cam.ray(200.0, 100.0));
        assert_eq!(a.dir, -Vec3::Z);
        assert_eq!(b.dir, -Vec3::Z);
        // Top-left corner at (−8, 4), bottom-right at (8, −4): right = forward × up = (−z) × y = +x.
        assert!(
            close(a.origin, Vec3::new(-8.0, 4.0, 10.0), 1e-5),
            "{}",
            a.origin
        );
        assert!(
            close(b.origin, Vec3::new(8.0, -4.0, 10.0), 1e-5),
            "{}",
            b.origin
        );
    }

    #[test]
    fn orbit_frames_the_whole_box_at_any_angle() {
        let grid = Grid::new([512, 512, 1871]).with_spacing([0.7, 0.7, 1.0]);
        let b = Aabb::of_grid(&grid);
        // Computed in f64, then rounded once.
        assert_eq!(
            b.max,
            Vec3::new((511.0 * 0.7f64) as f32, (511.0 * 0.7f64) as f32, 1870.0)
        );
        // The tall phantom and a cube (which a portrait image must fit across its width).
        let cube = Aabb::of_grid(&Grid::new([256, 256, 256]));
        for (b, proj) in [b, cube].into_iter().flat_map(|b| {
            [
                Projection::Perspective { fov_y_deg: 30.0 },
                Projection::Orthographic { height: 1.0 },
            ]
            .map(|p| (b, p))
        }) {
            for (az, el) in [(0.0, 0.0), (90.0, 30.0), (215.0, -60.0), (-45.0, 89.9)] {
                for size in [[512, 512], [800, 300], [300, 800]] {
                    let cam = Camera::orbit(&b, az, el, 1.0, proj, size).unwrap();
                    let c = cam.ray(size[0] as f32 / 2.0, size[1] as f32 / 2.0);
                    let to_center = (b.center() - c.origin).normalize();
                    assert!(close(c.dir, to_center, 1e-4), "looks at the centre");
                    for k in 0..8 {
                        let p = Vec3::new(
                            if k & 1 == 0 { b.min.x } else { b.max.x },
                            if k & 2 == 0 { b.min.y } else { b.max.y },
                            if k & 4 == 0 { b.min.z } else { b.max.z },
                        );
                        let (px, z) = cam.project(p).expect("in front");
                        assert!(z > 0.0);
                        let inside =
                            (0..2).all(|i| px[i] >= -0.01 && px[i] <= size[i] as f32 + 0.01);
                        assert!(
                            inside,
                            "{proj:?} az {az} el {el} {size:?}: corner {p} at {px:?}"
                        );
                    }
                }
            }
        }
        // Azimuth 0 looks from −y (the front); zoom 2 halves the field.
        let b = Aabb::of_grid(&grid);
        let cam = Camera::orbit(
            &b,
            0.0,
            0.0,
            1.0,
            Projection::Perspective { fov_y_deg: 30.0 },
            [256, 256],
        )
        .unwrap();
        assert!(cam.eye().y < b.min.y);
        let z2 = Camera::orbit(
            &b,
            0.0,
            0.0,
            2.0,
            Projection::Perspective { fov_y_deg: 30.0 },
            [256, 256],
        )
        .unwrap();
        assert!((z2.eye() - b.center()).length() < (cam.eye() - b.center()).length() * 0.51);
    }

    #[test]
    fn clipping_is_exact_on_faces_edges_and_inside() {
        let b = Aabb {
            min: Vec3::ZERO,
            max: Vec3::new(4.0, 2.0, 1.0),
        };
        let r = |o: [f32; 3], d: [f32; 3]| Ray {
            origin: Vec3::from(o),
            dir: Vec3::from(d).normalize(),
        };
        assert_eq!(
            b.clip(&r([-1.0, 1.0, 0.5], [1.0, 0.0, 0.0])),
            Some((1.0, 5.0))
        );
        assert_eq!(
            b.clip(&r([5.0, 1.0, 0.5], [-1.0, 0.0, 0.0])),
            Some((1.0, 5.0))
        );
        assert_eq!(
            b.clip(&r([2.0, 1.0, 0.5], [1.0, 0.0, 0.0])),
            Some((0.0, 2.0)),
            "inside"
        );
        assert_eq!(
            b.clip(&r([-1.0, 3.0, 0.5], [1.0, 0.0, 0.0])),
            None,
            "parallel, outside"
        );
        assert_eq!(
            b.clip(&r([-1.0, 2.0, 1.0], [1.0, 0.0, 0.0])),
            Some((1.0, 5.0)),
            "along an edge"
        );
        assert_eq!(
            b.clip(&r([-1.0, 1.0, 0.5], [-1.0, 0.0, 0.0])),
            None,
            "pointing away"
        );
        // Through a corner diagonally: enters and leaves at the same point.
        let (t0, t1) = b.clip(&r([-1.0, -1.0, 0.0], [1.0, 1.0, 0.0])).unwrap();
        assert!((t0 - 2f32.sqrt()).abs() < 1e-6 && (t1 - 3.0 * 2f32.sqrt()).abs() < 1e-5);
        assert_eq!(
            b.clip(&Ray {
                origin: Vec3::NAN,
                dir: Vec3::X
            }),
            None
        );
        // A one-voxel-thick grid is a slab one voxel deep around its layer.
        let flat = Aabb::of_grid(&Grid::new([8, 8, 1]));
        assert_eq!(
            flat.clip(&r([3.0, 3.0, -5.0], [0.0, 0.0, 1.0])),
            Some((4.5, 5.5))
        );
    }

    #[test]
    fn bad_cameras_are_clear_errors() {
        let persp = Projection::Perspective { fov_y_deg: 45.0 };
        let cases = [
            (
                Camera::look_at(Vec3::ONE, Vec3::ONE, Vec3::Z, persp, [8, 8]),
                "coincide",
            ),
            (
                Camera::look_at(Vec3::ZERO, Vec3::Z, Vec3::Z, persp, [8, 8]),
                "along the view",
            ),
            (
                Camera::look_at(Vec3::ZERO, Vec3::X, Vec3::Z, persp, [0, 8]),
                "at least 1",
            ),
            (
                Camera::look_at(Vec3::ZERO, Vec3::X, Vec3::Z, persp, [65536, 65536]),
                "16384",
            ),
            (
                Camera::look_at(
                    Vec3::ZERO,
                    Vec3::X,
                    Vec3::Z,
                    Projection::Perspective { fov_y_deg: 180.0 },
                    [8, 8],
                ),
                "between 0 and 180",
            ),
            (
                Camera::look_at(
                    Vec3::ZERO,
                    Vec3::X,
                    Vec3::Z,
                    Projection::Orthographic { height: -1.0 },
                    [8, 8],
                ),
                "positive",
            ),
            (
                Camera::look_at(Vec3::NAN, Vec3::X, Vec3::Z, persp, [8, 8]),
                "finite",
            ),
        ];
        for (c, needle) in cases {
            let e = c.unwrap_err().to_string();
            assert!(e.starts_with("camera: ") && e.contains(needle), "{e}");
        }
        let b = Aabb::of_grid(&Grid::new([4, 4, 4]));
        assert!(Camera::orbit(&b, 0.0, 90.0, 1.0, persp, [8, 8]).is_err());
        assert!(Camera::orbit(&b, 0.0, 0.0, 0.0, persp, [8, 8]).is_err());
        assert!(Camera::orbit(&b, f32::NAN, 0.0, 1.0, persp, [8, 8]).is_err());
    }
}
