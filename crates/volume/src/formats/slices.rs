//! A directory of 2D images read as a volume, one image per z-slice.
//!
//! Supported subset:
//! - PNG and TIFF files (`.png`, `.tif`, `.tiff`, any case) in one directory, ordered by a natural
//!   sort of their names (`slice2` before `slice10`); hidden files and other extensions are
//!   ignored. A multi-page TIFF contributes its first page only.
//! - 8-bit images become a `u8` volume, 16-bit images a `u16` volume. Every image must have the
//!   same width, height and bit depth; the first one that differs is named in the error.
//! - Colour: grayscale is read as is; grayscale+alpha drops the alpha; RGB and RGBA images are
//!   converted to luminance (Rec. 709 weights, as the `image` crate does) with a warning, so a
//!   stack saved as gray-looking RGB still reads. Float images are refused.
//! - An optional `slices.json` in the directory gives the geometry:
//!   `{"spacing": [x, y, z], "origin": [x, y, z]}` (both optional; defaults 1 and 0).
//!
//! Only image headers are read when the stack is opened; each image is decoded when its slice is
//! read, so one slice is in memory at a time. Slices can be read in any order.

use std::cmp::Ordering;
use std::path::{Path, PathBuf};

use image::{ColorType, ImageDecoder, ImageReader};

use crate::error::{Result, VolumeError};
use crate::grid::Grid;
use crate::reader::{VolumeInfo, VolumeReader, check_request};
use crate::scalar::ScalarType;

/// The optional geometry sidecar of a slice directory.
pub const SIDECAR: &str = "slices.json";

/// Most bytes one decoded image may take (the decoder's allocation limit).
const MAX_IMAGE_BYTES: u64 = 8 << 30;

#[derive(Debug, Default, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct Sidecar {
    spacing: Option<[f64; 3]>,
    origin: Option<[f64; 3]>,
}

/// Compares names so that runs of digits compare as numbers: `s2 < s10`, `a01 < a2`. Ties (such
/// as `s01` and `s1`) fall back to plain string order, so the order is total.
pub fn natural_cmp(a: &str, b: &str) -> Ordering {
    let (ab, bb) = (a.as_bytes(), b.as_bytes());
    let (mut i, mut j) = (0, 0);
    while i < ab.len() && j < bb.len() {
        if ab[i].is_ascii_digit() && bb[j].is_ascii_digit() {
            let si = i;
            while i < ab.len() && ab[i].is_ascii_digit() {
                i += 1;
            }
            let sj = j;
            while j < bb.len() && bb[j].is_ascii_digit() {
                j += 1;
            }
            let na = trim_zeros(&ab[si..i]);
            let nb = trim_zeros(&bb[sj..j]);
            let ord = na.len().cmp(&nb.len()).then_with(|| na.cmp(nb));
            if ord != Ordering::Equal {
                return ord;
            }
        } else {
            let ord = ab[i].to_ascii_lowercase().cmp(&bb[j].to_ascii_lowercase());
            if ord != Ordering::Equal {
                return ord;
            }
            i += 1;
            j += 1;
        }
    }
    (ab.len() - i).cmp(&(bb.len() - j)).then_with(|| a.cmp(b))
}

fn trim_zeros(d: &[u8]) -> &[u8] {
    let k = d.iter().take_while(|&&c| c == b'0').count();
    &d[k..]
}

fn is_slice_file(name: &str) -> bool {
    if name.starts_with('.') {
        return false;
    }
    let lower = name.to_ascii_lowercase();
    lower.ends_with(".png") || lower.ends_with(".tif") || lower.ends_with(".tiff")
}

fn decoder(path: &Path) -> Result<impl ImageDecoder> {
    let mut reader = ImageReader::open(path)
        .map_err(|e| VolumeError::io(path, e))?
        .with_guessed_format()
        .map_err(|e| VolumeError::io(path, e))?;
    let mut limits = image::Limits::default();
    limits.max_alloc = Some(MAX_IMAGE_BYTES);
    reader.limits(limits);
    reader.into_decoder().map_err(|e| {
        VolumeError::format(
            path,
            format!("cannot read this image ({e}); slices must be PNG or TIFF"),
        )
    })
}

