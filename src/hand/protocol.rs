//! The SDH ASCII protocol: command encoding, reply lines and a line reader.
//!
//! Wire format (SDHLibrary-CPP, firmware >= 0.0.3.1):
//!
//! * PC -> hand: one command per line, `name[(axis)][=v0,v1,...]` and `\r\n`.
//! * hand -> PC: lines ending in `\r\n`. `@...` lines are debug output,
//!   `E<n>` is an error, anything else echoes the command in upper case:
//!   `p=0,0,0,0,0,0,0` -> `P=0.000,...`, `m` -> `M=<seconds>`, `stop` ->
//!   `STOP`, `pos` -> `POS=<7 angles>`, `ver` -> `VER=0.0.3.1`.
//!
//! As in smoltcp, each wire format has a checked view ([`ReplyLine`], which
//! only validates) and a parsed form ([`Reply`], which interprets). Nothing
//! here allocates: commands are encoded into caller buffers and replies
//! borrow the received bytes. No input, however malformed, can panic.

use core::fmt::{self, Write as _};

use super::transport::{Transport, TransportError};

/// Number of axes of the SDH.
pub const AXES: usize = 7;

/// Line terminator the SDH expects after every command.
pub const EOL: &[u8] = b"\r\n";

/// Longest reply line kept (bytes, without the terminator). SDH replies are
/// under 100 bytes; longer lines are reported as [`LineError::TooLong`].
pub const MAX_LINE: usize = 256;

/// Most numbers one reply may carry (`temp` answers 9 sensors).
pub const MAX_VALUES: usize = 9;

/// Size of a command buffer that fits every [`Command`]. The longest,
/// `p=` with seven `-90.000` values, is 59 bytes.
pub const COMMAND_BUF: usize = 128;

/// Magnitude above which a number is refused by the encoder: keeps every
/// encoded value short and is far outside any SDH range.
const MAX_ENCODED_MAGNITUDE: f64 = 1.0e6;

/// The firmware error numbers of `E<n>` replies and their meaning
/// (SDHLibrary `cSDHBase::firmware_error_codes`).
pub fn error_meaning(code: u16) -> &'static str {
    match code {
        0 => "success",
        1 => "not available",
        2 => "not initialized",
        3 => "already running",
        4 => "feature not supported",
        5 => "inconsistent data",
        6 => "timeout",
        7 => "read error",
        8 => "write error",
        9 => "insufficient resources",
        10 => "checksum error",
        11 => "not enough parameters",
        12 => "no parameters expected",
        13 => "command unknown",
        14 => "command format error",
        15 => "access denied",
        16 => "interface already open",
        17 => "command failed",
        18 => "command aborted",
        19 => "invalid handle",
        20 => "device not found",
        21 => "device not opened",
        22 => "I/O error",
        23 => "invalid parameter",
        24 => "range error",
        25 => "no data pipe",
        26 => "index out of bounds",
        27 => "homing error",
        28 => "axis disabled",
        29 => "over temperature",
        30 => "max commands exceeded",
        31 => "invalid password",
        32 => "command line too long",
        33 => "CRC error",
        34 => "no command",
        35 => "internal error",
        36 => "unknown error",
        _ => "unlisted error code",
    }
}

// ---------------------------------------------------------------------------
// Encoding
// ---------------------------------------------------------------------------

/// Why a command could not be encoded.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum EncodeError {
    #[error("command buffer too small")]
    BufferTooSmall,
    #[error("value {index} is not a finite number")]
    NotFinite { index: usize },
    #[error("value {index} ({value}) is too large to encode")]
    TooLarge { index: usize, value: f64 },
    #[error("axis {axis} does not exist (the SDH has {AXES})")]
    NoSuchAxis { axis: u8 },
}

/// A `core::fmt::Write` into a fixed byte buffer; fails instead of growing.
#[derive(Debug)]
pub struct Cursor<'a> {
    buf: &'a mut [u8],
    len: usize,
}

