//! The Schunk SDH 3-finger hand: the only actuator the controller drives.
//!
//! Safety rule: any doubt means the hand holds. Every operation here either
//! confirms what the hand did or returns an error; a silent hand is a
//! [`HandError::Timeout`], never a hang, and no wire input can panic.
//!
//! * [`protocol`]: the SDH ASCII protocol (encoding, reply parsing, lines).
//! * [`transport`]: RS232 ([`SerialTransport`]) and CAN ([`CanTransport`]
//!   over [`SocketCanBus`] or, in tests, [`InMemoryCanBus`]).
//! * [`sdh`]: [`SdhHand`], the real hand over any [`Transport`].
//! * [`log`]: [`DryRunHand`], a dry run that only logs what it would send.
//! * [`firmware`]: [`SimulatedSdh`], an emulated SDH firmware for tests and
//!   hardware-in-the-loop rigs.
//!
//! Release is `p=<open angles>` then `m`: the SDH has no "open" command.
//! Hold is `stop`, which stops all axes but keeps the controllers on, so the
//! current grip stays.

pub mod dry_run;
pub mod firmware;
pub mod protocol;
pub mod sdh;
pub mod transport;

use std::time::Duration;

use crate::domain::HandCommand;

pub use dry_run::DryRunHand;
pub use firmware::{SimHandle, SimulatedSdh};
pub use protocol::AXES;
pub use sdh::{FirmwareVersion, SdhHand};
pub use transport::{
    BusError, CanBus, CanIds, CanTransport, InMemoryCanBus, SerialTransport, SocketCanBus, Transport,
    TransportError, SDH_BAUD,
};

/// The SDH over RS232.
pub type SerialSdh = SdhHand<SerialTransport>;
/// The SDH over SocketCAN.
pub type CanSdh = SdhHand<CanTransport<SocketCanBus>>;

/// Axis names in SDH order.
pub const AXIS_NAMES: [&str; AXES] = [
    "knuckle rotation",
    "finger 2 proximal",
    "finger 2 distal",
    "thumb proximal",
    "thumb distal",
    "finger 1 proximal",
    "finger 1 distal",
];

/// Lowest angle of each axis (deg), as SDHLibrary limits them.
pub const AXIS_MIN_DEG: [f64; AXES] = [0.0, -90.0, -90.0, -90.0, -90.0, -90.0, -90.0];
/// Highest angle of each axis (deg).
pub const AXIS_MAX_DEG: [f64; AXES] = [90.0; AXES];
/// The SDH's default velocity limit (deg/s).
pub const MAX_VELOCITY_DEG_S: f64 = 100.0;

/// What a confirmed release looked like.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ReleaseReport {
    /// Move time the hand announced in its `M=` reply (s).
    pub move_time_s: f64,
    /// From the `M=` reply until the fingers were seen at the open angles.
    pub settled_after: Duration,
    /// Actual angles read back at the end (deg).
    pub final_angles_deg: [f64; AXES],
    /// How many `pos` reads it took.
    pub polls: u32,
}

