//! OMG CDR (XCDR1) as ROS 2 middlewares write it: the payload of every MCAP
//! message with `message_encoding = "cdr"`.
//!
//! Wire format:
//!
//! * a 4-byte encapsulation header: bytes 0-1 the representation id
//!   (`00 00` CDR big-endian, `00 01` CDR little-endian), bytes 2-3 options,
//!   which carry nothing we need and are ignored;
//! * then the fields in declaration order, each primitive aligned to its own
//!   size (1, 2, 4, 8), counted from the first byte after the header;
//! * strings: `u32` length including the NUL, the bytes, the NUL;
//! * sequences: `u32` element count, then the elements; fixed arrays have no
//!   count. An empty sequence adds no alignment padding (Fast-CDR skips the
//!   alignment of an empty array, and rosbags does the same).
//!
//! As in smoltcp, [`CdrReader`] is a checked view over borrowed bytes: every
//! read is bounds-checked, every length is checked against the bytes left
//! before anything is allocated, and arithmetic on wire lengths is checked,
//! so no input can panic. Errors carry the byte offset from the start of the
//! message buffer (the header included) and the field being read.
//! [`CdrWriter`] appends to a caller's `Vec<u8>` (little-endian unless asked
//! otherwise) and pads the message to a multiple of 4 like rmw does.
//!
//! Why not `cdr-encoding` 0.11 (serde), which RustDDS already compiles in:
//! its reader bounds allocation as well (lengths are checked against the
//! bytes left; sequences grow as elements decode), but (1) its errors carry
//! no offset and no field ("unexpected end of input"), where a bad dump must
//! be reported by file, message and place; (2) it accepts a string without
//! its NUL or with another terminator, logging each one at info/warn, so a
//! malformed publisher is accepted and can fill the log at the wire's rate
//! (we refuse it, naming the offset); (3) `Image.data` and the other
//! large fields are borrowed here, never copied, on the camera's hot path.
//! The fuzz target (`fuzz/fuzz_targets/cdr_decode.rs`) checks this reader
//! never panics and round-trips what it accepts.

/// Length of the encapsulation header.
pub const HEADER_LEN: usize = 4;

/// Smallest encoded string: the `u32` length and the NUL.
const MIN_STRING_LEN: usize = 5;

/// Byte order of a CDR message, from its representation id.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Endianness {
    Big,
    Little,
}

impl Endianness {
    /// The encapsulation header a writer emits (options zero).
    pub const fn header(self) -> [u8; HEADER_LEN] {
        match self {
            Endianness::Big => [0x00, 0x00, 0x00, 0x00],
            Endianness::Little => [0x00, 0x01, 0x00, 0x00],
        }
    }
}

/// Name of an encapsulation representation id, for error messages.
pub fn representation_name(id: u16) -> &'static str {
    match id {
        0x0000 => "CDR_BE",
        0x0001 => "CDR_LE",
        0x0002 => "PL_CDR_BE",
        0x0003 => "PL_CDR_LE",
        0x0004 => "XML",
        0x0006 => "CDR2_BE (XCDR2)",
        0x0007 => "CDR2_LE (XCDR2)",
        0x0008 => "PL_CDR2_BE (XCDR2)",
        0x0009 => "PL_CDR2_LE (XCDR2)",
        0x000a => "D_CDR2_BE (XCDR2)",
        0x000b => "D_CDR2_LE (XCDR2)",
        _ => "unknown",
    }
}

