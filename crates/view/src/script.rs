//! Scripted sessions (`brickvol view --script session.json`): input events and UI actions
//! replayed into the viewer frame by frame, screenshots and scenes saved at marked points, for
//! tests and demos. The same [`Player`] drives an offscreen viewer and a window.
//!
//! ```json
//! {"size": [960, 640], "steps": [
//!   {"wait": "complete"},
//!   {"screenshot": "start.png"},
//!   {"drag": {"from": [300, 300], "to": [420, 300]}},
//!   {"scroll": {"at": [300, 300], "delta": 120}},
//!   {"key": "R"},
//!   {"action": {"preset": "ct-soft"}},
//!   {"wait": "complete"},
//!   {"frame_shot": "volume.png"},
//!   {"save_scene": "view.json"}
//! ]}
//! ```
//!
//! Positions are in points from the window's top left. `drag` moves the pointer in `steps`
//! (default 8) frames with `button` (`primary`, `secondary`, `middle`) held; `wait` runs frames
//! until the full-resolution frame of the view is complete (`"complete"`) or for `frames`
//! frames (`{"frames": 5}`), failing after `timeout_s` (120 s by default); `screenshot` writes
//! the whole window, `frame_shot` the volume frame alone (at its own resolution, as `render`
//! writes it), `save_scene` the scene `render --scene` redraws.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use serde::Deserialize;

use crate::app::{Action, Viewer};

/// A session file.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Script {
    /// The window's size in points (default the viewer's).
    pub size: Option<[u32; 2]>,
    /// What happens, in order.
    pub steps: Vec<Step>,
}

/// One step of a session.
#[derive(Clone, Debug, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum Step {
    /// Run frames until something holds.
    Wait(Until),
    /// A pointer drag.
    Drag(Drag),
    /// A wheel turn.
    Scroll {
        /// Where the pointer is.
        at: [f32; 2],
        /// Points scrolled (positive: zoom in).
        delta: f32,
    },
    /// A key press by egui's name (`R`, `H`, `ArrowLeft`, `Plus`, …).
    Key(String),
    /// A UI action by name.
    Action(Action),
    /// Writes the whole window as a PNG.
    Screenshot(PathBuf),
    /// Writes the volume frame alone as a PNG (the last frame drawn).
    FrameShot(PathBuf),
    /// Writes the view's scene as JSON.
    SaveScene(PathBuf),
}

/// What a `wait` waits for.
#[derive(Clone, Debug, Deserialize)]
#[serde(untagged)]
pub enum Until {
    /// `"complete"`: the full-resolution frame of the view is complete.
    Named(UntilName),
    /// A number of frames, or completion with a timeout.
    Frames {
        /// Frames to run.
        frames: Option<u32>,
        /// Seconds before a `complete` wait fails.
        timeout_s: Option<f64>,
        /// Wait for completion.
        complete: Option<bool>,
    },
}

/// The named waits.
#[derive(Clone, Copy, Debug, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum UntilName {
    /// The full-resolution frame of the view is complete.
    Complete,
}

/// A pointer drag.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Drag {
    /// Where it starts (points).
    pub from: [f32; 2],
    /// Where it ends.
    pub to: [f32; 2],
    /// `primary` (default), `secondary` or `middle`.
    pub button: Option<String>,
    /// Frames it takes (default 8).
    pub steps: Option<u32>,
}

/// What a step writes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OutputKind {
    /// A PNG of the window.
    Screenshot,
    /// A PNG of the volume frame.
    FrameShot,
    /// A scene JSON.
    Scene,
}

impl Script {
    /// Parses a session; `source_name` names it in errors.
    pub fn from_json(text: &str, source_name: &str) -> Result<Script, String> {
        let s: Script = serde_json::from_str(text).map_err(|e| {
            format!(
                "{source_name}: not a viewer session ({e}); expected {{\"steps\": [{{\"wait\": \
                 \"complete\"}}, {{\"screenshot\": \"a.png\"}}, …]}}"
            )
        })?;
        for (i, step) in s.steps.iter().enumerate() {
            if let Step::Drag(d) = step {
                button(d.button.as_deref()).map_err(|e| format!("{source_name}: step {i}: {e}"))?;
                if d.steps == Some(0) {
                    return Err(format!(
                        "{source_name}: step {i}: a drag takes at least 1 step"
                    ));
                }
            }
            if let Step::Key(k) = step
                && egui::Key::from_name(k).is_none()
            {
                return Err(format!(
                    "{source_name}: step {i}: key {k:?} is not a key name (R, H, ArrowLeft, Plus, …)"
                ));
            }
            let finite = |v: &[f32]| v.iter().all(|x| x.is_finite());
            let ok = match step {
                Step::Drag(d) => finite(&d.from) && finite(&d.to),
                Step::Scroll { at, delta } => finite(at) && delta.is_finite(),
                _ => true,
            };
            if !ok {
                return Err(format!(
                    "{source_name}: step {i}: positions must be finite numbers"
                ));
            }
        }
        if let Some([w, h]) = s.size
            && !((16..=16384).contains(&w) && (16..=16384).contains(&h))
        {
            return Err(format!(
                "{source_name}: size {w}x{h}: give each side within 16..=16384 points"
            ));
        }
        Ok(s)
    }

