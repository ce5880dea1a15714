//! Plain CDR (XCDR1), little endian, as rmw_zenoh puts it on the wire: a 4-byte
//! encapsulation header `00 01 00 00`, then the body, every primitive aligned to its own size
//! counted from the start of the body (so float64 fields pad to 8), strings as a u32 length
//! that counts the NUL, the bytes and the NUL, sequences as a u32 count then the elements,
//! fixed arrays without a count, nested structures inlined, no padding at the end.

/// The encapsulation header of little-endian plain CDR (representation id `CDR_LE`, options 0).
pub const ENCAPSULATION_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// Why a CDR payload was refused.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum CdrError {
    /// The payload ends before the field it should hold.
    #[error("truncated at byte {at}: {field} needs {need} bytes")]
    Truncated {
        /// Offset of the field in the payload.
        at: usize,
        /// What was being read.
        field: &'static str,
        /// Bytes it needs.
        need: usize,
    },
    /// The encapsulation header is not little-endian plain CDR.
    #[error("encapsulation {0:02x?} is not little-endian plain CDR (00 01 00 00)")]
    Encapsulation([u8; 4]),
    /// A string is not NUL-terminated UTF-8.
    #[error("string at byte {0} is not NUL-terminated UTF-8")]
    BadString(usize),
    /// A sequence claims more elements than the payload can hold.
    #[error("sequence at byte {at} claims {count} elements, the payload has room for {room}")]
    Count {
        /// Offset of the count.
        at: usize,
        /// The claimed count.
        count: usize,
        /// The most elements the rest of the payload could hold.
        room: usize,
    },
    /// The payload holds something this implementation does not carry.
    #[error("{0} is not supported")]
    Unsupported(&'static str),
    /// Bytes are left after the message (beyond the padding to four bytes).
    #[error("{0} bytes left over after the message")]
    Trailing(usize),
}

/// Writes a CDR payload, header included.
#[derive(Debug)]
pub struct Writer {
    buf: Vec<u8>,
}

impl Default for Writer {
    fn default() -> Self {
        Writer {
            buf: ENCAPSULATION_LE.to_vec(),
        }
    }
}

impl Writer {
    /// The payload written so far.
    pub fn finish(self) -> Vec<u8> {
        self.buf
    }

    /// Pads with zeros until the body offset is a multiple of `n`.
    fn align(&mut self, n: usize) {
        while !(self.buf.len() - ENCAPSULATION_LE.len()).is_multiple_of(n) {
            self.buf.push(0);
        }
    }

    /// Bytes without alignment or count (`uint8`, `int8`, `bool`, `uint8[N]`).
    pub fn bytes(&mut self, b: &[u8]) {
        self.buf.extend(b);
    }

    /// A `uint16`.
    pub fn u16(&mut self, v: u16) {
        self.align(2);
        self.buf.extend(v.to_le_bytes());
    }

    /// A `uint32`.
    pub fn u32(&mut self, v: u32) {
        self.align(4);
        self.buf.extend(v.to_le_bytes());
    }

    /// An `int32`.
    pub fn i32(&mut self, v: i32) {
        self.align(4);
        self.buf.extend(v.to_le_bytes());
    }

    /// A `float64`.
    pub fn f64(&mut self, v: f64) {
        self.align(8);
        self.buf.extend(v.to_le_bytes());
    }

    /// A sequence's element count (lengths beyond u32 cannot be CDR; messages here are far
    /// smaller, so this saturates rather than fails).
    pub fn count(&mut self, n: usize) {
        self.u32(u32::try_from(n).unwrap_or(u32::MAX));
    }

    /// A `string`: length with the NUL, the bytes, the NUL.
    pub fn string(&mut self, s: &str) {
        self.count(s.len() + 1);
        self.buf.extend(s.as_bytes());
        self.buf.push(0);
    }

    /// A `float64[]`.
    pub fn f64_seq(&mut self, v: &[f64]) {
        self.count(v.len());
        for x in v {
            self.f64(*x);
        }
    }

    /// A `string[]`.
    pub fn string_seq(&mut self, v: &[String]) {
        self.count(v.len());
        for s in v {
            self.string(s);
        }
    }
}

