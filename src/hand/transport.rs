//! Byte links to the SDH: RS232 through `serialport`, CAN through any
//! [`CanBus`] (SocketCAN on the robot, an in-memory bus in tests).
//!
//! The SDH ASCII protocol is a plain byte stream on both links. On CAN the
//! stream is cut into frames of up to 8 bytes, PC -> hand on id 0x02A and
//! hand -> PC on id 0x02B, with no header and no checksum (SDHLibrary's
//! `cCANSerial_ESD`/`PEAK`).

use std::io;
use std::time::{Duration, Instant};

use crossbeam_channel::{Receiver, RecvTimeoutError, SendTimeoutError, Sender};

/// Why a link failed.
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    /// Nothing arrived (read) or could be sent (write) in time.
    #[error("timed out")]
    Timeout,
    /// The other end is gone (pty closed, bus end dropped, hang-up).
    #[error("link closed")]
    Closed,
    #[error("I/O error: {0}")]
    Io(#[from] io::Error),
    #[error("CAN bus error: {0}")]
    Bus(#[from] BusError),
}

/// A byte link to the hand.
///
/// `read` contract: waits at most `timeout` (zero means poll) and returns
/// `Ok(n)` with `n > 0` bytes, or `Err(TransportError::Timeout)` when
/// nothing arrived in time; it never returns `Ok(0)` for "no data" (callers
/// still treat a stray `Ok(0)` as no data and re-check their deadline).
pub trait Transport: Send {
    fn write_all(&mut self, bytes: &[u8]) -> Result<(), TransportError>;
    fn read(&mut self, buf: &mut [u8], timeout: Duration) -> Result<usize, TransportError>;
}

impl<T: Transport + ?Sized> Transport for Box<T> {
    fn write_all(&mut self, bytes: &[u8]) -> Result<(), TransportError> {
        (**self).write_all(bytes)
    }

    fn read(&mut self, buf: &mut [u8], timeout: Duration) -> Result<usize, TransportError> {
        (**self).read(buf, timeout)
    }
}

fn map_io(e: io::Error) -> TransportError {
    match e.kind() {
        io::ErrorKind::TimedOut | io::ErrorKind::WouldBlock => TransportError::Timeout,
        io::ErrorKind::BrokenPipe
        | io::ErrorKind::UnexpectedEof
        | io::ErrorKind::ConnectionReset
        | io::ErrorKind::ConnectionAborted => TransportError::Closed,
        _ => TransportError::Io(e),
    }
}

// ---------------------------------------------------------------------------
// RS232
// ---------------------------------------------------------------------------

/// The SDH's RS232 rate.
pub const SDH_BAUD: u32 = 115_200;

/// RS232 link: 8N1, no flow control, raw (serialport sets raw mode).
pub struct SerialTransport {
    port: Box<dyn serialport::SerialPort>,
    write_timeout: Duration,
}

impl std::fmt::Debug for SerialTransport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SerialTransport")
            .field("port", &self.port.name())
            .field("write_timeout", &self.write_timeout)
            .finish()
    }
}

impl SerialTransport {
    /// Default limit for one write; 64 bytes take 6 ms at 115200 baud.
    pub const DEFAULT_WRITE_TIMEOUT: Duration = Duration::from_millis(500);

    /// Opens `path` (e.g. `/dev/ttyUSB0`) at `baud` (the SDH uses
    /// [`SDH_BAUD`]) and discards whatever input was already waiting, so a
    /// stale reply cannot be taken for the answer to our first command.
    pub fn open(path: &str, baud: u32) -> Result<Self, TransportError> {
        let port = serialport::new(path, baud)
            .data_bits(serialport::DataBits::Eight)
            .parity(serialport::Parity::None)
            .stop_bits(serialport::StopBits::One)
            .flow_control(serialport::FlowControl::None)
            .timeout(Self::DEFAULT_WRITE_TIMEOUT)
            .open()
            .map_err(|e| TransportError::Io(e.into()))?;
        port.clear(serialport::ClearBuffer::Input).map_err(|e| TransportError::Io(e.into()))?;
        Ok(SerialTransport { port, write_timeout: Self::DEFAULT_WRITE_TIMEOUT })
    }

    pub fn set_write_timeout(&mut self, timeout: Duration) {
        self.write_timeout = timeout;
    }

    /// The device path, as serialport reports it.
    pub fn name(&self) -> Option<String> {
        self.port.name()
    }
}

