//! [`SimulatedSdh`]: an emulated SDH firmware for tests and
//! hardware-in-the-loop rigs.
//!
//! It reads command lines from a byte stream and answers as the real
//! firmware does (see [`protocol`](super::protocol)): `ver`, `con`,
//! `numaxis`, `p=`, `p(n)=`, `v=`, `v(n)=`, `m`, `stop`, `pos`, `pos(n)`.
//! Unknown commands get `E13`, malformed ones `E14`, out-of-range values
//! `E24`, a bad axis index `E26`, an overlong line `E32`. A blank line (the
//! flushing space) gets no answer.
//!
//! Emulated state: target angles, velocities, and actual angles, which move
//! to the targets on `m` (at once, or over the announced move time scaled
//! by [`set_motion_time_scale`](SimulatedSdh::set_motion_time_scale)).
//! Fault knobs: answer a command with an error code, not at all, or with a
//! given line; emit `@` debug lines before every reply; delay replies; an
//! axis that does not move.
//!
//! [`spawn`] runs it on a thread over any `Read + Write` (a pty master, a
//! [`TransportStream`](super::transport::TransportStream) over CAN, a real
//! serial port) until stopped. The stream's reads must time out now and
//! then (`ErrorKind::TimedOut`/`WouldBlock`) so the stop flag is seen.

use std::fmt::Write as _;
use std::io::{self, Read, Write};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use super::protocol::{Assignment, LineReader, ReplyLine, Values, AXES, MAX_LINE};
use super::{AXIS_MAX_DEG, AXIS_MIN_DEG, MAX_VELOCITY_DEG_S};

/// What a faulted command gets instead of its normal handling. A faulted
/// command is never executed.
#[derive(Clone, Debug, PartialEq)]
pub enum Fault {
    /// Reply `E<code>`.
    Error(u16),
    /// Reply nothing.
    Silent,
    /// Reply this line (without `\r\n`).
    Reply(String),
}

#[derive(Clone, Copy, Debug)]
struct Motion {
    from: [f64; AXES],
    to: [f64; AXES],
    started: Instant,
    duration: Duration,
}

impl Motion {
    fn at(&self, now: Instant) -> [f64; AXES] {
        let elapsed = now.saturating_duration_since(self.started);
        if self.duration.is_zero() || elapsed >= self.duration {
            return self.to;
        }
        let f = elapsed.as_secs_f64() / self.duration.as_secs_f64();
        let mut out = self.from;
        for (o, (&a, &b)) in out.iter_mut().zip(self.from.iter().zip(&self.to)) {
            *o = a + (b - a) * f;
        }
        out
    }
}

/// The emulated firmware.
#[derive(Debug)]
pub struct SimulatedSdh {
    version: String,
    controller: u8,
    targets: [f64; AXES],
    velocities: [f64; AXES],
    motion: Motion,
    open_reference: [f64; AXES],
    motion_time_scale: f64,
    stuck_axis: Option<usize>,
    faults: Vec<(String, Fault)>,
    debug_lines: Vec<String>,
    reply_delay: Duration,
    received: Vec<String>,
    moves: u32,
    stops: u32,
    reader: LineReader<MAX_LINE>,
}

impl Default for SimulatedSdh {
    fn default() -> Self {
        Self::new()
    }
}

impl SimulatedSdh {
    /// Angles the fingers start at: a grasp.
    pub const GRASP_DEG: [f64; AXES] = [60.0, 10.0, 40.0, 10.0, 40.0, 10.0, 40.0];
    /// Reported firmware version.
    pub const VERSION: &'static str = "0.0.3.1";
    /// Commands kept in [`received`](Self::received).
    pub const RECEIVED_LIMIT: usize = 4096;

    pub fn new() -> Self {
        SimulatedSdh {
            version: Self::VERSION.to_owned(),
            controller: 0,
            targets: Self::GRASP_DEG,
            velocities: [MAX_VELOCITY_DEG_S; AXES],
            motion: Motion {
                from: Self::GRASP_DEG,
                to: Self::GRASP_DEG,
                started: Instant::now(),
                duration: Duration::ZERO,
            },
            open_reference: [0.0; AXES],
            motion_time_scale: 0.0,
            stuck_axis: None,
            faults: Vec::new(),
            debug_lines: Vec::new(),
            reply_delay: Duration::ZERO,
            received: Vec::new(),
            moves: 0,
            stops: 0,
            reader: LineReader::new(),
        }
    }

