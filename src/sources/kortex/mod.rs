//! The arm read directly, without ROS: a Kortex session (`client`) polled
//! over UDP at up to 1 kHz, each BaseCyclic feedback turned into a torque
//! sample (7 torques in N·m, 7 joint angles deg -> rad, wrapped; stamped
//! with its arrival on the controller's clock) and reduced to the model's
//! rate by that stamp. An arm in fault (a configured `active_state`, or any
//! non-zero fault bank) is an `ArmFault`, reported at its first feedback; a
//! feedback that cannot be read (no base feedback: the arm's state unknown;
//! not 7 actuators) a bad sample, which the intake refuses: the hand holds.
//! A feedback whose frame id does not advance is never a sample. A lost
//! session is reopened with backoff; each change of the link's state is
//! logged once, never per poll. What to do when is `link`'s (no I/O, time
//! passed in); `wire` is the format, `emulator` a stand-in arm for tests
//! and the rig.

pub mod client;
pub mod emulator;
pub mod link;
pub mod wire;

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use client::{KortexError, Login, Session};
pub use link::Refused;
use link::{Counts, Deliver, Link, LinkState, Miss, Next};
use wire::Feedback;

use crate::domain::{TorqueSample, JOINTS};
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

/// Why `[sources.kortex]` cannot be used; each message names the setting.
#[derive(Debug, thiserror::Error)]
pub enum KortexConfigError {
    #[error("sources.kortex.address: {address:?} does not resolve")]
    Unresolved { address: String },
    #[error(
        "sources.kortex: no password (set sources.kortex.password_file, or the environment variable {env})"
    )]
    NoPassword { env: String },
    #[error("sources.kortex.password_file: {}: {source}", path.display())]
    PasswordFile {
        path: std::path::PathBuf,
        #[source]
        source: std::io::Error,
    },
}

