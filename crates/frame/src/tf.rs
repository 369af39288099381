//! 1D transfer functions: piecewise-linear RGBA over data values.
//!
//! Colours are straight (not premultiplied) RGB in [0, 1]; alpha in [0, 1] is the opacity of one
//! *reference step* along a ray (a renderer defines its reference step, e.g. one level-0 voxel, and
//! corrects for other steps with [`correct_opacity`]). Between control points the RGBA is linear in
//! the value; below the first point it is the first point's, above the last the last's. Two points
//! may share a value (a step): the function is right-continuous there, taking the later point at the
//! value itself. A NaN value maps to transparent black, the rule every renderer of the project uses
//! for NaN voxels.
//!
//! JSON form (`--tf tf.json`): `{"points": [[value, r, g, b, a], ...]}` with values non-decreasing.

use serde::{Deserialize, Serialize};

/// One control point: a data value and its RGBA.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ControlPoint {
    /// The data value (in the store's units: HU for CT, raw values otherwise).
    pub value: f32,
    /// Straight RGB in [0, 1] and the opacity per reference step in [0, 1].
    pub rgba: [f32; 4],
}

/// What is wrong with a transfer function: where it came from, the point, and what to do.
#[derive(Debug, thiserror::Error)]
pub enum TfError {
    /// The text is not a transfer function in the JSON form.
    #[error(
        "{source_name}: not a transfer function ({detail}); expected {{\"points\": [[value, r, g, b, a], ...]}}"
    )]
    Parse {
        /// The file or "transfer function".
        source_name: String,
        /// The JSON parser's message, with line and column.
        detail: String,
    },
    /// A point or a parameter is out of its range.
    #[error("{source_name}: {reason}")]
    Invalid {
        /// The file, preset or "transfer function".
        source_name: String,
        /// What is wrong and what would be accepted.
        reason: String,
    },
    /// No preset of that name.
    #[error("no transfer function preset {name:?}; the presets are {}", PRESETS.iter().map(|p| p.0).collect::<Vec<_>>().join(", "))]
    UnknownPreset {
        /// The name asked for.
        name: String,
    },
}

/// The presets, by name, with what they show. CT presets are in Hounsfield units; `mri` and `grey`
/// span the range they are given (the volume's value range, or a window).
pub const PRESETS: &[(&str, &str)] = &[
    (
        "ct-bone",
        "CT in HU: air and soft tissue transparent (below 150 HU), bone from ivory to white",
    ),
    (
        "ct-soft",
        "CT in HU: faint fat and soft tissue, organs with contrast, bone nearly opaque",
    ),
    (
        "mri",
        "over the value range: background transparent, tissue from dim to bright",
    ),
    (
        "grey",
        "over the value range: black and transparent to white and opaque, linearly",
    ),
];

/// A 1D transfer function (see the module documentation for its rules).
#[derive(Clone, Debug, PartialEq)]
pub struct TransferFunction {
    points: Vec<ControlPoint>,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct TfJson {
    points: Vec<[f64; 5]>,
}

const TRANSPARENT: [f32; 4] = [0.0; 4];

impl TransferFunction {
    /// A transfer function of `points` (at least one), with values finite and non-decreasing and
    /// every channel in [0, 1]. `source_name` names where they came from in errors.
    pub fn new(points: Vec<ControlPoint>, source_name: &str) -> Result<Self, TfError> {
        let invalid = |reason: String| TfError::Invalid {
            source_name: source_name.to_string(),
            reason,
        };
        if points.is_empty() {
            return Err(invalid(
                "no control points; give at least one [value, r, g, b, a]".into(),
            ));
        }
        for (i, p) in points.iter().enumerate() {
            if !p.value.is_finite() {
                return Err(invalid(format!(
                    "point {i}: value {} is not a finite number",
                    p.value
                )));
            }
            if let Some(c) = p.rgba.iter().position(|c| !(0.0..=1.0).contains(c)) {
                return Err(invalid(format!(
                    "point {i} (value {}): {} = {} is outside [0, 1]; colours and opacities are \
                     fractions",
                    p.value,
                    ["r", "g", "b", "a"][c],
                    p.rgba[c]
                )));
            }
            if i > 0 && p.value < points[i - 1].value {
                return Err(invalid(format!(
                    "point {i}: value {} is below the previous point's {}; list points by \
                     increasing value",
                    p.value,
                    points[i - 1].value
                )));
            }
        }
        Ok(TransferFunction { points })
    }

