//! The transfer function as the ray caster applies it: a table over the store's value range, the
//! visibility of a value interval (empty-space skipping), and the table's slope (the first-order
//! error estimate of level of detail).

use crate::{TransferFunction, correct_opacity};

/// Entries of the classification table.
pub(crate) const TABLE: usize = 4096;

/// The transfer function as a lookup table over the store's value range (linear between 4096
/// entries; exact away from the table cells holding control points), or exact evaluation where the
/// range is a single value.
pub(crate) struct Classifier<'a> {
    tf: &'a TransferFunction,
    ratio: f32,
    table: Vec<[f32; 4]>,
    /// Per table cell `k` (between entries `k` and `k + 1`), the largest change per data unit of a
    /// premultiplied channel (`α·r`, `α·g`, `α·b`, `α`) of the step-corrected classification.
    slope: Vec<f32>,
    lo: f32,
    scale: f32,
    /// `visible_before[i]`: table entries below `i` with a non-zero opacity (a range query in
    /// constant time).
    visible_before: Vec<u32>,
}

impl<'a> Classifier<'a> {
    /// `range` is the store's value range, `ratio` the step in reference voxels.
    pub(crate) fn new(tf: &'a TransferFunction, range: Option<[f64; 2]>, ratio: f32) -> Self {
        let (lo, hi) = range.map_or((0.0, 0.0), |[a, b]| (a as f32, b as f32));
        let table = if lo < hi {
            tf.bake(lo, hi, TABLE, ratio).unwrap_or_default()
        } else {
            Vec::new()
        };
        let scale = if table.is_empty() {
            0.0
        } else {
            (TABLE - 1) as f32 / (hi - lo)
        };
        let pre = |c: [f32; 4]| [c[0] * c[3], c[1] * c[3], c[2] * c[3], c[3]];
        let slope = table
            .windows(2)
            .map(|w| {
                let (a, b) = (pre(w[0]), pre(w[1]));
                (0..4).map(|k| (b[k] - a[k]).abs()).fold(0.0, f32::max) * scale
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
            tf,
            ratio,
            table,
            slope,
            lo,
            scale,
            visible_before,
        }
    }

    /// Whether any value in `[lo, hi]` (a brick's range, widened by an ulp for interpolation
    /// rounding) can classify to a non-zero opacity here: the table entries whose cells meet the
    /// range, or the exact function.
    pub(crate) fn may_be_visible(&self, lo: f32, hi: f32) -> bool {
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
        let idx = |v: f32| ((v - self.lo) * self.scale).clamp(0.0, (TABLE - 1) as f32);
        let i0 = (idx(lo).floor() as usize).saturating_sub(1);
        let i1 = (idx(hi).ceil() as usize + 1).min(TABLE - 1);
        self.visible_before[i1 + 1] > self.visible_before[i0]
    }

    /// Straight colour and step opacity of value `v` (NaN: transparent).
    #[inline]
    pub(crate) fn classify(&self, v: f32) -> ([f32; 3], f32) {
        if v.is_nan() {
            return ([0.0; 3], 0.0);
        }
        if self.table.is_empty() {
            let c = self.tf.eval(v);
            return ([c[0], c[1], c[2]], correct_opacity(c[3], self.ratio));
        }
        let x = ((v - self.lo) * self.scale).clamp(0.0, (TABLE - 1) as f32);
        let i = (x as usize).min(TABLE - 2);
        let t = x - i as f32;
        let (a, b) = (self.table[i], self.table[i + 1]);
        let c: [f32; 4] = std::array::from_fn(|k| a[k] + (b[k] - a[k]) * t);
        ([c[0], c[1], c[2]], c[3])
    }

    /// How fast the premultiplied step classification changes at `v`, per data unit (0 for NaN or
    /// a single-valued range): a sample off by `e` changes what it adds by about `slope · e`.
    #[inline]
    pub(crate) fn slope(&self, v: f32) -> f32 {
        if v.is_nan() || self.slope.is_empty() {
            return 0.0;
        }
        let x = ((v - self.lo) * self.scale).clamp(0.0, (TABLE - 1) as f32);
        self.slope[(x as usize).min(TABLE - 2)]
    }
}

/// A 2D transfer function as the ray caster applies it: one baked table (value × gradient
/// magnitude) per ray step in use.
pub(crate) struct Classifier2D {
    /// `tables[j]`: the table for a step of `2^j` lattice steps, if that step is in use.
    tables: Vec<Option<crate::Table2D>>,
    /// Value per table column, for the slope.
    dv: f32,
}

/// Table columns (values) and rows (gradient magnitudes).
const TABLE_2D: [usize; 2] = [512, 256];

impl Classifier2D {
    /// Tables for the steps `2^j · step` with `used[j]`, over the store's value `range` and
    /// gradients from 0 to the largest a field of that range can have on a grid of `spacing`.
    pub(crate) fn new(
        tf: &crate::TransferFunction2D,
        range: Option<[f64; 2]>,
        spacing: [f64; 3],
        step: f32,
        used: &[bool],
    ) -> Classifier2D {
        let (lo, hi) = range.map_or((0.0, 1.0), |[a, b]| (a as f32, b as f32));
        let (lo, hi) = if lo < hi {
            (lo, hi)
        } else {
            (lo - 0.5, lo + 0.5)
        };
        let gmax = crate::gradient_bound([lo, hi], spacing).max(f32::MIN_POSITIVE);
        let tables = used
            .iter()
            .enumerate()
            .map(|(j, &u)| {
                u.then(|| {
                    tf.bake(
                        [lo, hi],
                        [0.0, gmax],
                        TABLE_2D[0],
                        TABLE_2D[1],
                        step * (1u64 << j) as f32,
                    )
                    .ok()
                })
                .flatten()
            })
            .collect();
        Classifier2D {
            tables,
            dv: (hi - lo) / (TABLE_2D[0] - 1) as f32,
        }
    }

    /// Straight colour and step opacity of value `v` at gradient magnitude `g` for a step of
    /// `2^j` lattice steps (transparent where no table was made).
    #[inline]
    pub(crate) fn classify(&self, j: usize, v: f32, g: f32) -> ([f32; 3], f32) {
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
    pub(crate) fn slope(&self, j: usize, v: f32, g: f32) -> f32 {
        let pre = |(c, a): ([f32; 3], f32)| [c[0] * a, c[1] * a, c[2] * a, a];
        let (p, q) = (
            pre(self.classify(j, v, g)),
            pre(self.classify(j, v + self.dv, g)),
        );
        (0..4).map(|k| (q[k] - p[k]).abs()).fold(0.0, f32::max) / self.dv
    }
}
