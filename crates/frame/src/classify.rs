//! The transfer function as the ray caster applies it: a table over the transfer function's own
//! domain (its first to its last control point), the visibility of a value interval (empty-space
//! skipping), and the table's slope (the first-order error estimate of level of detail).
//!
//! The table never spans the data: one voxel of 1e30 in a volume of ordinary values would put
//! every ordinary value into the first cell of a table over the store's range. Values beyond the
//! domain take the end points' classification, as [`TransferFunction::eval`] clamps.

use crate::{TransferFunction, correct_opacity};

/// Entries of the classification table.
pub const TABLE: usize = 4096;

/// The transfer function as a lookup table over its domain (linear between 4096 entries; exact
/// away from the table cells holding control points; values beyond the domain clamp to its ends),
/// or exact evaluation where the domain is a single value (one point, or a step at one value).
pub struct Classifier {
    tf: TransferFunction,
    ratio: f32,
    table: Vec<[f32; 4]>,
    /// Per table cell `k` (between entries `k` and `k + 1`), the largest change per data unit of a
    /// premultiplied channel (`α·r`, `α·g`, `α·b`, `α`) of the step-corrected classification.
    slope: Vec<f32>,
    /// The domain's first value, and table cells per data unit (in f64: a domain as wide as
    /// f32's range has no f32 width).
    lo: f64,
    scale: f64,
    /// `visible_before[i]`: table entries below `i` with a non-zero opacity (a range query in
    /// constant time).
    visible_before: Vec<u32>,
}

/// The domain of `tf`: its first and last control points' values.
pub fn domain(tf: &TransferFunction) -> [f32; 2] {
    let p = tf.points();
    [p[0].value, p[p.len() - 1].value]
}

impl Classifier {
    /// The classification of `tf` for a ray step of `ratio` reference voxels.
    pub fn new(tf: &TransferFunction, ratio: f32) -> Self {
        let [lo, hi] = domain(tf);
        let table = if lo < hi {
            tf.bake(lo, hi, TABLE, ratio).unwrap_or_default()
        } else {
            Vec::new()
        };
        let scale = if table.is_empty() {
            0.0
        } else {
            (TABLE - 1) as f64 / (f64::from(hi) - f64::from(lo))
        };
        let pre = |c: [f32; 4]| [c[0] * c[3], c[1] * c[3], c[2] * c[3], c[3]];
        let slope = table
            .windows(2)
            .map(|w| {
                let (a, b) = (pre(w[0]), pre(w[1]));
                ((0..4).map(|k| (b[k] - a[k]).abs()).fold(0.0, f32::max) as f64 * scale) as f32
            })
            .collect();
        let mut visible_before = Vec::with_capacity(table.len() + 1);
        let mut n = 0u32;
        visible_before.push(0);
        for c in &table {
            n += (c[3] > 0.0) as u32;
            visible_before.push(n);
        }
        Classifier {
            tf: tf.clone(),
            ratio,
            table,
            slope,
            lo: f64::from(lo),
            scale,
            visible_before,
        }
    }

    /// The baked table (straight RGB and step opacity, [`TABLE`] entries from the domain's first
    /// to its last value), empty where the domain is a single value (then [`Classifier::classify`]
    /// evaluates exactly).
    pub fn table(&self) -> &[[f32; 4]] {
        &self.table
    }

    /// The table's domain as `(first value, entries per data unit)`: entry `(v − first) · scale`.
    pub fn table_map(&self) -> (f64, f64) {
        (self.lo, self.scale)
    }

    /// The table position of `v` (not NaN), unclamped: in `[0, TABLE − 1]` inside the domain.
    #[inline]
    fn position(&self, v: f32) -> f64 {
        (f64::from(v) - self.lo) * self.scale
    }