    /// Parses the JSON form; `source_name` (the file) is named in errors.
    pub fn from_json(text: &str, source_name: &str) -> Result<Self, TfError> {
        let j: TfJson = serde_json::from_str(text).map_err(|e| TfError::Parse {
            source_name: source_name.to_string(),
            // serde names the Rust type it expected; say what the file should hold.
            detail: e.to_string().replace("struct TfJson", "a JSON object"),
        })?;
        let mut points = Vec::with_capacity(j.points.len());
        for (i, [v, r, g, b, a]) in j.points.into_iter().enumerate() {
            // Values beyond f32 would become infinite and be refused by `new`; say why here.
            if v.is_finite() && (v as f32).is_infinite() {
                return Err(TfError::Invalid {
                    source_name: source_name.to_string(),
                    reason: format!("point {i}: value {v} is beyond the f32 range of voxel values"),
                });
            }
            points.push(ControlPoint {
                value: v as f32,
                rgba: [r as f32, g as f32, b as f32, a as f32],
            });
        }
        Self::new(points, source_name)
    }

    /// The JSON form, which [`TransferFunction::from_json`] reads back to the same function.
    pub fn to_json(&self) -> String {
        let j = TfJson {
            points: self
                .points
                .iter()
                .map(|p| {
                    let [r, g, b, a] = p.rgba.map(f64::from);
                    [f64::from(p.value), r, g, b, a]
                })
                .collect(),
        };
        serde_json::to_string_pretty(&j).expect("numbers serialize")
    }

    /// The preset `name` (see [`PRESETS`]); `range` is the value range that `mri` and `grey` span
    /// (CT presets are absolute, in HU, and ignore it). A range of one value (a constant volume,
    /// a one-voxel store) is widened to `value ± max(|value|·10⁻³, 1)` (within f32), so that value
    /// sits in the middle of the preset; the points are placed in f64, so a range as wide as
    /// f32's (±3.4e38) gives finite, ordered points.
    pub fn preset(name: &str, range: [f32; 2]) -> Result<Self, TfError> {
        let p = |value: f32, rgba: [f32; 4]| ControlPoint { value, rgba };
        let relative = |name: &str, pts: &[(f32, [f32; 4])]| {
            let [lo, hi] = range;
            if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
                return Err(TfError::Invalid {
                    source_name: format!("preset {name}"),
                    reason: format!(
                        "value range [{lo}, {hi}] is not an interval of finite numbers; the \
                         preset spans the volume's range"
                    ),
                });
            }
            let (mut lo, mut hi) = (f64::from(lo), f64::from(hi));
            if lo == hi {
                let w = (lo.abs() * 1e-3).max(1.0);
                let max = f64::from(f32::MAX);
                (lo, hi) = ((lo - w).max(-max), (hi + w).min(max));
            }
            let pts = pts
                .iter()
                .map(|&(t, rgba)| p((lo + (hi - lo) * f64::from(t)) as f32, rgba))
                .collect();
            Self::new(pts, &format!("preset {name}"))
        };
        match name {
            "ct-bone" => Self::new(
                vec![
                    p(150.0, [0.90, 0.82, 0.70, 0.0]),
                    p(300.0, [0.95, 0.88, 0.76, 0.25]),
                    p(700.0, [1.0, 0.97, 0.92, 0.8]),
                    p(2000.0, [1.0, 1.0, 1.0, 0.95]),
                ],
                "preset ct-bone",
            ),
            "ct-soft" => Self::new(
                vec![
                    p(-600.0, [0.0, 0.0, 0.0, 0.0]),
                    p(-100.0, [0.90, 0.72, 0.50, 0.01]),
                    p(40.0, [0.80, 0.35, 0.30, 0.04]),
                    p(150.0, [0.95, 0.55, 0.45, 0.08]),
                    p(300.0, [1.0, 0.95, 0.85, 0.6]),
                    p(1500.0, [1.0, 1.0, 1.0, 0.85]),
                ],
                "preset ct-soft",
            ),
            "mri" => relative(
                "mri",
                &[
                    (0.1, [0.2, 0.2, 0.25, 0.0]),
                    (0.35, [0.75, 0.6, 0.5, 0.08]),
                    (0.7, [1.0, 0.9, 0.8, 0.4]),
                    (1.0, [1.0, 1.0, 1.0, 0.8]),
                ],
            ),
            "grey" => relative(
                "grey",
                &[(0.0, [0.0, 0.0, 0.0, 0.0]), (1.0, [1.0, 1.0, 1.0, 1.0])],
            ),
            _ => Err(TfError::UnknownPreset {
                name: name.to_string(),
            }),
        }
    }