    // ----- setup and fault knobs -------------------------------------

    /// Puts the fingers (actual and target) at `angles`, not moving.
    pub fn set_angles(&mut self, angles: [f64; AXES]) {
        self.targets = angles;
        self.motion = Motion { from: angles, to: angles, started: Instant::now(), duration: Duration::ZERO };
    }

    /// The open angles [`released`](Self::released) compares against.
    pub fn set_open_reference(&mut self, angles: [f64; AXES]) {
        self.open_reference = angles;
    }

    pub fn set_version(&mut self, version: &str) {
        self.version = version.to_owned();
    }

    /// Controller type `con` reports (0 pose, 1 velocity, 2 velocity with
    /// acceleration).
    pub fn set_controller(&mut self, controller: u8) {
        self.controller = controller;
    }

    /// 0 (default): `m` moves at once. Otherwise the emulated move lasts
    /// the announced move time times `scale` (e.g. 0.1 for fast tests).
    pub fn set_motion_time_scale(&mut self, scale: f64) {
        self.motion_time_scale = if scale.is_finite() { scale.max(0.0) } else { 0.0 };
    }

    /// An axis that stays where it is on `m` (blocked finger).
    pub fn set_stuck_axis(&mut self, axis: Option<usize>) {
        self.stuck_axis = axis;
    }

    /// From now on `command` (lower-case name, e.g. `"m"`) gets `fault`.
    pub fn inject(&mut self, command: &str, fault: Fault) {
        let name = command.to_ascii_lowercase();
        self.faults.retain(|(n, _)| *n != name);
        self.faults.push((name, fault));
    }

    /// `command` is answered `E<code>` and not executed.
    pub fn fail_command(&mut self, command: &str, code: u16) {
        self.inject(command, Fault::Error(code));
    }

    /// `command` is neither answered nor executed.
    pub fn silence_command(&mut self, command: &str) {
        self.inject(command, Fault::Silent);
    }

    /// `command` is answered with `line` and not executed.
    pub fn reply_instead(&mut self, command: &str, line: &str) {
        self.inject(command, Fault::Reply(line.to_owned()));
    }

    pub fn clear_faults(&mut self) {
        self.faults.clear();
    }

    /// Lines (each should start with `@`) sent before every reply.
    pub fn set_debug_lines<S: Into<String>>(&mut self, lines: impl IntoIterator<Item = S>) {
        self.debug_lines = lines.into_iter().map(Into::into).collect();
    }

    /// Wait before each reply is written (applied by [`serve`]).
    pub fn set_reply_delay(&mut self, delay: Duration) {
        self.reply_delay = delay;
    }

    pub fn reply_delay(&self) -> Duration {
        self.reply_delay
    }

    // ----- queries ----------------------------------------------------

    pub fn actual_angles(&self) -> [f64; AXES] {
        self.motion.at(Instant::now())
    }

    pub fn target_angles(&self) -> [f64; AXES] {
        self.targets
    }

    pub fn velocities(&self) -> [f64; AXES] {
        self.velocities
    }

    /// Every actual angle within `tolerance_deg` of `angles`.
    pub fn is_at(&self, angles: &[f64; AXES], tolerance_deg: f64) -> bool {
        self.actual_angles().iter().zip(angles).all(|(a, b)| (a - b).abs() <= tolerance_deg)
    }

    /// The fingers are at (within 1 deg of) the open reference angles.
    pub fn released(&self) -> bool {
        self.is_at(&self.open_reference, 1.0)
    }

    /// Command lines received (trimmed, blank lines left out).
    pub fn received(&self) -> &[String] {
        &self.received
    }

    /// How many received lines were the command `name` (any arguments).
    pub fn count_received(&self, name: &str) -> usize {
        self.received
            .iter()
            .filter(|l| Assignment::parse(l).is_some_and(|a| a.name.eq_ignore_ascii_case(name)))
            .count()
    }

    /// `m` commands executed.
    pub fn moves(&self) -> u32 {
        self.moves
    }

    /// `stop` commands executed.
    pub fn stops(&self) -> u32 {
        self.stops
    }

    // ----- protocol ---------------------------------------------------