/// Why a CDR message could not be decoded. Every variant names the field
/// being read and the offset (from the start of the message buffer, header
/// included) where the problem is.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum CdrError {
    #[error("message is {len} bytes, too short for the 4-byte CDR encapsulation header")]
    NoHeader { len: usize },
    #[error(
        "representation id {id:#06x} ({name}) at offset 0 is not supported: \
         only plain CDR, 0x0000 (big-endian) or 0x0001 (little-endian)"
    )]
    UnsupportedRepresentation { id: u16, name: &'static str },
    #[error("{field}: {needed} bytes needed at offset {offset} but the message ends at {len}")]
    Truncated { field: &'static str, offset: usize, needed: usize, len: usize },
    #[error("{field}: string length {length} at offset {offset} exceeds the {left} bytes left")]
    StringTooLong { field: &'static str, offset: usize, length: u32, left: usize },
    #[error("{field}: string length 0 at offset {offset} (a CDR string length counts its NUL terminator)")]
    EmptyString { field: &'static str, offset: usize },
    #[error("{field}: string with length at offset {offset} ends in byte {last:#04x}, not NUL")]
    MissingNul { field: &'static str, offset: usize, last: u8 },
    #[error("{field}: string with length at offset {offset} is not UTF-8 (invalid byte at offset {bad_at})")]
    InvalidUtf8 { field: &'static str, offset: usize, bad_at: usize },
    #[error(
        "{field}: sequence count {count} at offset {offset} needs at least {} bytes \
         ({elem_size} per element) but only {left} are left",
        u64::from(*.count).saturating_mul(*.elem_size as u64)
    )]
    SequenceTooLong { field: &'static str, offset: usize, count: u32, elem_size: usize, left: usize },
    #[error("{field}: bool at offset {offset} is {value}, not 0 or 1")]
    InvalidBool { field: &'static str, offset: usize, value: u8 },
}

impl CdrError {
    /// Offset of the problem from the start of the message buffer.
    pub fn offset(&self) -> usize {
        match *self {
            CdrError::NoHeader { .. } | CdrError::UnsupportedRepresentation { .. } => 0,
            CdrError::Truncated { offset, .. }
            | CdrError::StringTooLong { offset, .. }
            | CdrError::EmptyString { offset, .. }
            | CdrError::MissingNul { offset, .. }
            | CdrError::InvalidUtf8 { offset, .. }
            | CdrError::SequenceTooLong { offset, .. }
            | CdrError::InvalidBool { offset, .. } => offset,
        }
    }
}

/// Why a value could not be encoded: a length that a CDR `u32` cannot hold.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
#[error("{field}: length {len} does not fit the u32 length of a CDR string or sequence")]
pub struct CdrEncodeError {
    pub field: &'static str,
    pub len: usize,
}

/// A type that can be written as CDR fields (without the encapsulation header).
pub trait CdrEncode {
    fn encode_cdr(&self, w: &mut CdrWriter<'_>) -> Result<(), CdrEncodeError>;
}

/// A type that can be read from CDR fields; `'a` lets it borrow the message.
pub trait CdrDecode<'a>: Sized {
    fn decode_cdr(r: &mut CdrReader<'a>) -> Result<Self, CdrError>;
}

/// Decodes a complete message (header included). Bytes after the last field
/// (rmw's padding, or anything else) are accepted and ignored.
pub fn from_bytes<'a, T: CdrDecode<'a>>(bytes: &'a [u8]) -> Result<T, CdrError> {
    let mut r = CdrReader::new(bytes)?;
    T::decode_cdr(&mut r)
}

/// Appends `value` as a complete little-endian message (header, fields,
/// padding to a multiple of 4) and returns the number of bytes appended.
/// On error `out` is left as it was.
pub fn encode_into<T: CdrEncode + ?Sized>(value: &T, out: &mut Vec<u8>) -> Result<usize, CdrEncodeError> {
    encode_into_with(value, out, Endianness::Little)
}

/// [`encode_into`] with a chosen byte order (big-endian is for tests and
/// interoperability checks; ROS 2 writes little-endian on every platform we run).
pub fn encode_into_with<T: CdrEncode + ?Sized>(
    value: &T,
    out: &mut Vec<u8>,
    endianness: Endianness,
) -> Result<usize, CdrEncodeError> {
    let start = out.len();
    let mut w = CdrWriter::new(out, endianness);
    match value.encode_cdr(&mut w) {
        Ok(()) => Ok(w.finish()),
        Err(e) => {
            out.truncate(start);
            Err(e)
        }
    }
}

/// [`encode_into`] into a new vector.
pub fn to_vec<T: CdrEncode + ?Sized>(value: &T) -> Result<Vec<u8>, CdrEncodeError> {
    let mut out = Vec::new();
    encode_into(value, &mut out)?;
    Ok(out)
}

// ---------------------------------------------------------------------------
// Reading
// ---------------------------------------------------------------------------

/// A checked, zero-copy reader over one CDR message.
#[derive(Clone, Debug)]
pub struct CdrReader<'a> {
    /// The bytes after the encapsulation header; alignment counts from here.
    body: &'a [u8],
    /// Read position within `body`; never past `body.len()`.
    pos: usize,
    endianness: Endianness,
}

macro_rules! read_primitive {
    ($(#[$doc:meta])* $name:ident, $ty:ty) => {
        $(#[$doc])*
        pub fn $name(&mut self, field: &'static str) -> Result<$ty, CdrError> {
            let bytes = self.primitive::<{ core::mem::size_of::<$ty>() }>(field)?.0;
            Ok(match self.endianness {
                Endianness::Big => <$ty>::from_be_bytes(bytes),
                Endianness::Little => <$ty>::from_le_bytes(bytes),
            })
        }
    };
}

impl<'a> CdrReader<'a> {
    /// Checks the encapsulation header. The options bytes are ignored.
    pub fn new(buf: &'a [u8]) -> Result<Self, CdrError> {
        let Some((header, body)) = buf.split_first_chunk::<HEADER_LEN>() else {
            return Err(CdrError::NoHeader { len: buf.len() });
        };
        let id = u16::from_be_bytes([header[0], header[1]]);
        let endianness = match id {
            0x0000 => Endianness::Big,
            0x0001 => Endianness::Little,
            _ => return Err(CdrError::UnsupportedRepresentation { id, name: representation_name(id) }),
        };
        Ok(CdrReader { body, pos: 0, endianness })
    }

    pub fn endianness(&self) -> Endianness {
        self.endianness
    }

    /// Current offset from the start of the message buffer (header included).
    pub fn offset(&self) -> usize {
        self.abs(self.pos)
    }

    /// Bytes not read yet.
    pub fn remaining(&self) -> usize {
        self.body.len().saturating_sub(self.pos)
    }

    /// Body position -> offset in the whole message buffer. Cannot overflow
    /// for a real slice (the header precedes the body in memory); saturating
    /// keeps it panic-free for a position computed past the end.
    fn abs(&self, pos: usize) -> usize {
        pos.saturating_add(HEADER_LEN)
    }

    fn message_len(&self) -> usize {
        self.body.len().saturating_add(HEADER_LEN)
    }

    fn truncated(&self, field: &'static str, pos: usize, needed: usize) -> CdrError {
        CdrError::Truncated { field, offset: self.abs(pos), needed, len: self.message_len() }
    }

    /// `n` raw bytes at the current position, no alignment.
    fn take(&mut self, n: usize, field: &'static str) -> Result<&'a [u8], CdrError> {
        let bytes = self
            .pos
            .checked_add(n)
            .and_then(|end| self.body.get(self.pos..end))
            .ok_or_else(|| self.truncated(field, self.pos, n))?;
        self.pos = self.pos.saturating_add(n);
        Ok(bytes)
    }

    /// `N` bytes aligned to `N`, and the message offset where they start.
    fn primitive<const N: usize>(&mut self, field: &'static str) -> Result<([u8; N], usize), CdrError> {
        // Alignment padding is skipped, not checked: writers leave it as
        // garbage as often as zero.
        let start = self.pos.checked_next_multiple_of(N).unwrap_or(usize::MAX);
        let bytes = self
            .body
            .get(start..)
            .and_then(|rest| rest.first_chunk::<N>())
            .ok_or_else(|| self.truncated(field, start, N))?;
        self.pos = start.saturating_add(N);
        Ok((*bytes, self.abs(start)))
    }

    read_primitive!(u8, u8);
    read_primitive!(i8, i8);
    read_primitive!(u16, u16);
    read_primitive!(i16, i16);
    read_primitive!(u32, u32);
    read_primitive!(i32, i32);
    read_primitive!(u64, u64);
    read_primitive!(i64, i64);
    read_primitive!(f32, f32);
    read_primitive!(f64, f64);

    /// A bool: one byte, 0 or 1 (Fast-CDR rejects anything else too).
    pub fn bool(&mut self, field: &'static str) -> Result<bool, CdrError> {
        let ([value], offset) = self.primitive::<1>(field)?;
        match value {
            0 => Ok(false),
            1 => Ok(true),
            _ => Err(CdrError::InvalidBool { field, offset, value }),
        }
    }

    /// A `u32` and the offset it was read at.
    fn u32_at(&mut self, field: &'static str) -> Result<(u32, usize), CdrError> {
        let (bytes, offset) = self.primitive::<4>(field)?;
        let value = match self.endianness {
            Endianness::Big => u32::from_be_bytes(bytes),
            Endianness::Little => u32::from_le_bytes(bytes),
        };
        Ok((value, offset))
    }

    /// A string, borrowed from the message.
    pub fn string(&mut self, field: &'static str) -> Result<&'a str, CdrError> {
        let (length, offset) = self.u32_at(field)?;
        if length == 0 {
            return Err(CdrError::EmptyString { field, offset });
        }
        let left = self.remaining();
        let n = usize::try_from(length).ok().filter(|&n| n <= left).ok_or(CdrError::StringTooLong {
            field,
            offset,
            length,
            left,
        })?;
        let bytes = self.take(n, field)?;
        let Some((&last, text)) = bytes.split_last() else {
            return Err(CdrError::EmptyString { field, offset });
        };
        if last != 0 {
            return Err(CdrError::MissingNul { field, offset, last });
        }
        core::str::from_utf8(text).map_err(|e| CdrError::InvalidUtf8 {
            field,
            offset,
            bad_at: offset.saturating_add(4).saturating_add(e.valid_up_to()),
        })
    }

    /// A sequence count, checked against the bytes left before the caller
    /// allocates: `count * min_elem_size` must fit, so a forged count cannot
    /// make us reserve more than the message size.
    pub fn sequence_len(&mut self, min_elem_size: usize, field: &'static str) -> Result<usize, CdrError> {
        let (count, offset) = self.u32_at(field)?;
        let left = self.remaining();
        usize::try_from(count)
            .ok()
            .filter(|&n| n.checked_mul(min_elem_size).is_some_and(|bytes| bytes <= left))
            .ok_or(CdrError::SequenceTooLong { field, offset, count, elem_size: min_elem_size, left })
    }

    /// A `uint8[]` (or `octet` sequence), borrowed from the message.
    pub fn byte_sequence(&mut self, field: &'static str) -> Result<&'a [u8], CdrError> {
        let n = self.sequence_len(1, field)?;
        self.take(n, field)
    }

    /// A `float64[]`. Elements are aligned individually, so an empty sequence
    /// adds no padding.
    pub fn f64_sequence(&mut self, field: &'static str) -> Result<Vec<f64>, CdrError> {
        let n = self.sequence_len(8, field)?;
        let mut values = Vec::with_capacity(n);
        for _ in 0..n {
            values.push(self.f64(field)?);
        }
        Ok(values)
    }

    /// A `float64[N]`: no count on the wire.
    pub fn f64_array<const N: usize>(&mut self, field: &'static str) -> Result<[f64; N], CdrError> {
        let mut values = [0.0; N];
        for v in values.iter_mut() {
            *v = self.f64(field)?;
        }
        Ok(values)
    }

    /// A `string[]`, copied out (each string is checked as [`Self::string`]).
    pub fn string_sequence(&mut self, field: &'static str) -> Result<Vec<String>, CdrError> {
        let n = self.sequence_len(MIN_STRING_LEN, field)?;
        let mut values = Vec::with_capacity(n);
        for _ in 0..n {
            values.push(self.string(field)?.to_owned());
        }
        Ok(values)
    }

    /// A nested struct (CDR gives structs no alignment of their own).
    pub fn decode<T: CdrDecode<'a>>(&mut self) -> Result<T, CdrError> {
        T::decode_cdr(self)
    }
}

// ---------------------------------------------------------------------------
// Writing
// ---------------------------------------------------------------------------

/// Appends one CDR message to a caller's buffer. Created by
/// [`encode_into`]/[`encode_into_with`], or directly with [`CdrWriter::new`]
/// and closed with [`CdrWriter::finish`].
#[derive(Debug)]
pub struct CdrWriter<'a> {
    out: &'a mut Vec<u8>,
    /// Index in `out` of the first byte after the header; alignment counts from here.
    origin: usize,
    endianness: Endianness,
}

macro_rules! write_primitive {
    ($(#[$doc:meta])* $name:ident, $ty:ty) => {
        $(#[$doc])*
        pub fn $name(&mut self, value: $ty) {
            self.align(core::mem::size_of::<$ty>());
            match self.endianness {
                Endianness::Big => self.out.extend_from_slice(&value.to_be_bytes()),
                Endianness::Little => self.out.extend_from_slice(&value.to_le_bytes()),
            }
        }
    };
}

impl<'a> CdrWriter<'a> {
    /// Appends the encapsulation header (options zero) to `out`.
    pub fn new(out: &'a mut Vec<u8>, endianness: Endianness) -> Self {
        out.extend_from_slice(&endianness.header());
        let origin = out.len();
        CdrWriter { out, origin, endianness }
    }

    /// Bytes written after the header so far.
    fn body_len(&self) -> usize {
        self.out.len().saturating_sub(self.origin)
    }

    /// Zero padding up to a multiple of `n` (a power of two) from the origin.
    fn align(&mut self, n: usize) {
        let pad = self.body_len().wrapping_neg() & n.wrapping_sub(1);
        self.out.extend(core::iter::repeat_n(0u8, pad));
    }

    fn length(len: usize, field: &'static str) -> Result<u32, CdrEncodeError> {
        u32::try_from(len).map_err(|_| CdrEncodeError { field, len })
    }

    write_primitive!(u8, u8);
    write_primitive!(i8, i8);
    write_primitive!(u16, u16);
    write_primitive!(i16, i16);
    write_primitive!(u32, u32);
    write_primitive!(i32, i32);
    write_primitive!(u64, u64);
    write_primitive!(i64, i64);
    write_primitive!(f32, f32);
    write_primitive!(f64, f64);

    pub fn bool(&mut self, value: bool) {
        self.u8(u8::from(value));
    }

    /// A string: length with the NUL, bytes, NUL.
    pub fn string(&mut self, s: &str, field: &'static str) -> Result<(), CdrEncodeError> {
        let len = s.len().checked_add(1).ok_or(CdrEncodeError { field, len: s.len() })?;
        self.u32(Self::length(len, field)?);
        self.out.extend_from_slice(s.as_bytes());
        self.out.push(0);
        Ok(())
    }

    /// A `uint8[]`.
    pub fn byte_sequence(&mut self, bytes: &[u8], field: &'static str) -> Result<(), CdrEncodeError> {
        self.u32(Self::length(bytes.len(), field)?);
        self.out.extend_from_slice(bytes);
        Ok(())
    }

    /// A `float64[]`; no padding when empty, as Fast-CDR writes it.
    pub fn f64_sequence(&mut self, values: &[f64], field: &'static str) -> Result<(), CdrEncodeError> {
        self.u32(Self::length(values.len(), field)?);
        self.f64_array(values);
        Ok(())
    }

    /// A fixed `float64[N]`: the elements only.
    pub fn f64_array(&mut self, values: &[f64]) {
        for &v in values {
            self.f64(v);
        }
    }

    /// A `string[]`.
    pub fn string_sequence<S: AsRef<str>>(
        &mut self,
        values: &[S],
        field: &'static str,
    ) -> Result<(), CdrEncodeError> {
        self.u32(Self::length(values.len(), field)?);
        for s in values {
            self.string(s.as_ref(), field)?;
        }
        Ok(())
    }

    /// A nested struct.
    pub fn encode<T: CdrEncode + ?Sized>(&mut self, value: &T) -> Result<(), CdrEncodeError> {
        value.encode_cdr(self)
    }

    /// Pads the message to a multiple of 4 (as rmw does) and returns its
    /// length, header included.
    pub fn finish(mut self) -> usize {
        self.align(4);
        self.body_len().saturating_add(HEADER_LEN)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Prims;

    impl CdrEncode for Prims {
        fn encode_cdr(&self, w: &mut CdrWriter<'_>) -> Result<(), CdrEncodeError> {
            w.u8(0xAB);
            w.u16(0x1234);
            w.u8(0xCD);
            w.u32(0xDEAD_BEEF);
            w.u8(0xEF);
            w.f64(1.5);
            w.i8(-2);
            w.i16(-3);
            w.i32(-4);
            w.i64(-5);
            w.f32(0.25);
            w.u64(u64::MAX);
            w.bool(true);
            Ok(())
        }
    }

    #[test]
    fn primitives_are_aligned_from_after_the_header() {
        let bytes = to_vec(&Prims).unwrap();
        #[rustfmt::skip]
        let expected: &[u8] = &[
            0x00, 0x01, 0x00, 0x00,             // header (LE)
            0xAB, 0x00, 0x34, 0x12,             // u8, pad, u16 at body offset 2
            0xCD, 0x00, 0x00, 0x00,             // u8, pad to 4
            0xEF, 0xBE, 0xAD, 0xDE,             // u32 at body offset 8
            0xEF, 0, 0, 0,                      // u8 at body offset 12, pad to 8
            0, 0, 0, 0, 0, 0, 0xF8, 0x3F,       // f64 1.5 at body offset 16
            0xFE, 0x00, 0xFD, 0xFF,             // i8 -2, pad, i16 -3 at 26
            0xFC, 0xFF, 0xFF, 0xFF,             // i32 -4 at 28
            0xFB, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, // i64 -5 at 32
            0x00, 0x00, 0x80, 0x3E,             // f32 0.25 at 40
            0, 0, 0, 0,                         // pad to 8
            0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, // u64 at 48
            0x01, 0, 0, 0,                      // bool at 56, final pad to 4
        ];
        assert_eq!(bytes, expected);

        let mut r = CdrReader::new(&bytes).unwrap();
        assert_eq!(r.endianness(), Endianness::Little);
        assert_eq!(r.u8("a").unwrap(), 0xAB);
        assert_eq!(r.u16("b").unwrap(), 0x1234);
        assert_eq!(r.u8("c").unwrap(), 0xCD);
        assert_eq!(r.u32("d").unwrap(), 0xDEAD_BEEF);
        assert_eq!(r.u8("e").unwrap(), 0xEF);
        assert_eq!(r.f64("f").unwrap(), 1.5);
        assert_eq!(r.i8("g").unwrap(), -2);
        assert_eq!(r.i16("h").unwrap(), -3);
        assert_eq!(r.i32("i").unwrap(), -4);
        assert_eq!(r.i64("j").unwrap(), -5);
        assert_eq!(r.f32("k").unwrap(), 0.25);
        assert_eq!(r.u64("l").unwrap(), u64::MAX);
        assert!(r.bool("m").unwrap());
        assert_eq!(r.remaining(), 3);
    }

    #[test]
    fn big_endian_primitives() {
        let mut out = Vec::new();
        encode_into_with(&Prims, &mut out, Endianness::Big).unwrap();
        assert_eq!(&out[..4], &[0, 0, 0, 0]);
        assert_eq!(&out[6..8], &[0x12, 0x34]);
        let mut r = CdrReader::new(&out).unwrap();
        assert_eq!(r.endianness(), Endianness::Big);
        assert_eq!(r.u8("a").unwrap(), 0xAB);
        assert_eq!(r.u16("b").unwrap(), 0x1234);
        assert_eq!(r.u8("c").unwrap(), 0xCD);
        assert_eq!(r.u32("d").unwrap(), 0xDEAD_BEEF);
    }

    #[test]
    fn header_errors() {
        assert_eq!(CdrReader::new(&[0, 1, 0]).unwrap_err(), CdrError::NoHeader { len: 3 });
        for id in [0x0002u16, 0x0003, 0x0006, 0x0007, 0x0008, 0x0009, 0x000a, 0x000b, 0x0100, 0xffff] {
            let [a, b] = id.to_be_bytes();
            let err = CdrReader::new(&[a, b, 0, 0]).unwrap_err();
            assert!(matches!(err, CdrError::UnsupportedRepresentation { id: i, .. } if i == id), "{err}");
            assert_eq!(err.offset(), 0);
        }
        let msg = CdrReader::new(&[0, 7, 0, 0]).unwrap_err().to_string();
        assert!(msg.contains("0x0007") && msg.contains("XCDR2"), "{msg}");
        // Options bytes are ignored.
        assert!(CdrReader::new(&[0, 1, 0xFF, 0xFF]).is_ok());
        assert_eq!(CdrReader::new(&[0, 0, 0x12, 0x34]).unwrap().endianness(), Endianness::Big);
    }

    #[test]
    fn truncated_primitive_reports_aligned_offset() {
        // Body: one u8, then a u32 whose padding is cut off.
        let bytes = [0, 1, 0, 0, 7, 0];
        let mut r = CdrReader::new(&bytes).unwrap();
        r.u8("x").unwrap();
        let err = r.u32("count").unwrap_err();
        assert_eq!(err, CdrError::Truncated { field: "count", offset: 8, needed: 4, len: 6 });
        assert_eq!(err.to_string(), "count: 4 bytes needed at offset 8 but the message ends at 6");
    }

    #[test]
    fn string_checks() {
        let le = |len: u32, rest: &[u8]| {
            let mut v = vec![0, 1, 0, 0];
            v.extend_from_slice(&len.to_le_bytes());
            v.extend_from_slice(rest);
            v
        };
        let ok = le(3, b"hi\0");
        assert_eq!(CdrReader::new(&ok).unwrap().string("s").unwrap(), "hi");
        let empty = le(1, b"\0");
        assert_eq!(CdrReader::new(&empty).unwrap().string("s").unwrap(), "");

        let zero = le(0, b"");
        assert_eq!(
            CdrReader::new(&zero).unwrap().string("s").unwrap_err(),
            CdrError::EmptyString { field: "s", offset: 4 }
        );
        let no_nul = le(3, b"hi!");
        assert_eq!(
            CdrReader::new(&no_nul).unwrap().string("s").unwrap_err(),
            CdrError::MissingNul { field: "s", offset: 4, last: b'!' }
        );
        let bad_utf8 = le(4, b"a\xFFb\0");
        assert_eq!(
            CdrReader::new(&bad_utf8).unwrap().string("s").unwrap_err(),
            CdrError::InvalidUtf8 { field: "s", offset: 4, bad_at: 9 }
        );
        let huge = le(4_000_000_000, &[0; 120]);
        let err = CdrReader::new(&huge).unwrap().string("frame_id").unwrap_err();
        assert_eq!(
            err.to_string(),
            "frame_id: string length 4000000000 at offset 4 exceeds the 120 bytes left"
        );
    }

    #[test]
    fn sequence_count_is_checked_before_allocating() {
        let mut v = vec![0, 1, 0, 0];
        v.extend_from_slice(&u32::MAX.to_le_bytes());
        v.extend_from_slice(&[0; 16]);
        for err in [
            CdrReader::new(&v).unwrap().f64_sequence("d").unwrap_err(),
            CdrReader::new(&v).unwrap().string_sequence("name").map(|_| ()).unwrap_err(),
            CdrReader::new(&v).unwrap().byte_sequence("data").map(|_| ()).unwrap_err(),
        ] {
            assert!(matches!(err, CdrError::SequenceTooLong { offset: 4, count: u32::MAX, left: 16, .. }));
        }
        let msg = CdrReader::new(&v).unwrap().f64_sequence("d").unwrap_err().to_string();
        assert_eq!(
            msg,
            "d: sequence count 4294967295 at offset 4 needs at least 34359738360 bytes \
             (8 per element) but only 16 are left"
        );
        // Exactly enough bytes passes the count check (4 of them are the
        // padding that aligns the first element to 8).
        let mut v = vec![0, 1, 0, 0];
        v.extend_from_slice(&2u32.to_le_bytes());
        v.extend_from_slice(&[0; 20]);
        assert_eq!(CdrReader::new(&v).unwrap().f64_sequence("d").unwrap(), vec![0.0, 0.0]);
        // The count check is a lower bound; the padding is caught by the reads.
        v.truncate(v.len() - 4);
        assert_eq!(
            CdrReader::new(&v).unwrap().f64_sequence("d").unwrap_err(),
            CdrError::Truncated { field: "d", offset: 20, needed: 8, len: 24 }
        );
    }

    #[test]
    fn f64_sequence_padding_only_when_not_empty() {
        struct S<'a>(&'a [f64]);
        impl CdrEncode for S<'_> {
            fn encode_cdr(&self, w: &mut CdrWriter<'_>) -> Result<(), CdrEncodeError> {
                w.f64_sequence(self.0, "a")?;
                w.u32(9);
                Ok(())
            }
        }
        assert_eq!(to_vec(&S(&[])).unwrap(), [0, 1, 0, 0, 0, 0, 0, 0, 9, 0, 0, 0]);
        let one = to_vec(&S(&[2.0])).unwrap();
        assert_eq!(one.len(), 4 + 4 + 4 + 8 + 4);
        assert_eq!(&one[8..12], &[0, 0, 0, 0], "padding before the first element");
    }

    #[test]
    fn bool_must_be_0_or_1() {
        let err = CdrReader::new(&[0, 1, 0, 0, 2]).unwrap().bool("do_rectify").unwrap_err();
        assert_eq!(err, CdrError::InvalidBool { field: "do_rectify", offset: 4, value: 2 });
    }

    #[test]
    fn failed_encode_leaves_buffer_untouched() {
        struct TooLong;
        impl CdrEncode for TooLong {
            fn encode_cdr(&self, w: &mut CdrWriter<'_>) -> Result<(), CdrEncodeError> {
                w.u32(1);
                Err(CdrEncodeError { field: "x", len: usize::MAX })
            }
        }
        let mut out = vec![1, 2, 3];
        assert!(encode_into(&TooLong, &mut out).is_err());
        assert_eq!(out, [1, 2, 3]);
    }

    #[test]
    fn writer_aligns_relative_to_its_own_header() {
        // Appending after unaligned bytes must not shift the alignment.
        let mut out = vec![0xEE; 3];
        let n = encode_into(&Prims, &mut out).unwrap();
        assert_eq!(&out[3..], to_vec(&Prims).unwrap().as_slice());
        assert_eq!(n, out.len() - 3);
    }
}
