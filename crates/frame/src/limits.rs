//! The checks of the numbers a frame is given, whether as a flag or as a scene key: image sizes,
//! the ray step and the work it asks for, finite and bounded numbers. Each names where the number
//! came from (`from`: `--step`, or the scene's `"step"`), says the limit and why, and is done
//! before anything is allocated or started. [`crate::Scene::resolve`] applies them; the CLI's
//! other flags use them too.

use std::fmt::{Display, LowerExp};

/// A number given by the user, printed in its own type (an f32 flag as the f32 it is).
pub trait Number: Copy + Into<f64> + Display + LowerExp {}
impl Number for f32 {}
impl Number for f64 {}

/// The most bytes the images of one frame may take (its float pixels, the 8-bit copy, the PNG
/// encoder's rows): 4 GiB, about 11 500 × 11 500 pixels.
pub const MAX_IMAGE_BYTES: u64 = 4 << 30;
/// Bytes per pixel of a rendered frame: float RGBA (16), the 8-bit RGB copy (3), the PFM's float
/// RGB when asked for (12), and the PNG encoder's filtered rows (about 2).
const IMAGE_BYTES_PER_PIXEL: u64 = 33;
/// The smallest ray step, in level-0 voxels: 64 samples per voxel are far beyond any visible
/// difference (trilinear data change at most linearly within a voxel).
pub const MIN_STEP: f32 = 1.0 / 64.0;
/// The most samples one frame may take, counting every ray the whole length of the volume's
/// diagonal: 2^40 ≈ 1.1e12, hours at 100 M samples/s.
pub const MAX_SAMPLES: f64 = (1u64 << 40) as f64;

/// Checks that a `w × h` frame's images fit [`MAX_IMAGE_BYTES`]; `from` names the size.
pub fn image(from: &str, [w, h]: [u32; 2]) -> Result<(), String> {
    let bytes = u64::from(w) * u64::from(h) * IMAGE_BYTES_PER_PIXEL;
    if w == 0 || h == 0 {
        return Err(format!(
            "{from} {w}x{h}: give a width and a height of at least 1 pixel"
        ));
    }
    if bytes > MAX_IMAGE_BYTES {
        return Err(format!(
            "{from} {w}x{h}: the frame would take {} of image memory ({IMAGE_BYTES_PER_PIXEL} \
             bytes a pixel); at most {} (e.g. 8192x8192) are rendered",
            gib(bytes),
            gib(MAX_IMAGE_BYTES)
        ));
    }
    Ok(())
}

/// Checks a ray step (level-0 voxels) and the samples a frame may take with it: `rays` pixels,
/// each at most the volume's diagonal (`diagonal` level-0 voxels) long.
pub fn step(from: &str, step: f32, rays: u64, diagonal: f64) -> Result<(), String> {
    if !(step.is_finite() && step > 0.0) {
        return Err(format!(
            "{from} {}: give a positive ray step in voxels (0.5 is the default)",
            num(step)
        ));
    }
    if step < MIN_STEP {
        return Err(format!(
            "{from} {}: the smallest step is 1/64 voxel ({MIN_STEP}); finer steps change \
             nothing visible and only multiply the work",
            num(step)
        ));
    }
    let samples = rays as f64 * (diagonal / f64::from(step)).max(1.0);
    if samples > MAX_SAMPLES {
        return Err(format!(
            "{from} {}: up to {} samples ({rays} rays through {} voxels of diagonal); at most \
             {} are taken in one frame (hours at 100 M samples/s): raise the step or lower the \
             size",
            num(step),
            num(samples),
            num(diagonal),
            num(MAX_SAMPLES)
        ));
    }
    Ok(())
}

/// A finite number for `from`.
pub fn finite(from: &str, v: impl Number, what: &str) -> Result<(), String> {
    if !v.into().is_finite() {
        return Err(format!("{from} {}: give {what}", num(v)));
    }
    Ok(())
}

/// A number within `[lo, hi]` for `from`; `what` says what it is and why the limits.
pub fn within<T: Number>(from: &str, v: T, lo: T, hi: T, what: &str) -> Result<(), String> {
    if !(v.into() >= lo.into() && v.into() <= hi.into()) {
        return Err(format!(
            "{from} {}: give {what}, from {} to {}",
            num(v),
            num(lo),
            num(hi)
        ));
    }
    Ok(())
}

/// A number as a person reads it: the shortest form that parses back, in scientific notation
/// when that is shorter (`1e-300`, not 300 zeros).
pub fn num(v: impl Number) -> String {
    let plain = format!("{v}");
    let sci = format!("{v:e}");
    if sci.len() < plain.len() { sci } else { plain }
}

fn gib(bytes: u64) -> String {
    format!("{:.1} GiB", bytes as f64 / f64::from(1u32 << 30))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_print_short() {
        assert_eq!(num(1e-300), "1e-300");
        assert_eq!(num(0.5), "0.5");
        assert_eq!(num(1e30), "1e30");
        assert_eq!(num(-3.0), "-3");
        assert!(num(f64::NAN).contains("NaN"));
        assert_eq!(num(1e-9f32), "1e-9");
        assert_eq!(num(1e38f32), "1e38");
    }

    #[test]
    fn limits_refuse_with_the_limit_named() {
        let e = image("--size", [16384, 16384]).unwrap_err();
        assert!(e.contains("8.2 GiB") && e.contains("4.0 GiB"), "{e}");
        assert!(image("--size", [4096, 4096]).is_ok());
        assert!(
            image("--size", [0, 4])
                .unwrap_err()
                .contains("at least 1 pixel")
        );
        let e = step("--step", 1e-9, 1, 100.0).unwrap_err();
        assert!(e.contains("1e-9") && e.contains("1/64"), "{e}");
        let e = step("--step", 0.02, 1 << 28, 4000.0).unwrap_err();
        assert!(e.contains("raise the step"), "{e}");
        assert!(step("--step", 0.5, 1 << 24, 3000.0).is_ok());
        let e = within(
            "the scene's \"fov\"",
            200.0f32,
            0.01,
            179.0,
            "a field of view",
        )
        .unwrap_err();
        assert!(
            e.starts_with("the scene's \"fov\" 200: give a field of view, from 0.01 to 179"),
            "{e}"
        );
        assert!(finite("--iso", f32::NAN, "a finite isovalue").is_err());
    }
}