    /// Whether any value in `[lo, hi]` (a brick's range, widened by an ulp for interpolation
    /// rounding) can classify to a non-zero opacity here: the table entries whose cells meet the
    /// range (a range reaching beyond the domain meets the end entry, the clamped value), or the
    /// exact function.
    pub fn may_be_visible(&self, lo: f32, hi: f32) -> bool {
        if lo.is_nan() || hi.is_nan() || lo > hi {
            // Empty or NaN range: an all-NaN brick, transparent.
            return false;
        }
        if lo == hi {
            // Every corner of every cell holds this value, and a trilinear sample of equal
            // corners is that value exactly: its classification decides.
            return self.classify(lo).1 > 0.0;
        }
        if self.table.is_empty() {
            let widen = |v: f32| v.abs() * 1e-6 + 1e-30;
            return self.tf.max_opacity(lo - widen(lo), hi + widen(hi)) > 0.0;
        }
        let last = (TABLE - 1) as f64;
        let (a, b) = (self.position(lo), self.position(hi));
        if b <= 0.0 {
            // Wholly at or below the domain: the first point's classification.
            return self.table[0][3] > 0.0;
        }
        if a >= last {
            return self.table[TABLE - 1][3] > 0.0;
        }
        // The cells the range meets, and one more on each side (rounding of the position).
        let i0 = (a.max(0.0).floor() as usize).saturating_sub(1);
        let i1 = (b.min(last).ceil() as usize + 1).min(TABLE - 1);
        self.visible_before[i1 + 1] > self.visible_before[i0]
    }

    /// Straight colour and step opacity of value `v` (NaN: transparent).
    #[inline]
    pub fn classify(&self, v: f32) -> ([f32; 3], f32) {
        if v.is_nan() {
            return ([0.0; 3], 0.0);
        }
        if self.table.is_empty() {
            let c = self.tf.eval(v);
            return ([c[0], c[1], c[2]], correct_opacity(c[3], self.ratio));
        }
        let x = self.position(v).clamp(0.0, (TABLE - 1) as f64);
        let i = (x as usize).min(TABLE - 2);
        let t = (x - i as f64) as f32;
        let (a, b) = (self.table[i], self.table[i + 1]);
        let c: [f32; 4] = std::array::from_fn(|k| a[k] + (b[k] - a[k]) * t);
        ([c[0], c[1], c[2]], c[3])
    }

    /// How fast the premultiplied step classification changes at `v`, per data unit (0 for NaN,
    /// beyond the domain where the function is constant, or a single-valued domain): a sample off
    /// by `e` changes what it adds by about `slope · e`.
    #[inline]
    pub fn slope(&self, v: f32) -> f32 {
        if v.is_nan() || self.slope.is_empty() {
            return 0.0;
        }
        let x = self.position(v);
        if !(0.0..=(TABLE - 1) as f64).contains(&x) {
            return 0.0;
        }
        self.slope[(x as usize).min(TABLE - 2)]
    }
}

/// A 2D transfer function as the ray caster applies it: one baked table (value × gradient
/// magnitude) per ray step in use, all from one bake per frame (each widget over the entries its
/// support covers, then the opacity corrected per step), and the visibility of a value range.
pub struct Classifier2D {
    /// `tables[j]`: the table for a step of `2^j` lattice steps, if that step is in use.
    tables: Vec<Option<crate::Table2D>>,
    /// Value per table column, for the slope.
    dv: f32,
}

/// Table columns (values) and rows (gradient magnitudes).
const TABLE_2D: [usize; 2] = [512, 256];

/// The values a 2D table spans: the union of the visible widgets' value supports (widened by
/// about a column, so the end columns are transparent and values beyond clamp to nothing),
/// clipped to the store's range where they overlap (an outlier of 1e30 in the data would
/// otherwise put every ordinary value into one column); `None` where no widget can show.
pub fn domain_2d(tf: &crate::TransferFunction2D, range: Option<[f64; 2]>) -> Option<[f32; 2]> {
    let (lo, hi) = tf
        .widgets()
        .iter()
        .filter(|w| w.rgba()[3] > 0.0)
        .map(|w| w.support()[0])
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), [l, h]| {
            (a.min(f64::from(l)), b.max(f64::from(h)))
        });
    if lo > hi {
        return None;
    }
    let pad = ((hi - lo) / (TABLE_2D[0] - 2) as f64)
        .max(lo.abs().max(hi.abs()) * 1e-6)
        .max(1e-6);
    let (mut lo, mut hi) = (lo - pad, hi + pad);
    if let Some([a, b]) = range
        && lo.max(a) < hi.min(b)
    {
        (lo, hi) = (lo.max(a), hi.min(b));
    }
    let f = |v: f64| v.clamp(f64::from(f32::MIN), f64::from(f32::MAX)) as f32;
    let (lo, hi) = (f(lo), f(hi));
    (lo < hi).then_some([lo, hi])
}

