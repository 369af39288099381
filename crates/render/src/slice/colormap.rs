//! From slice values to pixels: window/level, colormaps, and isolines drawn over the result.

use super::{Slice, SliceError};
use crate::Polyline;

/// Window/level: the values `center ± width / 2` map onto the colormap's ends, values outside
/// clamp to them.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Window {
    /// The value shown at the colormap's middle (data units).
    pub center: f64,
    /// The value range the colormap spans (data units, positive).
    pub width: f64,
}

impl Window {
    /// A window of `width > 0` around `center`, both finite.
    pub fn new(center: f64, width: f64) -> Result<Window, SliceError> {
        if !(center.is_finite() && width.is_finite() && width > 0.0) {
            return Err(SliceError::BadWindow { center, width });
        }
        Ok(Window { center, width })
    }

    /// The window spanning `[lo, hi]` (a store's value range); a single value gets a tiny width,
    /// so that it maps to the middle of nothing rather than dividing by zero.
    pub fn of_range([lo, hi]: [f64; 2]) -> Window {
        Window {
            center: (lo + hi) / 2.0,
            width: (hi - lo).max(1e-12),
        }
    }

    /// Where `v` falls in the window, in `[0, 1]`; `None` for NaN (no value: the background).
    pub fn unit(&self, v: f64) -> Option<f64> {
        if v.is_nan() {
            return None;
        }
        Some(((v - (self.center - self.width / 2.0)) / self.width).clamp(0.0, 1.0))
    }
}

/// The colour of pixels without a value (outside the volume, or NaN voxels): black.
pub const BACKGROUND: [u8; 3] = [0, 0, 0];

/// A map from `[0, 1]` (after window/level) to colour.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Colormap {
    /// Black to white.
    Grey,
    /// Grey with a blue tint in the darks and mid-tones: `(7 · grey + hot with R and B swapped) / 8`
    /// (the classic MATLAB `bone`).
    Bone,
    /// Black, red, yellow, white: red rises over the first 3/8, green over the next 3/8, blue over
    /// the last quarter (MATLAB `hot`).
    Hot,
    /// Matplotlib's perceptually uniform `viridis`, dark purple to yellow: 16 evenly spaced
    /// anchors, linear in between.
    Viridis,
}

/// viridis at `k / 15`, k = 0..15, in 8-bit sRGB.
const VIRIDIS: [[u8; 3]; 16] = [
    [68, 1, 84],
    [72, 26, 108],
    [71, 47, 125],
    [65, 68, 135],
    [57, 86, 140],
    [49, 104, 142],
    [42, 120, 142],
    [35, 136, 142],
    [31, 152, 139],
    [34, 168, 132],
    [53, 183, 121],
    [84, 197, 104],
    [122, 209, 81],
    [165, 219, 54],
    [210, 226, 27],
    [253, 231, 37],
];

impl Colormap {
    /// Every colormap, in the order the CLI lists them.
    pub const ALL: [Colormap; 4] = [
        Colormap::Grey,
        Colormap::Bone,
        Colormap::Hot,
        Colormap::Viridis,
    ];

    /// The name the CLI takes (`grey`, `bone`, `hot`, `viridis`).
    pub fn name(self) -> &'static str {
        match self {
            Colormap::Grey => "grey",
            Colormap::Bone => "bone",
            Colormap::Hot => "hot",
            Colormap::Viridis => "viridis",
        }
    }

    /// The colormap called `name` (also `gray`).
    pub fn from_name(name: &str) -> Option<Colormap> {
        match name {
            "gray" => Some(Colormap::Grey),
            _ => Colormap::ALL.into_iter().find(|c| c.name() == name),
        }
    }

    /// The colour at `t` (clamped into `[0, 1]`), RGB in `[0, 1]`.
    pub fn rgb(self, t: f64) -> [f64; 3] {
        let t = if t.is_nan() { 0.0 } else { t.clamp(0.0, 1.0) };
        let hot = |t: f64| {
            [
                (t / 0.375).min(1.0),
                ((t - 0.375) / 0.375).clamp(0.0, 1.0),
                ((t - 0.75) / 0.25).clamp(0.0, 1.0),
            ]
        };
        match self {
            Colormap::Grey => [t; 3],
            Colormap::Hot => hot(t),
            Colormap::Bone => {
                let h = hot(t);
                [
                    (7.0 * t + h[2]) / 8.0,
                    (7.0 * t + h[1]) / 8.0,
                    (7.0 * t + h[0]) / 8.0,
                ]
            }
            Colormap::Viridis => {
                let x = t * (VIRIDIS.len() - 1) as f64;
                let k = (x as usize).min(VIRIDIS.len() - 2);
                let f = x - k as f64;
                std::array::from_fn(|c| {
                    let (a, b) = (f64::from(VIRIDIS[k][c]), f64::from(VIRIDIS[k + 1][c]));
                    (a + (b - a) * f) / 255.0
                })
            }
        }
    }

    /// The colour at `t` in 8 bits (rounded; grey gives `round(255 t)` in every channel).
    pub fn rgb8(self, t: f64) -> [u8; 3] {
        self.rgb(t).map(|c| (c * 255.0).round() as u8)
    }

    /// Line colours that stand out on this colormap, one per isovalue (cycled): none of them is
    /// a colour the colormap produces.
    pub fn line_colors(self) -> &'static [[u8; 3]] {
        match self {
            // Saturated hues never occur in grey, and bone is nearly grey.
            Colormap::Grey | Colormap::Bone => &[
                [255, 255, 0],
                [0, 255, 255],
                [255, 0, 255],
                [0, 255, 0],
                [255, 128, 0],
                [255, 0, 0],
            ],
            // hot has red ≥ green ≥ blue everywhere.
            Colormap::Hot => &[[0, 255, 255], [0, 255, 0], [255, 0, 255], [0, 128, 255]],
            // viridis has no saturated red, magenta or white.
            Colormap::Viridis => &[[255, 0, 0], [255, 255, 255], [255, 0, 255], [255, 128, 0]],
        }
    }
}

