//! [`SdhHand`]: the SDH over any [`Transport`], speaking the ASCII protocol.
//!
//! Each command is one exchange: drop stale input, send the line, then read
//! lines until the reply, skipping `@` debug lines, within `reply_timeout`
//! (debug chatter does not extend it). `E<n>` becomes
//! [`HandError::Device`], anything but the command's echo
//! [`HandError::UnexpectedReply`]. Buffers are fixed: a release allocates
//! nothing unless it fails.

use std::fmt;
use std::time::{Duration, Instant};

use tracing::{debug, info, warn};

use super::protocol::{
    error_meaning, Command, Echo, LineReader, Reply, ReplyLine, Values, AXES, COMMAND_BUF,
};
use super::transport::{Transport, TransportError};
use super::{Hand, HandError, HandOptions, ReleaseReport};

/// Echoed values may differ from the sent ones by this much (deg, deg/s):
/// the firmware prints 3 decimals, we send at most 3.
const ECHO_TOLERANCE: f64 = 0.01;

/// Upper bound on the whole post-flush quiet wait at connect, so a hand
/// that keeps talking cannot stall connect.
const CONNECT_DRAIN_LIMIT: Duration = Duration::from_secs(1);

/// At most this many reads are spent discarding stale input per command.
const STALE_READS: usize = 16;

/// Oldest firmware whose `m` answers `M=<seconds>` (SDHLibrary).
const MIN_FIRMWARE: [u16; 4] = [0, 0, 3, 1];

/// A dotted firmware version such as `0.0.3.1`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub struct FirmwareVersion {
    parts: [u16; 4],
    len: u8,
}

impl FirmwareVersion {
    /// Parses 1 to 4 dot-separated numbers; missing parts compare as 0.
    pub fn parse(text: &str) -> Option<FirmwareVersion> {
        let mut parts = [0u16; 4];
        let mut len = 0u8;
        for piece in text.trim().split('.') {
            let slot = parts.get_mut(usize::from(len))?;
            if piece.is_empty() || !piece.bytes().all(|b| b.is_ascii_digit()) {
                return None;
            }
            *slot = piece.parse().ok()?;
            len += 1;
        }
        Some(FirmwareVersion { parts, len })
    }

    pub fn parts(&self) -> &[u16] {
        self.parts.get(..usize::from(self.len)).unwrap_or(&self.parts)
    }

    fn at_least(&self, min: [u16; 4]) -> bool {
        self.parts >= min
    }
}

impl fmt::Display for FirmwareVersion {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, p) in self.parts().iter().enumerate() {
            if i > 0 {
                f.write_str(".")?;
            }
            write!(f, "{p}")?;
        }
        Ok(())
    }
}

/// The Schunk SDH over a byte link.
///
/// * `connect`: a space (ends a half-received command, like SDHLibrary),
///   wait for quiet, `ver` (firmware 0.0.3.1 or later), `con` (must be the
///   pose controller, 0), then `v=` if velocities are configured.
/// * `release`: `p=<open angles>` (the echo must match), `m` (`M=<s>`,
///   finite, not negative, at most `move_timeout`), then `pos` until every
///   axis is within tolerance of its open angle or `move_timeout` passed.
/// * `hold`: `stop`, echo `STOP`.
pub struct SdhHand<T: Transport> {
    transport: T,
    options: HandOptions,
    reader: LineReader,
    tx: [u8; COMMAND_BUF],
    firmware: Option<FirmwareVersion>,
    connected: bool,
}

impl<T: Transport> fmt::Debug for SdhHand<T> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("SdhHand")
            .field("options", &self.options)
            .field("firmware", &self.firmware)
            .field("connected", &self.connected)
            .finish_non_exhaustive()
    }
}

/// What an exchange extracts from an echo, or why the echo is wrong.
type Extract<R> = Result<R, HandError>;