/// The gradient above which no visible widget of `tf` changes: a widget's finite upper end
/// (falloff included), or for a box open to the top the start of its full band.
fn gradient_top(tf: &crate::TransferFunction2D) -> f32 {
    tf.widgets()
        .iter()
        .filter(|w| w.rgba()[3] > 0.0)
        .map(|w| {
            let hi = w.support()[1][1];
            match w {
                crate::Widget::Box(b) if hi >= f32::MAX / 2.0 => b.gradient[0],
                _ => hi,
            }
        })
        .fold(0.0f32, f32::max)
}

impl Classifier2D {
    /// Tables for the steps `2^j · step` with `used[j]`, over [`domain_2d`] and gradients from 0
    /// to the largest a field of the store's value `range` can have on a grid of `spacing`.
    pub fn new(
        tf: &crate::TransferFunction2D,
        range: Option<[f64; 2]>,
        spacing: [f64; 3],
        step: f32,
        used: &[bool],
    ) -> Classifier2D {
        let [lo, hi] = domain_2d(tf, range).unwrap_or([0.0, 1.0]);
        let (dlo, dhi) = range.map_or((lo, hi), |[a, b]| (a as f32, b as f32));
        // Up to where the widgets stop changing with the gradient (beyond, the top row holds for
        // every gradient), and no further than a field of the data's range can reach.
        let gmax = crate::gradient_bound([dlo, dhi], spacing)
            .min(gradient_top(tf) * (1.0 + 4.0 / TABLE_2D[1] as f32))
            .clamp(f32::MIN_POSITIVE, f32::MAX);
        // One bake with the reference step; each step's table corrects its opacities, which is
        // what a bake at that step computes, entry for entry.
        let base = tf
            .bake([lo, hi], [0.0, gmax], TABLE_2D[0], TABLE_2D[1], 1.0)
            .ok();
        let tables = used
            .iter()
            .enumerate()
            .map(|(j, &u)| {
                let base = base.as_ref().filter(|_| u)?;
                let ratio = step * (1u64 << j) as f32;
                let mut t = base.clone();
                // Widgets are mostly flat: runs of one opacity share one correction.
                let (mut last, mut corrected) = (0.0f32, 0.0f32);
                for e in &mut t.entries {
                    if e[3] != last {
                        (last, corrected) = (e[3], correct_opacity(e[3], ratio));
                    }
                    e[3] = corrected;
                }
                Some(t)
            })
            .collect();
        Classifier2D {
            tables,
            dv: (hi - lo) / (TABLE_2D[0] - 1) as f32,
        }
    }

    /// The baked table for a step of `2^j` lattice steps, if that step is in use.
    pub fn table(&self, j: usize) -> Option<&crate::Table2D> {
        self.tables.get(j)?.as_ref()
    }

    /// Straight colour and step opacity of value `v` at gradient magnitude `g` for a step of
    /// `2^j` lattice steps (transparent where no table was made).
    #[inline]
    pub fn classify(&self, j: usize, v: f32, g: f32) -> ([f32; 3], f32) {
        match self.tables.get(j).and_then(Option::as_ref) {
            Some(t) => {
                let c = t.lookup(v, g);
                ([c[0], c[1], c[2]], c[3])
            }
            None => ([0.0; 3], 0.0),
        }
    }

    /// The largest change per data unit of a premultiplied channel at `(v, g)` (a one-column
    /// difference of the table).
    pub fn slope(&self, j: usize, v: f32, g: f32) -> f32 {
        let pre = |(c, a): ([f32; 3], f32)| [c[0] * a, c[1] * a, c[2] * a, a];
        let (p, q) = (
            pre(self.classify(j, v, g)),
            pre(self.classify(j, v + self.dv, g)),
        );
        (0..4).map(|k| (q[k] - p[k]).abs()).fold(0.0, f32::max) / self.dv
    }
}

/// Which values a 2D transfer function can show at any gradient, by columns over its
/// [`domain_2d`]: a widget marks the columns its value support meets (one more on each side for
/// rounding), or that it reaches below or above the domain. A range query in constant time,
/// conservative (never false where some widget is visible), where the exact bound costs a pass
/// over every widget per brick and per macro-cell.
pub struct Columns2D {
    lo: f64,
    scale: f64,
    /// `before[i]`: marked columns below `i`.
    before: Vec<u32>,
    below: bool,
    above: bool,
}

const COLUMNS_2D: usize = 4096;

