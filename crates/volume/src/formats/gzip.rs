//! Gzip (RFC 1952) decoding that checks everything the format carries a check for.
//!
//! [`GzipReader`] decodes every member of a (possibly multi-member) gzip stream and, at the end of
//! each member, compares the CRC-32 and the length mod 2^32 (ISIZE) of what it decompressed with
//! the member's trailer; the header's own CRC-16 is checked when its `FHCRC` flag is set. After
//! the last member only zero bytes may follow (padding, which gzip and Python's gzip module
//! accept too); anything else is an error. So a stream read to its end (`read` returning 0) has
//! had every byte checked. A reader that stops after the bytes it needs has not: callers that
//! want the check (every voxel reader does) read on to the end, see
//! [`crate::StreamReader`].
//!
//! Errors are `std::io::Error`s of kind `InvalidData` (damaged data) or `UnexpectedEof` (the file
//! ends inside a member) whose message says which member, at which byte of the file, and what is
//! wrong; the readers turn them into [`crate::VolumeError::Format`] naming the file.

use std::io::{self, BufRead, Read};

use flate2::{Crc, Decompress, FlushDecompress, Status};

/// The two bytes every gzip member starts with.
pub const MAGIC: [u8; 2] = [0x1f, 0x8b];

const FHCRC: u8 = 0x02;
const FEXTRA: u8 = 0x04;
const FNAME: u8 = 0x08;
const FCOMMENT: u8 = 0x10;
const RESERVED: u8 = 0xe0;

enum State {
    /// Before a member's header; `first` for the first member of the stream.
    Header { first: bool },
    /// Inside a member's deflate data.
    Body,
    /// The deflate data ended; the 8-byte trailer comes next.
    Trailer,
    /// Every member was checked and the stream is at its end.
    Done,
    /// An error was returned; later reads repeat that the stream is broken.
    Failed,
}

/// Decompresses a gzip stream, verifying every member (see the module header).
pub struct GzipReader<R> {
    inner: R,
    /// Byte offset of the stream's first byte in its file, so messages give file offsets.
    base: u64,
    /// Compressed bytes consumed so far.
    pos: u64,
    state: State,
    inflate: Decompress,
    crc: Crc,
    /// 1-based number of the current member.
    member: u64,
    /// File offset where the current member starts.
    member_start: u64,
}

fn invalid(msg: String) -> io::Error {
    io::Error::new(io::ErrorKind::InvalidData, msg)
}

fn eof(msg: String) -> io::Error {
    io::Error::new(io::ErrorKind::UnexpectedEof, msg)
}

const DAMAGED: &str = "the file is damaged: fetch or export it again";
const TRUNCATED: &str = "the file is truncated: fetch or export it again";

impl<R: BufRead> GzipReader<R> {
    /// `inner` must be positioned at the first byte of the gzip data, which sits at byte `base`
    /// of its file (used in messages only).
    pub fn new(inner: R, base: u64) -> GzipReader<R> {
        GzipReader {
            inner,
            base,
            pos: 0,
            state: State::Header { first: true },
            inflate: Decompress::new(false),
            crc: Crc::new(),
            member: 0,
            member_start: base,
        }
    }

    fn offset(&self) -> u64 {
        self.base + self.pos
    }