impl<T: Transport> SdhHand<T> {
    /// Wraps an open link; options are validated here.
    pub fn new(transport: T, options: HandOptions) -> Result<Self, HandError> {
        options.validate()?;
        Ok(SdhHand {
            transport,
            options,
            reader: LineReader::new(),
            tx: [0; COMMAND_BUF],
            firmware: None,
            connected: false,
        })
    }

    pub fn options(&self) -> &HandOptions {
        &self.options
    }

    /// Firmware version read at connect.
    pub fn firmware_version(&self) -> Option<FirmwareVersion> {
        self.firmware
    }

    pub fn is_connected(&self) -> bool {
        self.connected
    }

    pub fn transport_mut(&mut self) -> &mut T {
        &mut self.transport
    }

    pub fn into_transport(self) -> T {
        self.transport
    }

    /// Reads the actual axis angles (`pos`).
    pub fn actual_angles(&mut self) -> Result<[f64; AXES], HandError> {
        let cmd = Command::ActualAngles;
        self.exchange(cmd, |echo| seven_values(&cmd, echo))
    }

    /// Drops whatever arrived since the last exchange: a late reply to a
    /// timed-out command must not be taken for the next command's answer.
    fn discard_stale(&mut self) -> Result<(), HandError> {
        let mut dropped = self.reader.pending().len();
        self.reader.clear();
        for _ in 0..STALE_READS {
            match self.reader.fill(&mut self.transport, Duration::ZERO) {
                Ok(0) | Err(TransportError::Timeout) => break,
                Ok(n) => {
                    dropped += n;
                    self.reader.clear();
                }
                Err(e) => return Err(HandError::from_transport(e, "(resync)", Duration::ZERO)),
            }
        }
        if dropped > 0 {
            warn!(dropped, "discarded stale bytes from the hand");
        }
        Ok(())
    }

    fn send(&mut self, cmd: &Command) -> Result<(), HandError> {
        let n = cmd.encode(&mut self.tx)?;
        let bytes = self.tx.get(..n).unwrap_or_default();
        debug!(line = %String::from_utf8_lossy(bytes).trim_end(), "hand <-");
        self.transport.write_all(bytes).map_err(|e| HandError::from_transport(e, cmd.name(), Duration::ZERO))
    }

