//! 2D transfer functions over (data value, gradient magnitude), after Kindlmann & Durkin (1998) and
//! the widgets of Kniss, Kindlmann & Hansen (2002).
//!
//! A boundary between two materials of values `v₁ < v₂` shows in a value × gradient-magnitude
//! histogram as an arch from `(v₁, 0)` to `(v₂, 0)` whose top, at the boundary's middle value, is
//! its steepest gradient. Homogeneous material sits at the bottom (gradient near 0); boundaries
//! rise above it. A 2D transfer function picks out such arches where a 1D function could not tell
//! a boundary's middle values from a material that happens to have them.
//!
//! # Units
//! - The value is in the store's units (HU for CT).
//! - The gradient magnitude is in data units per **world** unit (HU/mm for CT with spacing in mm):
//!   the central difference of the sampled field divided by the spacing of the level sampled
//!   (`spacing · 2^level`), as the ray caster's shading and [`crate::histogram_2d`] compute it.
//! - Colours are straight (not premultiplied) RGB in [0, 1]; opacities are per reference step, one
//!   level-0 voxel of the finest spacing, as for the 1D [`crate::TransferFunction`], and are
//!   corrected for other steps with [`crate::correct_opacity`].
//!
//! # Widgets
//! - **box**: `value: [lo, hi]`, `gradient: [lo, hi]`, `rgba`, optional `falloff: [dv, dg]` (≥ 0,
//!   default 0). Full opacity `a` inside the closed box; outside it the opacity falls linearly to
//!   0 over `dv` in value and `dg` in gradient (the two weights multiply), so the support is the
//!   box widened by the falloff. A box is the tool for a material (low gradient) or for "these
//!   values, but only at boundaries" (a gradient floor).
//! - **triangle** (Kniss et al.'s boundary widget): `value: v0`, `width: w > 0`, `gradient: [lo,
//!   hi]` (`0 ≤ lo < hi`), `rgba`. Its apex is at `(v0, 0)` and it widens with the gradient: at
//!   gradient `g` in `[lo, hi]` the opacity is a tent across value,
//!   `a · max(0, 1 − |v − v0| / h(g))` with half-width `h(g) = (w / 2) · g / hi`, so it is `w` wide
//!   at its top `g = hi`; outside `[lo, hi]` it is 0. Because `h` grows in proportion to `g`, the
//!   layer it selects around a boundary has the same thickness in space, `|v − v0| / g ≤ w / (2·hi)`
//!   world units, however sharp the boundary is. `lo > 0` cuts away the noise of homogeneous
//!   regions near the apex.
//!
//! # Combining widgets
//! Overlapping widgets mix like media sharing a volume (Max 1995): their extinctions add. With
//! `τᵢ = −ln(1 − aᵢ)` per reference step, the opacity is `1 − Π(1 − aᵢ)` and the colour is the
//! extinction-weighted mean `Σ τᵢ cᵢ / Σ τᵢ` (the mean of the fully opaque widgets' colours where
//! some `aᵢ = 1`). So one widget alone is itself, a widget of opacity 0 changes nothing, the order
//! of widgets does not matter, and opacity correction of the mix equals the mix of the corrected
//! widgets. Where no widget has opacity, the result is transparent black (a baked table then holds
//! black beside a widget's edge; a renderer interpolating straight colours darkens that edge by at
//! most the opacity of one table cell).
//!
//! NaN values or gradients map to transparent.
//!
//! # JSON (`--tf2d tf2d.json`)
//! ```json
//! {"kind": "2d", "widgets": [
//!   {"type": "box", "value": [300, 1500], "gradient": [60, 100000], "falloff": [150, 40],
//!    "rgba": [1.0, 0.95, 0.85, 0.6]},
//!   {"type": "triangle", "value": -500, "width": 900, "gradient": [30, 900],
//!    "rgba": [0.9, 0.65, 0.55, 0.3]}
//! ]}
//! ```

use serde::{Deserialize, Serialize};

use crate::{TfError, correct_opacity};

/// A box widget: a rectangle in (value, gradient) with linear soft edges outside it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BoxWidget {
    /// `[lo, hi]` in data values, `lo ≤ hi`.
    pub value: [f32; 2],
    /// `[lo, hi]` in data units per world unit, `0 ≤ lo ≤ hi`.
    pub gradient: [f32; 2],
    /// Widths `[dv, dg]` (≥ 0) over which the opacity falls to 0 outside the box.
    pub falloff: [f32; 2],
    /// Straight RGB and the opacity per reference step inside the box.
    pub rgba: [f32; 4],
}

/// A triangle widget (Kniss et al. 2002): apex at `(value, 0)`, `width` wide at the top gradient.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TriangleWidget {
    /// The apex value `v0`: where the boundary's gradient peaks (between its two materials).
    pub value: f32,
    /// The value extent at the top gradient `gradient[1]` (> 0).
    pub width: f32,
    /// `[lo, hi]`, `0 ≤ lo < hi`: the gradients it covers.
    pub gradient: [f32; 2],
    /// Straight RGB and the opacity per reference step on its centre line.
    pub rgba: [f32; 4],
}

/// One primitive of a [`TransferFunction2D`] (see the module documentation).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Widget {
    /// See [`BoxWidget`].
    Box(BoxWidget),
    /// See [`TriangleWidget`].
    Triangle(TriangleWidget),
}

impl Widget {
    /// The widget's straight colour and its peak opacity (per reference step).
    pub fn rgba(&self) -> [f32; 4] {
        match self {
            Widget::Box(b) => b.rgba,
            Widget::Triangle(t) => t.rgba,
        }
    }

    /// The widget's opacity at `(v, g)`, per reference step (0 for NaN).
    pub fn opacity(&self, v: f32, g: f32) -> f32 {
        self.opacity64(f64::from(v), f64::from(g)) as f32
    }

    /// The closed `[value lo, value hi] × [gradient lo, gradient hi]` box outside which the
    /// widget's opacity is 0.
    pub fn support(&self) -> [[f32; 2]; 2] {
        match self {
            Widget::Box(b) => [
                [b.value[0] - b.falloff[0], b.value[1] + b.falloff[0]],
                [
                    (b.gradient[0] - b.falloff[1]).max(0.0),
                    b.gradient[1] + b.falloff[1],
                ],
            ],
            Widget::Triangle(t) => {
                let h = t.width / 2.0;
                [[t.value - h, t.value + h], t.gradient]
            }
        }
    }