    /// The next byte, or `None` at end of input.
    fn byte(&mut self) -> io::Result<Option<u8>> {
        loop {
            match self.inner.fill_buf() {
                Ok([]) => return Ok(None),
                Ok(buf) => {
                    let b = buf[0];
                    self.inner.consume(1);
                    self.pos += 1;
                    return Ok(Some(b));
                }
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) => return Err(e),
            }
        }
    }

    /// The next header byte, added to the header CRC; the end of input here is an error.
    fn header_byte(&mut self, crc: &mut Crc) -> io::Result<u8> {
        match self.byte()? {
            Some(b) => {
                crc.update(&[b]);
                Ok(b)
            }
            None => Err(eof(format!(
                "the file ends inside the header of gzip member {} (which starts at byte {}); \
                 {TRUNCATED}",
                self.member, self.member_start
            ))),
        }
    }

    fn header(&mut self, first: bool) -> io::Result<()> {
        self.member += 1;
        self.member_start = self.offset();
        let mut crc = Crc::new();
        // The end of input here is reported as "not gzip" below; read errors are passed on.
        let magic = match (self.byte()?, self.byte()?) {
            (Some(a), Some(b)) => Some([a, b]),
            _ => None,
        };
        crc.update(&magic.unwrap_or_default());
        if magic != Some(MAGIC) {
            let shown = match magic {
                Some([a, b]) => format!("{a:02x} {b:02x}"),
                None => "fewer than two bytes".into(),
            };
            return Err(invalid(if first {
                format!(
                    "the data at byte {} is not gzip: it does not start with the gzip magic 1f 8b \
                     (found {shown}); the file is not compressed as its name or header says, or \
                     is damaged",
                    self.member_start
                )
            } else {
                format!(
                    "gzip member {} at byte {} does not start with the gzip magic 1f 8b (found \
                     {shown}); {DAMAGED}",
                    self.member, self.member_start
                )
            }));
        }
        let method = self.header_byte(&mut crc)?;
        if method != 8 {
            return Err(invalid(format!(
                "gzip member {} at byte {} uses compression method {method}; gzip defines only 8 \
                 (deflate): {DAMAGED}",
                self.member, self.member_start
            )));
        }
        let flags = self.header_byte(&mut crc)?;
        if flags & RESERVED != 0 {
            return Err(invalid(format!(
                "gzip member {} at byte {} sets reserved header flags ({flags:#04x}); {DAMAGED}",
                self.member, self.member_start
            )));
        }
        // MTIME (4), XFL, OS.
        for _ in 0..6 {
            self.header_byte(&mut crc)?;
        }
        if flags & FEXTRA != 0 {
            let lo = self.header_byte(&mut crc)? as usize;
            let hi = self.header_byte(&mut crc)? as usize;
            for _ in 0..(lo | hi << 8) {
                self.header_byte(&mut crc)?;
            }
        }
        for flag in [FNAME, FCOMMENT] {
            if flags & flag != 0 {
                // A zero-terminated string: file name or comment.
                while self.header_byte(&mut crc)? != 0 {}
            }
        }
        if flags & FHCRC != 0 {
            let want = crc.sum() & 0xffff;
            let mut unused = Crc::new();
            let lo = self.header_byte(&mut unused)? as u32;
            let hi = self.header_byte(&mut unused)? as u32;
            let got = lo | hi << 8;
            if got != want {
                return Err(invalid(format!(
                    "the header CRC-16 of gzip member {} at byte {} is {got:#06x} but the header \
                     bytes give {want:#06x}; {DAMAGED}",
                    self.member, self.member_start
                )));
            }
        }
        self.inflate.reset(false);
        self.crc.reset();
        Ok(())
    }

    /// Decompresses into `out` (non-empty); returns the bytes produced, 0 at the end of the
    /// member's deflate data.
    fn body(&mut self, out: &mut [u8]) -> io::Result<usize> {
        loop {
            let input = match self.inner.fill_buf() {
                Ok(b) => b,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
                Err(e) => return Err(e),
            };
            let at_end = input.is_empty();
            let (in0, out0) = (self.inflate.total_in(), self.inflate.total_out());
            let status = self
                .inflate
                .decompress(input, out, FlushDecompress::None)
                .map_err(|e| {
                    invalid(format!(
                        "the compressed data of gzip member {} (which starts at byte {}) is \
                         corrupt near byte {} ({e}); {DAMAGED}",
                        self.member,
                        self.member_start,
                        self.offset()
                    ))
                })?;
            let used = (self.inflate.total_in() - in0) as usize;
            let made = (self.inflate.total_out() - out0) as usize;
            self.inner.consume(used);
            self.pos += used as u64;
            self.crc.update(&out[..made]);
            if status == Status::StreamEnd {
                self.state = State::Trailer;
                return Ok(made);
            }
            if made > 0 {
                return Ok(made);
            }
            if at_end {
                return Err(eof(format!(
                    "the file ends inside the compressed data of gzip member {} (which starts at \
                     byte {}) after {} bytes; {TRUNCATED}",
                    self.member,
                    self.member_start,
                    self.offset()
                )));
            }
            if used == 0 {
                // Input and output space were offered and the decoder took neither: it cannot
                // make progress, so the data cannot be valid deflate.
                return Err(invalid(format!(
                    "the compressed data of gzip member {} (which starts at byte {}) stalls at \
                     byte {}; {DAMAGED}",
                    self.member,
                    self.member_start,
                    self.offset()
                )));
            }
        }
    }

    fn trailer(&mut self) -> io::Result<()> {
        let at = self.offset();
        let mut t = [0u8; 8];
        for (i, slot) in t.iter_mut().enumerate() {
            *slot = self.byte()?.ok_or_else(|| {
                eof(format!(
                    "the file ends {i} bytes into the 8-byte trailer (CRC-32 and ISIZE) of gzip \
                     member {} at byte {at}, so its data cannot be verified; {TRUNCATED}",
                    self.member
                ))
            })?;
        }
        let want_crc = u32::from_le_bytes([t[0], t[1], t[2], t[3]]);
        let want_len = u32::from_le_bytes([t[4], t[5], t[6], t[7]]);
        let (got_crc, got_len) = (self.crc.sum(), self.inflate.total_out() as u32);
        if got_crc != want_crc {
            return Err(invalid(format!(
                "gzip member {} (which starts at byte {}): the CRC-32 of its decompressed data is \
                 {got_crc:#010x} but its trailer says {want_crc:#010x}; {DAMAGED}",
                self.member, self.member_start
            )));
        }
        if got_len != want_len {
            let total = self.inflate.total_out();
            let size = if total == got_len as u64 {
                format!("{total} bytes")
            } else {
                format!("{total} bytes ({got_len} mod 2^32)")
            };
            return Err(invalid(format!(
                "gzip member {} (which starts at byte {}) decompresses to {size} but its \
                 trailer's ISIZE says {want_len}; {DAMAGED}",
                self.member, self.member_start
            )));
        }
        self.next_member()
    }

    /// After a trailer: end of input, zero padding to the end, or another member.
    fn next_member(&mut self) -> io::Result<()> {
        let after = self.offset();
        loop {
            let here = self.offset();
            let buf = match self.inner.fill_buf() {
                Ok(b) => b,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
                Err(e) => return Err(e),
            };
            if buf.is_empty() {
                self.state = State::Done;
                return Ok(());
            }
            let zeros = buf.iter().take_while(|&&b| b == 0).count();
            if zeros == 0 {
                let first = buf[0];
                if first == MAGIC[0] && here == after {
                    self.state = State::Header { first: false };
                    return Ok(());
                }
                let shown: Vec<String> = buf.iter().take(8).map(|b| format!("{b:02x}")).collect();
                return Err(invalid(format!(
                    "the data at byte {} after gzip member {} is not a gzip member (it starts \
                     with {}) nor zero padding; {DAMAGED}",
                    here,
                    self.member,
                    shown.join(" ")
                )));
            }
            self.inner.consume(zeros);
            self.pos += zeros as u64;
        }
    }
}