/// Reads a CDR payload written by [`Writer`] (or any XCDR1 little-endian encoder).
#[derive(Debug)]
pub struct Reader<'a> {
    data: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    /// A reader of `data`, after checking its encapsulation header.
    pub fn new(data: &'a [u8]) -> Result<Self, CdrError> {
        let mut r = Reader { data, pos: 0 };
        let header: [u8; 4] = r.take(4, "encapsulation")?.try_into().unwrap_or_default();
        // Options (bytes 2–3) carry XCDR2's padding count; XCDR1 writers leave them zero
        // and readers ignore them.
        if header[..2] != ENCAPSULATION_LE[..2] {
            return Err(CdrError::Encapsulation(header));
        }
        Ok(r)
    }

    /// Succeeds if nothing but the padding to a multiple of four is left.
    pub fn finish(&self) -> Result<(), CdrError> {
        let left = self.data.len() - self.pos;
        let padding = (4 - (self.pos - ENCAPSULATION_LE.len()) % 4) % 4;
        if left > padding || self.data[self.pos..].iter().any(|b| *b != 0) {
            return Err(CdrError::Trailing(left));
        }
        Ok(())
    }

    fn take(&mut self, n: usize, field: &'static str) -> Result<&'a [u8], CdrError> {
        let end = self.pos.checked_add(n).filter(|e| *e <= self.data.len());
        let end = end.ok_or(CdrError::Truncated {
            at: self.pos,
            field,
            need: n,
        })?;
        let bytes = &self.data[self.pos..end];
        self.pos = end;
        Ok(bytes)
    }

    fn align(&mut self, n: usize, field: &'static str) -> Result<(), CdrError> {
        let body = self.pos.saturating_sub(ENCAPSULATION_LE.len());
        self.take((n - body % n) % n, field).map(|_| ())
    }

    fn array<const N: usize>(&mut self, field: &'static str) -> Result<[u8; N], CdrError> {
        self.align(N, field)?;
        let bytes = self.take(N, field)?;
        // `take` returned exactly N bytes.
        Ok(bytes.try_into().unwrap_or([0; N]))
    }

    /// `N` bytes without alignment or count (`uint8`, `int8`, `bool`, `uint8[N]`).
    pub fn fixed<const N: usize>(&mut self, field: &'static str) -> Result<[u8; N], CdrError> {
        let bytes = self.take(N, field)?;
        Ok(bytes.try_into().unwrap_or([0; N]))
    }

    /// A `uint16`.
    pub fn u16(&mut self, field: &'static str) -> Result<u16, CdrError> {
        self.array(field).map(u16::from_le_bytes)
    }

    /// A `uint32`.
    pub fn u32(&mut self, field: &'static str) -> Result<u32, CdrError> {
        self.array(field).map(u32::from_le_bytes)
    }

    /// An `int32`.
    pub fn i32(&mut self, field: &'static str) -> Result<i32, CdrError> {
        self.array(field).map(i32::from_le_bytes)
    }

    /// A `float64` (any value: a message's own checks refuse NaN where it matters).
    pub fn f64(&mut self, field: &'static str) -> Result<f64, CdrError> {
        self.array(field).map(f64::from_le_bytes)
    }

    /// A sequence count whose elements take at least `min_size` bytes each, checked against
    /// what is left (so a forged count never allocates more than the payload's size).
    pub fn count(&mut self, field: &'static str, min_size: usize) -> Result<usize, CdrError> {
        let at = self.pos;
        let count = self.u32(field)? as usize;
        let room = (self.data.len() - self.pos) / min_size.max(1);
        if count > room {
            return Err(CdrError::Count { at, count, room });
        }
        Ok(count)
    }

    /// A `string`.
    pub fn string(&mut self, field: &'static str) -> Result<String, CdrError> {
        let at = self.pos;
        let len = self.count(field, 1)?;
        let bytes = self.take(len, field)?;
        match bytes.split_last() {
            Some((0, text)) => std::str::from_utf8(text)
                .map(str::to_owned)
                .map_err(|_| CdrError::BadString(at)),
            _ => Err(CdrError::BadString(at)),
        }
    }

    /// A `float64[]`.
    pub fn f64_seq(&mut self, field: &'static str) -> Result<Vec<f64>, CdrError> {
        let n = self.count(field, 8)?;
        (0..n).map(|_| self.f64(field)).collect()
    }

    /// A `string[]`.
    pub fn string_seq(&mut self, field: &'static str) -> Result<Vec<String>, CdrError> {
        // An empty string still takes its length and NUL: 5 bytes.
        let n = self.count(field, 5)?;
        (0..n).map(|_| self.string(field)).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn alignment_counts_from_the_body_and_strings_carry_their_nul() {
        let mut w = Writer::default();
        w.string("ab");
        w.f64(1.0);
        w.u16(7);
        w.u32(9);
        let bytes = w.finish();
        // header, len 3, "ab\0", pad to 8 (body offset 7 → 8), f64, u16, pad 2, u32.
        assert_eq!(bytes.len(), 4 + 4 + 3 + 1 + 8 + 2 + 2 + 4);
        let mut r = Reader::new(&bytes).unwrap();
        assert_eq!(r.string("s").unwrap(), "ab");
        assert_eq!(r.f64("f").unwrap(), 1.0);
        assert_eq!(r.u16("u").unwrap(), 7);
        assert_eq!(r.u32("v").unwrap(), 9);
        r.finish().unwrap();
    }

    #[test]
    fn bad_payloads_are_refused_with_a_reason() {
        assert!(matches!(
            Reader::new(&[0, 0, 0, 0]),
            Err(CdrError::Encapsulation(_))
        ));
        assert!(matches!(
            Reader::new(&[0, 1]),
            Err(CdrError::Truncated { .. })
        ));
        // A count of 2^32-1 strings in a 12-byte payload.
        let forged = [0, 1, 0, 0, 0xff, 0xff, 0xff, 0xff, 0, 0, 0, 0];
        let mut r = Reader::new(&forged).unwrap();
        assert!(matches!(
            r.string_seq("names"),
            Err(CdrError::Count {
                count: 4294967295,
                ..
            })
        ));
        // A string without its NUL.
        let no_nul = [0, 1, 0, 0, 2, 0, 0, 0, b'a', b'b'];
        let mut r = Reader::new(&no_nul).unwrap();
        assert_eq!(r.string("s"), Err(CdrError::BadString(4)));
        // Padding to four is accepted at the end, more is not.
        let mut w = Writer::default();
        w.string("a");
        let mut padded = w.finish();
        padded.extend([0, 0]);
        let mut r = Reader::new(&padded).unwrap();
        r.string("s").unwrap();
        r.finish().unwrap();
        padded.extend([0, 0, 0, 0]);
        let mut r = Reader::new(&padded).unwrap();
        r.string("s").unwrap();
        assert_eq!(r.finish(), Err(CdrError::Trailing(6)));
    }
}
