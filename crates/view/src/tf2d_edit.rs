//! The 2D transfer function editor: box and triangle widgets (Kniss, Kindlmann & Hansen 2002)
//! over the store's value × gradient-magnitude histogram.
//!
//! The histogram is counted on a background thread at the finest level of at most
//! [`HISTOGRAM_VOXELS`] voxels (its bricks decoded through the store's cache, never on the UI
//! thread) and shown with log counts. Widgets are drawn over it in the function's own units
//! (value across, gradient magnitude up): drag a widget to move it, drag a box's top-right or
//! bottom-left corner or a triangle's top-right corner to reshape it; the selected widget's
//! colour and opacity are in the controls. Every edit is the whole new function, handed back to
//! the viewer as [`crate::Action::Tf2d`].

use std::sync::{Arc, OnceLock};

#[cfg(test)]
use brickvol_frame::TransferFunction2D;
use brickvol_frame::{BoxWidget, TriangleWidget, Widget};
use brickvol_render::{coarse_level, histogram_2d};
use brickvol_store::Store;

/// The most voxels the editor's histogram counts (the level used is the finest under it).
pub const HISTOGRAM_VOXELS: u64 = 1 << 22;
/// Bins along value and gradient.
const BINS: [usize; 2] = [160, 80];

/// The histogram as the editor shows it.
pub struct Shown2D {
    /// Log counts in [0, 1], gradient rows from the bottom (row 0 = gradient 0).
    pub log: Vec<f32>,
    /// Bins along value and gradient.
    pub bins: [usize; 2],
    /// The value axis.
    pub value: [f32; 2],
    /// The gradient axis (from 0).
    pub gradient_max: f32,
    /// The level counted.
    pub level: usize,
}

/// The histogram, counted in the background once asked for.
#[derive(Default)]
pub struct Histogram2DTask {
    result: Arc<OnceLock<Result<Shown2D, String>>>,
    started: bool,
}

impl Histogram2DTask {
    /// Starts counting (once); `wake` repaints the UI when it is done.
    pub fn start(&mut self, store: &Arc<Store>, wake: Arc<dyn Fn() + Send + Sync>) {
        if self.started {
            return;
        }
        self.started = true;
        let (store, result) = (store.clone(), self.result.clone());
        let spawned = std::thread::Builder::new()
            .name("brickvol-view-histogram".into())
            .spawn(move || {
                let level = coarse_level(&store, HISTOGRAM_VOXELS);
                let h = histogram_2d(&store, level, BINS[0], BINS[1])
                    .map(|h| {
                        let max = (h.max_count() as f32 + 1.0).ln().max(f32::MIN_POSITIVE);
                        Shown2D {
                            log: h
                                .counts
                                .iter()
                                .map(|&c| (c as f32 + 1.0).ln() / max)
                                .collect(),
                            bins: h.bins,
                            value: [h.value_range[0] as f32, h.value_range[1] as f32],
                            gradient_max: h.gradient_range[1] as f32,
                            level: h.level,
                        }
                    })
                    .map_err(|e| e.to_string());
                let _ = result.set(h);
                wake();
            });
        if let Err(e) = spawned {
            let _ = self
                .result
                .set(Err(format!("cannot start the histogram thread: {e}")));
        }
    }

    /// The histogram once counted.
    pub fn get(&self) -> Option<&Result<Shown2D, String>> {
        self.result.get()
    }
}

/// What a drag on the editor holds.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Grip {
    /// The widget's body: moves it.
    Body,
    /// A box's high corner (value hi, gradient hi), or a triangle's top-right corner (width,
    /// gradient hi).
    High,
    /// A box's low corner (value lo, gradient lo).
    Low,
}

/// The editor's own state between frames.
#[derive(Default)]
pub struct Editor2D {
    /// The selected widget.
    pub selected: Option<usize>,
    /// The widget held: its index, the grip, the widget as it was and where the press was.
    grip: Option<(usize, Grip, Widget, egui::Pos2)>,
    /// The texture of the histogram.
    texture: Option<egui::TextureHandle>,
    /// The plot's axes as last drawn.
    axes: Option<Axes>,
}

/// Plot coordinates: value across `[v0, v1]`, gradient up `[0, gmax]`, into `rect`.
#[derive(Clone, Copy)]
struct Axes {
    rect: egui::Rect,
    v: [f32; 2],
    gmax: f32,
}

impl Axes {
    fn screen(&self, v: f32, g: f32) -> egui::Pos2 {
        let x = (v - self.v[0]) / (self.v[1] - self.v[0]).max(f32::MIN_POSITIVE);
        let y = (g / self.gmax.max(f32::MIN_POSITIVE)).min(1.05);
        egui::pos2(
            self.rect.left() + x * self.rect.width(),
            self.rect.bottom() - y * self.rect.height(),
        )
    }