/// Bit depth class of a colour type, and whether it needs conversion to gray.
fn classify(c: ColorType) -> Option<(ScalarType, bool)> {
    match c {
        ColorType::L8 => Some((ScalarType::U8, false)),
        ColorType::La8 | ColorType::Rgb8 | ColorType::Rgba8 => Some((ScalarType::U8, true)),
        ColorType::L16 => Some((ScalarType::U16, false)),
        ColorType::La16 | ColorType::Rgb16 | ColorType::Rgba16 => Some((ScalarType::U16, true)),
        _ => None,
    }
}

fn color_name(c: ColorType) -> String {
    format!("{c:?}")
}

/// Opens a directory of slices.
pub fn open(dir: &Path) -> Result<Box<dyn VolumeReader>> {
    let entries = std::fs::read_dir(dir).map_err(|e| VolumeError::io(dir, e))?;
    let mut names = Vec::new();
    for entry in entries {
        let entry = entry.map_err(|e| VolumeError::io(dir, e))?;
        let name = entry.file_name().to_string_lossy().into_owned();
        if is_slice_file(&name) && entry.path().is_file() {
            names.push(name);
        }
    }
    if names.is_empty() {
        return Err(VolumeError::format(
            dir,
            "the directory holds no .png, .tif or .tiff slices; a slice stack is a directory of \
             2D images, one per z-slice",
        ));
    }
    names.sort_by(|a, b| natural_cmp(a, b));
    let files: Vec<PathBuf> = names.iter().map(|n| dir.join(n)).collect();

    let mut first: Option<(u32, u32, ColorType)> = None;
    let mut converted = 0usize;
    let mut scalar = ScalarType::U8;
    for f in &files {
        let d = decoder(f)?;
        let (w, h) = d.dimensions();
        let c = d.color_type();
        let Some((s, convert)) = classify(c) else {
            return Err(VolumeError::Unsupported(format!(
                "{}: {} images are not read as slices; save the stack as 8- or 16-bit grayscale",
                f.display(),
                color_name(c)
            )));
        };
        converted += convert as usize;
        match first {
            None => {
                first = Some((w, h, c));
                scalar = s;
            }
            Some((w0, h0, c0)) => {
                if (w, h) != (w0, h0) {
                    return Err(VolumeError::format(
                        f,
                        format!(
                            "this slice is {w}x{h} but {} is {w0}x{h0}; every slice of a stack \
                             must have the same size",
                            files[0].display()
                        ),
                    ));
                }
                if s != scalar {
                    return Err(VolumeError::format(
                        f,
                        format!(
                            "this slice is {} ({}) but {} is {} ({}); every slice of a stack must \
                             have the same bit depth",
                            color_name(c),
                            s.name(),
                            files[0].display(),
                            color_name(c0),
                            scalar.name()
                        ),
                    ));
                }
            }
        }
    }
    let Some((w, h, _)) = first else {
        return Err(VolumeError::format(dir, "the directory holds no slices"));
    };

    let sidecar_path = dir.join(SIDECAR);
    let sidecar = if sidecar_path.is_file() {
        let text = std::fs::read_to_string(&sidecar_path)
            .map_err(|e| VolumeError::io(&sidecar_path, e))?;
        serde_json::from_str::<Sidecar>(&text).map_err(|e| {
            VolumeError::format(
                &sidecar_path,
                format!(
                    "not a valid slice sidecar ({e}); expected e.g. {{\"spacing\": [0.5, 0.5, 1.0], \
                     \"origin\": [0, 0, 0]}}"
                ),
            )
        })?
    } else {
        Sidecar::default()
    };
    let slice_bytes = w as u64 * h as u64 * scalar.size() as u64;
    if slice_bytes > MAX_IMAGE_BYTES {
        return Err(VolumeError::Unsupported(format!(
            "{}: slices of {w}x{h} {} take {slice_bytes} bytes each; at most {MAX_IMAGE_BYTES} \
             are read",
            files[0].display(),
            scalar.name()
        )));
    }
    let grid = Grid {
        dims: [w as usize, h as usize, files.len()],
        spacing: sidecar.spacing.unwrap_or([1.0; 3]),
        origin: sidecar.origin.unwrap_or([0.0; 3]),
    };
    grid.validate(&dir.display().to_string())?;
    let mut warnings = Vec::new();
    if converted > 0 {
        warnings.push(format!(
            "{}: {converted} of {} slices are colour or have alpha; converted to luminance",
            dir.display(),
            files.len()
        ));
    }
    Ok(Box::new(SliceStack {
        info: VolumeInfo {
            grid,
            scalar,
            source_type: scalar.source(),
            format: "slices",
            path: dir.into(),
            orientation: None,
        },
        files,
        warnings,
    }))
}

