//! Voxels written as text: whitespace-separated numbers, x fastest (VTK legacy ASCII and NRRD's
//! `ascii`/`text` encoding).
//!
//! [`TextReader`] parses the stream token by token, one request's slices at a time, so a text
//! volume of any size is read in bounded memory. Front to back only, like every stream. Integer
//! types must be written as integers in their type's range (an integral float such as `3.0` is
//! accepted); float types accept anything Rust's `f64` parser does (`nan`, `inf`, exponents).

use std::io::BufRead;
use std::path::Path;

use crate::error::{Result, VolumeError};
use crate::grid::Grid;
use crate::reader::{VolumeInfo, VolumeReader, check_request};
use crate::scalar::{Lost, Scalar, ScalarType, SourceType};
use crate::with_scalar;

/// Longest token accepted; numbers are never longer, so a longer one means binary data.
const MAX_TOKEN: usize = 128;

/// Reads whitespace-separated numbers front to back into the stored type.
pub struct TextReader {
    info: VolumeInfo,
    input: Box<dyn BufRead + Send>,
    next_z: usize,
    values_read: u64,
    lost: Lost,
    token: Vec<u8>,
    /// Values are fractions in [0, 1] standing for bytes `round(v · 255)` (VTK ASCII
    /// `COLOR_SCALARS`).
    unit_to_byte: bool,
}

impl TextReader {
    /// `input` must be positioned at the first number.
    pub fn new(
        path: &Path,
        grid: Grid,
        input: Box<dyn BufRead + Send>,
        source: SourceType,
        format: &'static str,
    ) -> Result<TextReader> {
        grid.validate(&path.display().to_string())?;
        Ok(TextReader {
            info: VolumeInfo {
                grid,
                scalar: source.stored(),
                source_type: source,
                format,
                path: path.into(),
                orientation: None,
            },
            input,
            next_z: 0,
            values_read: 0,
            lost: Lost::default(),
            token: Vec::with_capacity(MAX_TOKEN),
            unit_to_byte: false,
        })
    }

    /// Reads values in [0, 1] as bytes `round(v · 255)`; the source type must be u8.
    pub fn unit_to_byte(mut self) -> TextReader {
        self.unit_to_byte = self.info.source_type == SourceType::U8;
        self
    }

    fn io_err(&self, e: std::io::Error) -> VolumeError {
        VolumeError::io(&self.info.path, e)
    }

    /// Reads the next token into `self.token`; returns false at end of input.
    fn next_token(&mut self) -> Result<bool> {
        self.token.clear();
        loop {
            let buf = match self.input.fill_buf() {
                Ok(b) => b,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(e) => return Err(self.io_err(e)),
            };
            if buf.is_empty() {
                return Ok(!self.token.is_empty());
            }
            let mut i = 0;
            if self.token.is_empty() {
                while i < buf.len() && buf[i].is_ascii_whitespace() {
                    i += 1;
                }
            }
            let start = i;
            while i < buf.len() && !buf[i].is_ascii_whitespace() {
                i += 1;
            }
            let ended = i < buf.len() && (i > start || !self.token.is_empty());
            self.token.extend_from_slice(&buf[start..i]);
            self.input.consume(i);
            if self.token.len() > MAX_TOKEN {
                return Err(VolumeError::format(
                    &self.info.path,
                    format!(
                        "value {} of the text data is not a number (a run of more than {MAX_TOKEN} \
                         non-space bytes); the file is damaged or not a text encoding",
                        self.values_read + 1
                    ),
                ));
            }
            if ended {
                return Ok(true);
            }
        }
    }

    fn total_values(&self) -> u64 {
        // Checked by Grid::validate at construction.
        self.info.grid.dims.iter().map(|&d| d as u64).product()
    }

    /// Parses the next value as the source type, returning it as f64.
    fn next_value(&mut self) -> Result<f64> {
        if !self.next_token()? {
            return Err(VolumeError::format(
                &self.info.path,
                format!(
                    "the text data ends after {} of the {} values the header announces; the file is \
                     truncated or its dimensions are wrong",
                    self.values_read,
                    self.total_values()
                ),
            ));
        }
        self.values_read += 1;
        let text = String::from_utf8_lossy(&self.token);
        let source = self.info.source_type;
        let bad = |why: &str| {
            VolumeError::format(
                &self.info.path,
                format!(
                    "value {} of the text data, '{text}', {why} for type {}",
                    self.values_read,
                    source.name()
                ),
            )
        };
        if self.unit_to_byte {
            let v = text.parse::<f64>().map_err(|_| bad("is not a number"))?;
            if !(0.0..=1.0).contains(&v) {
                return Err(bad("is not a colour fraction between 0 and 1"));
            }
            return Ok((v * 255.0).round());
        }
        match source {
            SourceType::F32 | SourceType::F64 => {
                text.parse::<f64>().map_err(|_| bad("is not a number"))
            }
            _ => {
                let v = match text.parse::<i128>() {
                    Ok(i) => i as f64,
                    Err(_) => {
                        let f = text.parse::<f64>().map_err(|_| bad("is not an integer"))?;
                        if f != f.trunc() || !f.is_finite() {
                            return Err(bad("is not an integer"));
                        }
                        f
                    }
                };
                let (lo, hi) = int_range(source);
                if v < lo || v > hi {
                    return Err(bad("is out of range"));
                }
                Ok(v)
            }
        }
    }

