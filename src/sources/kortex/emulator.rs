//! A Kortex base emulator (the idea of `hand::firmware`, for the arm): TCP
//! and UDP on loopback, CreateSession / CloseSession / KeepAlive on TCP and
//! BaseCyclic.RefreshFeedback on UDP, serving the joint torques and angles
//! a function of time gives (the simulator's, in the rig), with fault
//! injection: dropped, delayed, duplicated, reordered, truncated and
//! garbage datagrams, stale feedbacks (the one before, again), fault banks
//! raised or the base feedback left out for a while, sessions that
//! expire. What the real arm answers where FACTS.md is silent (the error
//! code of refused credentials, silence to an unknown session) is this
//! emulator's choice, said where it is made.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream, UdpSocket};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use prost::Message;

use super::wire::{
    decode_frame, decode_payload, encode_frame, stream_bytes, ActuatorFeedback, BaseFeedback,
    CreateSessionInfo, Feedback, FrameType, HeaderFields, StreamDecoder, CLOSE_SESSION, CREATE_SESSION,
    KEEP_ALIVE, REFRESH_FEEDBACK,
};
use crate::domain::JOINTS;
use crate::rng::SplitMix64;

/// The emulator's answer to refused credentials (the real arm's code is
/// not known publicly).
pub const REFUSED_ERROR_CODE: u8 = 1;

/// Joint torques (N·m) and angles (deg) at `t` seconds since the start
/// (the first session's opening).
pub type Joints = Arc<dyn Fn(f64) -> ([f64; JOINTS], [f64; JOINTS]) + Send + Sync>;

/// Faults to inject; probabilities per reply.
#[derive(Clone, Debug, Default)]
pub struct Faults {
    pub drop: f64,
    pub duplicate: f64,
    /// Hold a reply back and send it after the next one.
    pub reorder: f64,
    /// Answer a request with the feedback served before (its frame id
    /// included), as an arm polled faster than its own cycle would.
    pub stale: f64,
    /// Send only the first half of the reply.
    pub truncate: f64,
    /// Send random bytes instead of the reply.
    pub garbage: f64,
    /// Every reply this late.
    pub delay: Duration,
    /// Seconds since the start during which actuator 4 reports fault bank A
    /// bit 0 and the base is in fault (`active_state` [`FAULT_STATE`]).
    pub fault_bank: Option<(f64, f64)>,
    /// Seconds since the start during which feedbacks come without their
    /// BaseFeedback (the arm's state unknown).
    pub no_base: Option<(f64, f64)>,
    /// Sessions end this long after they were opened (the TCP side closes).
    pub session_expiry: Option<Duration>,
    /// Every joint torque served with the other sign (an arm whose torque
    /// convention is not the one configured in `torque.sign`).
    pub reversed_torque: bool,
    /// No reply at all during these seconds since the start.
    pub silence: Option<(f64, f64)>,
}

/// The faults [`Faults::add`] knows.
const FAULT_KEYS: &str =
    "drop, duplicate, reorder, stale, truncate, garbage, delay-ms, fault-bank, no-base, silence, \
                          session-expiry, torque-sign";

/// Why a `--fault` spec is refused; each message quotes the spec.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum FaultSpecError {
    #[error("{spec:?}: expected KEY=VALUE")]
    NotKeyValue { spec: String },
    #[error("{spec:?}: {value:?} is not a non-negative number")]
    NotANumber { spec: String, value: String },
    #[error("{spec:?}: {value} is not in 0..=1")]
    NotAProbability { spec: String, value: f64 },
    #[error("{spec:?}: expected A..B (seconds)")]
    NotAWindow { spec: String },
    #[error("{spec:?}: the window ends before it begins")]
    EmptyWindow { spec: String },
    #[error("{spec:?}: {value:?} is neither \"reversed\" nor \"normal\"")]
    NotASign { spec: String, value: String },
    #[error("{spec:?}: unknown fault {key:?} ({FAULT_KEYS})")]
    Unknown { spec: String, key: String },
}

