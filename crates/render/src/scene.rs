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

use serde::{Deserialize, Serialize};

/// The camera of a scene.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneCamera {
    /// Degrees about the volume's z axis (0 = from −y).
    pub azimuth: Option<f32>,
    /// Degrees above the xy plane.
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
    /// The explicit camera's up direction (default +z).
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
    pub mode: Option<String>,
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

/// What is wrong with a scene file.
#[derive(Debug, thiserror::Error)]
#[error("scene {source_name}: {reason}")]
pub struct SceneError {
    source_name: String,
    reason: String,
}

impl Scene {
    /// Parses a scene; `source_name` names it in errors.
    pub fn from_json(text: &str, source_name: &str) -> Result<Scene, SceneError> {
        serde_json::from_str(text).map_err(|e| SceneError {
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
