//! Front-to-back emission–absorption along one ray, on one global sample lattice.
//!
//! Samples sit at `t = i · dt` from the ray's origin (never accumulated `t += dt`), so clipping the
//! ray to a box, skipping an empty brick or restarting in the next brick moves no sample: a ray
//! cast brick by brick takes exactly the samples of a ray cast through the whole volume.
//!
//! Each sample's straight colour `c` and opacity `α` (already corrected for the step, see
//! [`crate::correct_opacity`]) are composited front to back (Levoy 1990):
//! `C += (1 − A) · α · c`, `A += (1 − A) · α`. Early ray termination stops once `A ≥ 1 − ε`; what
//! the remaining samples could still add is at most `(1 − A) ≤ ε` times the brightest colour, so ε
//! bounds the per-channel error of a colour channel in [0, 1].

/// The lattice indices `i` with `i · dt` in `[t_enter, t_exit]`, as `first..=last`; `None` when no
/// sample falls inside (or the inputs are not finite, or `dt` is not positive).
pub fn lattice_range(t_enter: f32, t_exit: f32, dt: f32) -> Option<(u64, u64)> {
    if !(t_enter.is_finite() && t_exit.is_finite() && dt > 0.0 && dt.is_finite()) {
        return None;
    }
    let lo = (f64::from(t_enter.max(0.0)) / f64::from(dt)).ceil();
    let hi = (f64::from(t_exit) / f64::from(dt)).floor();
    // Beyond 2^53 steps the indices would not be exact; no ray is that long in samples.
    if hi < lo || hi >= 9.007_199_254_740_992e15 {
        return None;
    }
    Some((lo as u64, hi as u64))
}

/// The premultiplied colour and opacity gathered along a ray so far.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Accumulator {
    /// Premultiplied RGB.
    pub rgb: [f32; 3],
    /// Opacity in [0, 1].
    pub alpha: f32,
}

impl Accumulator {
    /// Composites one sample behind what is there: straight colour `rgb`, step opacity `alpha`.
    #[inline]
    pub fn add(&mut self, rgb: [f32; 3], alpha: f32) {
        let w = (1.0 - self.alpha) * alpha;
        for (c, s) in self.rgb.iter_mut().zip(rgb) {
            *c += w * s;
        }
        self.alpha += w;
    }

    /// Whether early ray termination at `eps` may stop here (`alpha ≥ 1 − eps`).
    #[inline]
    pub fn saturated(&self, eps: f32) -> bool {
        self.alpha >= 1.0 - eps
    }

    /// Over a background of straight colour `bg`: `C + (1 − A) · bg`.
    pub fn over(&self, bg: [f32; 3]) -> [f32; 3] {
        std::array::from_fn(|c| self.rgb[c] + (1.0 - self.alpha) * bg[c])
    }
}

