//! A cursor over a reader's bytes for the mesh parsers: lines, whitespace-separated tokens and
//! raw bytes, with the line and byte offset that errors report.

use std::io::{self, BufRead};

use super::{Location, MeshIoError};

/// The longest token accepted (numbers, keywords, names): anything longer is not a mesh file.
const MAX_TOKEN: usize = 4096;
/// The longest line accepted (an OBJ polygon of tens of thousands of corners still fits).
const MAX_LINE: usize = 1 << 20;

pub(super) struct Input<'r, R: BufRead> {
    r: &'r mut R,
    format: &'static str,
    /// Bytes consumed.
    offset: u64,
    /// The line of the next byte (1-based).
    line: usize,
    /// The line where the last token or line read began: the one errors name.
    item_line: usize,
    /// Report byte offsets rather than lines (in binary data, lines mean nothing).
    binary: bool,
    token: Vec<u8>,
}

/// `fill_buf`, retried when interrupted. A free function so that the buffer borrows only the
/// reader, not the whole cursor.
fn fill<R: BufRead>(r: &mut R) -> io::Result<&[u8]> {
    loop {
        match r.fill_buf() {
            Ok(_) => break,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    r.fill_buf()
}

/// How an ASCII number token is parsed ([`Input::number`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Number {
    F32,
    F64,
    Int,
}

impl<'r, R: BufRead> Input<'r, R> {
    pub fn new(r: &'r mut R, format: &'static str) -> Self {
        Input {
            r,
            format,
            offset: 0,
            line: 1,
            item_line: 1,
            binary: false,
            token: Vec::new(),
        }
    }

    /// From now on, errors name byte offsets.
    pub fn set_binary(&mut self) {
        self.binary = true;
    }

    pub fn at(&self) -> Location {
        if self.binary {
            Location::Byte(self.offset)
        } else {
            Location::Line(self.item_line)
        }
    }

    pub fn malformed(&self, reason: impl Into<String>) -> MeshIoError {
        MeshIoError::Malformed {
            format: self.format,
            at: self.at(),
            reason: reason.into(),
        }
    }

    pub fn truncated(&self, what: impl Into<String>) -> MeshIoError {
        MeshIoError::Truncated {
            format: self.format,
            at: if self.binary {
                Location::Byte(self.offset)
            } else {
                Location::Line(self.line)
            },
            what: what.into(),
        }
    }

    fn consume(&mut self, n: usize) {
        self.r.consume(n);
        self.offset += n as u64;
    }

    /// Fills `out` from the input; the end of input is [`MeshIoError::Truncated`] in `what`.
    pub fn read_exact(&mut self, out: &mut [u8], what: &str) -> Result<(), MeshIoError> {
        let mut done = 0;
        while done < out.len() {
            let buf = fill(self.r)?;
            if buf.is_empty() {
                return Err(self.truncated(what));
            }
            let n = buf.len().min(out.len() - done);
            out[done..done + n].copy_from_slice(&buf[..n]);
            self.consume(n);
            done += n;
        }
        Ok(())
    }

    pub fn array<const N: usize>(&mut self, what: &str) -> Result<[u8; N], MeshIoError> {
        let mut a = [0; N];
        self.read_exact(&mut a, what)?;
        Ok(a)
    }

    /// Reads as many bytes as the input has, up to `out.len()`; returns how many.
    pub fn read_up_to(&mut self, out: &mut [u8]) -> Result<usize, MeshIoError> {
        let mut done = 0;
        while done < out.len() {
            let buf = fill(self.r)?;
            if buf.is_empty() {
                break;
            }
            let n = buf.len().min(out.len() - done);
            out[done..done + n].copy_from_slice(&buf[..n]);
            self.consume(n);
            done += n;
        }
        Ok(done)
    }

    /// Reads the next line into `buf`, without its `\n` or `\r\n`; false at the end of input.
    pub fn line(&mut self, buf: &mut Vec<u8>) -> Result<bool, MeshIoError> {
        buf.clear();
        self.item_line = self.line;
        let mut any = false;
        loop {
            let chunk = fill(self.r)?;
            if chunk.is_empty() {
                break;
            }
            any = true;
            let newline = chunk.iter().position(|&b| b == b'\n');
            let n = newline.map_or(chunk.len(), |i| i + 1);
            if buf.len() + n > MAX_LINE {
                return Err(self.malformed(format!("a line longer than {MAX_LINE} bytes")));
            }
            buf.extend_from_slice(&chunk[..n]);
            self.consume(n);
            if newline.is_some() {
                self.line += 1;
                break;
            }
        }
        if buf.last() == Some(&b'\n') {
            buf.pop();
        }
        if buf.last() == Some(&b'\r') {
            buf.pop();
        }
        Ok(any)
    }

    /// Skips whitespace and reads one token into `self.token`; false at the end of input.
    fn next_token(&mut self) -> Result<bool, MeshIoError> {
        loop {
            let buf = fill(self.r)?;
            if buf.is_empty() {
                return Ok(false);
            }
            let start = buf.iter().position(|b| !b.is_ascii_whitespace());
            let n = start.unwrap_or(buf.len());
            let lines = buf[..n].iter().filter(|&&b| b == b'\n').count();
            self.consume(n);
            self.line += lines;
            if start.is_some() {
                break;
            }
        }
        self.item_line = self.line;
        self.token.clear();
        loop {
            let buf = fill(self.r)?;
            if buf.is_empty() {
                break;
            }
            let end = buf.iter().position(|b| b.is_ascii_whitespace());
            let n = end.unwrap_or(buf.len());
            if self.token.len() + n > MAX_TOKEN {
                return Err(self.malformed(format!("a word longer than {MAX_TOKEN} bytes")));
            }
            self.token.extend_from_slice(&buf[..n]);
            self.consume(n);
            if end.is_some() {
                break;
            }
        }
        Ok(true)
    }

    fn token_str(&self) -> Result<&str, MeshIoError> {
        std::str::from_utf8(&self.token).map_err(|_| self.malformed("a word that is not text"))
    }

    /// The next whitespace-separated token, or `None` at the end of input.
    pub fn token(&mut self) -> Result<Option<&str>, MeshIoError> {
        if !self.next_token()? {
            return Ok(None);
        }
        self.token_str().map(Some)
    }

    /// The next token; the end of input is [`MeshIoError::Truncated`] in `what`.
    /// The next token as a number of an ASCII body: parsed as an f32 for `float` (so that it
    /// comes back bit for bit), as an f64 for `double`, as an integer otherwise; `name` is the
    /// declared type, for the message.
    pub fn number(
        &mut self,
        kind: Number,
        name: &dyn std::fmt::Debug,
        what: &str,
    ) -> Result<f64, MeshIoError> {
        let tok = self.expect(what)?;
        let v = match kind {
            Number::F32 => tok.parse::<f32>().map(f64::from).ok(),
            Number::F64 => tok.parse::<f64>().ok(),
            Number::Int => tok.parse::<i64>().ok().map(|v| v as f64),
        };
        match v {
            Some(v) => Ok(v),
            None => {
                let tok = tok.to_owned();
                Err(self.malformed(format!("{what}: {tok:?} is not a {name:?} number")))
            }
        }
    }

    pub fn expect(&mut self, what: &str) -> Result<&str, MeshIoError> {
        if !self.next_token()? {
            return Err(self.truncated(what));
        }
        self.token_str()
    }

    /// The next token, which must be `word` (in any case).
    pub fn expect_word(&mut self, word: &str) -> Result<(), MeshIoError> {
        let t = self.expect(word)?;
        if t.eq_ignore_ascii_case(word) {
            Ok(())
        } else {
            let t = t.to_owned();
            Err(self.malformed(format!("expected {word:?}, found {t:?}")))
        }
    }

    /// The next token as an `f32` (parsed as one, so a shortest round-trip print comes back
    /// exactly).
    pub fn f32(&mut self, what: &str) -> Result<f32, MeshIoError> {
        let t = self.expect(what)?;
        match t.parse() {
            Ok(v) => Ok(v),
            Err(_) => {
                let t = t.to_owned();
                Err(self.malformed(format!("expected a number for {what}, found {t:?}")))
            }
        }
    }
}