    /// In f64, so that the bound and the evaluation round alike; every operation is monotone in
    /// the distance from the widget's full-opacity region, so evaluating at the nearest point of a
    /// box bounds every point of it (see [`TransferFunction2D::max_opacity_box`]).
    fn opacity64(&self, v: f64, g: f64) -> f64 {
        if v.is_nan() || g.is_nan() {
            return 0.0;
        }
        match self {
            Widget::Box(b) => {
                let wv = ramp(v, b.value, b.falloff[0]);
                if wv == 0.0 {
                    return 0.0;
                }
                f64::from(b.rgba[3]) * wv * ramp(g, b.gradient, b.falloff[1])
            }
            Widget::Triangle(t) => {
                let [glo, ghi] = t.gradient.map(f64::from);
                if !(g >= glo && g <= ghi) {
                    return 0.0;
                }
                let a = f64::from(t.rgba[3]);
                let d = (v - f64::from(t.value)).abs();
                let h = (0.5 * f64::from(t.width)) * (g / ghi);
                if d == 0.0 {
                    // On the centre line, the apex included.
                    return a;
                }
                if h <= 0.0 {
                    return 0.0;
                }
                a * (1.0 - d / h).max(0.0)
            }
        }
    }

    /// The largest opacity over the closed box (0 when it is empty or NaN): the widget at the
    /// box's point nearest its full-opacity region.
    fn max_over(&self, [vlo, vhi]: [f64; 2], [glo, ghi]: [f64; 2]) -> f64 {
        match self {
            Widget::Box(b) => {
                let v = nearest(vlo, vhi, b.value.map(f64::from));
                let g = nearest(glo, ghi, b.gradient.map(f64::from));
                self.opacity64(v, g)
            }
            Widget::Triangle(t) => {
                // The tent widens with the gradient: the largest gradient of the box inside the
                // widget's range, and the value nearest the apex.
                let [tlo, thi] = t.gradient.map(f64::from);
                if ghi < tlo || glo > thi {
                    return 0.0;
                }
                let g = ghi.min(thi);
                let v = f64::from(t.value).clamp(vlo, vhi);
                self.opacity64(v, g)
            }
        }
    }
}

/// The weight of a trapezoid: 1 on `[lo, hi]`, falling linearly to 0 over `f` outside.
fn ramp(x: f64, [lo, hi]: [f32; 2], f: f32) -> f64 {
    let (lo, hi, f) = (f64::from(lo), f64::from(hi), f64::from(f));
    let d = if x < lo {
        lo - x
    } else if x > hi {
        x - hi
    } else {
        return 1.0;
    };
    // Validated finite and ≥ 0: 0 is a hard edge.
    if f <= 0.0 {
        return 0.0;
    }
    (1.0 - d / f).max(0.0)
}

/// The point of `[lo, hi]` nearest the interval `[a, b]` (inside it if they meet).
fn nearest(lo: f64, hi: f64, [a, b]: [f64; 2]) -> f64 {
    if hi < a {
        hi
    } else if lo > b {
        lo
    } else {
        a.max(lo)
    }
}

/// The 2D presets, by name, with what they show (CT presets in HU and HU/mm).
pub const PRESETS_2D: &[(&str, &str)] = &[
    (
        "ct-bone-surface",
        "CT: bone values (300–1500 HU) only where the gradient exceeds 60 HU/mm, i.e. at bone \
         surfaces, ivory; marrow and flat regions stay clear",
    ),
    (
        "ct-skin-bone",
        "CT: the air–skin boundary as a faint triangle (apex −500 HU) and the bone surface box",
    ),
];

/// Widgets mixed at one point as media: the running transmittance, the extinction-weighted colour
/// of the translucent widgets and the colour of the opaque ones ([`TransferFunction2D::eval`]
/// and its baked tables share it, so they agree bit for bit).
#[derive(Clone, Copy)]
struct Mix {
    transmit: f64,
    rgb: [f64; 3],
    weight: f64,
    opaque_rgb: [f64; 3],
    opaque: u32,
}

impl Default for Mix {
    fn default() -> Self {
        Mix {
            transmit: 1.0,
            rgb: [0.0; 3],
            weight: 0.0,
            opaque_rgb: [0.0; 3],
            opaque: 0,
        }
    }
}

impl Mix {
    /// A widget of opacity `a > 0` and colour `c` at this point.
    #[inline]
    fn add(&mut self, a: f64, c: [f32; 4]) {
        self.transmit *= 1.0 - a;
        if a >= 1.0 {
            self.opaque += 1;
            for (o, &c) in self.opaque_rgb.iter_mut().zip(&c[..3]) {
                *o += f64::from(c);
            }
            return;
        }
        let tau = -(-a).ln_1p();
        self.weight += tau;
        for (o, &c) in self.rgb.iter_mut().zip(&c[..3]) {
            *o += tau * f64::from(c);
        }
    }

    /// The straight RGBA of the mix (transparent black where no widget covers the point).
    fn finish(&self) -> [f32; 4] {
        let alpha = (1.0 - self.transmit).clamp(0.0, 1.0) as f32;
        let rgb = if self.opaque > 0 {
            self.opaque_rgb.map(|c| c / f64::from(self.opaque))
        } else if self.weight > 0.0 {
            self.rgb.map(|c| c / self.weight)
        } else {
            return [0.0; 4];
        };
        let [r, g, b] = rgb.map(|c| c.clamp(0.0, 1.0) as f32);
        [r, g, b, alpha]
    }
}

/// A 2D transfer function: widgets over (value, gradient magnitude), mixed as media (see the
/// module documentation).
#[derive(Clone, Debug, PartialEq)]
pub struct TransferFunction2D {
    widgets: Vec<Widget>,
}

/// A [`TransferFunction2D`] baked into a table of `nv × ng` entries (gradient rows, value fastest)
/// at evenly spaced values and gradients, ends included, opacity corrected for a step.
#[derive(Clone, Debug, PartialEq)]
pub struct Table2D {
    /// Entries along the value axis.
    pub nv: usize,
    /// Entries along the gradient axis.
    pub ng: usize,
    /// The value of column 0 and of column `nv − 1`.
    pub value_range: [f32; 2],
    /// The gradient of row 0 and of row `ng − 1`.
    pub gradient_range: [f32; 2],
    /// `ng` rows of `nv` straight RGBA entries: entry `(i, j)` at `j · nv + i`.
    pub entries: Vec<[f32; 4]>,
}

impl Table2D {
    /// Entry `(i, j)`: value column `i`, gradient row `j`.
    pub fn get(&self, i: usize, j: usize) -> [f32; 4] {
        self.entries[j * self.nv + i]
    }