impl KortexOptions {
    /// From `[sources.kortex]`; the password from its file (relative to
    /// `base_dir`) or the environment.
    pub fn from_config(
        c: &crate::config::Config,
        base_dir: &std::path::Path,
    ) -> Result<Self, KortexConfigError> {
        use std::net::ToSocketAddrs;
        let k = &c.sources.kortex;
        let addr = |port: u16| {
            (k.address.as_str(), port)
                .to_socket_addrs()
                .ok()
                .and_then(|mut a| a.next())
                .ok_or_else(|| KortexConfigError::Unresolved { address: k.address.clone() })
        };
        let password = if k.password_file.as_os_str().is_empty() {
            std::env::var(&k.password_env)
                .map_err(|_| KortexConfigError::NoPassword { env: k.password_env.clone() })?
        } else {
            let path = if k.password_file.is_absolute() {
                k.password_file.clone()
            } else {
                base_dir.join(&k.password_file)
            };
            let text = std::fs::read_to_string(&path)
                .map_err(|source| KortexConfigError::PasswordFile { path: path.clone(), source })?;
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
    if let Some(base) = &fb.base {
        if fault_states.contains(&base.active_state) {
            return Err(Refused::ArmFault(format!(
                "the arm is in fault (active_state {})",
                base.active_state
            )));
        }
        if base.fault_bank_a != 0 || base.fault_bank_b != 0 {
            return Err(Refused::ArmFault(format!(
                "base fault banks A {:#x} B {:#x}",
                base.fault_bank_a, base.fault_bank_b
            )));
        }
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
    // Without its BaseFeedback the arm's state and fault banks are unknown:
    // never taken for a healthy arm's (zeros).
    let Some(base) = &fb.base else {
        return Err(Refused::Malformed(format!(
            "feedback {} has no base feedback: the arm's state is unknown",
            fb.frame_id
        )));
    };
    let torques_nm = std::array::from_fn(|j| f64::from(fb.actuators[j].torque));
    let positions_rad =
        std::array::from_fn(|j| crate::arm::wrap_pi(f64::from(fb.actuators[j].position).to_radians()));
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

/// `/joint_states` without ROS: the Kortex base's cyclic feedback. The
/// decisions are [`link::Link`]'s; this feeds it the clock and the
/// session's answers and does what it says.
pub struct KortexTorque {
    o: KortexOptions,
    clock: Arc<dyn Clock>,
    session: Option<Session>,
    link: Link,
    /// When [`KortexTorque::connect`] opened the first session, on the
    /// source's clock.
    opened: Option<Timestamp>,
}

/// The longest wait between two `Idle`s while a retry is not yet due, so
/// that the thread beats.
const BACKOFF_BEAT: Duration = Duration::from_millis(5);

impl KortexTorque {
    /// A source that logs in on first use (see [`KortexTorque::connect`]
    /// to fail at start-up instead).
    pub fn new(o: KortexOptions, clock: Arc<dyn Clock>) -> Self {
        let link = Link::new(o.rate_hz, o.model_period_ns, clock.now());
        KortexTorque { o, clock, session: None, link, opened: None }
    }

    /// Logs in now: a refused login (wrong password) is an error before the
    /// controller starts, with the reason.
    pub fn connect(o: KortexOptions, clock: Arc<dyn Clock>) -> Result<Self, KortexError> {
        let mut s = KortexTorque::new(o, clock);
        s.session = Some(Session::open(&s.o.login)?);
        let now = s.clock.now();
        s.opened = Some(now);
        s.link.on_open_ok(now);
        s.log_change();
        Ok(s)
    }

    /// When `connect` opened the session (the emulator's time zero).
    pub fn opened_at(&self) -> Option<Timestamp> {
        self.opened
    }

    /// Polls, feedbacks, skipped frames, repeats and malformed feedbacks so far.
    pub fn counts(&self) -> Counts {
        self.link.counts()
    }

    /// Logs the link's change of state, if any (once, never per poll).
    fn log_change(&mut self) {
        let Some(state) = self.link.take_change() else { return };
        let addr = self.o.login.tcp;
        match &state {
            LinkState::Up => {
                tracing::info!("Kortex {addr}: session open, polling feedback at {} Hz", self.o.rate_hz)
            }
            LinkState::Down(why) => tracing::error!("Kortex {addr}: {why}; holding, reconnecting"),
            LinkState::Bad(why) => tracing::error!("Kortex {addr}: {why}; holding"),
        }
    }

    fn lose_session(&mut self, why: String) {
        self.session = None;
        self.link.on_session_lost(self.clock.now(), why);
        self.log_change();
    }

    /// What a poll without a new feedback means: `Some` to return.
    fn missed(&mut self, miss: Miss) -> Option<TorqueItem> {
        match miss {
            Miss::PollAgain => None,
            Miss::Idle => Some(TorqueItem::Idle),
            Miss::CheckSession => {
                // An expired session stops answering on UDP first: ask on
                // TCP now rather than at the next KeepAlive.
                let answered = self.session.as_mut().map(Session::keep_alive);
                match answered {
                    Some(Ok(())) => {
                        self.link.on_session_answers();
                        self.log_change();
                        Some(TorqueItem::Idle)
                    }
                    Some(Err(e)) => {
                        self.lose_session(e.to_string());
                        None
                    }
                    None => None,
                }
            }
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
            match self.link.next(self.clock.now()) {
                Next::Backoff(left) => {
                    self.clock.sleep(left.min(BACKOFF_BEAT));
                    return Some(TorqueItem::Idle);
                }
                Next::Open => {
                    match Session::open(&self.o.login) {
                        Ok(s) => {
                            self.session = Some(s);
                            self.link.on_open_ok(self.clock.now());
                            self.log_change();
                        }
                        Err(e) => {
                            self.link.on_open_err(self.clock.now(), e.to_string());
                            self.log_change();
                            return Some(TorqueItem::Idle);
                        }
                    }
                    continue;
                }
                Next::Poll(wait) => {
                    if !wait.is_zero() {
                        self.clock.sleep(wait);
                    }
                }
            }
            let timeout = self.o.login.reply_timeout;
            let Some(session) = self.session.as_mut() else {
                // The link thinks a session is open that is not: lose it.
                self.lose_session("no session".into());
                continue;
            };
            if let Err(e) = session.keep_alive_if_due() {
                self.lose_session(e.to_string());
                continue;
            }
            self.link.on_poll(self.clock.now());
            let fb = match session.refresh_feedback(timeout) {
                Ok(Some(fb)) => fb,
                Ok(None) => {
                    let miss = self.link.on_no_feedback();
                    match self.missed(miss) {
                        Some(item) => return Some(item),
                        None => continue,
                    }
                }
                Err(e) => {
                    self.lose_session(e.to_string());
                    continue;
                }
            };
            let arrival = self.clock.now();
            let read = feedback_sample(&fb, arrival, &self.o.fault_states);
            let deliver = self.link.on_feedback(arrival, fb.frame_id, read.as_ref().map(|_| ()));
            self.log_change();
            match (deliver, read) {
                (Deliver::Skip, _) => continue,
                (Deliver::Repeat(miss), _) => match self.missed(miss) {
                    Some(item) => return Some(item),
                    None => continue,
                },
                // A fault, never a gap to wait out.
                (Deliver::ArmFault(time), _) => return Some(TorqueItem::ArmFault(time)),
                (Deliver::Sample(time), Ok(sample)) => {
                    return Some(TorqueItem::Sample(TorqueSample { time, ..sample }))
                }
                // Bad data: the intake refuses it (torque-invalid).
                (Deliver::Malformed(time) | Deliver::Sample(time), _) => {
                    return Some(TorqueItem::Sample(TorqueSample {
                        time,
                        torques_nm: [f64::NAN; JOINTS],
                        positions_rad: None,
                        tool_wrench: None,
                    }))
                }
            }
        }
    }
}

#[cfg(test)]
mod tests;