impl Faults {
    /// Adds one fault given as `key=value` (`handover sim kortex --fault`):
    /// drop, duplicate, reorder, stale, truncate, garbage (probabilities
    /// 0..=1), delay-ms, fault-bank, no-base and silence (`A..B`, seconds
    /// since the first login), session-expiry (seconds), torque-sign
    /// (`reversed` or `normal`).
    pub fn add(&mut self, spec: &str) -> Result<(), FaultSpecError> {
        let owned = || spec.to_string();
        let (key, value) =
            spec.split_once('=').ok_or_else(|| FaultSpecError::NotKeyValue { spec: owned() })?;
        let number = |v: &str| -> Result<f64, FaultSpecError> {
            v.trim()
                .parse::<f64>()
                .ok()
                .filter(|x| x.is_finite() && *x >= 0.0)
                .ok_or_else(|| FaultSpecError::NotANumber { spec: owned(), value: v.to_string() })
        };
        let probability = |v: &str| {
            number(v).and_then(|p| {
                if p <= 1.0 {
                    Ok(p)
                } else {
                    Err(FaultSpecError::NotAProbability { spec: owned(), value: p })
                }
            })
        };
        let window = |v: &str| -> Result<(f64, f64), FaultSpecError> {
            let (a, b) = v.split_once("..").ok_or_else(|| FaultSpecError::NotAWindow { spec: owned() })?;
            let (a, b) = (number(a)?, number(b)?);
            if b <= a {
                return Err(FaultSpecError::EmptyWindow { spec: owned() });
            }
            Ok((a, b))
        };
        match key.trim() {
            "drop" => self.drop = probability(value)?,
            "duplicate" => self.duplicate = probability(value)?,
            "reorder" => self.reorder = probability(value)?,
            "stale" => self.stale = probability(value)?,
            "truncate" => self.truncate = probability(value)?,
            "garbage" => self.garbage = probability(value)?,
            "delay-ms" => self.delay = Duration::from_secs_f64(number(value)? / 1e3),
            "fault-bank" => self.fault_bank = Some(window(value)?),
            "no-base" => self.no_base = Some(window(value)?),
            "silence" => self.silence = Some(window(value)?),
            "session-expiry" => self.session_expiry = Some(Duration::from_secs_f64(number(value)?)),
            "torque-sign" => {
                self.reversed_torque = match value.trim() {
                    "reversed" => true,
                    "normal" => false,
                    _ => return Err(FaultSpecError::NotASign { spec: owned(), value: value.to_string() }),
                }
            }
            other => return Err(FaultSpecError::Unknown { spec: owned(), key: other.to_string() }),
        }
        Ok(())
    }
}

/// `active_state` of an arm in fault, as the emulator reports it
/// (ARMSTATE_IN_FAULT in Kortex's Base.proto, from the public protos: not
/// in FACTS.md; the source's `fault_states` is configurable).
pub const FAULT_STATE: u32 = 4;
/// `active_state` of a servoing arm.
pub const SERVOING_STATE: u32 = 7;

/// What the emulator has served.
#[derive(Debug, Default)]
pub struct Served {
    pub sessions_opened: AtomicU64,
    pub sessions_refused: AtomicU64,
    pub feedbacks: AtomicU64,
    pub dropped: AtomicU64,
}

/// A running emulator; stops when dropped.
pub struct Emulator {
    pub tcp: SocketAddr,
    pub udp: SocketAddr,
    pub served: Arc<Served>,
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
}

struct Shared {
    username: String,
    password: String,
    faults: Faults,
    /// When the first session opened: time zero of the joints and of the
    /// fault windows, so that a controller's clock started at its login
    /// lines up with them.
    start: std::sync::OnceLock<Instant>,
    /// Open sessions: id and when they were opened.
    sessions: Mutex<Vec<(u16, Instant)>>,
    served: Arc<Served>,
}

impl Emulator {
    /// Binds TCP and UDP on 127.0.0.1 (ephemeral ports) and serves `joints`.
    pub fn spawn(
        username: &str,
        password: &str,
        faults: Faults,
        joints: Joints,
    ) -> std::io::Result<Emulator> {
        Self::spawn_with(username, password, faults, joints, || ())
    }

    /// As [`Emulator::spawn`], `on_feedback_thread` run first on the
    /// feedback (UDP) thread. The HIL rig sets that thread's scheduling
    /// there: the emulator stands for the arm's own computer, and beside a
    /// controller whose torque path runs at SCHED_FIFO on the same cores,
    /// a normal-priority emulator went unanswered for 25 ms at a time,
    /// which the real arm never is.
    pub fn spawn_with(
        username: &str,
        password: &str,
        faults: Faults,
        joints: Joints,
        on_feedback_thread: impl FnOnce() + Send + 'static,
    ) -> std::io::Result<Emulator> {
        let any = SocketAddr::from(([127, 0, 0, 1], 0));
        Self::start(any, any, username, password, faults, joints, on_feedback_thread)
    }

