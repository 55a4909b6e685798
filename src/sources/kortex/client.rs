//! A Kortex session over the network: log in over TCP (CreateSession),
//! keep the session alive, poll `BaseCyclic.RefreshFeedback` over UDP.
//! Blocking, with a timeout on every wait; the source drives it.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream, UdpSocket};
use std::time::{Duration, Instant};

use prost::Message;

use super::wire::{
    decode_frame, decode_payload, encode_frame, stream_bytes, CreateSessionInfo, Feedback, FrameType,
    HeaderFields, StreamDecoder, WireError, CLOSE_SESSION, CREATE_SESSION, KEEP_ALIVE, REFRESH_FEEDBACK,
};

/// Clients send a KeepAlive after this much TCP silence (Kortex's own).
pub const KEEP_ALIVE_AFTER: Duration = Duration::from_millis(150);

/// Where and as whom to log in. Its `Debug` leaves the password out.
#[derive(Clone)]
pub struct Login {
    pub tcp: SocketAddr,
    pub udp: SocketAddr,
    pub username: String,
    /// Never logged.
    pub password: String,
    pub session_timeout: Duration,
    pub connect_timeout: Duration,
    pub reply_timeout: Duration,
}

impl std::fmt::Debug for Login {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Login")
            .field("tcp", &self.tcp)
            .field("udp", &self.udp)
            .field("username", &self.username)
            .field("password", &"<not shown>")
            .field("session_timeout", &self.session_timeout)
            .field("connect_timeout", &self.connect_timeout)
            .field("reply_timeout", &self.reply_timeout)
            .finish()
    }
}

/// Why a session failed.
#[derive(Debug, thiserror::Error)]
pub enum KortexError {
    #[error("{addr}: {what}: {source}")]
    Io {
        addr: SocketAddr,
        what: &'static str,
        #[source]
        source: std::io::Error,
    },
    #[error(
        "{addr}: the arm refused the session (error {code}, sub-code {sub_code}): wrong user or password?"
    )]
    Refused { addr: SocketAddr, code: u8, sub_code: u16 },
    #[error("{addr}: no reply to {what} within {timeout:?}")]
    Timeout { addr: SocketAddr, what: &'static str, timeout: Duration },
    #[error("{addr}: {0}", addr = .1)]
    Wire(WireError, SocketAddr),
}

/// One logged-in session.
pub struct Session {
    login: Login,
    tcp: TcpStream,
    udp: UdpSocket,
    stream: StreamDecoder,
    pub session_id: u16,
    next_id: u16,
    last_tcp_send: Instant,
}

impl Session {
    /// Connects and logs in; refused credentials are [`KortexError::Refused`].
    pub fn open(login: &Login) -> Result<Session, KortexError> {
        let io = |what, addr| move |source| KortexError::Io { addr, what, source };
        let tcp = TcpStream::connect_timeout(&login.tcp, login.connect_timeout)
            .map_err(io("connect", login.tcp))?;
        tcp.set_nodelay(true).map_err(io("TCP_NODELAY", login.tcp))?;
        tcp.set_read_timeout(Some(login.reply_timeout)).map_err(io("read timeout", login.tcp))?;
        let bind: SocketAddr =
            if login.udp.is_ipv4() { "0.0.0.0:0" } else { "[::]:0" }.parse().unwrap_or(login.udp);
        let udp = UdpSocket::bind(bind).map_err(io("UDP bind", login.udp))?;
        udp.connect(login.udp).map_err(io("UDP connect", login.udp))?;
        // Waits are `wait_readable`'s: a socket read timeout is counted in
        // kernel ticks (4 ms at HZ=250), which doubles a 5 ms reply timeout.
        udp.set_nonblocking(true).map_err(io("UDP non-blocking", login.udp))?;
        let mut s = Session {
            login: login.clone(),
            tcp,
            udp,
            stream: StreamDecoder::default(),
            session_id: 0,
            next_id: 1,
            last_tcp_send: Instant::now(),
        };
        let timeout_ms = |d: Duration| u32::try_from(d.as_millis()).unwrap_or(u32::MAX);
        let info = CreateSessionInfo {
            username: login.username.clone(),
            session_inactivity_timeout: timeout_ms(login.session_timeout),
            password: login.password.clone(),
            connection_inactivity_timeout: timeout_ms(login.session_timeout),
        };
        let reply = s.tcp_request(CREATE_SESSION, info.encode_to_vec(), "CreateSession")?;
        if reply.error_code != 0 {
            return Err(KortexError::Refused {
                addr: login.tcp,
                code: reply.error_code,
                sub_code: reply.error_sub_code,
            });
        }
        // The session id is assigned in the reply's header.
        s.session_id = reply.session_id;
        Ok(s)
    }

    fn message_id(&mut self) -> u16 {
        let id = self.next_id;
        // Message ids start at 1 and wrap at 0x10000 (0 is never used).
        self.next_id = if self.next_id == u16::MAX { 1 } else { self.next_id + 1 };
        id
    }