    /// Takes received bytes; appends the replies to send to `out`.
    pub fn feed(&mut self, mut bytes: &[u8], out: &mut Vec<u8>) {
        loop {
            let taken = self.reader.push(bytes);
            bytes = bytes.get(taken..).unwrap_or_default();
            loop {
                let line = match self.reader.next_line() {
                    None => break,
                    Some(Ok(line)) => line.to_vec(),
                    Some(Err(_)) => {
                        reply(out, "E32");
                        continue;
                    }
                };
                self.handle_line(&line, out);
            }
            if bytes.is_empty() {
                return;
            }
        }
    }

    /// Handles one command line (without its `\n`).
    pub fn handle_line(&mut self, raw: &[u8], out: &mut Vec<u8>) {
        let text = match ReplyLine::new_checked(raw) {
            Ok(line) => line.as_str().trim_matches(|c| c == ' ' || c == '\t'),
            Err(_) => return self.answer(out, Err(14)),
        };
        if text.is_empty() {
            return; // the flushing space: nothing to answer
        }
        if self.received.len() >= Self::RECEIVED_LIMIT {
            self.received.remove(0);
        }
        self.received.push(text.to_owned());
        let Some(cmd) = Assignment::parse(text) else {
            return self.answer(out, Err(14));
        };
        let name = cmd.name.to_ascii_lowercase();
        if let Some((_, fault)) = self.faults.iter().find(|(n, _)| *n == name) {
            match fault.clone() {
                Fault::Error(code) => self.answer(out, Err(code)),
                Fault::Silent => {}
                Fault::Reply(line) => self.answer(out, Ok(line)),
            }
            return;
        }
        let result = self.execute(&name, &cmd);
        self.answer(out, result);
    }

    fn answer(&self, out: &mut Vec<u8>, result: Result<String, u16>) {
        for line in &self.debug_lines {
            reply(out, line);
        }
        match result {
            Ok(line) => reply(out, &line),
            Err(code) => reply(out, &format!("E{code}")),
        }
    }

    fn execute(&mut self, name: &str, cmd: &Assignment<'_>) -> Result<String, u16> {
        let no_args = cmd.axis.is_none() && cmd.value.is_none();
        match name {
            "ver" if no_args => Ok(format!("VER={}", self.version)),
            "numaxis" if no_args => Ok(format!("NUMAXIS={AXES}")),
            "con" if cmd.axis.is_none() => {
                if let Some(v) = cmd.value {
                    let c: u8 = v.trim().parse().map_err(|_| 14u16)?;
                    if c > 2 {
                        return Err(24);
                    }
                    self.controller = c;
                }
                Ok(format!("CON={}", self.controller))
            }
            "p" => {
                let mut t = self.targets;
                axis_command(cmd, &mut t, |axis, v| {
                    let (min, max) = (AXIS_MIN_DEG[axis], AXIS_MAX_DEG[axis]);
                    (min..=max).contains(&v)
                })
                .inspect(|_| self.targets = t)
                .map(|text| format!("P{text}"))
            }
            "v" => {
                let mut v = self.velocities;
                axis_command(cmd, &mut v, |_, x| x > 0.0 && x <= MAX_VELOCITY_DEG_S)
                    .inspect(|_| self.velocities = v)
                    .map(|text| format!("V{text}"))
            }
            "pos" if cmd.value.is_none() => {
                let mut a = self.actual_angles();
                axis_command(cmd, &mut a, |_, _| false).map(|text| format!("POS{text}"))
            }
            "m" if no_args => Ok(format!("M={:.3}", self.start_move())),
            "stop" if no_args => {
                let here = self.actual_angles();
                self.set_angles(here);
                self.stops += 1;
                Ok("STOP".to_owned())
            }
            "ver" | "numaxis" | "con" | "pos" | "m" | "stop" => Err(14),
            _ => Err(13),
        }
    }

    /// Starts the move to the targets; returns its duration (s).
    fn start_move(&mut self) -> f64 {
        let now = Instant::now();
        let from = self.motion.at(now);
        let mut to = self.targets;
        if let Some(slot) = self.stuck_axis.and_then(|a| to.get_mut(a)) {
            *slot = self.stuck_axis.and_then(|a| from.get(a).copied()).unwrap_or(*slot);
        }
        let mut seconds: f64 = 0.0;
        for axis in 0..AXES {
            let t = (to[axis] - from[axis]).abs() / self.velocities[axis];
            if t.is_finite() {
                seconds = seconds.max(t);
            }
        }
        let duration =
            Duration::try_from_secs_f64(seconds * self.motion_time_scale).unwrap_or(Duration::ZERO);
        self.motion = Motion { from, to, started: now, duration };
        self.moves += 1;
        seconds
    }
}