    /// Value and gradient per point.
    fn per_point(&self) -> (f32, f32) {
        (
            (self.v[1] - self.v[0]) / self.rect.width().max(1.0),
            self.gmax / self.rect.height().max(1.0),
        )
    }
}

/// The outline of a widget on screen (a closed polygon), clipped to the plot's top.
fn outline(w: &Widget, ax: &Axes) -> Vec<egui::Pos2> {
    let top = ax.gmax * 1.05;
    match w {
        Widget::Box(b) => {
            let g1 = b.gradient[1].min(top);
            vec![
                ax.screen(b.value[0], b.gradient[0]),
                ax.screen(b.value[1], b.gradient[0]),
                ax.screen(b.value[1], g1),
                ax.screen(b.value[0], g1),
            ]
        }
        Widget::Triangle(t) => {
            let hi = t.gradient[1];
            let half = |g: f32| 0.5 * t.width * g / hi;
            let (lo, g1) = (t.gradient[0], hi.min(top));
            vec![
                ax.screen(t.value - half(lo), lo),
                ax.screen(t.value + half(lo), lo),
                ax.screen(t.value + half(g1), g1),
                ax.screen(t.value - half(g1), g1),
            ]
        }
    }
}

/// The point of a widget each grip drags.
fn grip_point(w: &Widget, grip: Grip, ax: &Axes) -> egui::Pos2 {
    let top = ax.gmax * 1.05;
    match (w, grip) {
        (Widget::Box(b), Grip::High) => ax.screen(b.value[1], b.gradient[1].min(top)),
        (Widget::Box(b), _) => ax.screen(b.value[0], b.gradient[0]),
        (Widget::Triangle(t), _) => ax.screen(t.value + 0.5 * t.width, t.gradient[1].min(top)),
    }
}

fn inside(poly: &[egui::Pos2], p: egui::Pos2) -> bool {
    let mut c = false;
    let n = poly.len();
    for i in 0..n {
        let (a, b) = (poly[i], poly[(i + n - 1) % n]);
        if (a.y > p.y) != (b.y > p.y) && p.x < (b.x - a.x) * (p.y - a.y) / (b.y - a.y) + a.x {
            c = !c;
        }
    }
    c
}

/// `w` moved or reshaped by a drag of `d` (value, gradient) on `grip`.
fn dragged(w: &Widget, grip: Grip, dv: f32, dg: f32) -> Widget {
    match (*w, grip) {
        (Widget::Box(mut b), Grip::Body) => {
            let dg = dg.max(-b.gradient[0]);
            b.value = b.value.map(|v| v + dv);
            b.gradient = b.gradient.map(|g| g + dg);
            Widget::Box(b)
        }
        (Widget::Box(mut b), Grip::High) => {
            b.value[1] = (b.value[1] + dv).max(b.value[0]);
            b.gradient[1] = (b.gradient[1] + dg).max(b.gradient[0]);
            Widget::Box(b)
        }
        (Widget::Box(mut b), Grip::Low) => {
            b.value[0] = (b.value[0] + dv).min(b.value[1]);
            b.gradient[0] = (b.gradient[0] + dg).clamp(0.0, b.gradient[1]);
            Widget::Box(b)
        }
        (Widget::Triangle(mut t), Grip::Body) => {
            t.value += dv;
            Widget::Triangle(t)
        }
        (Widget::Triangle(mut t), _) => {
            // Never narrower than a thousandth of what it was, nor flat.
            t.width = (t.width + 2.0 * dv).max(1e-3 * t.width.abs().max(1.0));
            let floor = t.gradient[0] + 1e-3 * t.gradient[1].abs().max(1.0);
            t.gradient[1] = (t.gradient[1] + dg).max(floor);
            Widget::Triangle(t)
        }
    }
}

/// A new box over the middle third of the value axis, in the upper half of the gradients (a
/// boundary picker), or a triangle with its apex in the middle.
pub fn new_widget(triangle: bool, value: [f32; 2], gradient_max: f32) -> Widget {
    let (lo, hi) = (value[0], value[1]);
    let span = (hi - lo).max(f32::MIN_POSITIVE);
    if triangle {
        Widget::Triangle(TriangleWidget {
            value: lo + 0.5 * span,
            width: span / 3.0,
            gradient: [0.05 * gradient_max, 0.9 * gradient_max],
            rgba: [0.9, 0.7, 0.5, 0.4],
        })
    } else {
        Widget::Box(BoxWidget {
            value: [lo + span / 3.0, lo + 2.0 * span / 3.0],
            gradient: [0.3 * gradient_max, 0.8 * gradient_max],
            falloff: [0.02 * span, 0.05 * gradient_max],
            rgba: [1.0, 0.9, 0.75, 0.5],
        })
    }
}