impl<'a> Cursor<'a> {
    pub fn new(buf: &'a mut [u8]) -> Self {
        Cursor { buf, len: 0 }
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    pub fn as_bytes(&self) -> &[u8] {
        self.buf.get(..self.len).unwrap_or_default()
    }

    pub fn push(&mut self, bytes: &[u8]) -> Result<(), EncodeError> {
        let end = self.len.checked_add(bytes.len()).ok_or(EncodeError::BufferTooSmall)?;
        let dst = self.buf.get_mut(self.len..end).ok_or(EncodeError::BufferTooSmall)?;
        dst.copy_from_slice(bytes);
        self.len = end;
        Ok(())
    }
}

impl fmt::Write for Cursor<'_> {
    fn write_str(&mut self, s: &str) -> fmt::Result {
        self.push(s.as_bytes()).map_err(|_| fmt::Error)
    }
}

/// Writes `value` with at most 3 decimals and no trailing zeros:
/// `10.5`, `-20`, `0.125`, `0` (never `-0`).
fn write_number(out: &mut Cursor<'_>, index: usize, value: f64) -> Result<(), EncodeError> {
    if !value.is_finite() {
        return Err(EncodeError::NotFinite { index });
    }
    if value.abs() > MAX_ENCODED_MAGNITUDE {
        return Err(EncodeError::TooLarge { index, value });
    }
    // 1e6 with 3 decimals and a sign is 12 bytes.
    let mut tmp = [0u8; 24];
    let mut c = Cursor::new(&mut tmp);
    write!(c, "{value:.3}").map_err(|_| EncodeError::BufferTooSmall)?;
    let mut s = c.as_bytes();
    // `{:.3}` always prints a '.', so trimming zeros cannot eat integer digits.
    while let [rest @ .., b'0'] = s {
        s = rest;
    }
    if let [rest @ .., b'.'] = s {
        s = rest;
    }
    if s == b"-0" {
        s = b"0";
    }
    out.push(s)
}

fn write_list(out: &mut Cursor<'_>, values: &[f64]) -> Result<(), EncodeError> {
    for (i, &v) in values.iter().enumerate() {
        if i > 0 {
            out.push(b",")?;
        }
        write_number(out, i, v)?;
    }
    Ok(())
}

/// The commands this crate sends to the SDH (and the simulator answers).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Command {
    /// A lone space: terminates any half-received command after a reconnect.
    Flush,
    /// `ver`: firmware version, reply `VER=0.0.3.1`.
    Version,
    /// `con`: query the controller type, reply `CON=0` (0 = pose).
    Controller,
    /// `p=a0,...,a6`: target angles (deg) of all axes; nothing moves yet.
    SetTargets([f64; AXES]),
    /// `p(n)=a`: target angle of one axis.
    SetTarget { axis: u8, angle_deg: f64 },
    /// `v=v0,...,v6`: target velocities (deg/s) used by the next move.
    SetVelocities([f64; AXES]),
    /// `m`: move to the targets, reply `M=<seconds>`.
    Move,
    /// `stop`: stop all axes, controllers stay on (the grip holds).
    Stop,
    /// `pos`: actual angles, reply `POS=<7 values>`.
    ActualAngles,
}

impl Command {
    /// The command name as sent (lower case); its echo is the upper case.
    pub fn name(&self) -> &'static str {
        match self {
            Command::Flush => " ",
            Command::Version => "ver",
            Command::Controller => "con",
            Command::SetTargets(_) | Command::SetTarget { .. } => "p",
            Command::SetVelocities(_) => "v",
            Command::Move => "m",
            Command::Stop => "stop",
            Command::ActualAngles => "pos",
        }
    }

    /// The axis an echo must name (`P(3)=...`), if any.
    pub fn axis(&self) -> Option<u8> {
        match self {
            Command::SetTarget { axis, .. } => Some(*axis),
            _ => None,
        }
    }

    /// Encodes the command and its `\r\n` into `buf`, returning the length.
    pub fn encode(&self, buf: &mut [u8]) -> Result<usize, EncodeError> {
        let mut out = Cursor::new(buf);
        out.push(self.name().as_bytes())?;
        match self {
            Command::SetTargets(values) | Command::SetVelocities(values) => {
                out.push(b"=")?;
                write_list(&mut out, values)?;
            }
            Command::SetTarget { axis, angle_deg } => {
                if usize::from(*axis) >= AXES {
                    return Err(EncodeError::NoSuchAxis { axis: *axis });
                }
                write!(out, "({axis})=").map_err(|_| EncodeError::BufferTooSmall)?;
                write_number(&mut out, 0, *angle_deg)?;
            }
            _ => {}
        }
        out.push(EOL)?;
        Ok(out.len())
    }
}

