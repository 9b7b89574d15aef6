//! A small reader and writer of the CDR encoding ROS 2 messages use (XCDR1, plain): a 4-byte
//! encapsulation header (`00 00` big-endian, `00 01` little-endian, then two option bytes), then the
//! fields, each primitive aligned to its own size counted from the end of the header. Strings are a
//! `u32` length including the terminating NUL, the bytes and the NUL; sequences a `u32` count and the
//! elements.
//!
//! Every read is bounds-checked: a message cut short gives a [`CdrError`] naming the field and the
//! offset, never a panic.

use std::fmt;

/// A CDR decoding failure: what was being read, at which byte, and why.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CdrError {
    /// The field being read (e.g. `header.frame_id`).
    pub field: String,
    /// Byte offset in the message (header included).
    pub offset: usize,
    /// What is wrong.
    pub message: String,
}

impl fmt::Display for CdrError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "CDR field {} at byte {}: {}", self.field, self.offset, self.message)
    }
}

impl std::error::Error for CdrError {}

/// Result of CDR reads.
pub type CdrResult<T> = std::result::Result<T, CdrError>;

/// Bytes of the encapsulation header.
const HEADER: usize = 4;

/// Reads the fields of one CDR message in order.
#[derive(Debug, Clone)]
pub struct CdrReader<'a> {
    buf: &'a [u8],
    pos: usize,
    little: bool,
}

impl<'a> CdrReader<'a> {
    /// Starts reading `buf`, a whole message with its encapsulation header.
    pub fn new(buf: &'a [u8]) -> CdrResult<Self> {
        if buf.len() < HEADER {
            return Err(CdrError {
                field: "encapsulation header".into(),
                offset: 0,
                message: format!("message has {} bytes, fewer than the 4-byte header", buf.len()),
            });
        }
        let little = match (buf[0], buf[1]) {
            (0, 0) => false,
            (0, 1) => true,
            (a, b) => {
                return Err(CdrError {
                    field: "encapsulation header".into(),
                    offset: 0,
                    message: format!(
                        "kind {a:#04x} {b:#04x} is not plain CDR (00 00 big-endian or 00 01 little-endian)"
                    ),
                });
            }
        };
        Ok(CdrReader { buf, pos: HEADER, little })
    }

    /// Whether the message is little-endian.
    pub fn little_endian(&self) -> bool {
        self.little
    }

    /// The current byte offset (header included).
    pub fn position(&self) -> usize {
        self.pos
    }

    fn err(&self, field: &str, message: String) -> CdrError {
        CdrError { field: field.into(), offset: self.pos, message }
    }

    fn align(&mut self, n: usize, field: &str) -> CdrResult<()> {
        let rel = self.pos - HEADER;
        let pad = (n - rel % n) % n;
        if self.pos + pad > self.buf.len() {
            return Err(self.err(field, format!("message ends at byte {} inside padding", self.buf.len())));
        }
        self.pos += pad;
        Ok(())
    }

    fn take(&mut self, n: usize, field: &str) -> CdrResult<&'a [u8]> {
        let end = self.pos.checked_add(n).filter(|&e| e <= self.buf.len()).ok_or_else(|| {
            self.err(field, format!("needs {n} bytes but the message ends at byte {}", self.buf.len()))
        })?;
        let s = &self.buf[self.pos..end];
        self.pos = end;
        Ok(s)
    }

    fn fixed<const N: usize>(&mut self, field: &str) -> CdrResult<[u8; N]> {
        self.align(N, field)?;
        let mut a = [0u8; N];
        a.copy_from_slice(self.take(N, field)?);
        if self.little == cfg!(target_endian = "big") {
            a.reverse();
        }
        Ok(a)
    }

    /// Reads a `uint8` (also `bool`, `byte`, `char`).
    pub fn u8(&mut self, field: &str) -> CdrResult<u8> {
        Ok(self.take(1, field)?[0])
    }

    /// Reads a `uint32`.
    pub fn u32(&mut self, field: &str) -> CdrResult<u32> {
        self.fixed::<4>(field).map(u32::from_ne_bytes)
    }

    /// Reads an `int32`.
    pub fn i32(&mut self, field: &str) -> CdrResult<i32> {
        self.fixed::<4>(field).map(i32::from_ne_bytes)
    }

    /// Reads a `float64`.
    pub fn f64(&mut self, field: &str) -> CdrResult<f64> {
        self.fixed::<8>(field).map(f64::from_ne_bytes)
    }

    /// Reads a `string` (UTF-8; invalid bytes are an error).
    pub fn string(&mut self, field: &str) -> CdrResult<String> {
        let n = self.u32(field)? as usize;
        if n == 0 {
            // Some writers give empty strings length 0 instead of 1 (just the NUL).
            return Ok(String::new());
        }
        let at = self.pos;
        let b = self.take(n, field)?;
        let b = b.strip_suffix(&[0]).unwrap_or(b);
        String::from_utf8(b.to_vec()).map_err(|_| CdrError {
            field: field.into(),
            offset: at,
            message: "string is not UTF-8".into(),
        })
    }

    /// Reads a `uint8[]` as a slice of the message.
    pub fn bytes(&mut self, field: &str) -> CdrResult<&'a [u8]> {
        let n = self.u32(field)? as usize;
        self.take(n, field)
    }

    /// Reads `n` `float64`s (a fixed array, or a sequence whose count was read).
    pub fn f64_array(&mut self, n: usize, field: &str) -> CdrResult<Vec<f64>> {
        if n.saturating_mul(8) > self.buf.len().saturating_sub(self.pos) {
            return Err(
                self.err(field, format!("{n} float64 values do not fit in the {} bytes left", self.remaining()))
            );
        }
        (0..n).map(|_| self.f64(field)).collect()
    }

    /// Reads a `float64[]` (count, then values).
    pub fn f64_seq(&mut self, field: &str) -> CdrResult<Vec<f64>> {
        let n = self.u32(field)? as usize;
        self.f64_array(n, field)
    }

    /// Bytes not yet read.
    pub fn remaining(&self) -> usize {
        self.buf.len() - self.pos
    }
}