    /// Sends `cmd` and hands its echo to `extract`; everything else that
    /// can come back is turned into the matching error here.
    fn exchange<R>(
        &mut self,
        cmd: Command,
        extract: impl FnOnce(&Echo<'_>) -> Extract<R>,
    ) -> Result<R, HandError> {
        self.discard_stale()?;
        self.send(&cmd)?;
        let command = cmd.name();
        let started = Instant::now();
        let deadline = started + self.options.reply_timeout;
        loop {
            match self.reader.next_line() {
                Some(Ok(raw)) => match ReplyLine::new_checked(raw).map(Reply::parse) {
                    Ok(Reply::Empty) => {}
                    Ok(Reply::Debug(text)) => debug!(command, text, "hand debug"),
                    // Even E0 ("success") is a refusal: it is not the echo.
                    Ok(Reply::Error(code)) => {
                        return Err(HandError::Device { command, code, meaning: error_meaning(code) })
                    }
                    Ok(Reply::Echo(echo)) if echo.is_echo_of(&cmd) => {
                        debug!(line = echo.line, "hand ->");
                        return extract(&echo);
                    }
                    Ok(_) | Err(_) => {
                        return Err(HandError::UnexpectedReply {
                            command,
                            reply: String::from_utf8_lossy(raw).trim_end().to_owned(),
                        })
                    }
                },
                Some(Err(e)) => return Err(HandError::UnexpectedReply { command, reply: format!("<{e}>") }),
                None => {
                    let now = Instant::now();
                    if now >= deadline {
                        return Err(HandError::Timeout { command, waited: now - started });
                    }
                    match self.reader.fill(&mut self.transport, deadline - now) {
                        Ok(_) | Err(TransportError::Timeout) => {} // deadline re-checked above
                        Err(e) => return Err(HandError::from_transport(e, command, now - started)),
                    }
                }
            }
        }
    }

    /// After the flushing space: read and drop input until the link has
    /// been quiet for `connect_quiet` (bounded by CONNECT_DRAIN_LIMIT).
    fn drain_until_quiet(&mut self) -> Result<(), HandError> {
        let started = Instant::now();
        let mut dropped = 0usize;
        while started.elapsed() < CONNECT_DRAIN_LIMIT {
            self.reader.clear();
            match self.reader.fill(&mut self.transport, self.options.connect_quiet) {
                Ok(n) => dropped += n,
                Err(TransportError::Timeout) => break,
                Err(e) => return Err(HandError::from_transport(e, " ", started.elapsed())),
            }
        }
        self.reader.clear();
        if dropped > 0 {
            debug!(dropped, "dropped the answer to the flushing space");
        }
        Ok(())
    }

    fn set_velocities(&mut self, v: [f64; AXES]) -> Result<(), HandError> {
        let cmd = Command::SetVelocities(v);
        self.exchange(cmd, |echo| {
            let echoed = seven_values(&cmd, echo)?;
            check_echo(&cmd, &v, &echoed)
        })
    }

    fn connect_inner(&mut self) -> Result<FirmwareVersion, HandError> {
        // Like SDHLibrary: a space ends any command a previous program left
        // half sent; its answer (if any) is ignored.
        self.discard_stale()?;
        self.send(&Command::Flush)?;
        self.drain_until_quiet()?;

        let cmd = Command::Version;
        let version = self.exchange(cmd, |echo| {
            echo.value.and_then(FirmwareVersion::parse).ok_or_else(|| unexpected(&cmd, echo))
        })?;
        if !version.at_least(MIN_FIRMWARE) {
            return Err(HandError::UnsupportedFirmware { version: version.to_string() });
        }

        // Read-only check: in velocity control `p=`/`m` would not do what
        // release means, and switching controllers here could move axes.
        let cmd = Command::Controller;
        let controller = self.exchange(cmd, |echo| match echo.values.as_ref().map(Values::as_slice) {
            Some(&[c]) => Ok(c),
            _ => Err(unexpected(&cmd, echo)),
        })?;
        if controller != 0.0 {
            return Err(HandError::WrongController { controller });
        }

        if let Some(v) = self.options.velocity_deg_s {
            self.set_velocities(v)?;
        }
        Ok(version)
    }

    fn release_inner(&mut self) -> Result<ReleaseReport, HandError> {
        let open = self.options.open_angles_deg;

        // Targets first: `p=` moves nothing, so a wrong echo costs nothing.
        let cmd = Command::SetTargets(open);
        self.exchange(cmd, |echo| {
            let echoed = seven_values(&cmd, echo)?;
            check_echo(&cmd, &open, &echoed)
        })?;

        let cmd = Command::Move;
        let move_time_s = self.exchange(cmd, |echo| match echo.values.as_ref().map(Values::as_slice) {
            Some(&[t]) if t.is_finite() && t >= 0.0 => Ok(t),
            _ => Err(unexpected(&cmd, echo)),
        })?;
        let acked = Instant::now();
        let limit = self.options.move_timeout;
        if move_time_s > limit.as_secs_f64() {
            return Err(HandError::MoveTooSlow { move_time_s, limit });
        }

        // The firmware says nothing when a move ends: read the angles back.
        let deadline = acked + limit;
        let tol = self.options.position_tolerance_deg;
        let mut polls = 0u32;
        loop {
            let actual = self.actual_angles()?;
            polls = polls.saturating_add(1);
            // Only axes still outside the tolerance count.
            let outside = worst_axis(&open, &actual).filter(|&(_, err)| err > tol);
            let now = Instant::now();
            match outside {
                None => {
                    return Ok(ReleaseReport {
                        move_time_s,
                        settled_after: now - acked,
                        final_angles_deg: actual,
                        polls,
                    })
                }
                Some((axis, _)) if now >= deadline => {
                    return Err(HandError::NotSettled {
                        axis,
                        actual_deg: actual[axis],
                        target_deg: open[axis],
                        tolerance_deg: tol,
                        waited: now - acked,
                    })
                }
                Some(_) => std::thread::sleep(self.options.poll_interval.min(deadline - now)),
            }
        }
    }
}

fn unexpected(cmd: &Command, echo: &Echo<'_>) -> HandError {
    HandError::UnexpectedReply { command: cmd.name(), reply: echo.line.to_owned() }
}

fn seven_values(cmd: &Command, echo: &Echo<'_>) -> Result<[f64; AXES], HandError> {
    echo.values.as_ref().and_then(Values::axes).ok_or_else(|| unexpected(cmd, echo))
}

fn check_echo(cmd: &Command, sent: &[f64; AXES], echoed: &[f64; AXES]) -> Result<(), HandError> {
    for (axis, (&s, &e)) in sent.iter().zip(echoed).enumerate() {
        if (s - e).abs() > ECHO_TOLERANCE {
            return Err(HandError::EchoMismatch { command: cmd.name(), axis, sent: s, echoed: e });
        }
    }
    Ok(())
}

/// The axis farthest from its target and how far (deg); `None` if all are
/// exactly there.
fn worst_axis(target: &[f64; AXES], actual: &[f64; AXES]) -> Option<(usize, f64)> {
    let mut worst: Option<(usize, f64)> = None;
    for (axis, (&t, &a)) in target.iter().zip(actual).enumerate() {
        let err = (t - a).abs();
        if err > 0.0 && worst.is_none_or(|(_, w)| err > w) {
            worst = Some((axis, err));
        }
    }
    worst
}

impl<T: Transport> Hand for SdhHand<T> {
    fn connect(&mut self) -> Result<(), HandError> {
        self.connected = false;
        let version = self.connect_inner()?;
        self.firmware = Some(version);
        self.connected = true;
        info!(firmware = %version, "SDH connected");
        Ok(())
    }