    /// The files the session writes, in order (so a caller checks every path before it starts).
    pub fn outputs(&self) -> Vec<(PathBuf, OutputKind)> {
        self.steps
            .iter()
            .filter_map(|s| match s {
                Step::Screenshot(p) => Some((p.clone(), OutputKind::Screenshot)),
                Step::FrameShot(p) => Some((p.clone(), OutputKind::FrameShot)),
                Step::SaveScene(p) => Some((p.clone(), OutputKind::Scene)),
                _ => None,
            })
            .collect()
    }
}

fn button(name: Option<&str>) -> Result<egui::PointerButton, String> {
    Ok(match name.unwrap_or("primary") {
        "primary" => egui::PointerButton::Primary,
        "secondary" => egui::PointerButton::Secondary,
        "middle" => egui::PointerButton::Middle,
        b => return Err(format!("button {b:?}: give primary, secondary or middle")),
    })
}

/// What the host does after a frame.
pub enum After {
    /// Nothing: run the next frame.
    Continue,
    /// Write output `index` of [`Script::outputs`]: a PNG of the window (the host reads back
    /// what it painted) or the given bytes.
    Write {
        /// Which output.
        index: usize,
        /// The bytes, or None for a screenshot of the window.
        bytes: Option<Vec<u8>>,
    },
    /// The session is over.
    Done,
}

/// Replays a [`Script`] one frame at a time: [`Player::events`] before a frame gives its input,
/// [`Player::after`] after it says what to write.
pub struct Player {
    script: Script,
    at: usize,
    sub: u32,
    output: usize,
    wait_started: Option<Instant>,
}

impl Player {
    /// A player at the start of `script`.
    pub fn new(script: Script) -> Player {
        Player {
            script,
            at: 0,
            sub: 0,
            output: 0,
            wait_started: None,
        }
    }

    /// Whether the step after the next frame writes a screenshot (the host then paints that
    /// frame into a [`crate::Target`] too).
    pub fn screenshot_next(&self) -> bool {
        matches!(self.script.steps.get(self.at), Some(Step::Screenshot(_)))
    }

    /// The input events of the next frame.
    pub fn events(&mut self) -> Vec<egui::Event> {
        let Some(step) = self.script.steps.get(self.at) else {
            return Vec::new();
        };
        let pos = |p: [f32; 2]| egui::pos2(p[0], p[1]);
        match step {
            Step::Drag(d) => {
                let n = d.steps.unwrap_or(8);
                let b = button(d.button.as_deref()).unwrap_or(egui::PointerButton::Primary);
                let (a, z) = (pos(d.from), pos(d.to));
                let press = |pressed, at| egui::Event::PointerButton {
                    pos: at,
                    button: b,
                    pressed,
                    modifiers: Default::default(),
                };
                // Frame 0 presses, frames 1..=n move, frame n+1 releases.
                if self.sub == 0 {
                    vec![egui::Event::PointerMoved(a), press(true, a)]
                } else if self.sub <= n {
                    vec![egui::Event::PointerMoved(
                        a + (z - a) * (self.sub as f32 / n as f32),
                    )]
                } else {
                    vec![press(false, z)]
                }
            }
            Step::Scroll { at, delta } if self.sub == 0 => vec![
                egui::Event::PointerMoved(pos(*at)),
                egui::Event::MouseWheel {
                    unit: egui::MouseWheelUnit::Point,
                    delta: egui::vec2(0.0, *delta),
                    phase: egui::TouchPhase::Move,
                    source: egui::MouseWheelSource::Wheel,
                    modifiers: Default::default(),
                },
            ],
            Step::Key(k) if self.sub == 0 => {
                let key = egui::Key::from_name(k).unwrap_or(egui::Key::R);
                [true, false]
                    .map(|pressed| egui::Event::Key {
                        key,
                        physical_key: None,
                        pressed,
                        repeat: false,
                        modifiers: Default::default(),
                    })
                    .to_vec()
            }
            _ => Vec::new(),
        }
    }