    /// Bilinear interpolation of the entries at `(v, g)`, clamped to the table's ranges
    /// (transparent for NaN).
    pub fn lookup(&self, v: f32, g: f32) -> [f32; 4] {
        if v.is_nan() || g.is_nan() {
            return [0.0; 4];
        }
        let pos = |x: f32, [lo, hi]: [f32; 2], n: usize| {
            let t = ((x - lo) / (hi - lo) * (n - 1) as f32).clamp(0.0, (n - 1) as f32);
            let i = (t as usize).min(n - 2);
            (i, t - i as f32)
        };
        let (i, tx) = pos(v, self.value_range, self.nv);
        let (j, ty) = pos(g, self.gradient_range, self.ng);
        let (a, b, c, d) = (
            self.get(i, j),
            self.get(i + 1, j),
            self.get(i, j + 1),
            self.get(i + 1, j + 1),
        );
        std::array::from_fn(|k| {
            let lo = a[k] + (b[k] - a[k]) * tx;
            let hi = c[k] + (d[k] - c[k]) * tx;
            lo + (hi - lo) * ty
        })
    }
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Tf2dJson {
    kind: String,
    widgets: Vec<WidgetJson>,
}

#[derive(Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "lowercase", deny_unknown_fields)]
enum WidgetJson {
    Box {
        value: [f64; 2],
        gradient: [f64; 2],
        #[serde(default)]
        falloff: [f64; 2],
        rgba: [f64; 4],
    },
    Triangle {
        value: f64,
        width: f64,
        gradient: [f64; 2],
        rgba: [f64; 4],
    },
}

const EXPECTED: &str = "expected {\"kind\": \"2d\", \"widgets\": [{\"type\": \"box\", \"value\": \
     [lo, hi], \"gradient\": [lo, hi], \"falloff\": [dv, dg], \"rgba\": [r, g, b, a]}, {\"type\": \
     \"triangle\", \"value\": v0, \"width\": w, \"gradient\": [lo, hi], \"rgba\": [r, g, b, a]}]}";

impl TransferFunction2D {
    /// A 2D transfer function of `widgets` (at least one), each valid: finite numbers, intervals
    /// with `lo ≤ hi` (`lo < hi` for a triangle's gradients), gradients and falloffs ≥ 0, a
    /// triangle's width > 0, channels in [0, 1]. `source_name` names where they came from.
    pub fn new(widgets: Vec<Widget>, source_name: &str) -> Result<Self, TfError> {
        let invalid = |reason: String| TfError::Invalid {
            source_name: source_name.to_string(),
            reason,
        };
        if widgets.is_empty() {
            return Err(invalid(format!(
                "no widgets; give at least one box or triangle ({EXPECTED})"
            )));
        }
        for (i, w) in widgets.iter().enumerate() {
            let (kind, rgba) = match w {
                Widget::Box(_) => ("box", w.rgba()),
                Widget::Triangle(_) => ("triangle", w.rgba()),
            };
            let at = format!("widget {i} ({kind})");
            if let Some(c) = rgba.iter().position(|c| !(0.0..=1.0).contains(c)) {
                return Err(invalid(format!(
                    "{at}: {} = {} is outside [0, 1]; colours and opacities are fractions",
                    ["r", "g", "b", "a"][c],
                    rgba[c]
                )));
            }
            let interval = |name: &str, [lo, hi]: [f32; 2], non_negative: bool, strict: bool| {
                if !(lo.is_finite() && hi.is_finite()) {
                    return Err(invalid(format!(
                        "{at}: {name} [{lo}, {hi}] must hold two finite numbers"
                    )));
                }
                if non_negative && lo < 0.0 {
                    return Err(invalid(format!(
                        "{at}: {name} [{lo}, {hi}] starts below 0; a gradient magnitude is never \
                         negative (use 0 for \"from the flattest\")"
                    )));
                }
                if hi < lo || (strict && hi == lo) {
                    return Err(invalid(format!(
                        "{at}: {name} [{lo}, {hi}] is not an interval; give [lo, hi] with lo {} hi",
                        if strict { "<" } else { "≤" }
                    )));
                }
                Ok(())
            };
            match w {
                Widget::Box(b) => {
                    interval("value", b.value, false, false)?;
                    interval("gradient", b.gradient, true, false)?;
                    if let Some(k) = b.falloff.iter().position(|f| !(f.is_finite() && *f >= 0.0)) {
                        return Err(invalid(format!(
                            "{at}: falloff [{}, {}]: the {} width must be a finite number ≥ 0 \
                             (0 for a hard edge)",
                            b.falloff[0],
                            b.falloff[1],
                            ["value", "gradient"][k]
                        )));
                    }
                }
                Widget::Triangle(t) => {
                    if !t.value.is_finite() {
                        return Err(invalid(format!(
                            "{at}: value {} is not a finite number",
                            t.value
                        )));
                    }
                    if !(t.width.is_finite() && t.width > 0.0) {
                        return Err(invalid(format!(
                            "{at}: width {} must be a positive finite number (the value extent \
                             at the top gradient)",
                            t.width
                        )));
                    }
                    interval("gradient", t.gradient, true, true)?;
                }
            }
        }
        Ok(TransferFunction2D { widgets })
    }