/// The slice directory, decoding one image per slice read.
struct SliceStack {
    info: VolumeInfo,
    files: Vec<PathBuf>,
    warnings: Vec<String>,
}

impl SliceStack {
    fn decode(&self, z: usize, dst: &mut [u8]) -> Result<()> {
        let path = &self.files[z];
        let d = decoder(path)?;
        let (w, h) = d.dimensions();
        let c = d.color_type();
        let same = [w as usize, h as usize] == [self.info.grid.dims[0], self.info.grid.dims[1]];
        let class = classify(c).map(|k| k.0);
        if !same || class != Some(self.info.scalar) {
            return Err(VolumeError::format(
                path,
                format!(
                    "the image changed since the stack was opened (now {w}x{h} {})",
                    color_name(c)
                ),
            ));
        }
        let fail = |e: image::ImageError| {
            VolumeError::format(path, format!("cannot decode this slice: {e}"))
        };
        if matches!(c, ColorType::L8 | ColorType::L16) {
            // Native-endian gray pixels, exactly one slice: decode in place.
            return d.read_image(dst).map_err(fail);
        }
        let img = image::DynamicImage::from_decoder(d).map_err(fail)?;
        match self.info.scalar {
            ScalarType::U8 => dst.copy_from_slice(img.to_luma8().as_raw()),
            _ => dst.copy_from_slice(bytemuck::cast_slice(img.to_luma16().as_raw())),
        }
        Ok(())
    }
}

impl VolumeReader for SliceStack {
    fn info(&self) -> &VolumeInfo {
        &self.info
    }

    fn read_slices(&mut self, z0: usize, dst: &mut [u8]) -> Result<()> {
        check_request(&self.info, z0, dst)?;
        let sb = self.info.slice_bytes();
        for (k, slice) in dst.chunks_mut(sb).enumerate() {
            self.decode(z0 + k, slice)?;
        }
        Ok(())
    }

    fn warnings(&self) -> Vec<String> {
        self.warnings.clone()
    }
}