impl Transport for SerialTransport {
    fn write_all(&mut self, bytes: &[u8]) -> Result<(), TransportError> {
        // Only sets a field in serialport: no syscall, no allocation.
        self.port.set_timeout(self.write_timeout).map_err(|e| TransportError::Io(e.into()))?;
        // No flush: serialport keeps no user-space buffer, and its flush is
        // a tcdrain that would only wait for the UART to shift the bytes.
        io::Write::write_all(&mut self.port, bytes).map_err(map_io)
    }

    fn read(&mut self, buf: &mut [u8], timeout: Duration) -> Result<usize, TransportError> {
        if buf.is_empty() {
            return Ok(0);
        }
        // A poll (used before every command to drop stale input) asks the
        // driver how much is queued: serialport would allocate an io::Error
        // for every read that times out.
        if timeout.is_zero() && self.port.bytes_to_read().map_err(|e| TransportError::Io(e.into()))? == 0 {
            return Err(TransportError::Timeout);
        }
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            self.port.set_timeout(left).map_err(|e| TransportError::Io(e.into()))?;
            match io::Read::read(&mut self.port, buf) {
                // A readable tty that yields nothing has hung up.
                Ok(0) => return Err(TransportError::Closed),
                Ok(n) => return Ok(n),
                Err(e) if e.kind() == io::ErrorKind::Interrupted && !left.is_zero() => continue,
                Err(e) => return Err(map_io(e)),
            }
        }
    }
}

// ---------------------------------------------------------------------------
// CAN
// ---------------------------------------------------------------------------

/// Why a CAN bus operation failed.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    #[error("CAN id {0:#x} is not an 11-bit id")]
    InvalidId(u16),
    #[error("CAN payload of {0} bytes exceeds 8")]
    PayloadTooLong(usize),
    /// The kernel has no SocketCAN (`socket(AF_CAN)` fails with EAFNOSUPPORT).
    #[error("AF_CAN not available in this kernel (EAFNOSUPPORT)")]
    AfCanUnsupported,
    /// The other end of an in-memory bus was dropped.
    #[error("CAN bus disconnected")]
    Disconnected,
    /// The frame could not be queued in time.
    #[error("CAN transmit queue full")]
    TxFull,
    #[error("CAN socket error: {0}")]
    Io(#[from] io::Error),
}

/// Largest 11-bit CAN id.
pub const MAX_STANDARD_ID: u16 = 0x7ff;

/// One classic CAN data frame with an 11-bit id.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BusFrame {
    pub id: u16,
    pub data: [u8; 8],
    pub len: u8,
}

impl BusFrame {
    pub fn new(id: u16, payload: &[u8]) -> Result<Self, BusError> {
        if id > MAX_STANDARD_ID {
            return Err(BusError::InvalidId(id));
        }
        let mut data = [0u8; 8];
        let dst = data.get_mut(..payload.len()).ok_or(BusError::PayloadTooLong(payload.len()))?;
        dst.copy_from_slice(payload);
        Ok(BusFrame {
            id,
            data,
            len: payload.len() as u8, // <= 8, checked above
        })
    }

    pub fn payload(&self) -> &[u8] {
        self.data.get(..usize::from(self.len)).unwrap_or(&self.data)
    }
}

/// A CAN bus carrying classic frames with 11-bit ids.
pub trait CanBus: Send {
    /// Queues one data frame (`data.len() <= 8`, `id <= 0x7ff`).
    fn send(&mut self, id: u16, data: &[u8]) -> Result<(), BusError>;
    /// The next frame received within `timeout`, or `None` when none came.
    fn recv(&mut self, timeout: Duration) -> Result<Option<BusFrame>, BusError>;
}

/// CAN ids of the byte stream, seen from this end.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CanIds {
    /// Id of the frames this end sends.
    pub tx: u16,
    /// Id of the frames this end reads; every other id is ignored.
    pub rx: u16,
}

impl CanIds {
    /// The SDH defaults as the PC sees them: send 0x02A, receive 0x02B.
    pub const SDH: CanIds = CanIds { tx: 0x02a, rx: 0x02b };

    /// The ids as the other end sees them (for a simulated hand).
    pub const fn swapped(self) -> CanIds {
        CanIds { tx: self.rx, rx: self.tx }
    }
}

impl Default for CanIds {
    fn default() -> Self {
        CanIds::SDH
    }
}

/// The SDH byte stream over CAN frames of up to 8 bytes.
#[derive(Debug)]
pub struct CanTransport<B: CanBus> {
    bus: B,
    ids: CanIds,
    /// Bytes of a received frame that did not fit the caller's buffer.
    rest: [u8; 8],
    rest_start: usize,
    rest_end: usize,
}