    /// Window/level as a transfer function: black and transparent at `center − width/2`, white and
    /// opaque at `center + width/2`, linear between (the grey ramp of slicing, as a DVR transfer
    /// function).
    pub fn window(center: f32, width: f32) -> Result<Self, TfError> {
        if !(center.is_finite() && width.is_finite() && width > 0.0) {
            return Err(TfError::Invalid {
                source_name: "window".into(),
                reason: format!(
                    "center {center}, width {width}: the center must be a finite value and the \
                     width a positive one"
                ),
            });
        }
        let (lo, hi) = (center - width / 2.0, center + width / 2.0);
        Self::new(
            vec![
                ControlPoint {
                    value: lo,
                    rgba: [0.0; 4],
                },
                ControlPoint {
                    value: hi,
                    rgba: [1.0; 4],
                },
            ],
            "window",
        )
    }

    /// The control points, by value.
    pub fn points(&self) -> &[ControlPoint] {
        &self.points
    }

    /// The RGBA at `value` (see the module documentation: clamped beyond the ends, right-continuous
    /// at steps, NaN transparent).
    pub fn eval(&self, value: f32) -> [f32; 4] {
        if value.is_nan() {
            return TRANSPARENT;
        }
        let pts = &self.points;
        // The first point above `value`; the segment is [i − 1, i].
        let i = pts.partition_point(|p| p.value <= value);
        if i == 0 {
            return pts[0].rgba;
        }
        if i == pts.len() {
            return pts[i - 1].rgba;
        }
        let (a, b) = (&pts[i - 1], &pts[i]);
        // a.value ≤ value < b.value, so the width is positive; in f64 where it is wider than
        // f32 can hold (points near ±3.4e38).
        let width = b.value - a.value;
        let t = if width.is_finite() {
            (value - a.value) / width
        } else {
            ((f64::from(value) - f64::from(a.value)) / (f64::from(b.value) - f64::from(a.value)))
                as f32
        };
        std::array::from_fn(|c| a.rgba[c] + (b.rgba[c] - a.rgba[c]) * t)
    }

    /// The largest value at or below which the opacity is 0 everywhere (`None` where the first
    /// point is already opaque, as every value below it is too). A maximum projection may leave
    /// out what lies at or below it: a ray whose maximum does is transparent however large that
    /// maximum is.
    pub fn opacity_floor(&self) -> Option<f32> {
        let k = self.points.iter().position(|p| p.rgba[3] > 0.0)?;
        if k == 0 {
            return None;
        }
        let (zero, first) = (self.points[k - 1].value, self.points[k].value);
        // At a step the value itself takes the opaque side (right-continuous).
        Some(if zero < first { zero } else { zero.next_down() })
    }

    /// The smallest value at or above which the opacity is 0 everywhere (`None` where the last
    /// point is opaque): what a minimum projection may leave out.
    pub fn opacity_ceiling(&self) -> Option<f32> {
        let k = self.points.iter().rposition(|p| p.rgba[3] > 0.0)?;
        // Right-continuous: a step down to 0 at x is 0 at x itself.
        self.points.get(k + 1).map(|p| p.value)
    }