// ---------------------------------------------------------------------------
// Reply lines
// ---------------------------------------------------------------------------

/// Why received bytes are not a usable line.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum LineError {
    #[error("line longer than {limit} bytes")]
    TooLong { limit: usize },
    #[error("byte {byte:#04x} at offset {offset} is not printable ASCII")]
    NotAscii { offset: usize, byte: u8 },
}

/// Checked view of one line: printable ASCII (tab allowed), with leading
/// and trailing CR/LF removed as SDHLibrary does.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ReplyLine<'a> {
    text: &'a str,
}

impl<'a> ReplyLine<'a> {
    pub fn new_checked(raw: &'a [u8]) -> Result<Self, LineError> {
        let lead = raw.iter().take_while(|b| matches!(b, b'\r' | b'\n')).count();
        let mut bytes = raw.get(lead..).unwrap_or_default();
        while let [rest @ .., b'\r' | b'\n'] = bytes {
            bytes = rest;
        }
        for (i, &b) in bytes.iter().enumerate() {
            if !(b == b'\t' || (0x20..=0x7e).contains(&b)) {
                return Err(LineError::NotAscii { offset: lead + i, byte: b });
            }
        }
        // Printable ASCII is valid UTF-8, so this cannot fail.
        let text = core::str::from_utf8(bytes)
            .map_err(|_| LineError::NotAscii { offset: lead, byte: bytes.first().copied().unwrap_or(0) })?;
        Ok(ReplyLine { text })
    }

    pub fn as_str(&self) -> &'a str {
        self.text
    }
}

/// Up to [`MAX_VALUES`] finite numbers of a reply, without heap.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Values {
    buf: [f64; MAX_VALUES],
    len: u8,
}

impl Values {
    /// Parses `a,b,c`: 1..=MAX_VALUES comma-separated finite numbers,
    /// spaces around each allowed (the firmware pads with `%12.3f`).
    pub fn parse(text: &str) -> Option<Values> {
        let mut v = Values { buf: [0.0; MAX_VALUES], len: 0 };
        for part in text.split(',') {
            let x: f64 = part.trim_matches(|c| c == ' ' || c == '\t').parse().ok()?;
            if !x.is_finite() {
                return None;
            }
            let slot = v.buf.get_mut(usize::from(v.len))?;
            *slot = x;
            v.len += 1;
        }
        Some(v)
    }

    pub fn as_slice(&self) -> &[f64] {
        self.buf.get(..usize::from(self.len)).unwrap_or_default()
    }

    pub fn len(&self) -> usize {
        usize::from(self.len)
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The values as one array per axis, when there are exactly [`AXES`].
    pub fn axes(&self) -> Option<[f64; AXES]> {
        self.as_slice().try_into().ok()
    }
}

/// `NAME[(axis)][=value]`, the grammar of both commands and echoes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Assignment<'a> {
    pub name: &'a str,
    pub axis: Option<u8>,
    /// Text after `=`, if there is one (may be empty).
    pub value: Option<&'a str>,
}