impl<B: CanBus> CanTransport<B> {
    pub fn new(bus: B, ids: CanIds) -> Result<Self, TransportError> {
        for id in [ids.tx, ids.rx] {
            if id > MAX_STANDARD_ID {
                return Err(BusError::InvalidId(id).into());
            }
        }
        Ok(CanTransport { bus, ids, rest: [0; 8], rest_start: 0, rest_end: 0 })
    }

    pub fn ids(&self) -> CanIds {
        self.ids
    }

    pub fn bus_mut(&mut self) -> &mut B {
        &mut self.bus
    }

    fn take_rest(&mut self, buf: &mut [u8]) -> usize {
        let rest = self.rest.get(self.rest_start..self.rest_end).unwrap_or_default();
        let n = rest.len().min(buf.len());
        if let (Some(dst), Some(src)) = (buf.get_mut(..n), rest.get(..n)) {
            dst.copy_from_slice(src);
        }
        self.rest_start += n;
        n
    }
}

impl<B: CanBus> Transport for CanTransport<B> {
    fn write_all(&mut self, bytes: &[u8]) -> Result<(), TransportError> {
        for chunk in bytes.chunks(8) {
            self.bus.send(self.ids.tx, chunk)?;
        }
        Ok(())
    }

    fn read(&mut self, buf: &mut [u8], timeout: Duration) -> Result<usize, TransportError> {
        if buf.is_empty() {
            return Ok(0);
        }
        if self.rest_start < self.rest_end {
            return Ok(self.take_rest(buf));
        }
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let Some(frame) = self.bus.recv(left)? else {
                return Err(TransportError::Timeout);
            };
            // Other nodes share the bus: only our rx id carries the stream.
            if frame.id != self.ids.rx || frame.len == 0 {
                if left.is_zero() {
                    return Err(TransportError::Timeout);
                }
                continue;
            }
            self.rest = frame.data;
            self.rest_start = 0;
            self.rest_end = usize::from(frame.len).min(8);
            return Ok(self.take_rest(buf));
        }
    }
}

/// Two bus ends joined by channels, for tests and simulation: what one end
/// sends, the other receives.
#[derive(Debug)]
pub struct InMemoryCanBus {
    tx: Sender<BusFrame>,
    rx: Receiver<BusFrame>,
}

impl InMemoryCanBus {
    /// Frames queued per direction before `send` waits.
    pub const CAPACITY: usize = 1024;
    /// How long `send` waits for room before failing with `TxFull`.
    pub const SEND_TIMEOUT: Duration = Duration::from_millis(100);

    pub fn pair() -> (InMemoryCanBus, InMemoryCanBus) {
        let (a_tx, b_rx) = crossbeam_channel::bounded(Self::CAPACITY);
        let (b_tx, a_rx) = crossbeam_channel::bounded(Self::CAPACITY);
        (InMemoryCanBus { tx: a_tx, rx: a_rx }, InMemoryCanBus { tx: b_tx, rx: b_rx })
    }
}

impl CanBus for InMemoryCanBus {
    fn send(&mut self, id: u16, data: &[u8]) -> Result<(), BusError> {
        let frame = BusFrame::new(id, data)?;
        self.tx.send_timeout(frame, Self::SEND_TIMEOUT).map_err(|e| match e {
            SendTimeoutError::Timeout(_) => BusError::TxFull,
            SendTimeoutError::Disconnected(_) => BusError::Disconnected,
        })
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<BusFrame>, BusError> {
        match self.rx.recv_timeout(timeout) {
            Ok(frame) => Ok(Some(frame)),
            Err(RecvTimeoutError::Timeout) => Ok(None),
            Err(RecvTimeoutError::Disconnected) => Err(BusError::Disconnected),
        }
    }
}

/// EAFNOSUPPORT as Linux numbers it (asm-generic; MIPS, SPARC, Alpha and
/// PA-RISC differ). Spelled out to avoid a direct `libc` dependency.
#[cfg(any(target_arch = "mips", target_arch = "mips64"))]
const EAFNOSUPPORT: i32 = 124;
#[cfg(any(target_arch = "sparc", target_arch = "sparc64"))]
const EAFNOSUPPORT: i32 = 47;
#[cfg(not(any(
    target_arch = "mips",
    target_arch = "mips64",
    target_arch = "sparc",
    target_arch = "sparc64"
)))]
const EAFNOSUPPORT: i32 = 97;