    /// The largest opacity over the values `[lo, hi]` (0 when the interval is empty, `lo > hi`, as
    /// the range of an all-NaN brick is). A brick whose footprint range gets 0 contributes nothing
    /// under this function at any level: empty-space skipping.
    pub fn max_opacity(&self, lo: f32, hi: f32) -> f32 {
        if lo.is_nan() || hi.is_nan() || lo > hi {
            return 0.0;
        }
        // Piecewise linear: the maximum is at an end or at a control point inside (both sides of a
        // step, as both are values the function takes or approaches).
        let inside = self
            .points
            .iter()
            .filter(|p| p.value >= lo && p.value <= hi)
            .map(|p| p.rgba[3]);
        inside
            .chain([self.eval(lo)[3], self.eval(hi)[3]])
            .fold(0.0, f32::max)
    }

    /// How far apart, per channel, the pixels of a projection can be whose values lie in
    /// `[lo, hi]` (ends may be infinite; 0 for an empty or NaN interval): the range of
    /// `c(v)·a(v) + background·(1 − a(v))` (the colour `c` and opacity `a` at `v` composited over
    /// `background`, as a maximum, minimum or average projection draws value `v`) over the
    /// interval. Exact: between control points each channel is a quadratic in `v`, so its extremes
    /// are at the interval's ends, at control points (both sides of a step) and at a vertex.
    pub fn colour_range(&self, lo: f32, hi: f32, background: [f32; 3]) -> [f32; 3] {
        if lo.is_nan() || hi.is_nan() || lo > hi {
            return [0.0; 3];
        }
        let bg = background.map(f64::from);
        let pixel = |c: [f32; 4]| -> [f64; 3] {
            let a = f64::from(c[3]);
            std::array::from_fn(|k| f64::from(c[k]) * a + bg[k] * (1.0 - a))
        };
        let (mut mn, mut mx) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
        let mut take = |p: [f64; 3]| {
            for k in 0..3 {
                mn[k] = mn[k].min(p[k]);
                mx[k] = mx[k].max(p[k]);
            }
        };
        take(pixel(self.eval(lo)));
        take(pixel(self.eval(hi)));
        for p in self
            .points
            .iter()
            .filter(|p| p.value >= lo && p.value <= hi)
        {
            take(pixel(p.rgba));
        }
        // The vertex of each channel's quadratic on each segment meeting the interval:
        // q(t) = (c0 + dc·t)(a0 + da·t) + bg·(1 − a0 − da·t), t ∈ [0, 1] along the segment.
        for w in self.points.windows(2) {
            let (a, b) = (&w[0], &w[1]);
            if !(a.value < b.value && b.value >= lo && a.value <= hi) {
                continue;
            }
            let width = f64::from(b.value) - f64::from(a.value);
            let t_of = |v: f32| ((f64::from(v) - f64::from(a.value)) / width).clamp(0.0, 1.0);
            let (t0, t1) = (t_of(lo), t_of(hi));
            let (a0, da) = (
                f64::from(a.rgba[3]),
                f64::from(b.rgba[3]) - f64::from(a.rgba[3]),
            );
            for k in 0..3 {
                let (c0, dc) = (
                    f64::from(a.rgba[k]),
                    f64::from(b.rgba[k]) - f64::from(a.rgba[k]),
                );
                let curve = 2.0 * dc * da;
                let t = if curve != 0.0 {
                    (bg[k] * da - dc * a0 - c0 * da) / curve
                } else {
                    f64::NAN
                };
                if t > t0 && t < t1 {
                    let q = (c0 + dc * t) * (a0 + da * t) + bg[k] * (1.0 - a0 - da * t);
                    mn[k] = mn[k].min(q);
                    mx[k] = mx[k].max(q);
                }
            }
        }
        std::array::from_fn(|k| (mx[k] - mn[k]).max(0.0) as f32)
    }

