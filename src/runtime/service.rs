//! systemd's service protocol (sd_notify), without libsystemd: datagrams
//! to `$NOTIFY_SOCKET`. `READY=1` once the controller is really running,
//! `WATCHDOG=1` while every runtime thread is alive, `STOPPING=1` at
//! shutdown. Outside systemd (no `$NOTIFY_SOCKET`) there is no notifier.

use std::os::unix::net::{SocketAddr, UnixDatagram};
use std::time::Duration;

/// A connection to the service manager.
#[derive(Debug)]
pub struct Notifier {
    socket: UnixDatagram,
    addr: SocketAddr,
    watchdog: Option<Duration>,
}

impl Notifier {
    /// From systemd's environment: `NOTIFY_SOCKET` (a path, or `@name` for
    /// an abstract socket) and `WATCHDOG_USEC` (ignored when `WATCHDOG_PID`
    /// names another process). `None` outside systemd; a socket that
    /// cannot be opened is logged and treated the same.
    pub fn from_env() -> Option<Notifier> {
        let path = std::env::var_os("NOTIFY_SOCKET")?;
        let path = path.to_string_lossy().into_owned();
        let for_us =
            std::env::var("WATCHDOG_PID").map_or(true, |p| p.trim() == std::process::id().to_string());
        let watchdog = std::env::var("WATCHDOG_USEC")
            .ok()
            .and_then(|v| v.trim().parse::<u64>().ok())
            .filter(|&us| us > 0 && for_us)
            .map(Duration::from_micros);
        match Notifier::new(&path, watchdog) {
            Ok(n) => Some(n),
            Err(e) => {
                tracing::warn!("NOTIFY_SOCKET={path}: {e}; not notifying systemd");
                None
            }
        }
    }

    /// A notifier on `path` (`@name`: abstract) with a watchdog timeout.
    pub fn new(path: &str, watchdog: Option<Duration>) -> std::io::Result<Notifier> {
        let addr = match path.strip_prefix('@') {
            Some(name) => {
                use std::os::linux::net::SocketAddrExt;
                SocketAddr::from_abstract_name(name.as_bytes())?
            }
            None => SocketAddr::from_pathname(path)?,
        };
        let socket = UnixDatagram::unbound()?;
        socket.set_nonblocking(true)?;
        Ok(Notifier { socket, addr, watchdog })
    }

    /// How often to ping: half the watchdog timeout, as sd_watchdog_enabled(3)
    /// advises; `None` without a watchdog.
    pub fn ping_interval(&self) -> Option<Duration> {
        self.watchdog.map(|w| w / 2)
    }

    fn send(&self, state: &str) {
        // Never blocks the supervisor: a full or missing socket is a log line.
        if let Err(e) = self.socket.send_to_addr(state.as_bytes(), &self.addr) {
            tracing::warn!("sd_notify {:?}: {e}", state.lines().next().unwrap_or_default());
        }
    }

    pub fn ready(&self, status: &str) {
        self.send(&format!("READY=1\nSTATUS={status}\nMAINPID={}", std::process::id()));
    }

    pub fn watchdog(&self) {
        self.send("WATCHDOG=1");
    }

    pub fn status(&self, status: &str) {
        self.send(&format!("STATUS={status}"));
    }

    pub fn stopping(&self) {
        self.send("STOPPING=1");
    }
}

/// When the supervisor tells systemd what: pure, so it is tested apart from
/// sockets and clocks.
#[derive(Debug, Default)]
pub struct ServiceState {
    ready: bool,
    last_ping_ns: Option<u64>,
}

/// What to send on this poll.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Notify {
    pub ready: bool,
    pub watchdog: bool,
}

impl ServiceState {
    /// `live`: both sensor streams have delivered a verdict; `all_beating`:
    /// no runtime thread is late; `interval_ns`: the ping interval (None: no
    /// watchdog). Ready once, when live; pings only while ready and every
    /// thread beats, at most once per interval.
    pub fn poll(&mut self, now_ns: u64, live: bool, all_beating: bool, interval_ns: Option<u64>) -> Notify {
        let mut n = Notify { ready: false, watchdog: false };
        if !self.ready && live {
            self.ready = true;
            n.ready = true;
        }
        if let (true, true, Some(every)) = (self.ready, all_beating, interval_ns) {
            if self.last_ping_ns.is_none_or(|t| now_ns.saturating_sub(t) >= every) {
                self.last_ping_ns = Some(now_ns);
                n.watchdog = true;
            }
        }
        n
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ready_once_when_live_and_pings_only_while_every_thread_beats() {
        let mut s = ServiceState::default();
        let every = Some(1_000);
        let n = |ready, watchdog| Notify { ready, watchdog };
        assert_eq!(s.poll(0, false, true, every), n(false, false), "not live: no ready, no ping");
        assert_eq!(s.poll(100, true, true, every), n(true, true));
        assert_eq!(s.poll(600, true, true, every), n(false, false), "within the interval");
        assert_eq!(s.poll(1_100, true, false, every), n(false, false), "a late thread: no ping");
        assert_eq!(s.poll(5_000, true, false, every), n(false, false), "still late: systemd will restart us");
        assert_eq!(s.poll(5_100, true, true, every), n(false, true), "beating again");
        assert_eq!(s.poll(9_000, true, true, None), n(false, false), "no watchdog configured");
    }

    #[test]
    fn datagrams_reach_the_socket() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("notify");
        let server = UnixDatagram::bind(&path).unwrap();
        let n = Notifier::new(path.to_str().unwrap(), Some(Duration::from_secs(2))).unwrap();
        assert_eq!(n.ping_interval(), Some(Duration::from_secs(1)));
        n.ready("running");
        n.watchdog();
        let mut buf = [0u8; 256];
        let got = server.recv(&mut buf).unwrap();
        let text = std::str::from_utf8(&buf[..got]).unwrap();
        assert!(text.starts_with("READY=1\nSTATUS=running\nMAINPID="), "{text}");
        let got = server.recv(&mut buf).unwrap();
        assert_eq!(&buf[..got], b"WATCHDOG=1");
    }
}