/// Everything that can go wrong talking to the hand. All of them mean:
/// the release is not confirmed, treat the hand as holding.
#[derive(Debug, thiserror::Error)]
pub enum HandError {
    #[error("hand did not answer `{command}` within {waited:?}")]
    Timeout { command: &'static str, waited: Duration },
    #[error("hand refused `{command}` with E{code} ({meaning})")]
    Device { command: &'static str, code: u16, meaning: &'static str },
    #[error("unexpected reply to `{command}`: {reply:?}")]
    UnexpectedReply { command: &'static str, reply: String },
    #[error("hand echoed {echoed} for axis {axis} of `{command}`, {sent} was sent")]
    EchoMismatch { command: &'static str, axis: usize, sent: f64, echoed: f64 },
    #[error("hand announced a {move_time_s} s move, more than the {limit:?} allowed")]
    MoveTooSlow { move_time_s: f64, limit: Duration },
    #[error(
        "axis {axis} ({}) at {actual_deg:.2} deg did not reach {target_deg:.2} ± {tolerance_deg} deg within {waited:?}",
        AXIS_NAMES.get(*axis).copied().unwrap_or("?")
    )]
    NotSettled { axis: usize, actual_deg: f64, target_deg: f64, tolerance_deg: f64, waited: Duration },
    #[error("SDH firmware {version} is too old: `m` needs 0.0.3.1 or later")]
    UnsupportedFirmware { version: String },
    #[error("hand runs controller type {controller}, not the pose controller (0)")]
    WrongController { controller: f64 },
    #[error("hand not connected")]
    NotConnected,
    #[error(transparent)]
    Options(#[from] OptionsError),
    #[error("cannot encode command: {0}")]
    Encode(#[from] protocol::EncodeError),
    #[error("hand I/O error: {0}")]
    Io(#[from] std::io::Error),
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error("link to the hand closed")]
    Closed,
}

impl HandError {
    /// Maps a link failure while running `command`, which started `waited`
    /// ago.
    pub fn from_transport(e: TransportError, command: &'static str, waited: Duration) -> Self {
        match e {
            TransportError::Timeout => HandError::Timeout { command, waited },
            TransportError::Closed | TransportError::Bus(BusError::Disconnected) => HandError::Closed,
            TransportError::Io(e) => HandError::Io(e),
            TransportError::Bus(e) => HandError::Bus(e),
        }
    }
}

/// Invalid [`HandOptions`].
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum OptionsError {
    #[error("open angle of axis {axis} ({name}) is not a number")]
    AngleNotFinite { axis: usize, name: &'static str },
    #[error("open angle of axis {axis} ({name}) is {value} deg, outside {min}..={max}")]
    AngleOutOfRange { axis: usize, name: &'static str, value: f64, min: f64, max: f64 },
    #[error("velocity of axis {axis} ({name}) is {value} deg/s, outside (0, {max}]")]
    VelocityOutOfRange { axis: usize, name: &'static str, value: f64, max: f64 },
    #[error("{name} is {value:?}, outside {min:?}..={max:?}")]
    DurationOutOfRange { name: &'static str, value: Duration, min: Duration, max: Duration },
    #[error("position tolerance {0} deg is outside (0, 10]")]
    Tolerance(f64),
}

/// How the SDH is driven.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HandOptions {
    /// Target angles of a release (deg, SDH axis order).
    pub open_angles_deg: [f64; AXES],
    /// Axis velocities (deg/s) set with `v=` at connect; `None` keeps the
    /// hand's own.
    pub velocity_deg_s: Option<[f64; AXES]>,
    /// Longest wait for the reply to one command.
    pub reply_timeout: Duration,
    /// Longest wait, after the `M=` reply, for the fingers to be read back
    /// at the open angles. A hand announcing a longer move is refused.
    pub move_timeout: Duration,
    /// How close (deg) each axis must get to its open angle.
    pub position_tolerance_deg: f64,
    /// Pause between `pos` reads while the fingers open.
    pub poll_interval: Duration,
    /// At connect, how long the link must stay quiet after the flushing
    /// space before `ver` is sent (late replies to an interrupted command).
    pub connect_quiet: Duration,
}

impl HandOptions {
    pub const DEFAULT_REPLY_TIMEOUT: Duration = Duration::from_millis(500);
    pub const DEFAULT_MOVE_TIMEOUT: Duration = Duration::from_secs(3);
    pub const DEFAULT_TOLERANCE_DEG: f64 = 2.0;
    pub const DEFAULT_POLL_INTERVAL: Duration = Duration::from_millis(20);
    pub const DEFAULT_CONNECT_QUIET: Duration = Duration::from_millis(100);

    /// Options with defaults around the given open angles (not yet
    /// validated: call [`validate`](Self::validate) or let the hand do it).
    pub fn new(open_angles_deg: [f64; AXES]) -> Self {
        HandOptions {
            open_angles_deg,
            velocity_deg_s: None,
            reply_timeout: Self::DEFAULT_REPLY_TIMEOUT,
            move_timeout: Self::DEFAULT_MOVE_TIMEOUT,
            position_tolerance_deg: Self::DEFAULT_TOLERANCE_DEG,
            poll_interval: Self::DEFAULT_POLL_INTERVAL,
            connect_quiet: Self::DEFAULT_CONNECT_QUIET,
        }
    }

    /// The options the `[hand]` section asks for.
    pub fn from_config(cfg: &crate::config::HandConfig) -> Self {
        let mut o = HandOptions::new(cfg.open_angles_deg);
        o.velocity_deg_s = Some([cfg.velocity_deg_s; AXES]);
        o.reply_timeout = Duration::from_millis(cfg.reply_timeout_ms);
        o.move_timeout = Duration::from_millis(cfg.move_timeout_ms);
        o
    }

    pub fn validate(&self) -> Result<(), OptionsError> {
        for axis in 0..AXES {
            let name = AXIS_NAMES[axis];
            let value = self.open_angles_deg[axis];
            let (min, max) = (AXIS_MIN_DEG[axis], AXIS_MAX_DEG[axis]);
            if !value.is_finite() {
                return Err(OptionsError::AngleNotFinite { axis, name });
            }
            if !(min..=max).contains(&value) {
                return Err(OptionsError::AngleOutOfRange { axis, name, value, min, max });
            }
        }
        if let Some(v) = &self.velocity_deg_s {
            for (axis, &value) in v.iter().enumerate() {
                // `!(a < x)` also catches NaN.
                if !(value > 0.0 && value <= MAX_VELOCITY_DEG_S) {
                    return Err(OptionsError::VelocityOutOfRange {
                        axis,
                        name: AXIS_NAMES[axis],
                        value,
                        max: MAX_VELOCITY_DEG_S,
                    });
                }
            }
        }
        let ms = Duration::from_millis;
        let limits = [
            ("reply_timeout", self.reply_timeout, ms(1), ms(10_000)),
            ("move_timeout", self.move_timeout, ms(1), ms(30_000)),
            ("poll_interval", self.poll_interval, ms(1), ms(1_000)),
            ("connect_quiet", self.connect_quiet, ms(1), ms(1_000)),
        ];
        for (name, value, min, max) in limits {
            if value < min || value > max {
                return Err(OptionsError::DurationOutOfRange { name, value, min, max });
            }
        }
        let tol = self.position_tolerance_deg;
        if !(tol > 0.0 && tol <= 10.0) {
            return Err(OptionsError::Tolerance(tol));
        }
        Ok(())
    }
}

/// A hand that can let go of the object or keep holding it.
pub trait Hand: Send {
    /// Opens the conversation and checks the hand is there and usable.
    fn connect(&mut self) -> Result<(), HandError>;
    /// Opens the fingers to the configured angles and confirms they got
    /// there. Blocks for the move (at most `reply_timeout`s plus
    /// `move_timeout`).
    fn release(&mut self) -> Result<ReleaseReport, HandError>;
    /// Stops all finger motion; the grip stays.
    fn hold(&mut self) -> Result<(), HandError>;
    /// Short name for logs (`sdh`, `log`).
    fn name(&self) -> &'static str;

    /// Carries out a fusion decision; `Some` report for a release.
    fn execute(&mut self, command: HandCommand) -> Result<Option<ReleaseReport>, HandError> {
        match command {
            HandCommand::Release => self.release().map(Some),
            HandCommand::Hold => self.hold().map(|()| None),
        }
    }
}

impl<H: Hand + ?Sized> Hand for Box<H> {
    fn connect(&mut self) -> Result<(), HandError> {
        (**self).connect()
    }

    fn release(&mut self) -> Result<ReleaseReport, HandError> {
        (**self).release()
    }

    fn hold(&mut self) -> Result<(), HandError> {
        (**self).hold()
    }

    fn name(&self) -> &'static str {
        (**self).name()
    }

    fn execute(&mut self, command: HandCommand) -> Result<Option<ReleaseReport>, HandError> {
        (**self).execute(command)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const OPEN: [f64; AXES] = [60.0, -30.0, 10.0, -30.0, 10.0, -30.0, 10.0];

    #[test]
    fn defaults_validate() {
        assert_eq!(HandOptions::new(OPEN).validate(), Ok(()));
    }

    #[test]
    fn angle_errors_name_the_axis() {
        let mut o = HandOptions::new(OPEN);
        o.open_angles_deg[0] = -1.0;
        let e = o.validate().unwrap_err();
        assert!(matches!(e, OptionsError::AngleOutOfRange { axis: 0, .. }));
        assert!(e.to_string().contains("knuckle rotation"), "{e}");
        o.open_angles_deg[0] = 90.0;
        o.open_angles_deg[3] = 90.5;
        let e = o.validate().unwrap_err();
        assert!(e.to_string().contains("axis 3 (thumb proximal)"), "{e}");
        o.open_angles_deg[3] = -90.0;
        assert_eq!(o.validate(), Ok(()));
        o.open_angles_deg[6] = f64::NAN;
        assert!(matches!(o.validate(), Err(OptionsError::AngleNotFinite { axis: 6, .. })));
    }

    #[test]
    fn velocity_timeouts_and_tolerance_are_checked() {
        let mut o = HandOptions::new(OPEN);
        o.velocity_deg_s = Some([50.0, 50.0, 0.0, 50.0, 50.0, 50.0, 50.0]);
        assert!(matches!(o.validate(), Err(OptionsError::VelocityOutOfRange { axis: 2, .. })));
        o.velocity_deg_s = Some([f64::NAN; AXES]);
        assert!(o.validate().is_err());
        o.velocity_deg_s = Some([100.0; AXES]);
        assert_eq!(o.validate(), Ok(()));
        o.reply_timeout = Duration::ZERO;
        assert!(matches!(o.validate(), Err(OptionsError::DurationOutOfRange { name: "reply_timeout", .. })));
        o.reply_timeout = Duration::from_millis(200);
        o.position_tolerance_deg = f64::NAN;
        assert!(matches!(o.validate(), Err(OptionsError::Tolerance(_))));
    }
}