/// Writes the fields of one CDR message in order (little-endian unless asked otherwise).
#[derive(Debug, Clone)]
pub struct CdrWriter {
    buf: Vec<u8>,
    little: bool,
}

impl Default for CdrWriter {
    fn default() -> Self {
        Self::new(true)
    }
}

impl CdrWriter {
    /// A message with its encapsulation header, little- or big-endian.
    pub fn new(little: bool) -> Self {
        CdrWriter { buf: vec![0, little as u8, 0, 0], little }
    }

    fn align(&mut self, n: usize) {
        let rel = self.buf.len() - HEADER;
        let pad = (n - rel % n) % n;
        self.buf.extend(std::iter::repeat_n(0u8, pad));
    }

    fn fixed<const N: usize>(&mut self, mut a: [u8; N]) {
        self.align(N);
        if self.little == cfg!(target_endian = "big") {
            a.reverse();
        }
        self.buf.extend_from_slice(&a);
    }

    /// Writes a `uint8` / `bool`.
    pub fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }

    /// Writes a `uint32`.
    pub fn u32(&mut self, v: u32) {
        self.fixed(v.to_ne_bytes());
    }

    /// Writes an `int32`.
    pub fn i32(&mut self, v: i32) {
        self.fixed(v.to_ne_bytes());
    }

    /// Writes a `float32`.
    pub fn f32(&mut self, v: f32) {
        self.fixed(v.to_ne_bytes());
    }

    /// Writes a `float64`.
    pub fn f64(&mut self, v: f64) {
        self.fixed(v.to_ne_bytes());
    }

    /// Writes a `string` (length with the NUL, bytes, NUL).
    pub fn string(&mut self, s: &str) {
        self.u32(s.len() as u32 + 1);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
    }

    /// Writes a `uint8[]`.
    pub fn bytes(&mut self, b: &[u8]) {
        self.u32(b.len() as u32);
        self.buf.extend_from_slice(b);
    }

    /// Writes a sequence count.
    pub fn len(&mut self, n: usize) {
        self.u32(n as u32);
    }

    /// The message.
    pub fn finish(self) -> Vec<u8> {
        self.buf
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_both_endians_with_alignment() {
        for little in [true, false] {
            let mut w = CdrWriter::new(little);
            w.u8(7);
            w.f64(-1.25);
            w.string("camera_optical");
            w.u32(0xdead_beef);
            w.bytes(&[1, 2, 3]);
            w.len(2);
            w.f64(3.5);
            w.f64(f64::NAN);
            w.i32(-9);
            let b = w.finish();
            // u8 at 4; the f64 8-aligned from byte 4 (at 12); string at 20..39; u32 at 40; bytes at
            // 44..51; count at 52; f64s at 60 and 68; i32 at 76.
            assert_eq!(b.len(), 80);
            let mut r = CdrReader::new(&b).unwrap();
            assert_eq!(r.little_endian(), little);
            assert_eq!(r.u8("a").unwrap(), 7);
            assert_eq!(r.f64("b").unwrap(), -1.25);
            assert_eq!(r.string("c").unwrap(), "camera_optical");
            assert_eq!(r.u32("d").unwrap(), 0xdead_beef);
            assert_eq!(r.bytes("e").unwrap(), &[1, 2, 3]);
            let v = r.f64_seq("f").unwrap();
            assert_eq!(v[0], 3.5);
            assert!(v[1].is_nan());
            assert_eq!(r.i32("g").unwrap(), -9);
            assert_eq!(r.remaining(), 0);
        }
    }

    #[test]
    fn cut_messages_give_errors_naming_the_field() {
        let mut w = CdrWriter::new(true);
        w.string("frame");
        w.bytes(&[0; 100]);
        let b = w.finish();
        for cut in 0..b.len() {
            let r = CdrReader::new(&b[..cut]).and_then(|mut r| {
                r.string("header.frame_id")?;
                r.bytes("data").map(|_| ())
            });
            let e = r.unwrap_err();
            assert!(e.to_string().contains("byte"), "{e}");
        }
        let mut r = CdrReader::new(&b[..30]).unwrap();
        r.string("x").unwrap();
        assert!(r.bytes("data").unwrap_err().to_string().starts_with("CDR field data at byte 20"));
        // A huge count must not allocate or panic.
        let mut w = CdrWriter::new(true);
        w.u32(u32::MAX);
        assert!(CdrReader::new(&w.finish()).unwrap().f64_seq("d").is_err());
        assert!(CdrReader::new(&[1, 0, 0, 0]).is_err());
    }
}