    /// Parses the JSON form (see the module documentation); `source_name` (the file) is named in
    /// errors, with the widget and what would be accepted.
    pub fn from_json(text: &str, source_name: &str) -> Result<Self, TfError> {
        let parse_error = |detail: String| TfError::Invalid {
            source_name: source_name.to_string(),
            reason: format!("not a 2D transfer function ({detail}); {EXPECTED}"),
        };
        // A 1D function given where a 2D one is wanted deserves its own answer.
        if let Ok(serde_json::Value::Object(m)) = serde_json::from_str::<serde_json::Value>(text) {
            if m.contains_key("points") && !m.contains_key("kind") {
                return Err(TfError::Invalid {
                    source_name: source_name.to_string(),
                    reason: "this is a 1D transfer function ({\"points\": ...}); give it with \
                             --tf, or write a 2D one as {\"kind\": \"2d\", \"widgets\": [...]}"
                        .into(),
                });
            }
            if let Some(k) = m.get("kind")
                && k != "2d"
            {
                return Err(parse_error(format!("kind {k}, not \"2d\"")));
            }
        }
        let j: Tf2dJson = serde_json::from_str(text).map_err(|e| {
            // serde names the Rust type it expected; say what the file should hold.
            parse_error(e.to_string().replace("struct Tf2dJson", "a JSON object"))
        })?;
        let mut widgets = Vec::with_capacity(j.widgets.len());
        for (i, w) in j.widgets.into_iter().enumerate() {
            let nums: Vec<f64> = match &w {
                WidgetJson::Box {
                    value,
                    gradient,
                    falloff,
                    ..
                } => [*value, *gradient, *falloff].concat(),
                WidgetJson::Triangle {
                    value,
                    width,
                    gradient,
                    ..
                } => vec![*value, *width, gradient[0], gradient[1]],
            };
            // Numbers beyond f32 would become infinite and be refused by `new`; say why here.
            if let Some(x) = nums
                .iter()
                .find(|x| x.is_finite() && (**x as f32).is_infinite())
            {
                return Err(TfError::Invalid {
                    source_name: source_name.to_string(),
                    reason: format!("widget {i}: {x} is beyond the f32 range of voxel values"),
                });
            }
            let f = |a: [f64; 2]| a.map(|x| x as f32);
            let rgba4 = |a: [f64; 4]| a.map(|x| x as f32);
            widgets.push(match w {
                WidgetJson::Box {
                    value,
                    gradient,
                    falloff,
                    rgba,
                } => Widget::Box(BoxWidget {
                    value: f(value),
                    gradient: f(gradient),
                    falloff: f(falloff),
                    rgba: rgba4(rgba),
                }),
                WidgetJson::Triangle {
                    value,
                    width,
                    gradient,
                    rgba,
                } => Widget::Triangle(TriangleWidget {
                    value: value as f32,
                    width: width as f32,
                    gradient: f(gradient),
                    rgba: rgba4(rgba),
                }),
            });
        }
        Self::new(widgets, source_name)
    }

    /// The JSON form, which [`TransferFunction2D::from_json`] reads back to the same function.
    pub fn to_json(&self) -> String {
        let f = |a: [f32; 2]| a.map(f64::from);
        let j = Tf2dJson {
            kind: "2d".into(),
            widgets: self
                .widgets
                .iter()
                .map(|w| match *w {
                    Widget::Box(b) => WidgetJson::Box {
                        value: f(b.value),
                        gradient: f(b.gradient),
                        falloff: f(b.falloff),
                        rgba: b.rgba.map(f64::from),
                    },
                    Widget::Triangle(t) => WidgetJson::Triangle {
                        value: f64::from(t.value),
                        width: f64::from(t.width),
                        gradient: f(t.gradient),
                        rgba: t.rgba.map(f64::from),
                    },
                })
                .collect(),
        };
        serde_json::to_string_pretty(&j).expect("numbers serialize")
    }

