//! The arm read directly, without ROS: a Kortex session (`client`) polled
//! over UDP at up to 1 kHz, each BaseCyclic feedback turned into a torque
//! sample (7 torques in N·m, 7 joint angles deg -> rad, wrapped; stamped
//! with its arrival on the controller's clock) and reduced to the model's
//! rate by that stamp. An arm in fault (a configured `active_state`, or any
//! non-zero fault bank) gives a bad sample, which the intake refuses: the
//! hand holds. A lost session is reopened with backoff; each change of the
//! link's state is logged once, never per poll. `wire` is the format,
//! `emulator` a stand-in arm for tests and the rig.

pub mod client;
pub mod emulator;
pub mod wire;

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use client::{KortexError, Login, Session};
use wire::Feedback;

use crate::domain::{TorqueSample, JOINTS};
use crate::sources::stamps::{StampDecimator, StampDecision};
use crate::sources::{TorqueItem, TorqueSource};
use crate::time::{Clock, Timestamp};

/// The source's settings (`[sources.kortex]` resolved: the password read).
#[derive(Clone, Debug)]
pub struct KortexOptions {
    pub login: Login,
    /// Polls per second (40..=1000).
    pub rate_hz: f64,
    /// The model's sample period: feedbacks are reduced to it by arrival.
    pub model_period_ns: u64,
    /// `active_state` values that mean the arm is in fault.
    pub fault_states: Vec<u32>,
}

impl KortexOptions {
    /// From `[sources.kortex]`; the password from its file (relative to
    /// `base_dir`) or the environment. The error names the setting.
    pub fn from_config(c: &crate::config::Config, base_dir: &std::path::Path) -> Result<Self, String> {
        use std::net::ToSocketAddrs;
        let k = &c.sources.kortex;
        let addr = |port: u16| {
            (k.address.as_str(), port)
                .to_socket_addrs()
                .ok()
                .and_then(|mut a| a.next())
                .ok_or_else(|| format!("sources.kortex.address: {:?} does not resolve", k.address))
        };
        let password = if k.password_file.as_os_str().is_empty() {
            std::env::var(&k.password_env).map_err(|_| {
                format!(
                    "sources.kortex: no password (set sources.kortex.password_file, or the environment variable {})",
                    k.password_env
                )
            })?
        } else {
            let path = if k.password_file.is_absolute() {
                k.password_file.clone()
            } else {
                base_dir.join(&k.password_file)
            };
            let text = std::fs::read_to_string(&path)
                .map_err(|e| format!("sources.kortex.password_file: {}: {e}", path.display()))?;
            text.lines().next().unwrap_or_default().to_string()
        };
        let ms = Duration::from_millis;
        Ok(KortexOptions {
            login: Login {
                tcp: addr(k.tcp_port)?,
                udp: addr(k.udp_port)?,
                username: k.username.clone(),
                password,
                session_timeout: ms(k.session_timeout_ms),
                connect_timeout: ms(k.connect_timeout_ms),
                reply_timeout: ms(k.reply_timeout_ms),
            },
            rate_hz: k.rate_hz,
            model_period_ns: c.torque.period_ns(),
            fault_states: k.fault_states.clone(),
        })
    }
}

/// Why a feedback is not a torque sample.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Refused {
    /// The arm says it is in fault (its state or a fault bank).
    ArmFault(String),
    /// The feedback cannot be read as the 7-joint arm's.
    Malformed(String),
}

impl std::fmt::Display for Refused {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Refused::ArmFault(why) | Refused::Malformed(why) => f.write_str(why),
        }
    }
}

/// A feedback as a torque sample, or why it cannot be one.
pub fn feedback_sample(
    fb: &Feedback,
    time: Timestamp,
    fault_states: &[u32],
) -> Result<TorqueSample, Refused> {
    if fb.actuators.len() != JOINTS {
        return Err(Refused::Malformed(format!(
            "feedback {} has {} actuators, not {JOINTS}",
            fb.frame_id,
            fb.actuators.len()
        )));
    }
    let base = fb.base.clone().unwrap_or_default();
    if fault_states.contains(&base.active_state) {
        return Err(Refused::ArmFault(format!("the arm is in fault (active_state {})", base.active_state)));
    }
    if base.fault_bank_a != 0 || base.fault_bank_b != 0 {
        return Err(Refused::ArmFault(format!(
            "base fault banks A {:#x} B {:#x}",
            base.fault_bank_a, base.fault_bank_b
        )));
    }
    if let Some((j, a)) =
        fb.actuators.iter().enumerate().find(|(_, a)| a.fault_bank_a != 0 || a.fault_bank_b != 0)
    {
        return Err(Refused::ArmFault(format!(
            "actuator {} fault banks A {:#x} B {:#x}",
            j + 1,
            a.fault_bank_a,
            a.fault_bank_b
        )));
    }
    let torques_nm = std::array::from_fn(|j| f64::from(fb.actuators[j].torque));
    let positions_rad = std::array::from_fn(|j| wrap_pi(f64::from(fb.actuators[j].position).to_radians()));
    let tool_wrench = [
        base.tool_external_wrench_force_x,
        base.tool_external_wrench_force_y,
        base.tool_external_wrench_force_z,
        base.tool_external_wrench_torque_x,
        base.tool_external_wrench_torque_y,
        base.tool_external_wrench_torque_z,
    ]
    .map(f64::from);
    Ok(TorqueSample { time, torques_nm, positions_rad: Some(positions_rad), tool_wrench: Some(tool_wrench) })
}