    /// The Lipschitz constant of the opacity over `[lo, hi]`: the steepest `|Δa / Δvalue|` of a
    /// segment meeting the interval (infinite across a step that changes the opacity, 0 for an
    /// empty interval). A brick whose data error bound is `e` changes a sample's opacity by at most
    /// `lipschitz(min − e, max + e) · e`.
    pub fn lipschitz(&self, lo: f32, hi: f32) -> f64 {
        if lo.is_nan() || hi.is_nan() || lo > hi {
            return 0.0;
        }
        self.points
            .windows(2)
            .filter(|w| w[1].value >= lo && w[0].value <= hi)
            .map(|w| {
                let da = (f64::from(w[1].rgba[3]) - f64::from(w[0].rgba[3])).abs();
                let dv = f64::from(w[1].value) - f64::from(w[0].value);
                if da == 0.0 {
                    0.0
                } else if dv == 0.0 {
                    f64::INFINITY
                } else {
                    da / dv
                }
            })
            .fold(0.0, f64::max)
    }

    /// A lookup table of `n ≥ 2` entries at evenly spaced values from `lo` to `hi` (inclusive), with
    /// the opacity corrected for a ray step of `step_ratio` reference steps (1 for none): what the
    /// CPU ray caster indexes and the GPU renderer uploads as a texture.
    pub fn bake(
        &self,
        lo: f32,
        hi: f32,
        n: usize,
        step_ratio: f32,
    ) -> Result<Vec<[f32; 4]>, TfError> {
        if n < 2 || !(lo.is_finite() && hi.is_finite() && lo < hi) {
            return Err(TfError::Invalid {
                source_name: "transfer function table".into(),
                reason: format!(
                    "{n} entries over [{lo}, {hi}]: a table needs at least 2 entries over an \
                     interval of two different finite values"
                ),
            });
        }
        if !(step_ratio.is_finite() && step_ratio > 0.0) {
            return Err(TfError::Invalid {
                source_name: "transfer function table".into(),
                reason: format!("step ratio {step_ratio}: must be a positive finite number"),
            });
        }
        let span = f64::from(hi) - f64::from(lo);
        Ok((0..n)
            .map(|i| {
                // The ends exactly, the rest in f64 so that no entry drifts.
                let v = if i + 1 == n {
                    hi
                } else {
                    (f64::from(lo) + span * i as f64 / (n - 1) as f64) as f32
                };
                let mut c = self.eval(v);
                c[3] = correct_opacity(c[3], step_ratio);
                c
            })
            .collect())
    }
}

