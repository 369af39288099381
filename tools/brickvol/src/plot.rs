//! A small raster canvas for PNG plots (histograms), drawn with the `image` crate alone: filled
//! rectangles, thick and dashed lines clipped to a rectangle, a 3×5 pixel font for tick labels
//! (digits, `-`, `.`, `e`, `+`), nice tick positions and the viridis colour map.

use image::{Rgb, RgbImage};

/// RGB, 8 bits a channel.
pub type Colour = [u8; 3];

pub const WHITE: Colour = [255, 255, 255];
pub const BLACK: Colour = [0, 0, 0];

/// An RGB image with a clip rectangle that every drawing call respects.
pub struct Canvas {
    img: RgbImage,
    clip: [i64; 4],
}

impl Canvas {
    pub fn new(width: u32, height: u32, background: Colour) -> Canvas {
        Canvas {
            img: RgbImage::from_pixel(width, height, Rgb(background)),
            clip: [0, 0, i64::from(width), i64::from(height)],
        }
    }

    /// Drawing from now on stays inside `[x0, x1) × [y0, y1)` (within the image).
    pub fn clip_to(&mut self, x0: i64, y0: i64, x1: i64, y1: i64) {
        let (w, h) = (i64::from(self.img.width()), i64::from(self.img.height()));
        self.clip = [x0.max(0), y0.max(0), x1.min(w), y1.min(h)];
    }

    /// The whole image again.
    pub fn unclip(&mut self) {
        self.clip = [
            0,
            0,
            i64::from(self.img.width()),
            i64::from(self.img.height()),
        ];
    }

    #[inline]
    pub fn put(&mut self, x: i64, y: i64, c: Colour) {
        let [x0, y0, x1, y1] = self.clip;
        if x >= x0 && x < x1 && y >= y0 && y < y1 {
            self.img.put_pixel(x as u32, y as u32, Rgb(c));
        }
    }

    /// Fills `[x0, x1) × [y0, y1)`.
    pub fn fill(&mut self, x0: i64, y0: i64, x1: i64, y1: i64, c: Colour) {
        for y in y0..y1 {
            for x in x0..x1 {
                self.put(x, y, c);
            }
        }
    }

    /// A line `width` pixels thick (a square stamp every half pixel along it).
    pub fn line(&mut self, a: [f64; 2], b: [f64; 2], width: f64, c: Colour) {
        self.dashed(a, b, width, c, None);
    }

    /// A line drawn in dashes of `dash` pixels with gaps as long (`None`: solid).
    pub fn dashed(&mut self, a: [f64; 2], b: [f64; 2], width: f64, c: Colour, dash: Option<f64>) {
        if !(a.iter().chain(&b).all(|v| v.is_finite())) {
            return;
        }
        let len = ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt();
        // Lines far outside the image are not worth millions of stamps.
        let steps = ((len * 2.0).ceil() as usize).clamp(1, 1 << 16);
        let r = (width / 2.0).max(0.5);
        for s in 0..=steps {
            let t = s as f64 / steps as f64;
            if let Some(d) = dash
                && (t * len / d) as u64 % 2 == 1
            {
                continue;
            }
            let (x, y) = (a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t);
            let (x0, x1) = ((x - r + 0.5).floor() as i64, (x + r - 0.5).ceil() as i64);
            let (y0, y1) = ((y - r + 0.5).floor() as i64, (y + r - 0.5).ceil() as i64);
            for py in y0..=y1 {
                for px in x0..=x1 {
                    self.put(px, py, c);
                }
            }
        }
    }

    /// A closed polygon's outline: a black halo under the colour, visible on any background.
    pub fn outline(&mut self, pts: &[[f64; 2]], c: Colour, dash: Option<f64>) {
        for pass in [(4.0, BLACK), (2.0, c)] {
            for k in 0..pts.len() {
                let (a, b) = (pts[k], pts[(k + 1) % pts.len()]);
                self.dashed(a, b, pass.0, pass.1, dash);
            }
        }
    }

    /// `text` in the 3×5 font at `scale` pixels a font pixel, its top left at `(x, y)`; glyphs
    /// the font lacks are left blank.
    pub fn text(&mut self, x: i64, y: i64, text: &str, scale: i64, c: Colour) {
        for (n, ch) in text.chars().enumerate() {
            let Some(rows) = glyph(ch) else { continue };
            let gx = x + n as i64 * 4 * scale;
            for (r, bits) in rows.iter().enumerate() {
                for col in 0..3 {
                    if bits >> (2 - col) & 1 == 1 {
                        let (px, py) = (gx + col * scale, y + r as i64 * scale);
                        self.fill(px, py, px + scale, py + scale, c);
                    }
                }
            }
        }
    }

    pub fn into_image(self) -> RgbImage {
        self.img
    }
}

/// The width in pixels of `text` at `scale`.
pub fn text_width(text: &str, scale: i64) -> i64 {
    (text.chars().count() as i64 * 4 - 1).max(0) * scale
}