/// Shared shape of `p`, `v` and `pos`: query or set all axes (`=a,..,g`)
/// or one (`(n)=a`). Returns the reply text after the name.
fn axis_command(
    cmd: &Assignment<'_>,
    values: &mut [f64; AXES],
    in_range: impl Fn(usize, f64) -> bool,
) -> Result<String, u16> {
    match cmd.axis {
        None => {
            if let Some(text) = cmd.value {
                let new = Values::parse(text).and_then(|v| v.axes()).ok_or(14u16)?;
                if new.iter().enumerate().any(|(i, &x)| !in_range(i, x)) {
                    return Err(24);
                }
                *values = new;
            }
            let mut s = String::from("=");
            for (i, v) in values.iter().enumerate() {
                if i > 0 {
                    s.push(',');
                }
                let _ = write!(s, "{v:.3}");
            }
            Ok(s)
        }
        Some(axis) => {
            let axis = usize::from(axis);
            let slot = values.get_mut(axis).ok_or(26u16)?;
            if let Some(text) = cmd.value {
                let v = Values::parse(text).ok_or(14u16)?;
                let &[x] = v.as_slice() else { return Err(14) };
                if !in_range(axis, x) {
                    return Err(24);
                }
                *slot = x;
            }
            Ok(format!("({axis})={:.3}", *slot))
        }
    }
}

fn reply(out: &mut Vec<u8>, line: &str) {
    out.extend_from_slice(line.as_bytes());
    out.extend_from_slice(b"\r\n");
}

// ---------------------------------------------------------------------------
// Running on a stream
// ---------------------------------------------------------------------------

fn lock(sim: &Mutex<SimulatedSdh>) -> MutexGuard<'_, SimulatedSdh> {
    // A panicking test thread must not hide the simulator's state.
    sim.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// Serves `stream` until `stop` is set or the peer goes away (end of file,
/// broken pipe). Replies are computed under the lock, delayed and written
/// without it, so tests can inspect and re-configure the firmware meanwhile.
pub fn serve<S: Read + Write>(
    sim: &Mutex<SimulatedSdh>,
    stream: &mut S,
    stop: &AtomicBool,
) -> io::Result<()> {
    let mut buf = [0u8; 256];
    let mut out = Vec::with_capacity(512);
    while !stop.load(Ordering::Acquire) {
        let n = match stream.read(&mut buf) {
            Ok(0) => return Ok(()),
            Ok(n) => n,
            Err(e) => match e.kind() {
                io::ErrorKind::TimedOut | io::ErrorKind::WouldBlock | io::ErrorKind::Interrupted => continue,
                io::ErrorKind::BrokenPipe | io::ErrorKind::UnexpectedEof => return Ok(()),
                _ => return Err(e),
            },
        };
        out.clear();
        let delay = {
            let mut sim = lock(sim);
            sim.feed(buf.get(..n).unwrap_or_default(), &mut out);
            sim.reply_delay
        };
        if out.is_empty() {
            continue;
        }
        if !delay.is_zero() {
            std::thread::sleep(delay);
        }
        stream.write_all(&out)?;
        stream.flush()?;
    }
    Ok(())
}

/// A simulator running on its own thread. Dropping it stops the thread.
#[derive(Debug)]
pub struct SimHandle {
    sim: Arc<Mutex<SimulatedSdh>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<io::Result<()>>>,
}

/// Runs `sim` on a new thread over `stream` (see [`serve`]).
pub fn spawn<S>(sim: SimulatedSdh, mut stream: S) -> SimHandle
where
    S: Read + Write + Send + 'static,
{
    let sim = Arc::new(Mutex::new(sim));
    let stop = Arc::new(AtomicBool::new(false));
    let thread = {
        let (sim, stop) = (Arc::clone(&sim), Arc::clone(&stop));
        std::thread::Builder::new().name("sdh-sim".into()).spawn(move || serve(&sim, &mut stream, &stop))
    };
    SimHandle {
        sim,
        stop,
        // Without a thread the hand just sees silence, which tests report.
        thread: thread.ok(),
    }
}