    fn parse_into(&mut self, dst: &mut [u8]) -> Result<()> {
        let stored = self.info.scalar;
        with_scalar!(stored, T => {
            let out: &mut [T] = bytemuck::cast_slice_mut(dst);
            for o in out.iter_mut() {
                let v = self.next_value()?;
                if stored == ScalarType::F32 {
                    let f = v as f32;
                    if self.info.source_type != SourceType::F32 || f.is_infinite() {
                        // f32 text rounds silently (its digits are f32's), but not to ±Inf.
                        self.lost.note(v, f);
                    }
                }
                *o = T::from_f64(v);
            }
        });
        Ok(())
    }
}

fn int_range(t: SourceType) -> (f64, f64) {
    match t {
        SourceType::U8 => (0.0, u8::MAX as f64),
        SourceType::I8 => (i8::MIN as f64, i8::MAX as f64),
        SourceType::U16 => (0.0, u16::MAX as f64),
        SourceType::I16 => (i16::MIN as f64, i16::MAX as f64),
        SourceType::U32 => (0.0, u32::MAX as f64),
        SourceType::I32 => (i32::MIN as f64, i32::MAX as f64),
        SourceType::U64 => (0.0, u64::MAX as f64),
        SourceType::I64 => (i64::MIN as f64, i64::MAX as f64),
        SourceType::F32 | SourceType::F64 => (f64::NEG_INFINITY, f64::INFINITY),
    }
}

impl VolumeReader for TextReader {
    fn info(&self) -> &VolumeInfo {
        &self.info
    }

    fn read_slices(&mut self, z0: usize, dst: &mut [u8]) -> Result<()> {
        let n = check_request(&self.info, z0, dst)?;
        if z0 < self.next_z {
            return Err(VolumeError::Invalid(format!(
                "{}: text data is read front to back; slice {z0} was requested after slice {}",
                self.info.path.display(),
                self.next_z
            )));
        }
        let per_slice = self.info.grid.slice_voxels() as u64;
        while self.next_z < z0 {
            for _ in 0..per_slice {
                self.next_value()?;
            }
            self.next_z += 1;
        }
        self.parse_into(dst)?;
        self.next_z += n;
        Ok(())
    }

    fn warnings(&self) -> Vec<String> {
        self.lost.warnings(
            &self.info.path,
            &format!("{} text", self.info.source_type.name()),
            self.info.scalar.name(),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::{BufReader, Cursor};

    fn reader(text: &str, dims: [usize; 3], t: SourceType, cap: usize) -> TextReader {
        let input = BufReader::with_capacity(cap, Cursor::new(text.as_bytes().to_vec()));
        TextReader::new(
            Path::new("t.txt"),
            Grid::new(dims),
            Box::new(input),
            t,
            "test",
        )
        .unwrap()
    }

    #[test]
    fn parses_across_tiny_buffers() {
        for cap in [1, 2, 3, 7, 64] {
            let mut r = reader(
                " 1 2\n\n 300\t-4 5\r\n65535 ",
                [3, 1, 2],
                SourceType::I32,
                cap,
            );
            let mut s = vec![0u8; 12];
            r.read_slices(0, &mut s).unwrap();
            assert_eq!(bytemuck::cast_slice::<u8, f32>(&s), &[1.0, 2.0, 300.0]);
            r.read_slices(1, &mut s).unwrap();
            assert_eq!(bytemuck::cast_slice::<u8, f32>(&s), &[-4.0, 5.0, 65535.0]);
            assert!(r.read_slices(0, &mut s).is_err());
        }
    }

    #[test]
    fn skips_to_a_later_slice_and_reports_bad_values() {
        let mut r = reader("1 2 3 4 5 6", [2, 1, 3], SourceType::U8, 4);
        let mut s = vec![0u8; 2];
        r.read_slices(2, &mut s).unwrap();
        assert_eq!(s, [5, 6]);

        let mut r = reader("1 256", [2, 1, 1], SourceType::U8, 4);
        let msg = r.read_slices(0, &mut s).unwrap_err().to_string();
        assert!(
            msg.contains("'256'") && msg.contains("out of range"),
            "{msg}"
        );

        let mut r = reader("1 x", [2, 1, 1], SourceType::I16, 4);
        let mut s = vec![0u8; 4];
        let msg = r.read_slices(0, &mut s).unwrap_err().to_string();
        assert!(msg.contains("not an integer"), "{msg}");

        let mut r = reader("1", [2, 1, 1], SourceType::F32, 4);
        let mut s = vec![0u8; 8];
        let msg = r.read_slices(0, &mut s).unwrap_err().to_string();
        assert!(msg.contains("ends after 1 of the 2"), "{msg}");

        let long = "9".repeat(500);
        let mut r = reader(&long, [2, 1, 1], SourceType::F32, 16);
        assert!(r.read_slices(0, &mut s).is_err());
    }

    #[test]
    fn floats_and_precision_warnings() {
        let mut r = reader("nan 1e3 -0.5 0.1", [4, 1, 1], SourceType::F64, 8);
        let mut s = vec![0u8; 16];
        r.read_slices(0, &mut s).unwrap();
        let v = bytemuck::cast_slice::<u8, f32>(&s);
        assert!(v[0].is_nan());
        assert_eq!(&v[1..], &[1000.0, -0.5, 0.1]);
        assert_eq!(r.warnings().len(), 1);
        let mut r = reader("-1 2.0 -128", [3, 1, 1], SourceType::I8, 8);
        let mut s = vec![0u8; 6];
        r.read_slices(0, &mut s).unwrap();
        assert_eq!(bytemuck::cast_slice::<u8, i16>(&s), &[-1, 2, -128]);
    }
}