/// The opacity of a step `ratio` times the reference step for a reference opacity `alpha`:
/// `1 − (1 − alpha)^ratio`, so that compositing `k` steps of `ratio / k` equals one of `ratio`.
/// Always in [0, 1], never NaN: a NaN alpha or a ratio that is not positive gives 0, an infinite
/// ratio gives 1 for any positive alpha.
pub fn correct_opacity(alpha: f32, ratio: f32) -> f32 {
    if alpha.is_nan() || ratio.is_nan() || ratio <= 0.0 {
        return 0.0;
    }
    let a = alpha.clamp(0.0, 1.0);
    // Transparent stays transparent at any step (∞ · ln 1 would be NaN below).
    if ratio == 1.0 || a == 0.0 {
        return a;
    }
    // ln_1p keeps small opacities and small ratios accurate: 1 − e^{ratio · ln(1 − a)}.
    let l = f64::from(-a).ln_1p();
    (-(f64::from(ratio) * l).exp_m1()).clamp(0.0, 1.0) as f32
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tf(points: &[(f32, [f32; 4])]) -> TransferFunction {
        TransferFunction::new(
            points
                .iter()
                .map(|&(value, rgba)| ControlPoint { value, rgba })
                .collect(),
            "test",
        )
        .unwrap()
    }

    #[test]
    fn eval_is_exact_at_points_linear_between_and_clamped_beyond() {
        let f = tf(&[
            (0.0, [0.0, 0.0, 0.0, 0.0]),
            (10.0, [1.0, 0.5, 0.25, 0.8]),
            (20.0, [0.0, 1.0, 1.0, 0.4]),
        ]);
        assert_eq!(f.eval(0.0), [0.0; 4]);
        assert_eq!(f.eval(10.0), [1.0, 0.5, 0.25, 0.8]);
        assert_eq!(f.eval(5.0), [0.5, 0.25, 0.125, 0.4]);
        assert_eq!(f.eval(15.0), [0.5, 0.75, 0.625, 0.6]);
        assert_eq!(f.eval(-1e30), [0.0; 4]);
        assert_eq!(f.eval(1e30), [0.0, 1.0, 1.0, 0.4]);
        assert_eq!(f.eval(f32::INFINITY), [0.0, 1.0, 1.0, 0.4]);
        assert_eq!(f.eval(f32::NAN), [0.0; 4]);
        // One point: constant.
        let c = tf(&[(3.0, [0.2, 0.4, 0.6, 0.5])]);
        assert_eq!(c.eval(-7.0), c.eval(9.0));
    }

    #[test]
    fn steps_are_right_continuous_and_bounded_on_both_sides() {
        let f = tf(&[
            (0.0, [0.0, 0.0, 0.0, 0.0]),
            (100.0, [0.0, 0.0, 0.0, 0.0]),
            (100.0, [1.0, 1.0, 1.0, 0.9]),
            (200.0, [1.0, 1.0, 1.0, 0.9]),
        ]);
        assert_eq!(f.eval(99.999)[3], 0.0);
        assert_eq!(f.eval(100.0)[3], 0.9);
        assert_eq!(f.max_opacity(0.0, 99.9), 0.0);
        assert_eq!(f.max_opacity(0.0, 100.0), 0.9);
        assert_eq!(f.lipschitz(0.0, 99.0), 0.0);
        assert_eq!(f.lipschitz(50.0, 150.0), f64::INFINITY);
        assert_eq!(f.lipschitz(101.0, 150.0), 0.0);
    }

    #[test]
    fn ct_bone_skips_air_and_soft_tissue() {
        let f = TransferFunction::preset("ct-bone", [-1024.0, 3071.0]).unwrap();
        assert_eq!(f.max_opacity(-1024.0, 150.0), 0.0, "air to soft tissue");
        assert!(f.max_opacity(-1024.0, 400.0) > 0.0, "a brick reaching bone");
        assert_eq!(
            f.max_opacity(f32::INFINITY, f32::NEG_INFINITY),
            0.0,
            "all NaN"
        );
        for (name, _) in PRESETS {
            let f = TransferFunction::preset(name, [0.0, 4095.0]).unwrap();
            let back = TransferFunction::from_json(&f.to_json(), name).unwrap();
            assert_eq!(back, f, "{name} round-trips through JSON");
        }
        let e = TransferFunction::preset("bone", [0.0, 1.0])
            .unwrap_err()
            .to_string();
        assert!(e.contains("ct-bone") && e.contains("grey"), "{e}");
        let e = TransferFunction::preset("grey", [5.0, f32::NAN])
            .unwrap_err()
            .to_string();
        assert!(e.contains("preset grey") && e.contains("[5, NaN]"), "{e}");
    }

    /// Item 15: the relative presets of a constant volume (one value), of a one-voxel store and
    /// of a range as wide as f32's give valid functions with finite, ordered points that show the
    /// data, and huge values evaluate to numbers (before: "preset grey: point 0: value NaN" for
    /// ±3.4e38, and an error for one value).
    #[test]
    fn relative_presets_of_degenerate_and_huge_ranges_are_valid() {
        for name in ["grey", "mri"] {
            for range in [
                [5.0f32, 5.0],
                [0.0, 0.0],
                [-1e-30, -1e-30],
                [f32::MAX, f32::MAX],
                [f32::MIN, f32::MIN],
                [f32::MIN, f32::MAX],
                [-1e38, 3e38],
                [0.0, f32::MAX],
            ] {
                let f = TransferFunction::preset(name, range)
                    .unwrap_or_else(|e| panic!("{name} over {range:?}: {e}"));
                let pts = f.points();
                assert!(pts.iter().all(|p| p.value.is_finite()), "{name} {range:?}");
                assert!(
                    pts.windows(2).all(|w| w[0].value < w[1].value),
                    "{name} {range:?}"
                );
                let [lo, hi] = range;
                for v in [lo, hi, lo / 2.0 + hi / 2.0, f32::MAX, f32::MIN, 0.0] {
                    let c = f.eval(v);
                    assert!(
                        c.iter().all(|x| (0.0..=1.0).contains(x)),
                        "{name} {range:?} {v}: {c:?}"
                    );
                }
                // The range's own values are covered: the last point at or above it, and for
                // grey (0 to 1 of the range) the first at or below (a constant strictly inside).
                assert!(pts[pts.len() - 1].value >= hi, "{name} {range:?}");
                if name == "grey" {
                    assert!(pts[0].value <= lo, "{name} {range:?}");
                    if lo == hi {
                        assert!(pts[0].value < lo || hi < pts[1].value, "{name} {range:?}");
                    }
                }
                assert_eq!(
                    TransferFunction::from_json(&f.to_json(), name).unwrap(),
                    f,
                    "{name} {range:?} round-trips"
                );
            }
        }
        // A constant volume shows in grey: its value sits halfway up the ramp.
        let g = TransferFunction::preset("grey", [7.0, 7.0]).unwrap();
        assert_eq!(g.eval(7.0), [0.5; 4]);
        // Across f32's whole range, the middle of the ramp is the middle of the range.
        let g = TransferFunction::preset("grey", [f32::MIN, f32::MAX]).unwrap();
        assert!((g.eval(0.0)[3] - 0.5).abs() < 1e-6, "{:?}", g.eval(0.0));
        assert!(
            (g.eval(1.7e38)[3] - 0.75).abs() < 1e-3,
            "{:?}",
            g.eval(1.7e38)
        );
    }

    #[test]
    fn bad_functions_say_which_point_and_why() {
        let cases: [(&str, &[&str]); 7] = [
            ("{\"points\": []}", &["no control points"]),
            (
                "{\"points\": [[1, 0, 0, 0, 0], [0, 0, 0, 0, 0]]}",
                &["point 1", "increasing"],
            ),
            (
                "{\"points\": [[1, 0, 0, 1.5, 0]]}",
                &["point 0", "b = 1.5", "[0, 1]"],
            ),
            ("{\"points\": [[1, 0, 0, 0, -0.1]]}", &["a = -0.1"]),
            (
                "{\"points\": [[1e39, 0, 0, 0, 0]]}",
                &["point 0", "f32 range"],
            ),
            (
                "{\"points\": [[1, 0, 0, 0]]}",
                &["tf.json", "line 1", "expected"],
            ),
            ("{\"pts\": []}", &["tf.json", "unknown field"]),
        ];
        for (text, needles) in cases {
            let e = TransferFunction::from_json(text, "tf.json")
                .unwrap_err()
                .to_string();
            for n in needles {
                assert!(e.contains(n), "{text}: {e}");
            }
            assert!(e.starts_with("tf.json"), "{e}");
        }
        assert!(TransferFunction::window(100.0, 0.0).is_err());
        assert!(TransferFunction::window(f32::NAN, 10.0).is_err());
        let w = TransferFunction::window(40.0, 400.0).unwrap();
        assert_eq!(w.eval(-160.0), [0.0; 4]);
        assert_eq!(w.eval(40.0), [0.5; 4]);
        assert_eq!(w.eval(240.0), [1.0; 4]);
    }

    #[test]
    fn opacity_correction_composes_and_stays_in_range() {
        for &a in &[0.0f32, 1e-6, 0.01, 0.3, 0.9, 0.999_999, 1.0] {
            assert_eq!(correct_opacity(a, 1.0), a);
            for &r in &[1e-6f32, 0.01, 0.25, 0.5, 2.0, 7.0, 1e6] {
                let c = correct_opacity(a, r);
                assert!((0.0..=1.0).contains(&c), "a {a} r {r}: {c}");
                // Two steps of r equal one of 2r: 1 − (1 − c)² = correct(a, 2r).
                let two = 1.0 - (1.0 - f64::from(c)).powi(2);
                let want = f64::from(correct_opacity(a, 2.0 * r));
                assert!((two - want).abs() <= 2e-7, "a {a} r {r}: {two} vs {want}");
            }
        }
        assert_eq!(correct_opacity(f32::NAN, 1.0), 0.0);
        assert_eq!(correct_opacity(0.5, f32::NAN), 0.0);
        assert_eq!(correct_opacity(0.5, 0.0), 0.0);
        assert_eq!(correct_opacity(0.5, -1.0), 0.0);
        assert_eq!(correct_opacity(0.5, f32::INFINITY), 1.0);
        assert_eq!(correct_opacity(0.0, f32::INFINITY), 0.0);
        // A small opacity at a small step keeps its digits (1 − (1 − a)^r ≈ a·r).
        let c = correct_opacity(1e-6, 1e-3);
        assert!((f64::from(c) / 1e-9 - 1.0).abs() < 1e-3, "{c}");
    }

    #[test]
    fn baked_tables_hit_the_ends_and_correct_the_step() {
        let f = TransferFunction::preset("ct-soft", [-1024.0, 3071.0]).unwrap();
        let t = f.bake(-1024.0, 3071.0, 4096, 1.0).unwrap();
        assert_eq!(t.len(), 4096);
        assert_eq!(t[0], f.eval(-1024.0));
        assert_eq!(t[4095], f.eval(3071.0));
        let half = f.bake(-1024.0, 3071.0, 4096, 0.5).unwrap();
        for (a, b) in t.iter().zip(&half) {
            assert_eq!(&a[..3], &b[..3]);
            assert_eq!(b[3], correct_opacity(a[3], 0.5));
        }
        assert!(f.bake(0.0, 0.0, 16, 1.0).is_err());
        assert!(f.bake(0.0, 1.0, 1, 1.0).is_err());
        assert!(f.bake(0.0, 1.0, 16, 0.0).is_err());
    }

    mod properties {
        use super::*;
        use proptest::prelude::*;

        fn any_tf() -> impl Strategy<Value = TransferFunction> {
            prop::collection::vec(
                (-1000.0f32..1000.0, prop::array::uniform4(0.0f32..=1.0)),
                1..8,
            )
            .prop_map(|mut pts| {
                pts.sort_by(|a, b| a.0.total_cmp(&b.0));
                // Sometimes a step: two points at one value.
                if pts.len() > 2 {
                    pts[2].0 = pts[1].0;
                }
                tf(&pts)
            })
        }

        proptest! {
            #![proptest_config(ProptestConfig { failure_persistence: None, rng_seed: proptest::test_runner::RngSeed::Fixed(5), ..ProptestConfig::default() })]

            /// No sample in the interval exceeds max_opacity, and some candidate attains it; no
            /// pair of samples changes faster than the Lipschitz bound.
            #[test]
            fn max_opacity_and_lipschitz_bound_every_sample(
                f in any_tf(), a in -1200.0f32..1200.0, w in 0.0f32..800.0
            ) {
                let (lo, hi) = (a, a + w);
                let m = f.max_opacity(lo, hi);
                let l = f.lipschitz(lo, hi);
                let n = 257;
                let vals: Vec<f32> = (0..n).map(|i| lo + (hi - lo) * i as f32 / (n - 1) as f32).collect();
                let mut seen = 0.0f32;
                for &v in &vals {
                    let o = f.eval(v.clamp(lo, hi))[3];
                    prop_assert!(o <= m, "eval({v}) = {o} > max_opacity {m}");
                    seen = seen.max(o);
                }
                // Attained at an end or at a control point inside (the right side of a step).
                let attained = f.points().iter().any(|p| p.value >= lo && p.value <= hi && p.rgba[3] == m)
                    || f.eval(lo)[3] == m || f.eval(hi)[3] == m;
                prop_assert!(attained);
                for pair in vals.windows(2) {
                    let (x, y) = (pair[0], pair[1]);
                    if y <= x {
                        continue;
                    }
                    let d = (f64::from(f.eval(y)[3]) - f64::from(f.eval(x)[3])).abs();
                    prop_assert!(d <= l * f64::from(y - x) + 1e-5, "{x}..{y}: {d} over L {l}");
                }
            }
        }
    }
}
