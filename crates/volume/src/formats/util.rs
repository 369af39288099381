//! Helpers shared by the header parsers: bounded line reading with byte offsets, skipping stream
//! bytes, opening gzip streams and checking their plausibility, and number formatting for writers.

use std::io::{BufRead, Read};
use std::path::{Path, PathBuf};

use crate::error::{Result, VolumeError};
use crate::formats::gzip::GzipReader;
use crate::input::Input;

/// Reads text lines from the start of a file without ever buffering more than `max_line` bytes of
/// one line, and remembers the byte offset just past the last line returned (where data begins).
pub(crate) struct LineReader {
    inner: Box<dyn BufRead + Send>,
    path: PathBuf,
    pos: u64,
    max_line: usize,
    buf: Vec<u8>,
}

impl LineReader {
    pub(crate) fn open(input: &Input, max_line: usize) -> Result<LineReader> {
        Ok(LineReader {
            inner: input.open_at(0)?,
            path: input.path().into(),
            pos: 0,
            max_line,
            buf: Vec::new(),
        })
    }

    /// Byte offset just past the last line returned (its `\n` included).
    pub(crate) fn pos(&self) -> u64 {
        self.pos
    }

    /// The next line without its `\n` or `\r\n` (lossily decoded), or `None` at end of file.
    /// A line longer than `max_line` bytes is an error: a header never has one, so the file is
    /// not what its name says (or the header is missing its terminating blank line).
    pub(crate) fn next_line(&mut self, what: &str) -> Result<Option<String>> {
        self.buf.clear();
        let limit = self.max_line as u64 + 1;
        let n = (&mut self.inner)
            .take(limit)
            .read_until(b'\n', &mut self.buf)
            .map_err(|e| read_error(&self.path, e))?;
        if n == 0 {
            return Ok(None);
        }
        if self.buf.last() != Some(&b'\n') && n as u64 >= limit {
            return Err(VolumeError::format(
                &self.path,
                format!(
                    "a {what} header line at byte {} is longer than {} bytes; this is not a {what} \
                     header (or it lacks the blank line that ends the header)",
                    self.pos, self.max_line
                ),
            ));
        }
        self.pos += n as u64;
        let mut end = self.buf.len();
        if self.buf[..end].ends_with(b"\n") {
            end -= 1;
        }
        if self.buf[..end].ends_with(b"\r") {
            end -= 1;
        }
        Ok(Some(String::from_utf8_lossy(&self.buf[..end]).into_owned()))
    }
}

/// Turns an error from reading `path` into a [`VolumeError`]: damaged or cut-short data (what
/// [`GzipReader`] reports, kinds `InvalidData` and `UnexpectedEof`) is a format error, anything
/// else (permissions, a failing disk) an I/O error.
pub(crate) fn read_error(path: &Path, e: std::io::Error) -> VolumeError {
    match e.kind() {
        std::io::ErrorKind::InvalidData | std::io::ErrorKind::UnexpectedEof => {
            VolumeError::format(path, e.to_string())
        }
        _ => VolumeError::io(path, e),
    }
}

/// A buffered stream over an input.
pub(crate) type Stream = Box<dyn BufRead + Send>;

/// A verifying gzip stream over `input` from byte `offset` (see [`GzipReader`]).
pub(crate) fn open_gzip(input: &Input, offset: u64) -> Result<GzipReader<Stream>> {
    Ok(GzipReader::new(input.open_at(offset)?, offset))
}

/// Whether the file name ends in `.gz` (any case): its bytes must then be gzip.
pub(crate) fn named_gz(path: &Path) -> bool {
    path.file_name()
        .is_some_and(|n| n.to_string_lossy().to_ascii_lowercase().ends_with(".gz"))
}

/// Reads and discards exactly `n` bytes of `stream`; a short stream is a truncation error.
pub(crate) fn skip_bytes(stream: &mut dyn Read, n: u64, path: &Path, what: &str) -> Result<()> {
    let copied = std::io::copy(&mut stream.take(n), &mut std::io::sink())
        .map_err(|e| read_error(path, e))?;
    if copied < n {
        return Err(VolumeError::format(
            path,
            format!(
                "the file ends after {copied} of the {n} bytes of {what} to skip before the voxels; \
                 the file is truncated or the header is wrong"
            ),
        ));
    }
    Ok(())
}