fn classify_socket_error(e: io::Error) -> BusError {
    if e.raw_os_error() == Some(EAFNOSUPPORT) {
        BusError::AfCanUnsupported
    } else {
        BusError::Io(e)
    }
}

/// A SocketCAN raw socket on one interface (e.g. `can0`). The interface
/// must already be up at 1 Mbit/s (`ip link set can0 up type can bitrate
/// 1000000`): setting the bitrate needs privileges this process should not
/// have. Only classic data frames with 11-bit ids are passed on.
pub struct SocketCanBus {
    socket: socketcan::CanSocket,
    interface: String,
}

impl std::fmt::Debug for SocketCanBus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SocketCanBus").field("interface", &self.interface).finish()
    }
}

impl SocketCanBus {
    /// Limit for one frame write (a bus without acks fills the queue).
    pub const WRITE_TIMEOUT: Duration = Duration::from_millis(100);

    /// Opens a raw CAN socket bound to `interface`. Fails with
    /// [`BusError::AfCanUnsupported`] when the kernel has no AF_CAN.
    pub fn open(interface: &str) -> Result<Self, BusError> {
        use socketcan::Socket as _;
        let addr = match socketcan::CanAddr::from_iface(interface) {
            Ok(addr) => addr,
            Err(e) => {
                // Without AF_CAN no CAN interface can exist, so the name
                // lookup fails first; tell the two causes apart.
                return Err(match Self::probe() {
                    Err(BusError::AfCanUnsupported) => BusError::AfCanUnsupported,
                    _ => BusError::Io(e),
                });
            }
        };
        let socket = socketcan::CanSocket::open_addr(&addr).map_err(classify_socket_error)?;
        socket.set_write_timeout(Self::WRITE_TIMEOUT)?;
        Ok(SocketCanBus { socket, interface: interface.to_owned() })
    }

    /// Whether this kernel can create CAN sockets at all: creates (and
    /// drops) a raw socket bound to every interface.
    pub fn probe() -> Result<(), BusError> {
        use socketcan::Socket as _;
        socketcan::CanSocket::open_addr(&socketcan::CanAddr::new(0)).map(drop).map_err(classify_socket_error)
    }

    /// Lets the kernel drop every frame but `id` (saves wake-ups on a busy
    /// bus; [`CanTransport`] filters again anyway).
    pub fn set_rx_filter(&mut self, id: u16) -> Result<(), BusError> {
        use socketcan::SocketOptions as _;
        if id > MAX_STANDARD_ID {
            return Err(BusError::InvalidId(id));
        }
        let filter = socketcan::CanFilter::new(u32::from(id), u32::from(MAX_STANDARD_ID));
        self.socket.set_filters(&[filter])?;
        Ok(())
    }

    pub fn interface(&self) -> &str {
        &self.interface
    }
}

impl CanBus for SocketCanBus {
    fn send(&mut self, id: u16, data: &[u8]) -> Result<(), BusError> {
        use socketcan::{EmbeddedFrame as _, Socket as _};
        let sid = socketcan::StandardId::new(id).ok_or(BusError::InvalidId(id))?;
        let frame = socketcan::CanFrame::new(sid, data).ok_or(BusError::PayloadTooLong(data.len()))?;
        self.socket.write_frame(&frame).map_err(|e| match e.kind() {
            io::ErrorKind::TimedOut | io::ErrorKind::WouldBlock => BusError::TxFull,
            _ => BusError::Io(e),
        })
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<BusFrame>, BusError> {
        use socketcan::{EmbeddedFrame as _, Socket as _};
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let frame = match self.socket.read_frame_timeout(left) {
                Ok(frame) => frame,
                Err(e) if matches!(e.kind(), io::ErrorKind::TimedOut | io::ErrorKind::WouldBlock) => {
                    return Ok(None)
                }
                Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
                Err(e) => return Err(BusError::Io(e)),
            };
            let keep = match (&frame, frame.id()) {
                (socketcan::CanFrame::Data(_), socketcan::Id::Standard(sid)) => Some(sid.as_raw()),
                _ => None, // remote, error and 29-bit frames are not ours
            };
            if let Some(id) = keep {
                if let Ok(f) = BusFrame::new(id, frame.data()) {
                    return Ok(Some(f));
                }
            }
            if left.is_zero() {
                return Ok(None);
            }
        }
    }
}

// ---------------------------------------------------------------------------
// Adapter
// ---------------------------------------------------------------------------