impl<'a> Assignment<'a> {
    /// Splits a trimmed line; `None` if it does not follow the grammar.
    pub fn parse(text: &'a str) -> Option<Assignment<'a>> {
        let text = text.trim_matches(|c| c == ' ' || c == '\t');
        let bytes = text.as_bytes();
        let first = *bytes.first()?;
        if !first.is_ascii_alphabetic() {
            return None;
        }
        let name_len = bytes.iter().take_while(|b| b.is_ascii_alphanumeric() || **b == b'_').count();
        let (name, mut rest) = text.split_at_checked(name_len)?;
        let mut axis = None;
        if let Some(after) = rest.strip_prefix('(') {
            let close = after.find(')')?;
            let (digits, tail) = after.split_at_checked(close)?;
            if digits.is_empty() || !digits.bytes().all(|b| b.is_ascii_digit()) {
                return None;
            }
            axis = Some(digits.parse::<u8>().ok()?);
            rest = tail.strip_prefix(')')?;
        }
        let value = if rest.is_empty() { None } else { Some(rest.strip_prefix('=')?) };
        Some(Assignment { name, axis, value })
    }
}

/// A parsed echo reply such as `P=0.000,...` or `STOP`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Echo<'a> {
    /// The whole line, for error messages.
    pub line: &'a str,
    pub name: &'a str,
    pub axis: Option<u8>,
    /// Raw text after `=` (`None` when the reply has no `=`).
    pub value: Option<&'a str>,
    /// `value` as numbers, when it is a list of finite numbers.
    pub values: Option<Values>,
}

impl Echo<'_> {
    /// True when this is the reply the SDH gives to `command`: the same
    /// name, compared case-insensitively (`p` -> `P`, `stop` -> `STOP`),
    /// and the same axis for per-axis commands.
    pub fn is_echo_of(&self, command: &Command) -> bool {
        self.name.eq_ignore_ascii_case(command.name()) && self.axis == command.axis()
    }
}