    /// The preset `name` (see [`PRESETS_2D`]).
    pub fn preset(name: &str) -> Result<Self, TfError> {
        let bone = Widget::Box(BoxWidget {
            value: [300.0, 1500.0],
            gradient: [60.0, 100_000.0],
            falloff: [150.0, 40.0],
            rgba: [1.0, 0.95, 0.85, 0.6],
        });
        let skin = Widget::Triangle(TriangleWidget {
            value: -500.0,
            width: 900.0,
            gradient: [30.0, 900.0],
            rgba: [0.9, 0.65, 0.55, 0.3],
        });
        let source = format!("preset {name}");
        match name {
            "ct-bone-surface" => Self::new(vec![bone], &source),
            "ct-skin-bone" => Self::new(vec![skin, bone], &source),
            _ => Err(TfError::Invalid {
                source_name: "2D transfer function".into(),
                reason: format!(
                    "no 2D preset {name:?}; the 2D presets are {}",
                    PRESETS_2D
                        .iter()
                        .map(|p| p.0)
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            }),
        }
    }

    /// The widgets, in the order given.
    pub fn widgets(&self) -> &[Widget] {
        &self.widgets
    }

    /// The straight RGBA at value `v` and gradient magnitude `g` (see the module documentation:
    /// widgets mixed by adding extinctions; transparent black where none covers the point and
    /// for NaN).
    pub fn eval(&self, v: f32, g: f32) -> [f32; 4] {
        let (v, g) = (f64::from(v), f64::from(g));
        if v.is_nan() || g.is_nan() {
            return [0.0; 4];
        }
        let mut m = Mix::default();
        for w in &self.widgets {
            let a = w.opacity64(v, g);
            if a > 0.0 {
                m.add(a, w.rgba());
            }
        }
        m.finish()
    }

    /// An upper bound of the opacity over the closed box `[vlo, vhi] × [glo, ghi]` (0 when it is
    /// empty or NaN): never below [`TransferFunction2D::eval`]'s opacity at any point of the box,
    /// and equal to the largest one where a single widget covers it. A brick whose value range
    /// and gradient bound (e.g. [`gradient_bound`]) give 0 contributes nothing: empty-space
    /// skipping.
    pub fn max_opacity_box(&self, vlo: f32, vhi: f32, glo: f32, ghi: f32) -> f32 {
        let (vlo, vhi, glo, ghi) = (
            f64::from(vlo),
            f64::from(vhi),
            f64::from(glo),
            f64::from(ghi),
        );
        // NaN fails both comparisons.
        if !(vlo <= vhi && glo <= ghi) {
            return 0.0;
        }
        // Each widget's maximum bounds its opacity over the box, and the mix 1 − Π(1 − aᵢ) grows
        // with every aᵢ.
        let transmit = self
            .widgets
            .iter()
            .map(|w| 1.0 - w.max_over([vlo, vhi], [glo, ghi]))
            .product::<f64>();
        (1.0 - transmit).clamp(0.0, 1.0) as f32
    }

    /// A table of `nv × ng` entries (both ≥ 2) at evenly spaced values over `value_range` and
    /// gradients over `gradient_range` (ends included), with the opacity corrected for a ray step
    /// of `step_ratio` reference steps (1 for none): what a ray caster indexes or a GPU renderer
    /// uploads as a 2D texture.
    pub fn bake(
        &self,
        value_range: [f32; 2],
        gradient_range: [f32; 2],
        nv: usize,
        ng: usize,
        step_ratio: f32,
    ) -> Result<Table2D, TfError> {
        let invalid = |reason: String| TfError::Invalid {
            source_name: "2D transfer function table".into(),
            reason,
        };
        for (name, [lo, hi], n) in [
            ("values", value_range, nv),
            ("gradients", gradient_range, ng),
        ] {
            if n < 2 || !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return Err(invalid(format!(
                    "{n} entries over {name} [{lo}, {hi}]: a table needs at least 2 entries per \
                     axis over an interval of two different finite numbers"
                )));
            }
        }
        if nv.checked_mul(ng).is_none_or(|n| n > 1 << 26) {
            return Err(invalid(format!(
                "{nv} × {ng} entries: at most 2^26 (e.g. 8192 × 8192)"
            )));
        }
        if !(step_ratio.is_finite() && step_ratio > 0.0) {
            return Err(invalid(format!(
                "step ratio {step_ratio}: must be a positive finite number"
            )));
        }
        let at = |[lo, hi]: [f32; 2], i: usize, n: usize| {
            // The ends exactly, the rest in f64 so that no entry drifts.
            if i + 1 == n {
                hi
            } else {
                (f64::from(lo) + (f64::from(hi) - f64::from(lo)) * i as f64 / (n - 1) as f64) as f32
            }
        };
        // Widget by widget over the entries its support covers (one column and row more on each
        // side for rounding), accumulating what `eval` accumulates, in the same order per entry:
        // each entry equals `eval` at its node bit for bit, at a cost of the widgets' areas
        // rather than widgets × entries.
        let vs: Vec<f32> = (0..nv).map(|i| at(value_range, i, nv)).collect();
        let gs: Vec<f32> = (0..ng).map(|j| at(gradient_range, j, ng)).collect();
        let mut acc = vec![Mix::default(); nv * ng];
        let span = |[lo, hi]: [f32; 2], [a, b]: [f32; 2], n: usize| -> Option<(usize, usize)> {
            let (lo, hi, a, b) = (f64::from(lo), f64::from(hi), f64::from(a), f64::from(b));
            let k = (n - 1) as f64 / (hi - lo);
            let (x0, x1) = ((a - lo) * k, (b - lo) * k);
            if !(x1 >= -1.0 && x0 <= n as f64) {
                return None;
            }
            let i0 = (x0.floor() - 1.0).max(0.0) as usize;
            let i1 = ((x1.ceil() + 1.0).min((n - 1) as f64)) as usize;
            Some((i0, i1))
        };
        for w in &self.widgets {
            let [sv, sg] = w.support();
            let (Some((i0, i1)), Some((j0, j1))) =
                (span(value_range, sv, nv), span(gradient_range, sg, ng))
            else {
                continue;
            };
            let c = w.rgba();
            for j in j0..=j1 {
                let g = f64::from(gs[j]);
                for i in i0..=i1 {
                    let a = w.opacity64(f64::from(vs[i]), g);
                    if a > 0.0 {
                        acc[j * nv + i].add(a, c);
                    }
                }
            }
        }
        let (mut last, mut corrected) = (0.0f32, 0.0f32);
        let entries = acc
            .iter()
            .map(|m| {
                let mut c = m.finish();
                // Runs of one opacity (flat widgets) share one correction.
                if c[3] != last {
                    (last, corrected) = (c[3], correct_opacity(c[3], step_ratio));
                }
                c[3] = corrected;
                c
            })
            .collect();
        Ok(Table2D {
            nv,
            ng,
            value_range,
            gradient_range,
            entries,
        })
    }
}

/// An upper bound of the central-difference gradient magnitude (data units per world unit) of a
/// field whose samples all lie in `[lo, hi]`, on a level whose voxel spacing is `spacing` (world
/// units; `spacing · 2^level` for level `level`): each component `(s(p + e) − s(p − e)) / (2 h)`
/// is at most `(hi − lo) / (2 h)`. With a brick's value range, it bounds the gradients of samples
/// whose difference stencil stays inside the region that range covers. 0 for an empty or NaN range.
pub fn gradient_bound([lo, hi]: [f32; 2], spacing: [f64; 3]) -> f32 {
    if lo.is_nan() || hi.is_nan() || lo > hi {
        return 0.0;
    }
    let d = f64::from(hi) - f64::from(lo);
    let s: f64 = spacing.iter().map(|h| (d / (2.0 * h)).powi(2)).sum();
    // Rounded up, so that it stays a bound in f32.
    let b = s.sqrt() * (1.0 + 1e-6);
    b as f32
}

#[cfg(test)]
mod tests {
    use super::*;

    fn boxw(value: [f32; 2], gradient: [f32; 2], falloff: [f32; 2], rgba: [f32; 4]) -> Widget {
        Widget::Box(BoxWidget {
            value,
            gradient,
            falloff,
            rgba,
        })
    }

    fn tri(value: f32, width: f32, gradient: [f32; 2], rgba: [f32; 4]) -> Widget {
        Widget::Triangle(TriangleWidget {
            value,
            width,
            gradient,
            rgba,
        })
    }

    fn close(a: f32, b: f32) -> bool {
        (a - b).abs() <= 1e-6
    }

    #[test]
    fn box_is_full_inside_and_falls_off_linearly_outside() {
        let f = TransferFunction2D::new(
            vec![boxw(
                [100.0, 200.0],
                [10.0, 50.0],
                [20.0, 10.0],
                [1.0, 0.5, 0.25, 0.8],
            )],
            "test",
        )
        .unwrap();
        // Centre, corners and edges of the box: full.
        assert_eq!(f.eval(150.0, 30.0), [1.0, 0.5, 0.25, 0.8]);
        for (v, g) in [(100.0, 10.0), (200.0, 50.0), (100.0, 30.0), (150.0, 50.0)] {
            assert!(close(f.eval(v, g)[3], 0.8), "({v}, {g})");
        }
        // Half way through the value falloff, and through both.
        assert!(close(f.eval(90.0, 30.0)[3], 0.4));
        assert!(close(f.eval(210.0, 55.0)[3], 0.2));
        assert_eq!(f.eval(90.0, 30.0)[..3], [1.0, 0.5, 0.25]);
        // At and beyond the support's edge.
        assert_eq!(f.eval(80.0, 30.0), [0.0; 4]);
        assert_eq!(f.eval(150.0, 61.0), [0.0; 4]);
        assert_eq!(f.eval(150.0, 0.0), [0.0; 4]);
        assert_eq!(f.eval(f32::NAN, 30.0), [0.0; 4]);
        assert_eq!(f.eval(150.0, f32::NAN), [0.0; 4]);
        assert_eq!(f.eval(f32::INFINITY, 30.0), [0.0; 4]);
        assert_eq!(
            f.widgets()[0].support(),
            [[80.0, 220.0], [0.0, 60.0]],
            "the gradient support stops at 0"
        );
        // A hard box.
        let h = TransferFunction2D::new(
            vec![boxw([0.0, 1.0], [0.0, 1.0], [0.0, 0.0], [1.0; 4])],
            "t",
        )
        .unwrap();
        assert_eq!(h.eval(1.0, 1.0)[3], 1.0);
        assert_eq!(h.eval(1.000_001, 1.0)[3], 0.0);
    }