/// Rows of 3 bits, most significant on the left.
fn glyph(c: char) -> Option<[u8; 5]> {
    Some(match c {
        '0' => [0b111, 0b101, 0b101, 0b101, 0b111],
        '1' => [0b010, 0b110, 0b010, 0b010, 0b111],
        '2' => [0b111, 0b001, 0b111, 0b100, 0b111],
        '3' => [0b111, 0b001, 0b111, 0b001, 0b111],
        '4' => [0b101, 0b101, 0b111, 0b001, 0b001],
        '5' => [0b111, 0b100, 0b111, 0b001, 0b111],
        '6' => [0b111, 0b100, 0b111, 0b101, 0b111],
        '7' => [0b111, 0b001, 0b001, 0b010, 0b010],
        '8' => [0b111, 0b101, 0b111, 0b101, 0b111],
        '9' => [0b111, 0b101, 0b111, 0b001, 0b111],
        '-' => [0b000, 0b000, 0b111, 0b000, 0b000],
        '+' => [0b000, 0b010, 0b111, 0b010, 0b000],
        '.' => [0b000, 0b000, 0b000, 0b000, 0b010],
        'e' => [0b000, 0b111, 0b111, 0b100, 0b111],
        ' ' => [0; 5],
        _ => return None,
    })
}

/// Tick values at a 1, 2 or 5 × 10^k step over `[lo, hi]`, about `target` of them.
pub fn nice_ticks(lo: f64, hi: f64, target: usize) -> Vec<f64> {
    if !(lo.is_finite() && hi.is_finite() && hi > lo) || target == 0 {
        return Vec::new();
    }
    let raw = (hi - lo) / target as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    let first = (lo / step).ceil() as i64;
    let last = (hi / step).floor() as i64;
    (first..=last).map(|k| k as f64 * step).collect()
}

/// A tick label: integers as they are, others with up to 3 significant digits, very large or
/// small magnitudes in e-notation.
pub fn tick_label(v: f64) -> String {
    let a = v.abs();
    if a == 0.0 {
        return "0".into();
    }
    if !(1e-3..1e6).contains(&a) {
        return format!("{v:.0e}");
    }
    if (v - v.round()).abs() < 1e-9 * a.max(1.0) {
        return format!("{v:.0}");
    }
    let digits = (2 - a.log10().floor() as i64).clamp(0, 6) as usize;
    let s = format!("{v:.digits$}");
    s.trim_end_matches('0').trim_end_matches('.').to_string()
}

/// The viridis colour map at `t` in [0, 1] (linear between nine of its colours).
pub fn viridis(t: f64) -> Colour {
    const V: [[f64; 3]; 9] = [
        [68.0, 1.0, 84.0],
        [71.0, 44.0, 122.0],
        [59.0, 81.0, 139.0],
        [44.0, 113.0, 142.0],
        [33.0, 144.0, 141.0],
        [39.0, 173.0, 129.0],
        [92.0, 200.0, 99.0],
        [170.0, 220.0, 50.0],
        [253.0, 231.0, 37.0],
    ];
    let x = if t.is_nan() { 0.0 } else { t.clamp(0.0, 1.0) } * 8.0;
    let i = (x as usize).min(7);
    let f = x - i as f64;
    std::array::from_fn(|k| (V[i][k] + (V[i + 1][k] - V[i][k]) * f).round() as u8)
}

/// A straight RGB in [0, 1] as 8 bits.
pub fn rgb8(c: [f32; 3]) -> Colour {
    c.map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_round_and_inside() {
        assert_eq!(
            nice_ticks(0.0, 10.0, 5),
            vec![0.0, 2.0, 4.0, 6.0, 8.0, 10.0]
        );
        let t = nice_ticks(-1024.0, 3071.0, 8);
        assert_eq!(t.first(), Some(&-1000.0));
        assert_eq!(t.last(), Some(&3000.0));
        assert!(nice_ticks(1.0, 1.0, 5).is_empty());
        assert_eq!(tick_label(-1000.0), "-1000");
        assert_eq!(tick_label(0.25), "0.25");
        assert_eq!(tick_label(12.5), "12.5");
        assert_eq!(tick_label(1e7), "1e7");
        assert!(tick_label(-1000.0).chars().all(|c| glyph(c).is_some()));
        assert_eq!(viridis(0.0), [68, 1, 84]);
        assert_eq!(viridis(1.0), [253, 231, 37]);
        assert_eq!(viridis(f64::NAN), [68, 1, 84]);
    }

    #[test]
    fn drawing_stays_inside_the_clip() {
        let mut c = Canvas::new(20, 10, WHITE);
        c.clip_to(5, 2, 15, 8);
        c.line([-100.0, 5.0], [100.0, 5.0], 3.0, BLACK);
        c.text(0, 0, "8", 2, BLACK);
        let img = c.into_image();
        for (x, y, p) in img.enumerate_pixels() {
            let inside = (5..15).contains(&x) && (2..8).contains(&y);
            if !inside {
                assert_eq!(p.0, WHITE, "({x}, {y})");
            }
        }
        assert_eq!(img.get_pixel(10, 5).0, BLACK);
    }
}