    /// After a frame: applies actions, checks waits, says what to write. `painted_shot`: the
    /// host can read back the frame just painted (offscreen always; a window only for a frame
    /// it painted into a [`crate::Target`] as well, which it does when
    /// [`Player::screenshot_next`] said so); otherwise a screenshot waits for the next frame.
    pub fn after(&mut self, viewer: &mut Viewer, painted_shot: bool) -> Result<After, String> {
        loop {
            let Some(step) = self.script.steps.get(self.at).cloned() else {
                return Ok(After::Done);
            };
            let i = self.at;
            let fail = |e: String| format!("session step {i}: {e}");
            match step {
                Step::Drag(d) => {
                    if self.sub > d.steps.unwrap_or(8) {
                        self.next();
                    } else {
                        self.sub += 1;
                    }
                    return Ok(After::Continue);
                }
                Step::Scroll { .. } | Step::Key(_) => {
                    self.next();
                    return Ok(After::Continue);
                }
                Step::Action(a) => {
                    viewer.act(&a).map_err(fail)?;
                    self.next();
                    // Let the viewer see the change in a frame.
                    return Ok(After::Continue);
                }
                Step::Wait(u) => {
                    let started = *self.wait_started.get_or_insert_with(Instant::now);
                    let (frames, complete, timeout) = match u {
                        Until::Named(UntilName::Complete) => (None, true, 120.0),
                        Until::Frames {
                            frames,
                            timeout_s,
                            complete,
                        } => (
                            frames,
                            complete.unwrap_or(frames.is_none()),
                            timeout_s.unwrap_or(120.0),
                        ),
                    };
                    if let Some(e) = viewer.error() {
                        return Err(fail(format!("the frame failed: {e}")));
                    }
                    let frames_done = frames.is_none_or(|n| self.sub + 1 >= n);
                    let complete_done = !complete || viewer.settled().is_some();
                    if frames_done && complete_done {
                        self.next();
                        // An input step injects its first events before the next frame.
                        if matches!(
                            self.script.steps.get(self.at),
                            Some(Step::Drag(_) | Step::Scroll { .. } | Step::Key(_))
                        ) {
                            return Ok(After::Continue);
                        }
                        continue;
                    }
                    if started.elapsed() > Duration::from_secs_f64(timeout) {
                        return Err(fail(format!(
                            "the view was not complete after {timeout} s (a store too large for \
                             the cache, or a stalled renderer); raise timeout_s"
                        )));
                    }
                    self.sub += 1;
                    return Ok(After::Continue);
                }
                Step::Screenshot(_) if !painted_shot => return Ok(After::Continue),
                Step::Screenshot(_) => {
                    let index = self.take_output();
                    return Ok(After::Write { index, bytes: None });
                }
                Step::FrameShot(p) => {
                    let index = self.take_output();
                    let Some(f) = viewer.last_frame() else {
                        return Err(fail(format!(
                            "{}: no frame drawn yet (add a wait before it)",
                            p.display()
                        )));
                    };
                    return Ok(After::Write {
                        index,
                        bytes: Some(png(&f.image).map_err(fail)?),
                    });
                }
                Step::SaveScene(_) => {
                    let index = self.take_output();
                    let json = viewer.scene().to_json() + "\n";
                    return Ok(After::Write {
                        index,
                        bytes: Some(json.into_bytes()),
                    });
                }
            }
        }
    }

    fn take_output(&mut self) -> usize {
        let i = self.output;
        self.output += 1;
        self.next();
        i
    }

    fn next(&mut self) {
        self.at += 1;
        self.sub = 0;
        self.wait_started = None;
    }
}

/// A frame as an 8-bit RGB PNG, as `render` writes it.
pub fn png(image: &brickvol_frame::Image) -> Result<Vec<u8>, String> {
    let mut out = std::io::Cursor::new(Vec::new());
    image::write_buffer_with_format(
        &mut out,
        &image.to_rgb8(),
        image.width,
        image.height,
        image::ExtendedColorType::Rgb8,
        image::ImageFormat::Png,
    )
    .map_err(|e| format!("cannot encode the frame as PNG: {e}"))?;
    Ok(out.into_inner())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sessions_parse_and_bad_ones_say_what_is_wrong() {
        let s = Script::from_json(
            r#"{"size": [640, 480], "steps": [{"wait": "complete"}, {"screenshot": "a.png"},
                {"drag": {"from": [1, 2], "to": [3, 4], "button": "secondary"}},
                {"wait": {"frames": 3}}, {"action": {"preset": "ct-bone"}},
                {"action": {"move_point": {"index": 0, "value": 1, "opacity": 0.5}}},
                {"frame_shot": "f.png"}, {"save_scene": "v.json"}, {"key": "ArrowLeft"},
                {"scroll": {"at": [5, 5], "delta": -40}}]}"#,
            "s.json",
        )
        .unwrap();
        let outs: Vec<_> = s
            .outputs()
            .into_iter()
            .map(|(p, k)| (p.display().to_string(), k))
            .collect();
        assert_eq!(
            outs,
            [
                ("a.png".into(), OutputKind::Screenshot),
                ("f.png".into(), OutputKind::FrameShot),
                ("v.json".into(), OutputKind::Scene)
            ]
        );
        for (text, hint) in [
            (r#"{"steps": [{"jump": 1}]}"#, "not a viewer session"),
            (r#"{"stepz": []}"#, "not a viewer session"),
            (r#"{"steps": [{"key": "Hyper"}]}"#, "not a key name"),
            (
                r#"{"steps": [{"drag": {"from": [0, 0], "to": [1, 1], "button": "left"}}]}"#,
                "primary",
            ),
            (
                r#"{"steps": [{"drag": {"from": [0, 0], "to": [1, 1], "steps": 0}}]}"#,
                "at least 1",
            ),
            (r#"{"size": [8, 8], "steps": []}"#, "16..=16384"),
            (r#"{"steps": [{"action": {"mode": "xray"}}]}"#, "mode"),
        ] {
            let e = Script::from_json(text, "s.json").unwrap_err();
            assert!(e.contains("s.json") && e.contains(hint), "{text}: {e}");
        }
    }
}