    #[test]
    fn triangle_widens_with_the_gradient() {
        let f = TransferFunction2D::new(
            vec![tri(-500.0, 800.0, [0.0, 400.0], [0.9, 0.6, 0.5, 0.5])],
            "test",
        )
        .unwrap();
        // The apex, and the centre line at any gradient.
        assert_eq!(f.eval(-500.0, 0.0), [0.9, 0.6, 0.5, 0.5]);
        assert!(close(f.eval(-500.0, 200.0)[3], 0.5));
        assert!(close(f.eval(-500.0, 400.0)[3], 0.5));
        // Beside the apex at gradient 0 there is nothing; at the top the half-width is 400.
        assert_eq!(f.eval(-499.0, 0.0)[3], 0.0);
        assert!(close(f.eval(-300.0, 400.0)[3], 0.25));
        assert!(close(f.eval(-700.0, 400.0)[3], 0.25));
        assert_eq!(f.eval(-100.0, 400.0)[3], 0.0, "the edge at the top");
        // Half way up, the half-width is 200: the same value offset is more transparent.
        assert!(close(f.eval(-400.0, 200.0)[3], 0.25));
        assert!(close(f.eval(-400.0, 400.0)[3], 0.375));
        assert_eq!(f.eval(-500.0, 401.0)[3], 0.0, "above the top");
        // A gradient floor cuts the apex away.
        let g = TransferFunction2D::new(vec![tri(0.0, 10.0, [5.0, 10.0], [1.0; 4])], "t").unwrap();
        assert_eq!(g.eval(0.0, 4.9)[3], 0.0);
        assert_eq!(g.eval(0.0, 5.0)[3], 1.0);
        assert_eq!(g.widgets()[0].support(), [[-5.0, 5.0], [5.0, 10.0]]);
    }

    #[test]
    fn widgets_mix_as_media() {
        let red = boxw([0.0, 10.0], [0.0, 10.0], [0.0; 2], [1.0, 0.0, 0.0, 0.5]);
        let blue = boxw([5.0, 15.0], [0.0, 10.0], [0.0; 2], [0.0, 0.0, 1.0, 0.5]);
        let f = TransferFunction2D::new(vec![red, blue], "t").unwrap();
        // Alone, each is itself; together opacities combine as 1 − (1 − a)(1 − b) and equal
        // extinctions weigh the colours equally.
        assert_eq!(f.eval(2.0, 1.0), [1.0, 0.0, 0.0, 0.5]);
        assert_eq!(f.eval(12.0, 1.0), [0.0, 0.0, 1.0, 0.5]);
        let c = f.eval(7.0, 1.0);
        assert!(
            close(c[3], 0.75) && close(c[0], 0.5) && close(c[2], 0.5),
            "{c:?}"
        );
        // Order does not matter.
        let g = TransferFunction2D::new(vec![blue, red], "t").unwrap();
        assert_eq!(f.eval(7.0, 1.0), g.eval(7.0, 1.0));
        // A fully opaque widget takes its colour.
        let opaque = boxw([0.0, 10.0], [0.0, 10.0], [0.0; 2], [0.0, 1.0, 0.0, 1.0]);
        let h = TransferFunction2D::new(vec![red, opaque], "t").unwrap();
        assert_eq!(h.eval(5.0, 5.0), [0.0, 1.0, 0.0, 1.0]);
        // Correcting the mix equals mixing the corrected widgets: opacity correction per widget
        // is 1 − (1 − a)^r and the product of (1 − a)^r is (Π (1 − a))^r.
        let mixed = correct_opacity(c[3], 0.3);
        let each = 1.0 - (1.0 - correct_opacity(0.5, 0.3)).powi(2);
        assert!(close(mixed, each));
    }

    #[test]
    fn max_opacity_box_is_exact_for_one_widget_and_zero_outside() {
        let f = TransferFunction2D::preset("ct-bone-surface").unwrap();
        // Soft tissue and air, or bone values in flat regions: nothing.
        assert_eq!(f.max_opacity_box(-1024.0, 149.0, 0.0, 1e5), 0.0);
        assert_eq!(f.max_opacity_box(300.0, 1500.0, 0.0, 20.0), 0.0);
        assert!(close(f.max_opacity_box(-1024.0, 3000.0, 0.0, 1e5), 0.6));
        // Partly into the falloff.
        let m = f.max_opacity_box(0.0, 225.0, 0.0, 1e5);
        assert!(close(m, 0.3), "{m}");
        assert_eq!(f.max_opacity_box(5.0, 4.0, 0.0, 1.0), 0.0, "empty");
        assert_eq!(f.max_opacity_box(f32::NAN, 4.0, 0.0, 1.0), 0.0);
        let t =
            TransferFunction2D::new(vec![tri(0.0, 100.0, [10.0, 100.0], [1.0; 4])], "t").unwrap();
        // Off the apex the largest opacity is at the top gradient of the box.
        assert!(close(t.max_opacity_box(25.0, 30.0, 0.0, 50.0), 0.0));
        assert!(close(t.max_opacity_box(10.0, 30.0, 0.0, 50.0), 0.6));
        assert!(
            close(t.max_opacity_box(10.0, 30.0, 0.0, 5.0), 0.0),
            "below the floor"
        );
        assert!(
            close(t.max_opacity_box(-5.0, 30.0, 0.0, 50.0), 1.0),
            "the centre line"
        );
    }