impl Columns2D {
    /// The columns of `tf` over [`domain_2d`] (with the store's value `range`).
    pub fn new(tf: &crate::TransferFunction2D, range: Option<[f64; 2]>) -> Columns2D {
        let n = COLUMNS_2D;
        let Some([lo, hi]) = domain_2d(tf, range) else {
            return Columns2D {
                lo: 0.0,
                scale: 0.0,
                before: vec![0; n + 1],
                below: false,
                above: false,
            };
        };
        let (lo, scale) = (
            f64::from(lo),
            (n - 1) as f64 / (f64::from(hi) - f64::from(lo)),
        );
        let mut diff = vec![0i64; n + 1];
        let (mut below, mut above) = (false, false);
        for w in tf.widgets().iter().filter(|w| w.rgba()[3] > 0.0) {
            let [a, b] = w.support()[0];
            let (x0, x1) = ((f64::from(a) - lo) * scale, (f64::from(b) - lo) * scale);
            below |= x0 < 0.0;
            above |= x1 > (n - 1) as f64;
            if x1 < -1.0 || x0 > n as f64 {
                continue;
            }
            let i0 = (x0.floor() - 1.0).max(0.0) as usize;
            let i1 = ((x1.ceil() + 1.0).min((n - 1) as f64)) as usize;
            diff[i0] += 1;
            diff[i1 + 1] -= 1;
        }
        let mut before = Vec::with_capacity(n + 1);
        let (mut cover, mut marked) = (0i64, 0u32);
        before.push(0);
        for d in &diff[..n] {
            cover += d;
            marked += u32::from(cover > 0);
            before.push(marked);
        }
        Columns2D {
            lo,
            scale,
            before,
            below,
            above,
        }
    }

    /// Whether some value of `[lo, hi]` can classify to a non-zero opacity at some gradient.
    pub fn may_show(&self, lo: f32, hi: f32) -> bool {
        if lo.is_nan() || hi.is_nan() || lo > hi || self.scale == 0.0 {
            return false;
        }
        let last = (COLUMNS_2D - 1) as f64;
        let (x0, x1) = (
            (f64::from(lo) - self.lo) * self.scale,
            (f64::from(hi) - self.lo) * self.scale,
        );
        if (x0 < 0.0 && self.below) || (x1 > last && self.above) {
            return true;
        }
        if x1 < 0.0 || x0 > last {
            return false;
        }
        let i0 = x0.max(0.0).floor() as usize;
        let i1 = (x1.min(last).ceil() as usize).min(COLUMNS_2D - 1);
        self.before[i1 + 1] > self.before[i0]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{BoxWidget, TransferFunction2D, TriangleWidget, Widget};

    /// The column visibility of a 2D function is never false where the exact bound over the
    /// range (at any gradient) is positive, and is false far from every visible widget.
    #[test]
    fn columns_2d_are_conservative() {
        let w = |value: [f32; 2], falloff: f32, a: f32| {
            Widget::Box(BoxWidget {
                value,
                gradient: [20.0, f32::MAX],
                falloff: [falloff, 1.0],
                rgba: [1.0, 0.5, 0.2, a],
            })
        };
        let f = TransferFunction2D::new(
            vec![
                w([100.0, 100.5], 0.0, 0.2),
                w([400.0, 420.0], 30.0, 0.6),
                w([600.0, 900.0], 0.0, 0.0),
                Widget::Triangle(TriangleWidget {
                    value: 250.0,
                    width: 10.0,
                    gradient: [1.0, 50.0],
                    rgba: [0.2, 0.2, 0.2, 0.4],
                }),
            ],
            "test",
        )
        .unwrap();
        for range in [
            None,
            Some([0.0, 1000.0]),
            Some([90.0, 450.0]),
            Some([-1e30, 1e30]),
        ] {
            let c = Columns2D::new(&f, range);
            let mut seed = 11u64;
            let mut rnd = || {
                seed = seed
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                (seed >> 11) as f64 / (1u64 << 53) as f64
            };
            for _ in 0..20000 {
                let lo = (rnd() * 1200.0 - 100.0) as f32;
                let hi = lo + (rnd() * rnd() * 300.0) as f32;
                let exact = f.max_opacity_box(lo, hi, 0.0, f32::MAX) > 0.0;
                if exact {
                    assert!(c.may_show(lo, hi), "{range:?}: [{lo}, {hi}]");
                }
            }
            assert!(!c.may_show(600.0, 900.0), "{range:?}: a transparent widget");
            assert!(!c.may_show(150.0, 200.0), "{range:?}: between widgets");
            assert!(!c.may_show(f32::NAN, 1.0));
        }
    }
}