/// Composites the samples `first..=last` of a ray front to back: `sample(i)` gives the straight
/// RGB and step opacity at `t = i · dt`. Stops early once saturated at `eps` (0 never stops
/// before full opacity). Returns the accumulator and the number of samples taken.
pub fn composite(
    (first, last): (u64, u64),
    eps: f32,
    mut sample: impl FnMut(u64) -> ([f32; 3], f32),
) -> (Accumulator, u64) {
    let mut acc = Accumulator::default();
    let mut taken = 0;
    for i in first..=last {
        let (rgb, a) = sample(i);
        acc.add(rgb, a);
        taken += 1;
        if acc.saturated(eps) {
            break;
        }
    }
    (acc, taken)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::correct_opacity;

    #[test]
    fn the_lattice_is_global() {
        assert_eq!(lattice_range(0.0, 1.0, 0.25), Some((0, 4)));
        assert_eq!(lattice_range(0.3, 1.0, 0.25), Some((2, 4)));
        assert_eq!(lattice_range(0.26, 0.49, 0.25), None, "between two samples");
        assert_eq!(
            lattice_range(-5.0, 0.1, 0.25),
            Some((0, 0)),
            "starts at the origin"
        );
        assert_eq!(lattice_range(0.0, 1.0, 0.0), None);
        assert_eq!(lattice_range(0.0, f32::NAN, 0.5), None);
        // Split at any point into two boxes, the two ranges are the whole one's, disjoint.
        let (a, b) = (0.37f32, 9.81f32);
        let whole = lattice_range(a, b, 0.1).unwrap();
        for cut in [1.0f32, 2.5, 4.4449, 7.0] {
            let l = lattice_range(a, cut, 0.1).unwrap();
            let r = lattice_range(cut, b, 0.1).unwrap();
            let r0 = if r.0 == l.1 { r.0 + 1 } else { r.0 };
            assert_eq!((l.0, r.1), whole);
            assert_eq!(r0, l.1 + 1, "cut {cut}: {l:?} {r:?}");
        }
    }

    /// A homogeneous slab of thickness d with reference opacity α per unit length transmits
    /// exp(−τ d), τ = −ln(1 − α); sampled at step dt with corrected opacity the error is at most
    /// one sample's opacity (the lattice may put one sample more or less inside) and shrinks with dt.
    #[test]
    fn a_homogeneous_slab_transmits_exp_minus_tau_d() {
        let (alpha, d) = (0.05f32, 40.0f32);
        let tau = -(1.0 - f64::from(alpha)).ln();
        let want = (-tau * f64::from(d)).exp();
        let mut last_err = f64::INFINITY;
        for dt in [2.0f32, 1.0, 0.5, 0.25, 0.125] {
            let a = correct_opacity(alpha, dt);
            // The slab sits at an offset the lattice does not align with.
            let range = lattice_range(3.3, 3.3 + d, dt).unwrap();
            let (acc, n) = composite(range, 0.0, |_| ([1.0; 3], a));
            let got = 1.0 - f64::from(acc.alpha);
            let err = (got - want).abs();
            assert!(
                err <= f64::from(a) * 1.01 + 1e-6,
                "dt {dt}: {got} vs {want} ({n} samples)"
            );
            assert!(
                err <= last_err + 1e-6,
                "dt {dt}: error {err} grew from {last_err}"
            );
            last_err = err;
            // A constant colour composites to colour · opacity.
            assert!((acc.rgb[0] - acc.alpha).abs() < 1e-5);
        }
        assert!(last_err < 0.01);
    }

    #[test]
    fn front_to_back_equals_back_to_front_and_ert_stays_within_eps() {
        let mut seed = 3u64;
        let mut next = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 40) as f32 / (1u64 << 24) as f32
        };
        for _ in 0..50 {
            let samples: Vec<([f32; 3], f32)> = (0..200)
                .map(|_| ([next(), next(), next()], next() * 0.2))
                .collect();
            let (ftb, _) = composite((0, 199), 0.0, |i| samples[i as usize]);
            // Back to front: C = α c + (1 − α) C, A likewise.
            let (mut c, mut a) = ([0.0f64; 3], 0.0f64);
            for (rgb, al) in samples.iter().rev() {
                for k in 0..3 {
                    c[k] = f64::from(*al) * f64::from(rgb[k]) + (1.0 - f64::from(*al)) * c[k];
                }
                a = f64::from(*al) + (1.0 - f64::from(*al)) * a;
            }
            for (f, b) in ftb.rgb.iter().zip(c) {
                assert!((f64::from(*f) - b).abs() < 1e-5);
            }
            assert!((f64::from(ftb.alpha) - a).abs() < 1e-5);
            for eps in [0.001f32, 0.01, 0.1] {
                let (e, n) = composite((0, 199), eps, |i| samples[i as usize]);
                assert!(n <= 200);
                for k in 0..3 {
                    let diff = ftb.rgb[k] - e.rgb[k];
                    assert!((0.0..=eps + 1e-6).contains(&diff), "eps {eps}: {diff}");
                }
            }
        }
    }
}