    #[test]
    fn baked_tables_hit_the_ends_and_correct_the_step() {
        let f = TransferFunction2D::preset("ct-skin-bone").unwrap();
        let t = f
            .bake([-1024.0, 3071.0], [0.0, 2000.0], 256, 64, 1.0)
            .unwrap();
        assert_eq!(t.entries.len(), 256 * 64);
        assert_eq!(t.get(0, 0), f.eval(-1024.0, 0.0));
        assert_eq!(t.get(255, 63), f.eval(3071.0, 2000.0));
        let v = (-1024.0 + 4095.0 * 100.0 / 255.0f64) as f32;
        let g = (2000.0 * 7.0 / 63.0f64) as f32;
        assert_eq!(t.get(100, 7), f.eval(v, g));
        let (l, e) = (t.lookup(v, g), t.get(100, 7));
        assert!((0..4).all(|k| (l[k] - e[k]).abs() < 1e-4), "{l:?} vs {e:?}");
        assert_eq!(t.lookup(-5000.0, -1.0), t.get(0, 0), "clamped");
        assert_eq!(t.lookup(f32::NAN, 1.0), [0.0; 4]);
        let half = f
            .bake([-1024.0, 3071.0], [0.0, 2000.0], 256, 64, 0.5)
            .unwrap();
        for (a, b) in t.entries.iter().zip(&half.entries) {
            assert_eq!(&a[..3], &b[..3]);
            assert_eq!(b[3], correct_opacity(a[3], 0.5));
        }
        assert!(f.bake([0.0, 0.0], [0.0, 1.0], 16, 16, 1.0).is_err());
        assert!(f.bake([0.0, 1.0], [0.0, 1.0], 16, 1, 1.0).is_err());
        assert!(f.bake([0.0, 1.0], [0.0, 1.0], 16, 16, 0.0).is_err());
        assert!(
            f.bake([0.0, 1.0], [0.0, 1.0], 1 << 14, 1 << 14, 1.0)
                .is_err()
        );
    }

    /// Item 9: the bake goes widget by widget over the entries its support covers; every entry
    /// still equals direct evaluation at its node bit for bit (tolerance 0), with overlapping,
    /// opaque, falloff and triangle widgets, widgets reaching beyond the table and one outside
    /// it, at several steps.
    #[test]
    fn baked_tables_equal_direct_evaluation() {
        let mut widgets = vec![
            boxw(
                [100.0, 300.0],
                [0.0, f32::MAX],
                [20.0, 0.0],
                [0.9, 0.5, 0.2, 0.3],
            ),
            boxw(
                [250.0, 400.0],
                [10.0, 50.0],
                [5.0, 4.0],
                [0.1, 0.8, 0.4, 0.6],
            ),
            boxw(
                [380.0, 390.0],
                [0.0, 30.0],
                [0.0, 0.0],
                [1.0, 1.0, 1.0, 1.0],
            ),
            tri(200.0, 120.0, [5.0, 80.0], [0.3, 0.3, 0.9, 0.8]),
            boxw(
                [-500.0, 20.0],
                [40.0, 70.0],
                [30.0, 10.0],
                [0.5, 0.5, 0.5, 0.5],
            ),
            boxw(
                [5000.0, 6000.0],
                [0.0, 10.0],
                [0.0, 0.0],
                [1.0, 0.0, 0.0, 0.9],
            ),
        ];
        for k in 0..40 {
            let v = 10.0 * k as f32;
            widgets.push(boxw(
                [v, v + 3.0],
                [k as f32, 90.0],
                [1.5, 2.0],
                [0.7, 0.2, 0.1, 0.05],
            ));
        }
        let f = TransferFunction2D::new(widgets, "test").unwrap();
        for ratio in [1.0f32, 0.5, 3.0] {
            let (nv, ng) = (301, 77);
            let t = f.bake([-50.0, 700.0], [0.0, 100.0], nv, ng, ratio).unwrap();
            for j in 0..ng {
                let g = (100.0 * j as f64 / (ng - 1) as f64) as f32;
                let g = if j + 1 == ng { 100.0 } else { g };
                for i in 0..nv {
                    let v = (-50.0 + 750.0 * i as f64 / (nv - 1) as f64) as f32;
                    let v = if i + 1 == nv { 700.0 } else { v };
                    let mut want = f.eval(v, g);
                    want[3] = correct_opacity(want[3], ratio);
                    let got = t.get(i, j);
                    assert_eq!(
                        got.map(f32::to_bits),
                        want.map(f32::to_bits),
                        "ratio {ratio} entry ({i}, {j}) at ({v}, {g})"
                    );
                }
            }
        }
    }