/// An angle in (-pi, pi] (Kortex reports 0..360 degrees).
fn wrap_pi(a: f64) -> f64 {
    use std::f64::consts::PI;
    let w = (a + PI).rem_euclid(2.0 * PI) - PI;
    if w <= -PI {
        w + 2.0 * PI
    } else {
        w
    }
}

/// The link's state, logged on change.
#[derive(Clone, Debug, PartialEq)]
enum Link {
    Down(String),
    Up,
    /// Feedbacks stopped coming (or the arm is in fault), with why.
    Bad(String),
}

/// After this many polls without a feedback the source reports `Idle`, so
/// that silence shows as staleness downstream.
const MISSED_BEFORE_IDLE: u32 = 5;

/// `/joint_states` without ROS: the Kortex base's cyclic feedback.
pub struct KortexTorque {
    o: KortexOptions,
    clock: Arc<dyn Clock>,
    session: Option<Session>,
    link: Link,
    retry_at: Instant,
    backoff: Duration,
    /// When the current session opened.
    session_since: Option<Instant>,
    next_poll: Instant,
    decimator: StampDecimator,
    last_sent: Option<Timestamp>,
    missed: u32,
    /// When [`KortexTorque::connect`] opened the first session, on the
    /// source's clock.
    opened: Option<Timestamp>,
    /// Feedbacks received and polls made, for the loss figure.
    pub received: u64,
    pub polls: u64,
    /// Feedback frame ids skipped between two received feedbacks (the
    /// arm's count of what was not received); a frame id that does not
    /// advance (a repeat, or the arm restarted) counts nothing.
    pub frames_skipped: u64,
    last_frame_id: Option<u32>,
}

impl KortexTorque {
    /// A source that logs in on first use (see [`KortexTorque::connect`]
    /// to fail at start-up instead).
    pub fn new(o: KortexOptions, clock: Arc<dyn Clock>) -> Self {
        let decimator = StampDecimator::new(o.model_period_ns);
        KortexTorque {
            o,
            clock,
            session: None,
            link: Link::Down("not connected yet".into()),
            retry_at: Instant::now(),
            backoff: Duration::ZERO,
            session_since: None,
            next_poll: Instant::now(),
            decimator,
            last_sent: None,
            missed: 0,
            opened: None,
            frames_skipped: 0,
            last_frame_id: None,
            received: 0,
            polls: 0,
        }
    }

    /// Logs in now: a refused login (wrong password) is an error before the
    /// controller starts, with the reason.
    pub fn connect(o: KortexOptions, clock: Arc<dyn Clock>) -> Result<Self, KortexError> {
        let mut s = KortexTorque::new(o, clock);
        s.session = Some(Session::open(&s.o.login)?);
        s.session_since = Some(Instant::now());
        s.opened = Some(s.clock.now());
        s.set_link(Link::Up);
        Ok(s)
    }

    /// When `connect` opened the session (the emulator's time zero).
    pub fn opened_at(&self) -> Option<Timestamp> {
        self.opened
    }

    fn set_link(&mut self, link: Link) {
        if link != self.link {
            let addr = self.o.login.tcp;
            match &link {
                Link::Up => {
                    tracing::info!("Kortex {addr}: session open, polling feedback at {} Hz", self.o.rate_hz)
                }
                Link::Down(why) => tracing::error!("Kortex {addr}: {why}; holding, reconnecting"),
                Link::Bad(why) => tracing::error!("Kortex {addr}: {why}; holding"),
            }
            self.link = link;
        }
    }

