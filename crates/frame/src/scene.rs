//! A scene file: everything a frame needs besides the store, as JSON, so a view can be saved,
//! shared and re-rendered (`brickvol render --scene view.json`; flags given on the command line
//! override its keys). Every key is optional; what is missing takes the renderer's default.
//!
//! ```json
//! {
//!   "size": [800, 600],
//!   "camera": {"azimuth": 30, "elevation": 15, "zoom": 1.2, "fov": 30},
//!   "mode": "dvr",
//!   "preset": "ct-bone",
//!   "step": 0.5, "ert": 0.002, "tolerance": 1, "level": 0,
//!   "background": [0, 0, 0], "shading": true
//! }
//! ```
//!
//! The camera is either an orbit around the volume (`azimuth`, `elevation`, `zoom`) or explicit
//! `eye`, `target` and `up` in world units; `fov` (degrees) for perspective or `ortho: true`.
//! The transfer function is a `preset`, or `tf`: inline `{"points": [[v, r, g, b, a], ...]}`.

use brickvol_store::Store;
use serde::{Deserialize, Serialize};

use crate::limits::{finite, num, within};
use crate::{
    Aabb, Camera, CameraError, Mode, PatientAxes, Projection, RenderOptions, Shading, TfError,
    TransferFunction, TransferFunction2D,
};

/// The camera of a scene.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneCamera {
    /// Degrees about the patient's long axis (0 = from the front, 90 = from the patient's left;
    /// for a store of unknown orientation, about z from −y).
    pub azimuth: Option<f32>,
    /// Degrees towards the head (unknown orientation: above the xy plane).
    pub elevation: Option<f32>,
    /// 1 frames the volume.
    pub zoom: Option<f32>,
    /// Vertical field of view in degrees (perspective).
    pub fov: Option<f32>,
    /// Orthographic projection.
    pub ortho: Option<bool>,
    /// An explicit eye in world units (with `target`; overrides the orbit).
    pub eye: Option<[f32; 3]>,
    /// What the explicit camera looks at.
    pub target: Option<[f32; 3]>,
    /// The explicit camera's up direction in world units (default: towards the head, +z for a
    /// store of unknown orientation).
    pub up: Option<[f32; 3]>,
}

/// A frame's settings (see the module documentation).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scene {
    /// `[width, height]` in pixels.
    pub size: Option<[u32; 2]>,
    /// The camera.
    pub camera: Option<SceneCamera>,
    /// `dvr`, `mip`, `minip`, `avg` or `iso`.
    pub mode: Option<Mode>,
    /// The isovalue of `iso`.
    pub iso: Option<f32>,
    /// A transfer function preset.
    pub preset: Option<String>,
    /// An inline transfer function (`{"points": [...]}`), instead of `preset`.
    pub tf: Option<serde_json::Value>,
    /// An inline 2D transfer function (`{"kind": "2d", "widgets": [...]}`) for DVR.
    pub tf2d: Option<serde_json::Value>,
    /// A 2D transfer function preset.
    pub preset_2d: Option<String>,
    /// Ray step in level-0 voxels.
    pub step: Option<f32>,
    /// Early ray termination ε.
    pub ert: Option<f32>,
    /// Level-of-detail tolerance in pixels.
    pub tolerance: Option<f32>,
    /// The finest level drawn.
    pub level: Option<usize>,
    /// Straight RGB behind the volume.
    pub background: Option<[f32; 3]>,
    /// Blinn–Phong shading on or off.
    pub shading: Option<bool>,
    /// Empty-space skipping on or off.
    pub ess: Option<bool>,
    /// Pre-integrated classification on or off.
    pub preintegrated: Option<bool>,
}