    /// Sends a request over TCP and waits for its response's header.
    fn tcp_request(
        &mut self,
        uid: u32,
        payload: Vec<u8>,
        what: &'static str,
    ) -> Result<HeaderFields, KortexError> {
        let id = self.message_id();
        let frame = encode_frame(HeaderFields::new(FrameType::Request, uid, self.session_id, id), payload);
        let addr = self.login.tcp;
        self.tcp.write_all(&stream_bytes(&frame)).map_err(|source| KortexError::Io { addr, what, source })?;
        self.last_tcp_send = Instant::now();
        let deadline = Instant::now() + self.login.reply_timeout;
        let mut buf = [0u8; 4096];
        loop {
            while let Some(bytes) = self.stream.next_frame().map_err(|e| KortexError::Wire(e, addr))? {
                let (h, _) = decode_frame(&bytes).map_err(|e| KortexError::Wire(e, addr))?;
                if h.frame_type == FrameType::Response && h.message_id == id {
                    return Ok(h);
                }
            }
            if Instant::now() >= deadline {
                return Err(KortexError::Timeout { addr, what, timeout: self.login.reply_timeout });
            }
            match self.tcp.read(&mut buf) {
                Ok(0) => {
                    let source =
                        std::io::Error::new(std::io::ErrorKind::UnexpectedEof, "the arm closed the session");
                    return Err(KortexError::Io { addr, what, source });
                }
                Ok(n) => self.stream.push(&buf[..n]),
                Err(e)
                    if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => {}
                Err(source) => return Err(KortexError::Io { addr, what, source }),
            }
        }
    }

    /// A KeepAlive when the TCP side has been silent for 150 ms.
    pub fn keep_alive_if_due(&mut self) -> Result<(), KortexError> {
        if self.last_tcp_send.elapsed() < KEEP_ALIVE_AFTER {
            return Ok(());
        }
        self.keep_alive()
    }

    /// A KeepAlive now: is the session still open?
    pub fn keep_alive(&mut self) -> Result<(), KortexError> {
        let reply = self.tcp_request(KEEP_ALIVE, Vec::new(), "KeepAlive")?;
        if reply.error_code != 0 {
            return Err(KortexError::Refused {
                addr: self.login.tcp,
                code: reply.error_code,
                sub_code: reply.error_sub_code,
            });
        }
        Ok(())
    }

    /// One RefreshFeedback round trip over UDP, waiting at most `timeout`.
    /// Replies to earlier requests (late, duplicated, reordered) are
    /// skipped. A datagram that does not decode, or our reply whose
    /// payload does not, ends the wait at once with no feedback: with one
    /// request in flight it is most likely this poll's answer, spoilt, and
    /// waiting out the timeout for a reply that will not come left 5 ms
    /// holes in the 1 kHz stream (three in a row broke the 40 Hz window).
    pub fn refresh_feedback(&mut self, timeout: Duration) -> Result<Option<Feedback>, KortexError> {
        let id = self.message_id();
        let frame = encode_frame(
            HeaderFields::new(FrameType::Request, REFRESH_FEEDBACK, self.session_id, id),
            Vec::new(),
        );
        let addr = self.login.udp;
        self.udp.send(&frame).map_err(|source| KortexError::Io { addr, what: "RefreshFeedback", source })?;
        let deadline = Instant::now() + timeout;
        let mut buf = [0u8; 8192];
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(None);
            }
            let n = match self.udp.recv(&mut buf) {
                Ok(n) => n,
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                    match wait_readable(&self.udp, left) {
                        Ok(true) => continue,
                        Ok(false) => return Ok(None),
                        Err(source) => return Err(KortexError::Io { addr, what: "UDP wait", source }),
                    }
                }
                // A refused port (ICMP) on loopback shows as an error: silence.
                Err(e) if e.kind() == std::io::ErrorKind::ConnectionRefused => return Ok(None),
                Err(source) => return Err(KortexError::Io { addr, what: "RefreshFeedback", source }),
            };
            let Ok((h, payload)) = decode_frame(&buf[..n]) else { return Ok(None) };
            if h.frame_type != FrameType::Response || h.message_id != id || h.function_uid != REFRESH_FEEDBACK
            {
                continue;
            }
            if h.error_code != 0 {
                return Err(KortexError::Refused { addr, code: h.error_code, sub_code: h.error_sub_code });
            }
            return Ok(decode_payload::<Feedback>("Feedback", &payload).ok());
        }
    }

    /// Closes the session (best effort: the arm may already be gone).
    pub fn close(mut self) {
        let _ = self.tcp_request(CLOSE_SESSION, Vec::new(), "CloseSession");
    }
}

/// Whether `socket` has a datagram within `timeout`, waited with ppoll's
/// nanosecond timeout (a socket read timeout rounds up to kernel ticks).
fn wait_readable(socket: &UdpSocket, timeout: Duration) -> std::io::Result<bool> {
    use std::os::fd::AsRawFd;
    let mut fd = libc::pollfd { fd: socket.as_raw_fd(), events: libc::POLLIN, revents: 0 };
    let ts = libc::timespec {
        tv_sec: timeout.as_secs() as libc::time_t,
        tv_nsec: timeout.subsec_nanos() as libc::c_long,
    };
    // SAFETY: one valid pollfd for the call's duration, a valid timespec,
    // no signal mask.
    let n = unsafe { libc::ppoll(&mut fd, 1, &ts, std::ptr::null()) };
    match n {
        n if n > 0 => Ok(true),
        0 => Ok(false),
        _ => {
            let e = std::io::Error::last_os_error();
            // A signal: the caller's deadline decides whether to wait again.
            if e.kind() == std::io::ErrorKind::Interrupted {
                Ok(true)
            } else {
                Err(e)
            }
        }
    }
}