/// Writes `data` (one slice, `scalar` u8 or u16, native order) as a grayscale PNG. For tests and
/// tools that make slice stacks.
pub fn write_png_slice(
    path: &Path,
    width: u32,
    height: u32,
    scalar: ScalarType,
    data: &[u8],
) -> Result<()> {
    let color = match scalar {
        ScalarType::U8 => image::ExtendedColorType::L8,
        ScalarType::U16 => image::ExtendedColorType::L16,
        other => {
            return Err(VolumeError::Invalid(format!(
                "{}: PNG slices hold u8 or u16, not {}",
                path.display(),
                other.name()
            )));
        }
    };
    let expected = width as usize * height as usize * scalar.size();
    if data.len() != expected {
        return Err(VolumeError::Invalid(format!(
            "{}: {} bytes given for a {width}x{height} {} slice ({expected} bytes)",
            path.display(),
            data.len(),
            scalar.name()
        )));
    }
    image::save_buffer_with_format(path, data, width, height, color, image::ImageFormat::Png)
        .map_err(|e| VolumeError::format(path, format!("cannot write PNG: {e}")))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reader::read_all;

    #[test]
    fn natural_order() {
        let mut v = vec![
            "s10.png", "s2.png", "S1.png", "s02.png", "s1.png", "t.png", "s.png",
        ];
        v.sort_by(|a, b| natural_cmp(a, b));
        assert_eq!(
            v,
            [
                "s.png", "S1.png", "s1.png", "s02.png", "s2.png", "s10.png", "t.png"
            ]
        );
        assert_eq!(natural_cmp("img_999", "img_1000"), Ordering::Less);
        assert_eq!(natural_cmp("a", "a"), Ordering::Equal);
        let big = format!("x{}", "9".repeat(40));
        assert_eq!(natural_cmp(&big, "x1"), Ordering::Greater);
    }

    fn u16_slice(w: u32, h: u32, z: u16) -> Vec<u8> {
        let v: Vec<u16> = (0..w * h).map(|i| (i as u16) * 1000 + z).collect();
        bytemuck::cast_slice(&v).to_vec()
    }

    #[test]
    fn png_and_tiff_stack_reads_in_natural_order() {
        let dir = tempfile::tempdir().unwrap();
        let (w, h) = (5, 3);
        for z in 0..12u16 {
            let data = u16_slice(w, h, z);
            let p = dir.path().join(format!(
                "slice{z}.{}",
                if z % 2 == 0 { "png" } else { "tif" }
            ));
            if z % 2 == 0 {
                write_png_slice(&p, w, h, ScalarType::U16, &data).unwrap();
            } else {
                let img = image::ImageBuffer::<image::Luma<u16>, _>::from_raw(
                    w,
                    h,
                    bytemuck::cast_slice::<u8, u16>(&data).to_vec(),
                )
                .unwrap();
                img.save(&p).unwrap();
            }
        }
        std::fs::write(dir.path().join("notes.txt"), "ignored").unwrap();
        std::fs::write(dir.path().join(SIDECAR), r#"{"spacing":[0.5,0.5,2]}"#).unwrap();
        let mut r = open(dir.path()).unwrap();
        let info = r.info().clone();
        assert_eq!(info.format, "slices");
        assert_eq!(info.scalar, ScalarType::U16);
        assert_eq!(info.grid.dims, [5, 3, 12]);
        assert_eq!(info.grid.spacing, [0.5, 0.5, 2.0]);
        let mut s = vec![0u8; 30];
        r.read_slices(10, &mut s).unwrap();
        assert_eq!(s, u16_slice(w, h, 10));
        let all = read_all(r.as_mut()).unwrap();
        for z in 0..12 {
            assert_eq!(&all[z * 30..(z + 1) * 30], &u16_slice(w, h, z as u16)[..]);
        }
        assert!(r.warnings().is_empty());
    }

    #[test]
    fn rgb_converts_with_a_warning() {
        let dir = tempfile::tempdir().unwrap();
        let gray = image::GrayImage::from_raw(2, 1, vec![10, 200]).unwrap();
        gray.save(dir.path().join("a1.png")).unwrap();
        let rgb = image::RgbImage::from_raw(2, 1, vec![50, 50, 50, 255, 0, 0]).unwrap();
        rgb.save(dir.path().join("a2.png")).unwrap();
        let mut r = open(dir.path()).unwrap();
        assert_eq!(r.info().scalar, ScalarType::U8);
        let all = read_all(r.as_mut()).unwrap();
        assert_eq!(&all[..3], &[10, 200, 50]);
        assert!(all[3] > 40 && all[3] < 70, "{}", all[3]);
        assert_eq!(r.warnings().len(), 1);
    }

    #[test]
    fn mismatches_and_junk_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        assert!(open(d).err().unwrap().to_string().contains("no .png"));
        write_png_slice(&d.join("s1.png"), 2, 2, ScalarType::U8, &[0; 4]).unwrap();
        write_png_slice(&d.join("s2.png"), 2, 3, ScalarType::U8, &[0; 6]).unwrap();
        let msg = open(d).err().unwrap().to_string();
        assert!(msg.contains("s2.png") && msg.contains("2x3"), "{msg}");
        write_png_slice(&d.join("s2.png"), 2, 2, ScalarType::U16, &[0; 8]).unwrap();
        let msg = open(d).err().unwrap().to_string();
        assert!(msg.contains("s2.png") && msg.contains("bit depth"), "{msg}");
        std::fs::write(d.join("s2.png"), b"\x89PNG\r\n\x1a\nbroken").unwrap();
        let msg = open(d).err().unwrap().to_string();
        assert!(msg.contains("s2.png"), "{msg}");
        std::fs::write(d.join("s2.png"), b"not an image at all").unwrap();
        let msg = open(d).err().unwrap().to_string();
        assert!(msg.contains("s2.png"), "{msg}");
        write_png_slice(&d.join("s2.png"), 2, 2, ScalarType::U8, &[0; 4]).unwrap();
        std::fs::write(d.join(SIDECAR), r#"{"spacin":[1,1,1]}"#).unwrap();
        let msg = open(d).err().unwrap().to_string();
        assert!(msg.contains("slices.json"), "{msg}");
        std::fs::write(d.join(SIDECAR), r#"{"spacing":[1,0,1]}"#).unwrap();
        assert!(open(d).is_err());
        std::fs::remove_file(d.join(SIDECAR)).unwrap();
        // Changed between open and read: an error, not a panic.
        let mut r = open(d).unwrap();
        write_png_slice(&d.join("s2.png"), 3, 2, ScalarType::U8, &[0; 6]).unwrap();
        let mut s = vec![0u8; 4];
        r.read_slices(0, &mut s).unwrap();
        let msg = r.read_slices(1, &mut s).unwrap_err().to_string();
        assert!(msg.contains("changed"), "{msg}");
    }
}