/// What is wrong with a scene: its file, a value in it, or what it asks of the store.
#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    /// The file is not a scene.
    #[error("scene {source_name}: {reason}")]
    Parse {
        /// The file (or what stands for it).
        source_name: String,
        /// Why, and what a scene holds.
        reason: String,
    },
    /// A value is out of range: the message names it (as its caller named it), says the limit
    /// and what to give.
    #[error("{0}")]
    Invalid(String),
    /// A transfer function of the scene is wrong.
    #[error("{context}")]
    Tf {
        /// Which one, and what to do.
        context: String,
        /// What is wrong with it.
        #[source]
        source: TfError,
    },
    /// The camera it asks for does not exist.
    #[error(transparent)]
    Camera(#[from] CameraError),
}

/// A scene resolved against a store: everything a renderer needs to draw it.
#[derive(Clone, Debug, PartialEq)]
pub struct Resolved {
    /// The camera (its size is the frame's).
    pub camera: Camera,
    /// The 1D transfer function (DVR without a 2D one, and the projections' and isosurfaces'
    /// colours).
    pub tf: TransferFunction,
    /// How to render.
    pub options: RenderOptions,
}

/// The frame size when a scene names none.
pub const DEFAULT_SIZE: [u32; 2] = [512, 512];

impl Scene {
    /// Parses a scene; `source_name` names it in errors.
    pub fn from_json(text: &str, source_name: &str) -> Result<Scene, SceneError> {
        serde_json::from_str(text).map_err(|e| SceneError::Parse {
            source_name: source_name.into(),
            reason: format!(
                "{e} (a JSON object with the keys size, camera, mode, iso, preset, tf, tf2d, preset_2d, \
                 step, ert, tolerance, level, background, shading, ess, preintegrated; see `brickvol render --help`)"
            ),
        })
    }