impl<R: BufRead> Read for GzipReader<R> {
    fn read(&mut self, out: &mut [u8]) -> io::Result<usize> {
        loop {
            let step = match self.state {
                State::Header { first } => self.header(first).map(|()| {
                    self.state = State::Body;
                    None
                }),
                State::Body => {
                    if out.is_empty() {
                        return Ok(0);
                    }
                    self.body(out).map(|n| (n > 0).then_some(n))
                }
                State::Trailer => self.trailer().map(|()| None),
                State::Done => return Ok(0),
                State::Failed => {
                    return Err(invalid(
                        "the gzip stream failed to decode earlier; it cannot be read further"
                            .into(),
                    ));
                }
            };
            match step {
                Ok(Some(n)) => return Ok(n),
                Ok(None) => {}
                Err(e) => {
                    self.state = State::Failed;
                    return Err(e);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::{BufReader, Write};

    fn gz(data: &[u8]) -> Vec<u8> {
        let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
        e.write_all(data).unwrap();
        e.finish().unwrap()
    }

    fn decode(bytes: &[u8], cap: usize) -> io::Result<Vec<u8>> {
        let mut out = Vec::new();
        GzipReader::new(BufReader::with_capacity(cap, bytes), 100).read_to_end(&mut out)?;
        Ok(out)
    }

    fn err(bytes: &[u8]) -> String {
        decode(bytes, 7).unwrap_err().to_string()
    }

    #[test]
    fn members_padding_and_header_fields_decode() {
        let data: Vec<u8> = (0..5000u32).map(|i| (i * 7 % 251) as u8).collect();
        // A member with FEXTRA, FNAME, FCOMMENT and FHCRC.
        let mut named = flate2::GzBuilder::new()
            .extra(vec![1, 2, 3])
            .filename("name")
            .comment("comment")
            .write(Vec::new(), flate2::Compression::best());
        named.write_all(b"xyz").unwrap();
        let mut named = named.finish().unwrap();
        // Set FHCRC by hand (the builder writes none): CRC-16 of the header bytes before it.
        let hlen = 10 + 2 + 3 + 5 + 8;
        named[3] |= FHCRC;
        let mut crc = Crc::new();
        crc.update(&named[..hlen]);
        let c = (crc.sum() & 0xffff) as u16;
        named.splice(hlen..hlen, c.to_le_bytes());
        // Two members, the named one, an empty one, then zero padding (allowed at the end only).
        let mut stream = gz(&data[..1234]);
        stream.extend(gz(&data[1234..]));
        stream.extend(&named);
        stream.extend(gz(b""));
        stream.extend([0u8; 3]);
        for cap in [1, 2, 10, 64 * 1024] {
            let mut want = data.clone();
            want.extend_from_slice(b"xyz");
            assert_eq!(decode(&stream, cap).unwrap(), want, "cap {cap}");
        }
        // The header CRC is checked.
        let mut bad = named.clone();
        bad[hlen] ^= 1;
        assert!(err(&bad).contains("CRC-16"), "{}", err(&bad));
    }

    #[test]
    fn every_damage_is_an_error_that_says_where() {
        let data = vec![42u8; 3000];
        let good = gz(&data);
        let n = good.len();
        let mut crc = good.clone();
        crc[n - 6] ^= 0x10;
        assert!(err(&crc).contains("CRC-32"), "{}", err(&crc));
        assert!(err(&crc).contains("member 1 (which starts at byte 100)"));
        let mut len = good.clone();
        len[n - 1] = 1;
        assert!(err(&len).contains("ISIZE"), "{}", err(&len));
        for cut in 1..=8 {
            let m = err(&good[..n - cut]);
            assert!(
                m.contains(&format!("{} bytes into the 8-byte trailer", 8 - cut)),
                "{m}"
            );
        }
        let m = err(&good[..n - 9]);
        assert!(m.contains("ends inside the compressed data"), "{m}");
        let mut junk = good.clone();
        junk.extend_from_slice(b"PK\x03\x04");
        let m = err(&junk);
        assert!(
            m.contains("not a gzip member") && m.contains("50 4b 03 04"),
            "{m}"
        );
        let mut late = good.clone();
        late.extend_from_slice(&[0, 0, 7]);
        assert!(err(&late).contains("not a gzip member"), "{}", err(&late));
        let mut half = good.clone();
        half.push(0x1f);
        assert!(err(&half).contains("member 2"), "{}", err(&half));
        let m = err(b"BZh9");
        assert!(
            m.contains("not gzip") && m.contains("1f 8b") && m.contains("42 5a"),
            "{m}"
        );
        assert!(err(b"").contains("not gzip"));
        let mut method = good.clone();
        method[2] = 9;
        assert!(err(&method).contains("method 9"));
        let mut reserved = good.clone();
        reserved[3] = 0x80;
        assert!(err(&reserved).contains("reserved"));
        let mut body = good.clone();
        body[10] = 0xff;
        assert!(decode(&body, 7).is_err());
    }
}