    fn release(&mut self) -> Result<ReleaseReport, HandError> {
        if !self.connected {
            return Err(HandError::NotConnected);
        }
        let report = self.release_inner()?;
        info!(
            move_time_s = report.move_time_s,
            settled_ms = report.settled_after.as_millis() as u64,
            polls = report.polls,
            "SDH released"
        );
        Ok(report)
    }

    fn hold(&mut self) -> Result<(), HandError> {
        // Allowed before connect: stopping is always the safe side.
        let cmd = Command::Stop;
        self.exchange(cmd, |_| Ok(()))?;
        info!("SDH holding (stop)");
        Ok(())
    }

    fn name(&self) -> &'static str {
        "sdh"
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn firmware_versions_compare_numerically() {
        let v = FirmwareVersion::parse("0.0.3.1").unwrap();
        assert_eq!(v.to_string(), "0.0.3.1");
        assert!(v.at_least(MIN_FIRMWARE));
        assert!(FirmwareVersion::parse("0.0.10.0").unwrap().at_least(MIN_FIRMWARE));
        assert!(!FirmwareVersion::parse("0.0.2.9").unwrap().at_least(MIN_FIRMWARE));
        assert!(FirmwareVersion::parse("1").unwrap().at_least(MIN_FIRMWARE));
        for bad in ["", "0..1", "a.b", "1.2.3.4.5", "99999.1", "0.0.3.1-rc"] {
            assert_eq!(FirmwareVersion::parse(bad), None, "{bad}");
        }
    }

    #[test]
    fn worst_axis_picks_the_largest_error() {
        let t = [0.0; AXES];
        assert_eq!(worst_axis(&t, &t), None);
        let mut a = t;
        a[2] = 1.0;
        a[5] = -3.0;
        assert_eq!(worst_axis(&t, &a), Some((5, 3.0)));
    }
}