impl std::str::FromStr for Colormap {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Colormap::from_name(s).ok_or_else(|| {
            let names: Vec<&str> = Colormap::ALL.iter().map(|c| c.name()).collect();
            format!("unknown colormap '{s}'; pick one of {}", names.join(", "))
        })
    }
}

impl Slice {
    /// 8-bit grey pixels, row by row: `round(255 · window.unit(v))`, black where there is no
    /// value. The same bytes as [`Slice::to_rgb8`] with [`Colormap::Grey`] in one channel.
    pub fn to_grey8(&self, window: &Window) -> Vec<u8> {
        self.values
            .iter()
            .map(|&v| match window.unit(f64::from(v)) {
                Some(t) => (t * 255.0).round() as u8,
                None => BACKGROUND[0],
            })
            .collect()
    }

    /// 8-bit RGB pixels, row by row, through `window` and `colormap`; [`BACKGROUND`] where there
    /// is no value.
    pub fn to_rgb8(&self, window: &Window, colormap: Colormap) -> Vec<u8> {
        self.values
            .iter()
            .flat_map(|&v| match window.unit(f64::from(v)) {
                Some(t) => colormap.rgb8(t),
                None => BACKGROUND,
            })
            .collect()
    }
}

/// Draws `line` (in pixel coordinates: point `(x, y)` is the centre of pixel `(x, y)`, as
/// [`crate::isolines`] of a slice's values gives them) into an RGB8 image of `width × height`
/// pixels as 1-pixel segments between the pixels nearest to its points (Bresenham), clipped to
/// the image. Panics if `rgb` is not `3 · width · height` bytes.
pub fn draw_polyline(rgb: &mut [u8], width: usize, height: usize, line: &Polyline, color: [u8; 3]) {
    assert_eq!(
        rgb.len(),
        3 * width * height,
        "an RGB8 image of width × height"
    );
    let px = |p: [f32; 2]| (p[0].round() as i64, p[1].round() as i64);
    let mut plot = |x: i64, y: i64| {
        if (0..width as i64).contains(&x) && (0..height as i64).contains(&y) {
            let i = 3 * (y as usize * width + x as usize);
            rgb[i..i + 3].copy_from_slice(&color);
        }
    };
    let pts = &line.points;
    let n = line.segments();
    if pts.len() == 1 {
        let (x, y) = px(pts[0]);
        plot(x, y);
    }
    for s in 0..n {
        let (mut x0, mut y0) = px(pts[s]);
        let (x1, y1) = px(pts[(s + 1) % pts.len()]);
        let (dx, dy) = ((x1 - x0).abs(), -(y1 - y0).abs());
        let (sx, sy) = ((x1 - x0).signum(), (y1 - y0).signum());
        let mut err = dx + dy;
        loop {
            plot(x0, y0);
            if x0 == x1 && y0 == y1 {
                break;
            }
            let e2 = 2 * err;
            if e2 >= dy {
                err += dy;
                x0 += sx;
            }
            if e2 <= dx {
                err += dx;
                y0 += sy;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn window_maps_the_range_and_clamps() {
        let w = Window::new(100.0, 200.0).unwrap();
        assert_eq!(w.unit(0.0), Some(0.0));
        assert_eq!(w.unit(100.0), Some(0.5));
        assert_eq!(w.unit(200.0), Some(1.0));
        assert_eq!(w.unit(-5.0), Some(0.0));
        assert_eq!(w.unit(1e9), Some(1.0));
        assert_eq!(w.unit(f64::NAN), None);
        assert_eq!(w.unit(f64::INFINITY), Some(1.0));
        assert_eq!(
            Window::of_range([0.0, 255.0]),
            Window::new(127.5, 255.0).unwrap()
        );
        assert!((Window::of_range([7.0, 7.0]).unit(7.0).unwrap() - 0.5).abs() < 1e-3);
        for (c, w) in [
            (0.0, 0.0),
            (0.0, -1.0),
            (f64::NAN, 1.0),
            (0.0, f64::INFINITY),
        ] {
            assert!(Window::new(c, w).is_err(), "{c},{w}");
        }
    }

    #[test]
    fn colormaps_run_from_dark_to_light() {
        for c in Colormap::ALL {
            assert_eq!(Colormap::from_name(c.name()), Some(c));
            assert_eq!(c.name().parse::<Colormap>(), Ok(c));
            let lum = |t: f64| {
                let [r, g, b] = c.rgb(t);
                0.2126 * r + 0.7152 * g + 0.0722 * b
            };
            // Luminance rises monotonically (viridis by design, the others by construction).
            let mut last = -1.0;
            for k in 0..=1000 {
                let l = lum(k as f64 / 1000.0);
                assert!(l >= last - 1e-12, "{} at {k}", c.name());
                last = l;
            }
            assert!(
                c.rgb(0.0).iter().all(|&v| (0.0..=0.35).contains(&v)),
                "{}",
                c.name()
            );
            assert!(c.rgb(-1.0) == c.rgb(0.0) && c.rgb(2.0) == c.rgb(1.0));
        }
        assert!(
            "jet"
                .parse::<Colormap>()
                .unwrap_err()
                .contains("grey, bone, hot, viridis")
        );
        assert_eq!(Colormap::from_name("gray"), Some(Colormap::Grey));
        assert_eq!(Colormap::Grey.rgb8(0.5), [128; 3]);
        assert_eq!(Colormap::Hot.rgb8(0.0), [0, 0, 0]);
        assert_eq!(Colormap::Hot.rgb8(0.375), [255, 0, 0]);
        assert_eq!(Colormap::Hot.rgb8(0.75), [255, 255, 0]);
        assert_eq!(Colormap::Hot.rgb8(1.0), [255, 255, 255]);
        assert_eq!(Colormap::Bone.rgb8(1.0), [255, 255, 255]);
        // Bone is blue-tinted: blue leads in the darks.
        let [r, _, b] = Colormap::Bone.rgb(0.3);
        assert!(b > r);
        // viridis passes through its anchors exactly and is linear between them.
        assert_eq!(Colormap::Viridis.rgb8(0.0), [68, 1, 84]);
        assert_eq!(Colormap::Viridis.rgb8(0.6), [34, 168, 132]);
        assert_eq!(Colormap::Viridis.rgb8(1.0), [253, 231, 37]);
        assert_eq!(Colormap::Viridis.rgb8(0.5), [33, 144, 141]); // halfway between k = 7 and 8
        // No line colour is a colour of its colormap (every 8-bit step checked).
        for c in Colormap::ALL {
            for k in 0..=255 {
                let px = c.rgb8(k as f64 / 255.0);
                for l in c.line_colors() {
                    let d: i32 = (0..3).map(|i| (px[i] as i32 - l[i] as i32).abs()).sum();
                    assert!(
                        d > 60,
                        "{} at {k}: {px:?} is close to line colour {l:?}",
                        c.name()
                    );
                }
            }
        }
    }

    #[test]
    fn polylines_are_drawn_pixel_by_pixel() {
        let (w, h) = (10, 8);
        let mut img = vec![0u8; 3 * w * h];
        let line = Polyline {
            points: vec![[1.2, 1.0], [7.6, 1.0], [7.6, 6.4]],
            closed: true,
        };
        draw_polyline(&mut img, w, h, &line, [255, 255, 0]);
        let at = |img: &[u8], x: usize, y: usize| -> [u8; 3] {
            let i = 3 * (y * w + x);
            [img[i], img[i + 1], img[i + 2]]
        };
        // The top edge, the right edge and the diagonal back, 1 pixel wide, and nothing else.
        let lit = |img: &[u8], x, y| at(img, x, y) == [255, 255, 0];
        assert!((1..=8).all(|x| lit(&img, x, 1)));
        assert!((1..=6).all(|y| lit(&img, 8, y)));
        assert!(lit(&img, 1, 1) && lit(&img, 8, 6) && lit(&img, 5, 4));
        let count = (0..w * h).filter(|&i| img[3 * i] == 255).count();
        assert_eq!(count, 8 + 5 + 6);
        // Points outside the image are clipped, not a panic.
        let far = Polyline {
            points: vec![[-5.0, -5.0], [20.0, 20.0]],
            closed: false,
        };
        draw_polyline(&mut img, w, h, &far, [1, 2, 3]);
        assert!(lit(&img, 8, 1));
        assert_eq!(at(&img, 3, 3), [1, 2, 3]);
    }
}