impl SimHandle {
    /// The firmware state, for inspection or to change fault knobs.
    pub fn lock(&self) -> MutexGuard<'_, SimulatedSdh> {
        lock(&self.sim)
    }

    /// Stops the thread and returns how `serve` ended.
    pub fn stop(mut self) -> io::Result<()> {
        self.shutdown()
    }

    fn shutdown(&mut self) -> io::Result<()> {
        self.stop.store(true, Ordering::Release);
        match self.thread.take().map(JoinHandle::join) {
            None => Ok(()),
            Some(Ok(result)) => result,
            Some(Err(_)) => Err(io::Error::other("simulator thread panicked")),
        }
    }
}

impl Drop for SimHandle {
    fn drop(&mut self) {
        let _ = self.shutdown();
    }
}

/// The firmware's end of a tty, watching for each release's first line
/// (`p=`, the open targets): it notes when one arrives (the latency
/// harness's "on the wire" time) and, for the HIL rig's vanishing hand,
/// can end the stream there (the firmware thread returns and closes it).
pub struct ReleaseWatch<S> {
    inner: S,
    seen: Option<Arc<Mutex<Vec<Instant>>>>,
    vanish_on_release: bool,
    gone: bool,
}

impl<S> ReleaseWatch<S> {
    pub fn new(inner: S) -> Self {
        ReleaseWatch { inner, seen: None, vanish_on_release: false, gone: false }
    }

    /// Pushes the arrival time of each read that carries a release line.
    pub fn recording(mut self, seen: Arc<Mutex<Vec<Instant>>>) -> Self {
        self.seen = Some(seen);
        self
    }

    /// Ends the stream (reads return 0) from the first release line on.
    pub fn vanishing(mut self, on_release: bool) -> Self {
        self.vanish_on_release = on_release;
        self
    }
}

impl<S: Read> Read for ReleaseWatch<S> {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        if self.gone {
            return Ok(0);
        }
        let n = self.inner.read(buf)?;
        if !buf.get(..n).unwrap_or_default().windows(2).any(|w| w == b"p=") {
            return Ok(n);
        }
        if let Some(seen) = &self.seen {
            let now = Instant::now();
            if let Ok(mut s) = seen.lock() {
                s.push(now);
            }
        }
        if self.vanish_on_release {
            self.gone = true;
            return Ok(0);
        }
        Ok(n)
    }
}