/// One interpreted reply line.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Reply<'a> {
    /// Blank line (e.g. from a `\r\n\r\n`); carries nothing.
    Empty,
    /// `@...` debug output, text after the `@`.
    Debug(&'a str),
    /// `E<n>`: the firmware refused or failed the command.
    Error(u16),
    /// The echo of a command.
    Echo(Echo<'a>),
    /// Anything else.
    Other(&'a str),
}

impl<'a> Reply<'a> {
    pub fn parse(line: ReplyLine<'a>) -> Reply<'a> {
        let text = line.as_str().trim_matches(|c| c == ' ' || c == '\t');
        if text.is_empty() {
            return Reply::Empty;
        }
        if let Some(debug) = text.strip_prefix('@') {
            return Reply::Debug(debug);
        }
        if let Some(digits) = text.strip_prefix('E') {
            if !digits.is_empty() && digits.bytes().all(|b| b.is_ascii_digit()) {
                return match digits.parse::<u16>() {
                    Ok(code) => Reply::Error(code),
                    Err(_) => Reply::Other(text),
                };
            }
        }
        match Assignment::parse(text) {
            Some(a) => Reply::Echo(Echo {
                line: text,
                name: a.name,
                axis: a.axis,
                value: a.value,
                values: a.value.and_then(Values::parse),
            }),
            None => Reply::Other(text),
        }
    }

    /// Checks and parses raw bytes in one go.
    pub fn parse_bytes(raw: &'a [u8]) -> Result<Reply<'a>, LineError> {
        ReplyLine::new_checked(raw).map(Reply::parse)
    }
}

// ---------------------------------------------------------------------------
// Line reader
// ---------------------------------------------------------------------------

/// Accumulates received bytes in a fixed buffer and yields complete lines.
///
/// Lines end at `\n`; a preceding `\r` stays in the line and is removed by
/// [`ReplyLine`]. A line that does not fit the buffer is reported once as
/// [`LineError::TooLong`] and the rest of it, up to its `\n`, is dropped.
#[derive(Debug)]
pub struct LineReader<const N: usize = MAX_LINE> {
    buf: [u8; N],
    start: usize,
    end: usize,
    /// Dropping the tail of an overlong line.
    skipping: bool,
    /// An overflow found by `spare` that `next_line` has not reported yet.
    overflow_unreported: bool,
}

impl<const N: usize> Default for LineReader<N> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const N: usize> LineReader<N> {
    pub const fn new() -> Self {
        LineReader { buf: [0; N], start: 0, end: 0, skipping: false, overflow_unreported: false }
    }

    /// Forgets everything buffered (used to drop stale replies).
    pub fn clear(&mut self) {
        self.start = 0;
        self.end = 0;
        self.skipping = false;
        self.overflow_unreported = false;
    }

    /// Bytes buffered but not yet returned as a line.
    pub fn pending(&self) -> &[u8] {
        self.buf.get(self.start..self.end).unwrap_or_default()
    }

    /// The next complete line without its `\n`, if one is buffered.
    pub fn next_line(&mut self) -> Option<Result<&[u8], LineError>> {
        if self.overflow_unreported {
            self.overflow_unreported = false;
            return Some(Err(LineError::TooLong { limit: N }));
        }
        loop {
            let pending = self.buf.get(self.start..self.end).unwrap_or_default();
            match pending.iter().position(|&b| b == b'\n') {
                Some(i) => {
                    let line_start = self.start;
                    let line_end = self.start + i;
                    self.start = line_end + 1;
                    if self.skipping {
                        // Tail of an overlong line: already reported.
                        self.skipping = false;
                        continue;
                    }
                    return Some(Ok(self.buf.get(line_start..line_end).unwrap_or_default()));
                }
                None if self.skipping => {
                    self.clear();
                    self.skipping = true;
                    return None;
                }
                None if pending.len() >= N => {
                    self.clear();
                    self.skipping = true;
                    return Some(Err(LineError::TooLong { limit: N }));
                }
                None => return None,
            }
        }
    }

    /// Free space at the end of the buffer, after moving pending bytes to
    /// the front. Call [`commit`](Self::commit) with the bytes written.
    pub fn spare(&mut self) -> &mut [u8] {
        if self.start > 0 {
            self.buf.copy_within(self.start..self.end, 0);
            self.end -= self.start;
            self.start = 0;
        }
        if self.end >= N {
            // Full without a line and next_line not asked: drop it, report
            // it on the next call, and never hand out an empty buffer (a
            // reader would spin on zero-length reads).
            self.clear();
            self.skipping = true;
            self.overflow_unreported = true;
        }
        self.buf.get_mut(self.end..).unwrap_or_default()
    }

    /// Marks `n` bytes of [`spare`](Self::spare) as received.
    pub fn commit(&mut self, n: usize) {
        self.end = self.end.saturating_add(n).min(N);
    }

    /// Copies as much of `bytes` as fits; returns how many were taken.
    pub fn push(&mut self, bytes: &[u8]) -> usize {
        let spare = self.spare();
        let n = spare.len().min(bytes.len());
        if let (Some(dst), Some(src)) = (spare.get_mut(..n), bytes.get(..n)) {
            dst.copy_from_slice(src);
        }
        self.commit(n);
        n
    }

    /// Reads once from `transport` into the buffer.
    pub fn fill<T: Transport + ?Sized>(
        &mut self,
        transport: &mut T,
        timeout: core::time::Duration,
    ) -> Result<usize, TransportError> {
        let spare = self.spare();
        let n = transport.read(spare, timeout)?;
        self.commit(n);
        Ok(n)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn encode(c: Command) -> String {
        let mut buf = [0u8; COMMAND_BUF];
        let n = c.encode(&mut buf).unwrap();
        String::from_utf8(buf[..n].to_vec()).unwrap()
    }

    #[test]
    fn golden_commands() {
        // Golden bytes: up to 3 decimals, trailing zeros and '.' trimmed,
        // negative zero written as 0, CR LF terminated.
        assert_eq!(
            encode(Command::SetTargets([0.0, 10.5, -20.0, 30.25, -45.125, 90.0, -90.0])),
            "p=0,10.5,-20,30.25,-45.125,90,-90\r\n"
        );
        assert_eq!(
            encode(Command::SetTargets([-0.0, 0.0004, -0.0004, 1.2345, 1.2355, 89.9999, 0.1])),
            "p=0,0,0,1.234,1.236,90,0.1\r\n"
        );
        assert_eq!(
            encode(Command::SetVelocities([100.0, 40.0, 40.0, 40.0, 40.0, 40.0, 40.0])),
            "v=100,40,40,40,40,40,40\r\n"
        );
        assert_eq!(encode(Command::SetTarget { axis: 3, angle_deg: 12.0 }), "p(3)=12\r\n");
        assert_eq!(encode(Command::Move), "m\r\n");
        assert_eq!(encode(Command::Stop), "stop\r\n");
        assert_eq!(encode(Command::Version), "ver\r\n");
        assert_eq!(encode(Command::ActualAngles), "pos\r\n");
        assert_eq!(encode(Command::Controller), "con\r\n");
        assert_eq!(encode(Command::Flush), " \r\n");
    }

    #[test]
    fn longest_command_fits_and_small_buffers_fail() {
        let worst = Command::SetTargets([-90.125; AXES]);
        let mut buf = [0u8; COMMAND_BUF];
        let n = worst.encode(&mut buf).unwrap();
        assert!(n <= 64, "{n}");
        let mut small = [0u8; 20];
        assert_eq!(worst.encode(&mut small), Err(EncodeError::BufferTooSmall));
        let mut tiny = [0u8; 2];
        assert_eq!(Command::Move.encode(&mut tiny), Err(EncodeError::BufferTooSmall));
    }

    #[test]
    fn encoder_refuses_bad_numbers() {
        let mut buf = [0u8; COMMAND_BUF];
        let mut a = [0.0; AXES];
        a[4] = f64::NAN;
        assert_eq!(Command::SetTargets(a).encode(&mut buf), Err(EncodeError::NotFinite { index: 4 }));
        a[4] = 1e300;
        assert!(matches!(
            Command::SetTargets(a).encode(&mut buf),
            Err(EncodeError::TooLarge { index: 4, .. })
        ));
        assert_eq!(
            Command::SetTarget { axis: 7, angle_deg: 0.0 }.encode(&mut buf),
            Err(EncodeError::NoSuchAxis { axis: 7 })
        );
    }

    fn parse(raw: &str) -> Reply<'_> {
        Reply::parse_bytes(raw.as_bytes()).unwrap()
    }

    #[test]
    fn parses_each_reply_kind() {
        assert_eq!(parse("\r\n"), Reply::Empty);
        assert_eq!(parse("@Enabling all axis\r"), Reply::Debug("Enabling all axis"));
        assert_eq!(parse("E17\r"), Reply::Error(17));
        assert_eq!(parse("E0"), Reply::Error(0));
        assert_eq!(parse("E99999999"), Reply::Other("E99999999"));
        assert_eq!(parse("!!"), Reply::Other("!!"));
        assert_eq!(parse("P=1,2"), parse("P=1,2"));

        let Reply::Echo(e) = parse("P=0.000,10.500,-20.000,0.000,0.000,0.000,0.000\r") else {
            panic!("not an echo");
        };
        assert_eq!(e.name, "P");
        assert_eq!(e.axis, None);
        assert_eq!(e.values.unwrap().axes(), Some([0.0, 10.5, -20.0, 0.0, 0.0, 0.0, 0.0]));
        assert!(e.is_echo_of(&Command::SetTargets([0.0; AXES])));
        assert!(!e.is_echo_of(&Command::ActualAngles));

        let Reply::Echo(e) = parse("P(3)=      12.000") else { panic!() };
        assert_eq!(e.axis, Some(3));
        assert_eq!(e.values.unwrap().as_slice(), &[12.0]);
        assert!(e.is_echo_of(&Command::SetTarget { axis: 3, angle_deg: 12.0 }));
        assert!(!e.is_echo_of(&Command::SetTarget { axis: 2, angle_deg: 12.0 }));
        assert!(!e.is_echo_of(&Command::SetTargets([0.0; AXES])));

        let Reply::Echo(e) = parse("M=4.51") else { panic!() };
        assert!(e.is_echo_of(&Command::Move));
        assert_eq!(e.values.unwrap().as_slice(), &[4.51]);

        let Reply::Echo(e) = parse("STOP") else { panic!() };
        assert!(e.is_echo_of(&Command::Stop));
        assert_eq!((e.value, e.values), (None, None));

        let Reply::Echo(e) = parse("VER=0.0.3.1") else { panic!() };
        assert!(e.is_echo_of(&Command::Version));
        assert_eq!(e.value, Some("0.0.3.1"));
        assert_eq!(e.values, None);

        // Non-numeric or non-finite values are not values.
        let Reply::Echo(e) = parse("M=nan") else { panic!() };
        assert_eq!(e.values, None);
        let Reply::Echo(e) = parse("P=1,,2") else { panic!() };
        assert_eq!(e.values, None);
        let Reply::Echo(e) = parse("T=1,2,3,4,5,6,7,8,9,10") else { panic!() };
        assert_eq!(e.values, None);
        // Malformed grammar is Other, never a panic.
        for bad in ["P(", "P(3", "P()=1", "P(x)=1", "P(999)=1", "P x", "1P=2", "P(3)x"] {
            assert!(matches!(parse(bad), Reply::Other(_)), "{bad}");
        }
    }

    #[test]
    fn rejects_non_ascii_and_control_bytes() {
        assert_eq!(Reply::parse_bytes(b"\r\nP=\xc3\xa9"), Err(LineError::NotAscii { offset: 4, byte: 0xc3 }));
        assert!(Reply::parse_bytes(b"P=\x001").is_err());
        assert!(Reply::parse_bytes(b"P=1\r\x7f").is_err());
    }

    #[test]
    fn line_reader_handles_partial_reads_crlf_and_bare_lf() {
        let mut r: LineReader<32> = LineReader::new();
        r.push(b"P=1,");
        assert!(r.next_line().is_none());
        r.push(b"2\r\nSTOP\nM=0");
        assert_eq!(r.next_line().unwrap().unwrap(), b"P=1,2\r");
        assert_eq!(r.next_line().unwrap().unwrap(), b"STOP");
        assert!(r.next_line().is_none());
        r.push(b".5\r\n");
        assert_eq!(r.next_line().unwrap().unwrap(), b"M=0.5\r");
        assert!(r.next_line().is_none());
        assert!(r.pending().is_empty());
    }

    #[test]
    fn line_reader_reports_overlong_lines_once_and_recovers() {
        let mut r: LineReader<8> = LineReader::new();
        assert_eq!(r.push(b"0123456789"), 8);
        assert_eq!(r.next_line(), Some(Err(LineError::TooLong { limit: 8 })));
        r.push(b"abcdef");
        assert!(r.next_line().is_none());
        r.push(b"gh\nSTOP\n");
        assert_eq!(r.next_line().unwrap().unwrap(), b"STOP");
        assert!(r.next_line().is_none());
    }

    proptest! {
        #[test]
        fn parse_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..300)) {
            let _ = Reply::parse_bytes(&bytes);
            if let Ok(text) = core::str::from_utf8(&bytes) {
                let _ = Assignment::parse(text);
                let _ = Values::parse(text);
            }
        }

        #[test]
        fn parse_never_panics_on_protocol_like_text(s in "[@EPMV(),=0-9. \\-a-zA-Z\\r\\n]{0,80}") {
            let _ = Reply::parse_bytes(s.as_bytes());
        }

        #[test]
        fn line_reader_never_panics_and_keeps_short_lines(
            chunks in proptest::collection::vec(proptest::collection::vec(any::<u8>(), 0..40), 0..20)
        ) {
            let mut r: LineReader<16> = LineReader::new();
            for chunk in &chunks {
                let mut rest: &[u8] = chunk;
                while !rest.is_empty() {
                    let n = r.push(rest);
                    rest = &rest[n..];
                    while let Some(line) = r.next_line() {
                        if let Ok(line) = line {
                            prop_assert!(line.len() < 16);
                            prop_assert!(!line.contains(&b'\n'));
                        }
                    }
                }
            }
        }

        #[test]
        fn encoded_angles_round_trip(a in proptest::array::uniform7(-90.0f64..=90.0)) {
            let mut buf = [0u8; COMMAND_BUF];
            let n = Command::SetTargets(a).encode(&mut buf).unwrap();
            let line = &buf[..n];
            prop_assert!(line.ends_with(b"\r\n"));
            // The simulator's view: parse the command with the reply grammar.
            let text = core::str::from_utf8(&line[..n - 2]).unwrap();
            let asg = Assignment::parse(text).unwrap();
            let v = Values::parse(asg.value.unwrap()).unwrap().axes().unwrap();
            for i in 0..AXES {
                prop_assert!((v[i] - a[i]).abs() <= 0.0005 + 1e-9);
            }
        }
    }
}