    /// A session that lasted a second or more is reopened at once (one that
    /// expired is back within a poll or two); after that, and after a
    /// session that did not last, retries wait 100 ms doubling to 2 s, so a
    /// flapping link is never retried (or logged) at the poll rate.
    fn drop_session(&mut self, why: String) {
        if self.session_since.is_some_and(|t| t.elapsed() >= Duration::from_secs(1)) {
            self.backoff = Duration::ZERO;
        }
        self.session = None;
        self.session_since = None;
        self.set_link(Link::Down(why));
        self.retry_at = Instant::now() + self.backoff;
        self.backoff = (self.backoff * 2).clamp(Duration::from_millis(100), Duration::from_secs(2));
    }

    fn period(&self) -> Duration {
        Duration::from_secs_f64(1.0 / self.o.rate_hz.clamp(40.0, 1000.0))
    }

    /// Sleeps to the next poll's slot (skipping slots when late).
    fn pace(&mut self) {
        let now = Instant::now();
        if self.next_poll > now {
            std::thread::sleep(self.next_poll - now);
        }
        let period = self.period();
        self.next_poll += period;
        if self.next_poll + period < Instant::now() {
            self.next_poll = Instant::now() + period;
        }
    }
}

impl TorqueSource for KortexTorque {
    fn next(&mut self, stop: &AtomicBool) -> Option<TorqueItem> {
        loop {
            if stop.load(Ordering::Relaxed) {
                if let Some(s) = self.session.take() {
                    s.close();
                }
                return None;
            }
            if self.session.is_none() {
                if Instant::now() < self.retry_at {
                    std::thread::sleep(Duration::from_millis(5));
                    return Some(TorqueItem::Idle);
                }
                match Session::open(&self.o.login) {
                    Ok(s) => {
                        self.session = Some(s);
                        self.session_since = Some(Instant::now());
                        self.set_link(Link::Up);
                    }
                    Err(e) => {
                        self.drop_session(e.to_string());
                        return Some(TorqueItem::Idle);
                    }
                }
            }
            self.pace();
            let timeout = self.o.login.reply_timeout;
            let Some(session) = self.session.as_mut() else { continue };
            if let Err(e) = session.keep_alive_if_due() {
                self.drop_session(e.to_string());
                continue;
            }
            self.polls += 1;
            let fb = match session.refresh_feedback(timeout) {
                Ok(Some(fb)) => fb,
                Ok(None) => {
                    self.missed += 1;
                    if self.missed == MISSED_BEFORE_IDLE {
                        // An expired session stops answering on UDP first:
                        // ask on TCP now rather than at the next KeepAlive.
                        if let Err(e) = session.keep_alive() {
                            self.drop_session(e.to_string());
                            continue;
                        }
                        self.set_link(Link::Bad(format!("no feedback for {MISSED_BEFORE_IDLE} polls")));
                    }
                    if self.missed >= MISSED_BEFORE_IDLE {
                        return Some(TorqueItem::Idle);
                    }
                    continue;
                }
                Err(e) => {
                    self.drop_session(e.to_string());
                    continue;
                }
            };
            self.received += 1;
            self.missed = 0;
            if let Some(last) = self.last_frame_id {
                let ahead = fb.frame_id.wrapping_sub(last);
                // Less than half the id space ahead: skipped frames; else a
                // repeat or a restart.
                if (1..u32::MAX / 2).contains(&ahead) {
                    self.frames_skipped += u64::from(ahead - 1);
                }
            }
            self.last_frame_id = Some(fb.frame_id);
            let arrival = self.clock.now();
            let time = match self.decimator.offer(arrival.as_nanos()) {
                StampDecision::Skip => continue,
                StampDecision::Take => arrival,
                StampDecision::Backwards => self.last_sent.map_or(arrival, |l| l.min(arrival)),
            };
            self.last_sent = Some(time);
            let sample = match feedback_sample(&fb, time, &self.o.fault_states) {
                Ok(s) => {
                    self.set_link(Link::Up);
                    s
                }
                Err(Refused::ArmFault(why)) => {
                    self.set_link(Link::Bad(why));
                    // A fault, never a gap to wait out.
                    return Some(TorqueItem::ArmFault(time));
                }
                Err(Refused::Malformed(why)) => {
                    self.set_link(Link::Bad(why));
                    // Bad data: the intake refuses it (torque-invalid).
                    TorqueSample {
                        time,
                        torques_nm: [f64::NAN; JOINTS],
                        positions_rad: None,
                        tool_wrench: None,
                    }
                }
            };
            return Some(TorqueItem::Sample(sample));
        }
    }
}

#[cfg(test)]
mod tests;