    /// The scene as pretty JSON.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_default()
    }

    /// The scene resolved against `store`, its keys named as the scene's (`the scene's "step"`).
    pub fn resolve(&self, store: &Store) -> Result<Resolved, SceneError> {
        self.resolve_named(store, &|key| format!("the scene's \"{key}\""))
    }

    /// The scene resolved against `store`: every number checked before any work (the image
    /// memory, the ray step and the samples it asks for, ε, tolerance, the camera), the
    /// transfer functions built (a `tf` or a `preset` over the store's value range, `grey` when
    /// neither is given; a `tf2d` or a `preset_2d`), the camera made (explicit `eye` or an orbit)
    /// and the options filled with the renderer's defaults. `name(key)` says where a key came
    /// from in messages (a caller that took `step` from `--step` answers `--step`; for `tf` and
    /// `tf2d`, a file's name).
    pub fn resolve_named(
        &self,
        store: &Store,
        name: &dyn Fn(&str) -> String,
    ) -> Result<Resolved, SceneError> {
        let bad = SceneError::Invalid;
        let mode = self.mode.unwrap_or_default();
        let iso = match (mode, self.iso) {
            (Mode::Iso, None) => {
                return Err(bad(format!(
                    "{} iso needs the isovalue: add it (--iso V, or \"iso\" in the scene; in data \
                     units)",
                    name("mode")
                )));
            }
            (Mode::Iso, Some(v)) => {
                finite(&name("iso"), v, "a finite isovalue in data units").map_err(bad)?;
                v
            }
            (_, Some(_)) => {
                return Err(bad(format!(
                    "{} is the isovalue of mode iso; add --mode iso (\"mode\": \"iso\")",
                    name("iso")
                )));
            }
            (_, None) => 0.0,
        };
        let level = self.level.unwrap_or(0);
        if level >= store.level_count() {
            return Err(bad(format!(
                "{} {level}: level {level} does not exist; {} has levels 0..={}",
                name("level"),
                store.path().display(),
                store.level_count() - 1
            )));
        }
        self.check_numbers(store, name)?;
        let range = store.manifest().value_range.unwrap_or([0.0, 1.0]);
        let range = [range[0] as f32, range[1] as f32];
        let tf = match &self.tf {
            Some(v) => TransferFunction::from_json(&v.to_string(), &name("tf")).map_err(|e| {
                SceneError::Tf {
                    context: format!("{}: not a transfer function", name("tf")),
                    source: e,
                }
            })?,
            None => {
                let preset = self.preset.as_deref().unwrap_or("grey");
                TransferFunction::preset(preset, range).map_err(|e| SceneError::Tf {
                    context: format!(
                        "{}: pick one of ct-bone, ct-soft, mri, grey, or give a transfer function",
                        name("preset")
                    ),
                    source: e,
                })?
            }
        };
        let tf2d = match (&self.tf2d, &self.preset_2d) {
            (Some(v), _) => Some(
                TransferFunction2D::from_json(&v.to_string(), &name("tf2d")).map_err(|e| {
                    SceneError::Tf {
                        context: format!("{}: not a 2D transfer function", name("tf2d")),
                        source: e,
                    }
                })?,
            ),
            (None, Some(p)) => Some(TransferFunction2D::preset(p).map_err(|e| SceneError::Tf {
                context: format!(
                    "{}: pick one of ct-bone-surface, ct-skin-bone",
                    name("preset_2d")
                ),
                source: e,
            })?),
            (None, None) => None,
        };
        let camera = self.camera(store)?;
        let options = RenderOptions {
            mode,
            iso,
            tolerance: self.tolerance.unwrap_or(1.0),
            level,
            step: self.step.unwrap_or(0.5),
            ert: self.ert.unwrap_or(0.002),
            ess: self.ess.unwrap_or(true),
            background: self.background.unwrap_or([0.0; 3]),
            tf2d,
            preintegrated: self.preintegrated.unwrap_or(false),
            shading: self.shading.unwrap_or(true).then(Shading::default),
            damaged_as_missing: false,
        };
        Ok(Resolved {
            camera,
            tf,
            options,
        })
    }

    /// The scene's camera over `store`'s volume: an explicit `eye` (looking at `target`, the
    /// volume's centre by default, `up` towards the patient's head by default) or an orbit
    /// (azimuth, elevation, zoom; anatomical, [`Camera::orbit_in`]), perspective with `fov` (30° by
    /// default) or orthographic. Both follow the store's orientation ([`PatientAxes`]).
    pub fn camera(&self, store: &Store) -> Result<Camera, SceneError> {
        let [w, h] = self.size.unwrap_or(DEFAULT_SIZE);
        let c = self.camera.clone().unwrap_or_default();
        let projection = if c.ortho.unwrap_or(false) {
            Projection::Orthographic { height: 1.0 }
        } else {
            Projection::Perspective {
                fov_y_deg: c.fov.unwrap_or(30.0),
            }
        };
        let bounds = Aabb::of_grid(store.layout().grid());
        let axes = PatientAxes::of(store.orientation());
        Ok(match (c.eye, c.target) {
            (Some(eye), target) => {
                let projection = match projection {
                    // An explicit orthographic camera shows the volume's bounding sphere.
                    Projection::Orthographic { .. } => Projection::Orthographic {
                        height: (bounds.max - bounds.min).length() / c.zoom.unwrap_or(1.0),
                    },
                    p => p,
                };
                Camera::look_at_in(
                    &axes,
                    eye.into(),
                    target.map_or(bounds.center(), Into::into),
                    c.up.map_or(axes.superior(), Into::into),
                    projection,
                    [w, h],
                )?
            }
            (None, Some(_)) => {
                return Err(SceneError::Invalid(
                    "the scene's camera has a target but no eye: add \"eye\" (world units), \
                     or drop \"target\" to orbit the volume"
                        .into(),
                ));
            }
            (None, None) => Camera::orbit_in(
                &axes,
                &bounds,
                c.azimuth.unwrap_or(0.0),
                c.elevation.unwrap_or(0.0),
                c.zoom.unwrap_or(1.0),
                projection,
                [w, h],
            )?,
        })
    }

    /// Every number of the scene, named by `name`, before any work: the image memory, the ray
    /// step and the samples it asks for, ε, tolerance, background, camera.
    fn check_numbers(
        &self,
        store: &Store,
        name: &dyn Fn(&str) -> String,
    ) -> Result<(), SceneError> {
        let bad = SceneError::Invalid;
        let [w, h] = self.size.unwrap_or(DEFAULT_SIZE);
        crate::limits::image(&name("size"), [w, h]).map_err(bad)?;
        let dims = store.layout().grid().dims.map(|d| d as f64);
        let diagonal = (dims[0] * dims[0] + dims[1] * dims[1] + dims[2] * dims[2]).sqrt();
        crate::limits::step(
            &name("step"),
            self.step.unwrap_or(0.5),
            u64::from(w) * u64::from(h),
            diagonal,
        )
        .map_err(bad)?;
        if let Some(e) = self.ert
            && !(0.0..1.0).contains(&e)
        {
            return Err(bad(format!(
                "{} {}: give an early-termination ε in [0, 1) (0 turns it off)",
                name("ert"),
                num(e)
            )));
        }
        if let Some(t) = self.tolerance {
            within(
                &name("tolerance"),
                t,
                0.0,
                1e6,
                "a level-of-detail tolerance in pixels (0: every brick at --level)",
            )
            .map_err(bad)?;
        }
        if let Some(b) = self.background {
            for c in b {
                within(&name("background"), c, 0.0, 1.0, "RGB channels").map_err(bad)?;
            }
        }
        let c = self.camera.clone().unwrap_or_default();
        if let Some(z) = c.zoom {
            within(
                &name("camera.zoom"),
                z,
                1e-4,
                1e4,
                "a zoom factor (1 frames the whole volume, 2 shows half as much)",
            )
            .map_err(bad)?;
        }
        if let Some(f) = c.fov {
            within(
                &name("camera.fov"),
                f,
                0.01,
                179.0,
                "a vertical field of view in degrees",
            )
            .map_err(bad)?;
        }
        if let Some(a) = c.azimuth {
            finite(&name("camera.azimuth"), a, "an azimuth in degrees").map_err(bad)?;
        }
        if let Some(e) = c.elevation {
            within(
                &name("camera.elevation"),
                e,
                -89.9,
                89.9,
                "an elevation in degrees (straight above or below leaves no up direction)",
            )
            .map_err(bad)?;
        }
        for key in ["camera.eye", "camera.target", "camera.up"] {
            let v = match key {
                "camera.eye" => c.eye,
                "camera.target" => c.target,
                _ => c.up,
            };
            if let Some(v) = v
                && v.iter().any(|x| !x.is_finite())
            {
                return Err(bad(format!(
                    "{} {v:?}: give three finite numbers (world units)",
                    name(key)
                )));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scenes_round_trip_and_unknown_keys_are_errors() {
        let s = Scene::from_json(
            r#"{"size": [64, 48], "camera": {"azimuth": 30, "eye": [1, 2, 3], "target": [0, 0, 0]},
                "mode": "iso", "iso": 300, "tf": {"points": [[0, 1, 1, 1, 0.5]]}, "shading": false}"#,
            "v.json",
        )
        .unwrap();
        assert_eq!(s.size, Some([64, 48]));
        assert_eq!(s.camera.as_ref().unwrap().eye, Some([1.0, 2.0, 3.0]));
        assert_eq!(Scene::from_json(&s.to_json(), "again").unwrap(), s);
        let e = Scene::from_json(r#"{"sise": [1, 2]}"#, "v.json").unwrap_err();
        assert!(
            e.to_string().contains("v.json") && e.to_string().contains("sise"),
            "{e}"
        );
        let e = Scene::from_json(r#"{"camera": {"zoom": "far"}}"#, "v.json").unwrap_err();
        assert!(
            e.to_string().contains("zoom") || e.to_string().contains("f32"),
            "{e}"
        );
    }
}