/// `std::io::Read + Write` over a [`Transport`], so byte-stream code (the
/// simulated firmware) can run on a CAN transport. Reads wait at most
/// `read_timeout` and then fail with `ErrorKind::TimedOut`.
#[derive(Debug)]
pub struct TransportStream<T: Transport> {
    transport: T,
    read_timeout: Duration,
}

impl<T: Transport> TransportStream<T> {
    pub fn new(transport: T, read_timeout: Duration) -> Self {
        TransportStream { transport, read_timeout }
    }

    pub fn into_inner(self) -> T {
        self.transport
    }
}

fn to_io(e: TransportError) -> io::Error {
    match e {
        TransportError::Timeout => io::ErrorKind::TimedOut.into(),
        TransportError::Closed => io::ErrorKind::BrokenPipe.into(),
        TransportError::Io(e) => e,
        TransportError::Bus(BusError::Disconnected) => io::ErrorKind::BrokenPipe.into(),
        TransportError::Bus(e) => io::Error::other(e),
    }
}

impl<T: Transport> io::Read for TransportStream<T> {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        self.transport.read(buf, self.read_timeout).map_err(to_io)
    }
}

impl<T: Transport> io::Write for TransportStream<T> {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        self.transport.write_all(buf).map_err(to_io)?;
        Ok(buf.len())
    }

    fn flush(&mut self) -> io::Result<()> {
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thirty_byte_command_becomes_four_frames() {
        let (a, mut b) = InMemoryCanBus::pair();
        let mut t = CanTransport::new(a, CanIds::SDH).unwrap();
        let cmd = b"p=0,10.5,-20,30,40,50,60.125\r\n";
        assert_eq!(cmd.len(), 30);
        t.write_all(cmd).unwrap();
        let mut lens = Vec::new();
        let mut joined = Vec::new();
        while let Some(f) = b.recv(Duration::ZERO).unwrap() {
            assert_eq!(f.id, 0x02a);
            lens.push(f.len);
            joined.extend_from_slice(f.payload());
        }
        assert_eq!(lens, [8, 8, 8, 6]);
        assert_eq!(joined, cmd);
    }

    #[test]
    fn reassembly_ignores_foreign_ids_and_keeps_partial_frames() {
        let (a, mut b) = InMemoryCanBus::pair();
        let mut t = CanTransport::new(a, CanIds::SDH).unwrap();
        b.send(0x02b, b"P=1,2,3,").unwrap();
        b.send(0x123, b"NOISE!!!").unwrap();
        b.send(0x02a, b"ECHO").unwrap(); // our own tx id: not the hand
        b.send(0x02b, b"4\r\n").unwrap();
        let mut out = Vec::new();
        let mut small = [0u8; 5];
        loop {
            match t.read(&mut small, Duration::from_millis(20)) {
                Ok(n) => out.extend_from_slice(&small[..n]),
                Err(TransportError::Timeout) => break,
                Err(e) => panic!("{e}"),
            }
        }
        assert_eq!(out, b"P=1,2,3,4\r\n");
    }

    #[test]
    fn silence_is_a_timeout_and_a_dropped_end_is_an_error() {
        let (a, b) = InMemoryCanBus::pair();
        let mut t = CanTransport::new(a, CanIds::SDH).unwrap();
        let mut buf = [0u8; 8];
        let started = Instant::now();
        assert!(matches!(t.read(&mut buf, Duration::from_millis(30)), Err(TransportError::Timeout)));
        assert!(started.elapsed() >= Duration::from_millis(30));
        drop(b);
        assert!(matches!(
            t.read(&mut buf, Duration::from_millis(30)),
            Err(TransportError::Bus(BusError::Disconnected))
        ));
        assert!(matches!(t.write_all(b"m\r\n"), Err(TransportError::Bus(BusError::Disconnected))));
    }

    #[test]
    fn frames_are_checked() {
        assert!(matches!(BusFrame::new(0x800, b""), Err(BusError::InvalidId(0x800))));
        assert!(matches!(BusFrame::new(1, &[0; 9]), Err(BusError::PayloadTooLong(9))));
        assert_eq!(BusFrame::new(1, b"abc").unwrap().payload(), b"abc");
        let (a, _b) = InMemoryCanBus::pair();
        assert!(CanTransport::new(a, CanIds { tx: 0x02a, rx: 0xfff }).is_err());
        assert_eq!(CanIds::SDH.swapped(), CanIds { tx: 0x02b, rx: 0x02a });
    }
}