impl Editor2D {
    /// Where value `v` and gradient `g` are on screen (points), as last drawn.
    pub fn point(&self, v: f32, g: f32) -> Option<[f32; 2]> {
        self.axes.map(|a| {
            let p = a.screen(v, g);
            [p.x, p.y]
        })
    }

    /// Value and gradient per point of the plot, as last drawn.
    pub fn scale(&self) -> Option<(f32, f32)> {
        self.axes.map(|a| a.per_point())
    }

    /// Draws the editor of `widgets` into `ui`'s space, `width` points wide (the panel's, so
    /// that wider controls above it never stretch the plot), and returns them edited, if they
    /// were.
    pub fn ui(
        &mut self,
        ui: &mut egui::Ui,
        width: f32,
        widgets: &[Widget],
        histogram: Option<&Result<Shown2D, String>>,
        fallback_range: [f32; 2],
    ) -> Option<Vec<Widget>> {
        let (rect, response) = ui.allocate_exact_size(
            egui::vec2(width, ui.available_height().max(60.0)),
            egui::Sense::click_and_drag(),
        );
        let painter = ui.painter_at(rect);
        painter.rect_filled(rect, 0.0, egui::Color32::from_gray(12));
        let (value, gmax) = match histogram {
            Some(Ok(h)) => (h.value, h.gradient_max),
            _ => {
                let top = widgets
                    .iter()
                    .map(|w| w.support()[1][1])
                    .filter(|g| g.is_finite())
                    .fold(1.0f32, f32::max);
                (fallback_range, top)
            }
        };
        let ax = Axes {
            rect,
            v: value,
            gmax: gmax.max(f32::MIN_POSITIVE),
        };
        self.axes = Some(ax);
        match histogram {
            Some(Ok(h)) => {
                let [bv, bg] = h.bins;
                let pixels: Vec<egui::Color32> = (0..bg)
                    .rev()
                    .flat_map(|j| (0..bv).map(move |i| (i, j)))
                    .map(|(i, j)| egui::Color32::from_gray((h.log[j * bv + i] * 200.0) as u8))
                    .collect();
                let image = egui::ColorImage::new([bv, bg], pixels);
                let texture = self.texture.get_or_insert_with(|| {
                    ui.ctx()
                        .load_texture("histogram-2d", image, egui::TextureOptions::LINEAR)
                });
                let uv = egui::Rect::from_min_max(egui::pos2(0.0, 0.0), egui::pos2(1.0, 1.0));
                painter.image(texture.id(), rect, uv, egui::Color32::WHITE);
                painter.text(
                    rect.right_top() + egui::vec2(-4.0, 2.0),
                    egui::Align2::RIGHT_TOP,
                    format!("histogram of level {}, log counts", h.level),
                    egui::FontId::monospace(10.0),
                    egui::Color32::GRAY,
                );
            }
            Some(Err(e)) => {
                painter.text(
                    rect.center(),
                    egui::Align2::CENTER_CENTER,
                    e,
                    egui::FontId::proportional(12.0),
                    egui::Color32::from_rgb(255, 120, 120),
                );
            }
            None => {
                painter.text(
                    rect.center(),
                    egui::Align2::CENTER_CENTER,
                    "counting the value × gradient histogram…",
                    egui::FontId::proportional(12.0),
                    egui::Color32::GRAY,
                );
            }
        }
        for (i, w) in widgets.iter().enumerate() {
            let c = w.rgba();
            let colour = egui::Color32::from_rgba_unmultiplied(
                (c[0] * 255.0) as u8,
                (c[1] * 255.0) as u8,
                (c[2] * 255.0) as u8,
                (40.0 + 120.0 * c[3]) as u8,
            );
            let stroke = if self.selected == Some(i) {
                egui::Stroke::new(2.0, egui::Color32::YELLOW)
            } else {
                egui::Stroke::new(1.0, egui::Color32::WHITE)
            };
            painter.add(egui::Shape::convex_polygon(outline(w, &ax), colour, stroke));
            if let Widget::Triangle(t) = w {
                // The apex, on the value axis.
                let apex = ax.screen(t.value, 0.0);
                for p in &outline(w, &ax)[..2] {
                    painter.line_segment([apex, *p], egui::Stroke::new(1.0, egui::Color32::GRAY));
                }
            }
            let grips: &[Grip] = match w {
                Widget::Box(_) => &[Grip::High, Grip::Low],
                Widget::Triangle(_) => &[Grip::High],
            };
            for &g in grips {
                painter.circle_filled(grip_point(w, g, &ax), 4.0, egui::Color32::WHITE);
            }
        }
        painter.text(
            rect.left_top() + egui::vec2(4.0, 2.0),
            egui::Align2::LEFT_TOP,
            format!("gradient ↑ (0 … {gmax:.4})"),
            egui::FontId::monospace(10.0),
            egui::Color32::GRAY,
        );
        painter.text(
            rect.right_bottom() - egui::vec2(4.0, 2.0),
            egui::Align2::RIGHT_BOTTOM,
            format!("value → ({:.4} … {:.4})", value[0], value[1]),
            egui::FontId::monospace(10.0),
            egui::Color32::GRAY,
        );

        // Which widget a press takes: a grip first, then the topmost body under it, where the
        // button went down (a drag is only seen once the pointer has moved a few points).
        if response.drag_started() || response.clicked() {
            self.grip = None;
            let origin = ui.input(|i| i.pointer.press_origin());
            if let Some(p) = origin.or(response.interact_pointer_pos()) {
                let near = |q: egui::Pos2| q.distance(p) <= 7.0;
                let hit = widgets.iter().enumerate().rev().find_map(|(i, w)| {
                    [Grip::High, Grip::Low]
                        .into_iter()
                        .filter(|g| matches!(w, Widget::Box(_)) || *g == Grip::High)
                        .find(|g| near(grip_point(w, *g, &ax)))
                        .map(|g| (i, g))
                        .or_else(|| inside(&outline(w, &ax), p).then_some((i, Grip::Body)))
                });
                self.selected = hit.map(|(i, _)| i);
                self.grip = hit.map(|(i, g)| (i, g, widgets[i], p));
            }
        }
        let mut edited = None;
        // The widget as pressed, moved by the whole drag so far (no drift from frame deltas).
        let pointer = ui.input(|i| i.pointer.latest_pos());
        if let Some((i, grip, original, origin)) = self.grip
            && (response.dragged() || response.drag_stopped())
            && i < widgets.len()
            && let Some(p) = response.interact_pointer_pos().or(pointer)
        {
            let d = p - origin;
            let (pv, pg) = ax.per_point();
            let w = dragged(&original, grip, d.x * pv, -d.y * pg);
            if w != widgets[i] {
                let mut ws = widgets.to_vec();
                ws[i] = w;
                edited = Some(ws);
            }
        }
        if response.drag_stopped() {
            self.grip = None;
        }
        edited
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Drags move a widget by the drag (a triangle only across values: its apex stays on the
    /// value axis), reshape it at its corners, and never make it invalid.
    #[test]
    fn drags_move_and_reshape_widgets_within_their_rules() {
        let b = new_widget(false, [0.0, 300.0], 100.0);
        let Widget::Box(moved) = dragged(&b, Grip::Body, 10.0, -500.0) else {
            panic!()
        };
        let Widget::Box(b0) = b else { panic!() };
        assert_eq!(moved.value, [b0.value[0] + 10.0, b0.value[1] + 10.0]);
        assert_eq!(moved.gradient[0], 0.0, "gradients stay ≥ 0");
        let Widget::Box(grown) = dragged(&b, Grip::High, 5.0, 5.0) else {
            panic!()
        };
        assert_eq!(grown.value[1], b0.value[1] + 5.0);
        assert_eq!(grown.gradient[1], b0.gradient[1] + 5.0);
        let Widget::Box(shrunk) = dragged(&b, Grip::Low, 1e6, 1e6) else {
            panic!()
        };
        assert!(shrunk.value[0] <= shrunk.value[1] && shrunk.gradient[0] <= shrunk.gradient[1]);
        let t = new_widget(true, [0.0, 300.0], 100.0);
        let Widget::Triangle(t0) = t else { panic!() };
        let Widget::Triangle(tm) = dragged(&t, Grip::Body, 7.0, 50.0) else {
            panic!()
        };
        assert_eq!((tm.value, tm.gradient), (t0.value + 7.0, t0.gradient));
        let Widget::Triangle(tw) = dragged(&t, Grip::High, -1e6, -1e6) else {
            panic!()
        };
        assert!(tw.width > 0.0 && tw.gradient[1] > tw.gradient[0]);
        for w in [
            Widget::Box(moved),
            Widget::Box(grown),
            Widget::Box(shrunk),
            Widget::Triangle(tm),
            Widget::Triangle(tw),
        ] {
            TransferFunction2D::new(vec![w], "test").unwrap();
        }
    }
}