impl<S: Write> Write for ReleaseWatch<S> {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        self.inner.write(buf)
    }
    fn flush(&mut self) -> io::Result<()> {
        self.inner.flush()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_release_watch_notes_each_release_line_and_can_vanish_on_it() {
        let seen = Arc::new(Mutex::new(Vec::new()));
        let lines: &[u8] = b"ver\r\n";
        let mut w = ReleaseWatch::new(io::Cursor::new(lines.to_vec())).recording(seen.clone());
        let mut buf = [0u8; 64];
        assert_eq!(w.read(&mut buf).unwrap(), lines.len());
        assert!(seen.lock().unwrap().is_empty(), "no release line yet");
        let mut w =
            ReleaseWatch::new(io::Cursor::new(b"p=10,0,0,0,0,0,0\r\n".to_vec())).recording(seen.clone());
        assert_eq!(w.read(&mut buf).unwrap(), 18, "passed through");
        assert_eq!(seen.lock().unwrap().len(), 1);
        let mut w =
            ReleaseWatch::new(io::Cursor::new(b"p=10,0,0,0,0,0,0\r\nver\r\n".to_vec())).vanishing(true);
        assert_eq!(w.read(&mut buf[..4]).unwrap(), 0, "the stream ends on the release");
        assert_eq!(w.read(&mut buf).unwrap(), 0, "and stays ended");
    }

    fn run(sim: &mut SimulatedSdh, input: &str) -> String {
        let mut out = Vec::new();
        sim.feed(input.as_bytes(), &mut out);
        String::from_utf8(out).unwrap()
    }

    #[test]
    fn answers_like_the_firmware() {
        let mut s = SimulatedSdh::new();
        assert_eq!(run(&mut s, " \r\n"), "");
        assert_eq!(run(&mut s, "ver\r\n"), "VER=0.0.3.1\r\n");
        assert_eq!(run(&mut s, "con\r\n"), "CON=0\r\n");
        assert_eq!(run(&mut s, "numaxis\r\n"), "NUMAXIS=7\r\n");
        assert_eq!(
            run(&mut s, "p=0,10.5,-20,0,0,0,90\r\n"),
            "P=0.000,10.500,-20.000,0.000,0.000,0.000,90.000\r\n"
        );
        assert_eq!(run(&mut s, "p(3)=12\r\n"), "P(3)=12.000\r\n");
        assert_eq!(run(&mut s, "p(3)\r\n"), "P(3)=12.000\r\n");
        assert_eq!(
            run(&mut s, "v=50,50,50,50,50,50,50\r\n"),
            "V=50.000,50.000,50.000,50.000,50.000,50.000,50.000\r\n"
        );
        // From the grasp, axis 0 moves 60 deg at 50 deg/s: 1.2 s.
        assert_eq!(run(&mut s, "m\r\n"), "M=1.200\r\n");
        assert!(s.is_at(&[0.0, 10.5, -20.0, 12.0, 0.0, 0.0, 90.0], 1e-9));
        assert_eq!(run(&mut s, "pos(0)\r\n"), "POS(0)=0.000\r\n");
        assert_eq!(run(&mut s, "stop\r\n"), "STOP\r\n");
        assert_eq!((s.moves(), s.stops()), (1, 1));
    }

    #[test]
    fn refuses_bad_commands() {
        let mut s = SimulatedSdh::new();
        assert_eq!(run(&mut s, "jump\r\n"), "E13\r\n");
        assert_eq!(run(&mut s, "p=1,2\r\n"), "E14\r\n");
        assert_eq!(run(&mut s, "p=1,2,3,4,5,6,x\r\n"), "E14\r\n");
        assert_eq!(run(&mut s, "=5\r\n"), "E14\r\n");
        assert_eq!(run(&mut s, "m=3\r\n"), "E14\r\n");
        assert_eq!(run(&mut s, "pos=1\r\n"), "E14\r\n");
        assert_eq!(run(&mut s, "p=-1,0,0,0,0,0,0\r\n"), "E24\r\n");
        assert_eq!(run(&mut s, "v(2)=0\r\n"), "E24\r\n");
        assert_eq!(run(&mut s, "p(7)=0\r\n"), "E26\r\n");
        assert_eq!(run(&mut s, "p=\u{e9}\r\n"), "E14\r\n");
        let long = format!("{}\r\nver\r\n", "x".repeat(400));
        assert_eq!(run(&mut s, &long), "E32\r\nVER=0.0.3.1\r\n");
        assert_eq!(s.target_angles(), SimulatedSdh::GRASP_DEG);
    }

    #[test]
    fn faults_and_debug_lines() {
        let mut s = SimulatedSdh::new();
        s.fail_command("m", 17);
        s.silence_command("stop");
        s.reply_instead("ver", "VER=garbage");
        s.set_debug_lines(["@Enabling all axis"]);
        assert_eq!(run(&mut s, "m\r\n"), "@Enabling all axis\r\nE17\r\n");
        assert_eq!(run(&mut s, "stop\r\n"), "");
        assert_eq!(run(&mut s, "ver\r\n"), "@Enabling all axis\r\nVER=garbage\r\n");
        assert_eq!(s.moves() + s.stops(), 0);
        s.clear_faults();
        s.set_debug_lines(Vec::<String>::new());
        assert_eq!(run(&mut s, "stop\r\n"), "STOP\r\n");
        assert_eq!(s.count_received("stop"), 2);
    }

    #[test]
    fn timed_motion_and_stuck_axis() {
        let mut s = SimulatedSdh::new();
        s.set_motion_time_scale(1.0);
        s.set_stuck_axis(Some(2));
        run(&mut s, "p=0,0,0,0,0,0,0\r\nm\r\n");
        let a = s.actual_angles();
        assert!(a[0] > 50.0, "still near the start: {a:?}");
        assert_eq!(s.target_angles()[2], 0.0);
        run(&mut s, "stop\r\n");
        let frozen = s.actual_angles();
        std::thread::sleep(Duration::from_millis(5));
        assert_eq!(s.actual_angles(), frozen);
        assert_eq!(frozen[2], 40.0);
    }
}