    /// As [`Emulator::spawn`], on the given addresses (`handover sim kortex`).
    pub fn spawn_on(
        tcp: SocketAddr,
        udp: SocketAddr,
        username: &str,
        password: &str,
        faults: Faults,
        joints: Joints,
    ) -> std::io::Result<Emulator> {
        Self::start(tcp, udp, username, password, faults, joints, || ())
    }

    fn start(
        tcp: SocketAddr,
        udp: SocketAddr,
        username: &str,
        password: &str,
        faults: Faults,
        joints: Joints,
        on_feedback_thread: impl FnOnce() + Send + 'static,
    ) -> std::io::Result<Emulator> {
        let listener = TcpListener::bind(tcp)?;
        listener.set_nonblocking(true)?;
        let udp = UdpSocket::bind(udp)?;
        udp.set_read_timeout(Some(Duration::from_millis(20)))?;
        let (tcp_addr, udp_addr) = (listener.local_addr()?, udp.local_addr()?);
        let served = Arc::new(Served::default());
        let shared = Arc::new(Shared {
            username: username.to_string(),
            password: password.to_string(),
            faults,
            start: std::sync::OnceLock::new(),
            sessions: Mutex::new(Vec::new()),
            served: served.clone(),
        });
        let stop = Arc::new(AtomicBool::new(false));
        let (s1, st1) = (shared.clone(), stop.clone());
        let tcp_thread = std::thread::Builder::new()
            .name("kortex-emu-tcp".into())
            .spawn(move || serve_tcp(&listener, &s1, &st1))?;
        let (s2, st2) = (shared, stop.clone());
        let udp_thread = std::thread::Builder::new().name("kortex-emu-udp".into()).spawn(move || {
            on_feedback_thread();
            serve_udp(&udp, &s2, &st2, &joints)
        })?;
        Ok(Emulator { tcp: tcp_addr, udp: udp_addr, served, stop, threads: vec![tcp_thread, udp_thread] })
    }
}