    #[test]
    fn presets_and_json_round_trip() {
        for (name, _) in PRESETS_2D {
            let f = TransferFunction2D::preset(name).unwrap();
            let back = TransferFunction2D::from_json(&f.to_json(), name).unwrap();
            assert_eq!(back, f, "{name}");
        }
        let text = r#"{"kind": "2d", "widgets": [
            {"type": "box", "value": [1, 2], "gradient": [0, 3], "rgba": [0.5, 0.5, 0.5, 0.5]},
            {"type": "triangle", "value": 7, "width": 2, "gradient": [0, 1], "rgba": [1, 0, 0, 1]}]}"#;
        let f = TransferFunction2D::from_json(text, "t.json").unwrap();
        assert_eq!(
            f.widgets()[0],
            boxw([1.0, 2.0], [0.0, 3.0], [0.0; 2], [0.5; 4]),
            "falloff defaults to a hard edge"
        );
        assert_eq!(TransferFunction2D::from_json(&f.to_json(), "t").unwrap(), f);
        let e = TransferFunction2D::preset("bone").unwrap_err().to_string();
        assert!(
            e.contains("ct-bone-surface") && e.contains("ct-skin-bone"),
            "{e}"
        );
    }

    #[test]
    fn bad_json_says_which_widget_and_why() {
        let w = |s: &str| format!(r#"{{"kind": "2d", "widgets": [{s}]}}"#);
        let ok_box =
            r#"{"type": "box", "value": [0, 1], "gradient": [0, 1], "rgba": [1, 1, 1, 1]}"#;
        let cases: Vec<(String, &[&str])> = vec![
            (r#"{"kind": "2d", "widgets": []}"#.into(), &["no widgets"]),
            (
                r#"{"points": [[0, 0, 0, 0, 0]]}"#.into(),
                &["1D transfer function", "--tf"],
            ),
            (
                r#"{"kind": "3d", "widgets": []}"#.into(),
                &["kind \"3d\"", "expected"],
            ),
            (
                w(r#"{"type": "circle", "value": 1}"#),
                &["unknown variant `circle`", "box", "triangle", "line 1"],
            ),
            (
                w(r#"{"type": "box", "value": [2, 1], "gradient": [0, 1], "rgba": [1, 1, 1, 1]}"#),
                &["widget 0 (box)", "value [2, 1]", "lo ≤ hi"],
            ),
            (
                format!(
                    r#"{{"kind": "2d", "widgets": [{ok_box}, {{"type": "box", "value": [0, 1], "gradient": [-1, 1], "rgba": [1, 1, 1, 1]}}]}}"#
                ),
                &["widget 1 (box)", "below 0"],
            ),
            (
                w(
                    r#"{"type": "box", "value": [0, 1], "gradient": [0, 1], "falloff": [-1, 0], "rgba": [1, 1, 1, 1]}"#,
                ),
                &["falloff", "value width"],
            ),
            (
                w(
                    r#"{"type": "box", "value": [0, 1], "gradient": [0, 1], "rgba": [1, 1, 1.5, 1]}"#,
                ),
                &["widget 0 (box)", "b = 1.5", "[0, 1]"],
            ),
            (
                w(
                    r#"{"type": "triangle", "value": 0, "width": 0, "gradient": [0, 1], "rgba": [1, 1, 1, 1]}"#,
                ),
                &["widget 0 (triangle)", "width 0", "positive"],
            ),
            (
                w(
                    r#"{"type": "triangle", "value": 0, "width": 1, "gradient": [1, 1], "rgba": [1, 1, 1, 1]}"#,
                ),
                &["gradient [1, 1]", "lo < hi"],
            ),
            (
                w(
                    r#"{"type": "triangle", "value": 1e39, "width": 1, "gradient": [0, 1], "rgba": [1, 1, 1, 1]}"#,
                ),
                &["widget 0", "f32 range"],
            ),
            (
                w(
                    r#"{"type": "box", "value": [0, 1], "gradient": [0, 1], "rgba": [1, 1, 1, 1], "opacity": 1}"#,
                ),
                &["unknown field `opacity`"],
            ),
            (
                w(r#"{"type": "triangle", "value": 0, "gradient": [0, 1], "rgba": [1, 1, 1, 1]}"#),
                &["missing field `width`"],
            ),
            ("{\"kind\": \"2d\"".into(), &["EOF", "expected {\"kind\""]),
        ];
        for (text, needles) in cases {
            let e = TransferFunction2D::from_json(&text, "tf2d.json")
                .unwrap_err()
                .to_string();
            assert!(e.starts_with("tf2d.json: "), "{e}");
            for n in needles {
                assert!(e.contains(n), "{text}: {e}");
            }
        }
    }

    #[test]
    fn gradient_bound_covers_a_ramp() {
        // x + 2y + 3z per voxel at spacing (0.5, 1, 2): gradient (2, 2, 1.5) per world unit.
        // Over a 4³ block the values span 0..18.
        let b = gradient_bound([0.0, 18.0], [0.5, 1.0, 2.0]);
        let g = (4.0f32 + 4.0 + 2.25).sqrt();
        assert!(b >= g, "{b} < {g}");
        assert_eq!(gradient_bound([1.0, 0.0], [1.0; 3]), 0.0);
        assert_eq!(gradient_bound([f32::NAN, 0.0], [1.0; 3]), 0.0);
    }

    mod properties {
        use super::*;
        use proptest::prelude::*;

        fn any_widget() -> impl Strategy<Value = Widget> {
            let rgba = prop::array::uniform4(0.0f32..=1.0);
            prop_oneof![
                (
                    -1000.0f32..1000.0,
                    0.0f32..500.0,
                    0.0f32..100.0,
                    0.0f32..100.0,
                    prop::array::uniform2(prop_oneof![Just(0.0f32), 0.0f32..100.0]),
                    rgba.clone()
                )
                    .prop_map(|(v, dv, g, dg, falloff, rgba)| boxw(
                        [v, v + dv],
                        [g, g + dg],
                        falloff,
                        rgba
                    )),
                (
                    -1000.0f32..1000.0,
                    0.1f32..800.0,
                    prop_oneof![Just(0.0f32), 0.0f32..50.0],
                    0.1f32..150.0,
                    rgba
                )
                    .prop_map(|(v, w, g, dg, rgba)| tri(v, w, [g, g + dg], rgba)),
            ]
        }

        fn any_tf() -> impl Strategy<Value = TransferFunction2D> {
            prop::collection::vec(any_widget(), 1..5)
                .prop_map(|w| TransferFunction2D::new(w, "p").unwrap())
        }

        proptest! {
            #![proptest_config(ProptestConfig { failure_persistence: None, rng_seed: proptest::test_runner::RngSeed::Fixed(7), ..ProptestConfig::default() })]

            /// No point of a dense grid over the box (its edges and the widgets' apexes, edges
            /// and centres included) has more opacity than max_opacity_box.
            #[test]
            fn max_opacity_box_never_under_reports(
                f in any_tf(), v in -1500.0f32..1500.0, dv in 0.0f32..1000.0,
                g in 0.0f32..200.0, dg in 0.0f32..200.0
            ) {
                let (vlo, vhi, glo, ghi) = (v, v + dv, g, g + dg);
                let m = f.max_opacity_box(vlo, vhi, glo, ghi);
                prop_assert!((0.0..=1.0).contains(&m));
                let n = 41;
                let mut vs: Vec<f32> = (0..n).map(|i| vlo + (vhi - vlo) * i as f32 / (n - 1) as f32).collect();
                let mut gs: Vec<f32> = (0..n).map(|i| glo + (ghi - glo) * i as f32 / (n - 1) as f32).collect();
                // The points where the maxima sit, where they fall in the box.
                for w in f.widgets() {
                    let [[a, b], [c, d]] = w.support();
                    let mids = match w {
                        Widget::Box(bx) => [bx.value[0], bx.value[1], bx.gradient[0], bx.gradient[1]],
                        Widget::Triangle(t) => [t.value, t.value, t.gradient[0], t.gradient[1]],
                    };
                    vs.extend([a, b, mids[0], mids[1]].into_iter().filter(|x| (vlo..=vhi).contains(x)));
                    gs.extend([c, d, mids[2], mids[3]].into_iter().filter(|x| (glo..=ghi).contains(x)));
                }
                let mut seen = 0.0f32;
                for &x in &vs {
                    for &y in &gs {
                        let o = f.eval(x, y)[3];
                        prop_assert!(o <= m, "eval({x}, {y}) = {o} > bound {m}");
                        seen = seen.max(o);
                    }
                }
                // One widget: the bound is attained (at a point of the grid or between points).
                if f.widgets().len() == 1 && seen == 0.0 && m > 0.0 {
                    // The maximum sits between grid points; it is still in (0, 1].
                    prop_assert!(m <= f.widgets()[0].rgba()[3]);
                }
            }

            /// Evaluation stays in [0, 1] everywhere, NaN-free, for every finite or infinite input.
            #[test]
            fn eval_is_in_range(f in any_tf(), v in prop::num::f32::ANY, g in prop::num::f32::ANY) {
                let c = f.eval(v, g);
                for x in c {
                    prop_assert!((0.0..=1.0).contains(&x), "{c:?}");
                }
            }
        }
    }
}