/// Skips `lines` lines (each ending in `\n`) of `stream`; returns the bytes skipped.
pub(crate) fn skip_lines(stream: &mut dyn BufRead, lines: u64, path: &Path) -> Result<u64> {
    let mut total = 0u64;
    for i in 0..lines {
        let n = stream
            .skip_until(b'\n')
            .map_err(|e| VolumeError::io(path, e))?;
        if n == 0 {
            return Err(VolumeError::format(
                path,
                format!(
                    "the data file ends after {i} of the {lines} lines that 'line skip' asks to skip"
                ),
            ));
        }
        total += n as u64;
    }
    Ok(total)
}

/// Deflate cannot expand data by more than about 1032:1, so a gzip file of `compressed` bytes
/// cannot hold more than this many bytes. Checked before trusting a header's sizes.
pub(crate) fn check_gzip_plausible(path: &Path, compressed: u64, needed: u64) -> Result<()> {
    let max = compressed.saturating_mul(1100).saturating_add(1 << 16);
    if needed > max {
        return Err(VolumeError::Truncated {
            path: path.into(),
            expected: needed,
            actual: max,
        });
    }
    Ok(())
}

/// Text voxels take at least two bytes each (a digit and a separator, the last one alone), so a
/// header announcing more values than the file can hold is caught before anything is allocated.
pub(crate) fn check_text_plausible(input: &Input, offset: u64, values: u64) -> Result<()> {
    let path = input.path();
    let have = input.len()?.saturating_sub(offset);
    let need = values.saturating_mul(2).saturating_sub(1);
    if have < need {
        return Err(VolumeError::format(
            path,
            format!(
                "the header announces {values} text values but only {have} bytes follow it (at \
                 least {need} are needed); the file is truncated or the header is wrong"
            ),
        ));
    }
    Ok(())
}

/// Whether the bytes of `input` at `offset` start with `prefix` (ASCII case-insensitive).
pub(crate) fn starts_with_at(input: &Input, offset: u64, prefix: &[u8]) -> Result<bool> {
    let mut r = input.open_at(offset)?;
    let mut buf = vec![0u8; prefix.len()];
    let mut got = 0;
    while got < buf.len() {
        match r.read(&mut buf[got..]) {
            Ok(0) => return Ok(false),
            Ok(k) => got += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(VolumeError::io(input.path(), e)),
        }
    }
    Ok(buf.eq_ignore_ascii_case(prefix))
}

/// Whether the input starts with the gzip magic bytes.
pub(crate) fn is_gzip(input: &Input) -> Result<bool> {
    starts_with_at(input, 0, &crate::formats::gzip::MAGIC)
}

/// Formats a float so that C's `strtod` and Rust's `parse` read back the same value: integers
/// without a fraction, everything else in Rust's shortest round-trip form.
pub(crate) fn fmt_f64(v: f64) -> String {
    if v == v.trunc() && v.abs() < 1e15 {
        format!("{}", v as i64)
    } else {
        format!("{v:?}")
    }
}

/// Parses a number from a header, naming the field when it is not one.
pub(crate) fn parse_num<T: std::str::FromStr>(
    text: &str,
    field: &str,
    path: &Path,
    hint: &str,
) -> Result<T> {
    text.trim().parse::<T>().map_err(|_| {
        VolumeError::format(
            path,
            format!(
                "field '{field}': '{}' is not a valid number; {hint}",
                text.trim()
            ),
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn floats_format_round_trip() {
        for v in [0.0, 1.0, -3.0, 0.5, 1e-7, 1e300, 0.1 + 0.2, 123456.789] {
            assert_eq!(fmt_f64(v).parse::<f64>().unwrap(), v, "{}", fmt_f64(v));
        }
        assert_eq!(fmt_f64(2.0), "2");
    }

    #[test]
    fn lines_track_offsets_and_reject_long_lines() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("h.txt");
        std::fs::write(&p, b"ab\r\ncd\n\nxyz").unwrap();
        let mut r = LineReader::open(&Input::File(p.clone()), 16).unwrap();
        assert_eq!(r.next_line("t").unwrap().as_deref(), Some("ab"));
        assert_eq!(r.pos(), 4);
        assert_eq!(r.next_line("t").unwrap().as_deref(), Some("cd"));
        assert_eq!(r.next_line("t").unwrap().as_deref(), Some(""));
        assert_eq!(r.pos(), 8);
        assert_eq!(r.next_line("t").unwrap().as_deref(), Some("xyz"));
        assert_eq!(r.next_line("t").unwrap(), None);

        std::fs::write(&p, vec![b'a'; 100]).unwrap();
        let mut r = LineReader::open(&Input::File(p.clone()), 16).unwrap();
        let msg = r.next_line("NRRD").unwrap_err().to_string();
        assert!(msg.contains("longer than 16"), "{msg}");
    }
}