impl Drop for Emulator {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

fn session_alive(shared: &Shared, id: u16) -> bool {
    let Ok(sessions) = shared.sessions.lock() else { return false };
    sessions
        .iter()
        .any(|&(s, opened)| s == id && shared.faults.session_expiry.is_none_or(|e| opened.elapsed() < e))
}

fn serve_tcp(listener: &TcpListener, shared: &Shared, stop: &AtomicBool) {
    let mut next_session: u16 = 1;
    while !stop.load(Ordering::Relaxed) {
        match listener.accept() {
            Ok((stream, _)) => serve_connection(stream, shared, stop, &mut next_session),
            // 1 ms: the first login, and so time zero, comes within a
            // millisecond of the controller's connect (the rig's latency
            // figures count from the controller's start).
            Err(_) => std::thread::sleep(Duration::from_millis(1)),
        }
    }
}

/// One client at a time, until it closes, its session expires or stop.
fn serve_connection(mut stream: TcpStream, shared: &Shared, stop: &AtomicBool, next_session: &mut u16) {
    let _ = stream.set_read_timeout(Some(Duration::from_millis(20)));
    let _ = stream.set_nodelay(true);
    let mut decoder = StreamDecoder::default();
    let mut mine: Option<u16> = None;
    let mut buf = [0u8; 4096];
    while !stop.load(Ordering::Relaxed) {
        if let Some(id) = mine {
            if !session_alive(shared, id) {
                // Expired: the arm ends the connection.
                return;
            }
        }
        match stream.read(&mut buf) {
            Ok(0) => return,
            Ok(n) => decoder.push(&buf[..n]),
            Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => {
                continue
            }
            Err(_) => return,
        }
        loop {
            let bytes = match decoder.next_frame() {
                Ok(Some(b)) => b,
                Ok(None) => break,
                Err(_) => return,
            };
            let Ok((h, payload)) = decode_frame(&bytes) else { return };
            let mut reply =
                HeaderFields::new(FrameType::Response, h.function_uid, h.session_id, h.message_id);
            match h.function_uid {
                CREATE_SESSION => {
                    let ok = decode_payload::<CreateSessionInfo>("CreateSessionInfo", &payload)
                        .is_ok_and(|i| i.username == shared.username && i.password == shared.password);
                    if ok {
                        let id = *next_session;
                        *next_session = next_session.wrapping_add(1).max(1);
                        if let Ok(mut s) = shared.sessions.lock() {
                            s.push((id, Instant::now()));
                        }
                        shared.served.sessions_opened.fetch_add(1, Ordering::Relaxed);
                        shared.start.get_or_init(Instant::now);
                        mine = Some(id);
                        reply.session_id = id;
                    } else {
                        shared.served.sessions_refused.fetch_add(1, Ordering::Relaxed);
                        reply.error_code = REFUSED_ERROR_CODE;
                    }
                }
                KEEP_ALIVE => {}
                CLOSE_SESSION => {
                    if let Ok(mut s) = shared.sessions.lock() {
                        s.retain(|&(id, _)| id != h.session_id);
                    }
                    let _ = stream.write_all(&stream_bytes(&encode_frame(reply, Vec::new())));
                    return;
                }
                _ => reply.error_code = 2,
            }
            if stream.write_all(&stream_bytes(&encode_frame(reply, Vec::new()))).is_err() {
                return;
            }
        }
    }
}

fn serve_udp(udp: &UdpSocket, shared: &Shared, stop: &AtomicBool, joints: &Joints) {
    let f = &shared.faults;
    let mut r = SplitMix64::new(0x0C0DE);
    let mut held: Option<(Vec<u8>, SocketAddr)> = None;
    let mut frame_id: u32 = 0;
    let mut last: Option<Feedback> = None;
    let mut buf = [0u8; 2048];
    while !stop.load(Ordering::Relaxed) {
        let Ok((n, from)) = udp.recv_from(&mut buf) else { continue };
        let Ok((h, _)) = decode_frame(&buf[..n]) else { continue };
        // An unknown or expired session gets no answer (the emulator's choice).
        if h.function_uid != REFRESH_FEEDBACK || !session_alive(shared, h.session_id) {
            continue;
        }
        let t = shared.start.get().map_or(0.0, |s| s.elapsed().as_secs_f64());
        if f.silence.is_some_and(|(a, b)| (a..b).contains(&t)) {
            continue;
        }
        // The feedback served before, again (drawn only with the fault on,
        // so the other faults' draws stay as they were without it).
        let again = match last.take() {
            Some(old) if f.stale > 0.0 && r.uniform() < f.stale => Some(old),
            _ => None,
        };
        let feedback = again.unwrap_or_else(|| {
            let (torques, degrees) = joints(t);
            let faulted = f.fault_bank.is_some_and(|(a, b)| (a..b).contains(&t));
            let no_base = f.no_base.is_some_and(|(a, b)| (a..b).contains(&t));
            frame_id = frame_id.wrapping_add(1);
            Feedback {
                frame_id,
                base: (!no_base).then(|| BaseFeedback {
                    active_state: if faulted { FAULT_STATE } else { SERVOING_STATE },
                    ..Default::default()
                }),
                actuators: (0..JOINTS)
                    .map(|j| ActuatorFeedback {
                        position: degrees[j] as f32,
                        torque: if f.reversed_torque { -torques[j] } else { torques[j] } as f32,
                        fault_bank_a: u32::from(faulted && j == 3),
                        ..Default::default()
                    })
                    .collect(),
            }
        });
        let payload = feedback.encode_to_vec();
        last = Some(feedback);
        let reply = HeaderFields::new(FrameType::Response, REFRESH_FEEDBACK, h.session_id, h.message_id);
        let mut bytes = encode_frame(reply, payload);
        shared.served.feedbacks.fetch_add(1, Ordering::Relaxed);
        if r.uniform() < f.drop {
            shared.served.dropped.fetch_add(1, Ordering::Relaxed);
            continue;
        }
        if r.uniform() < f.truncate {
            bytes.truncate(bytes.len() / 2);
        }
        if r.uniform() < f.garbage {
            bytes = (0..bytes.len()).map(|_| r.next_u64() as u8).collect();
        }
        if !f.delay.is_zero() {
            std::thread::sleep(f.delay);
        }
        if r.uniform() < f.reorder && held.is_none() {
            held = Some((bytes, from));
            continue;
        }
        let _ = udp.send_to(&bytes, from);
        if r.uniform() < f.duplicate {
            let _ = udp.send_to(&bytes, from);
        }
        if let Some((late, to)) = held.take() {
            let _ = udp.send_to(&late, to);
        }
    }
}
