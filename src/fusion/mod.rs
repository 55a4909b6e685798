//! The fusion state machine: the only place that decides to let go.
//!
//! [`Fsm::step`] takes one event and the current time and may return a
//! command for the hand. It never reads a clock, does no I/O and does not
//! allocate, so the same events at the same times always give the same
//! decisions (replay and tests rely on it).
//!
//! The rule (fusion mode, the paper's method): release only when a fresh
//! torque verdict says pull, pull-up or hold with probability at least
//! `release_threshold`, a fresh vision verdict says grasped, the two were
//! taken within `sync_tolerance` of each other, and that held for at least
//! `confirm_windows` consecutive torque verdicts whose evidence adds up to
//! `release_evidence` (a sequential test: each verdict adds its class's
//! log-odds, so a confident pull releases in a few verdicts and a doubtful
//! one waits for more). With a model on the torque features
//! (`torque::features`) a verdict also needs its window to lie on the
//! current still baseline ([`Event::TorqueEvidence`]) and the receiver's
//! force to agree with its class (a hold: the receiver carrying a share of
//! the object's weight), not push, and be sustained rather than the falling
//! edge of a transient such as a bump; a verdict the CNN calls no action
//! whose force is a hold's adds a fixed, small evidence of its own (a carried
//! load the torques' shape does not show). No evidence after
//! the trial's end counts ([`Event::TrialEnds`]). Any doubt -- stale,
//! missing or malformed input, a model or bus error, torques the arm model
//! cannot explain -- is a fault, and a fault holds.

use crate::domain::{
    ActionClass, CameraFault, FusionMode, HandCommand, TorqueBaseline, TorqueVerdict, VisionVerdict,
};
use crate::time::Timestamp;
use std::time::Duration;

/// The FSM's settings, in nanoseconds.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FsmConfig {
    pub mode: FusionMode,
    pub release_threshold: f32,
    /// The fewest consecutive counting torque verdicts that may release ...
    pub confirm_windows: u32,
    /// ... and the log-odds (nats) they must add up to: each adds
    /// `ln(p / (1 - p))` of its class, at most [`MAX_VERDICT_NATS`]. 0 makes
    /// the count alone decide.
    pub release_evidence: f32,
    pub confirm_frames: u32,
    pub sync_tolerance_ns: u64,
    pub torque_stale_ns: u64,
    pub vision_stale_ns: u64,
    pub startup_timeout_ns: u64,
    pub fault_recovery_ns: u64,
    pub release_ack_timeout_ns: u64,
    /// Time one torque window spans (its start is `window_end` minus this).
    pub torque_window_ns: u64,
    /// Expected spacing of torque verdicts (stride x sample period); a
    /// larger gap between two verdicts breaks a run of confirmations.
    pub torque_hop_ns: u64,
    /// The torque verdicts rest on a baseline (`torque::features`): none
    /// counts until [`Event::TorqueEvidence`] says from when they may, and
    /// every rearm withdraws it until the new object's baseline is set.
    pub torque_baseline: bool,
    /// With the receiver's force on the verdict: a receiving class counts
    /// only if the force agrees (pull: away, hold: up, pull-up: either, by
    /// at least this, N) ...
    pub min_receiver_force_n: f32,
    /// ... and the receiver does not push toward the robot by more than this (N).
    pub push_veto_n: f32,
    /// ... and stands out of the baseline's force noise by this many of its
    /// standard deviations ([`TorqueBaseline::force_sd_n`]).
    pub force_noise_factor: f32,
    /// A hold's floor is this share of the object's weight
    /// ([`TorqueBaseline::object_weight_n`]) where that is known, in place
    /// of `min_receiver_force_n`: a receiver carrying a light object
    /// releases it, and a heavy object's force noise is no hold. 0: the
    /// absolute floor only.
    pub min_hold_share: f32,
    /// A receiving force counts only while it is at least this share of the
    /// receiver's recent peak force (a peak that decays by `e` every
    /// [`PEAK_DECAY_NS`]): a bump's falling edge is no pull. 0: off.
    pub sustain_share: f32,
    /// A carried load is evidence of a hold: a verdict the CNN reads as no
    /// action (or a hold below `release_threshold`) whose upward force
    /// passes a hold's check against the object's weight and the noise
    /// adds this many nats, so a light object carried for long enough is
    /// released though the CNN never names the hold. 0: off.
    pub carried_load_nats: f32,
}

/// The most one verdict adds to a run's evidence: `ln(99)`, a probability
/// of 0.99. A model's 0.9999 is no surer in fact than its 0.99, and one
/// overconfident window must not carry a release alone.
pub const MAX_VERDICT_NATS: f32 = 4.59512;

/// The receiver's peak force decays by a factor `e` over this (0.5 s): a
/// bump (50-150 ms) is still remembered on its falling edge, and a hold
/// that follows it a second later is judged on its own.
pub const PEAK_DECAY_NS: u64 = 500_000_000;

// `FsmConfig::new` (from a configuration) lives in config/: the FSM does not
// depend on the configuration's types (tests/layers.rs).

/// Why the FSM is in fault.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum FaultReason {
    /// No input delivered fresh data within the start-up timeout.
    NoData,
    /// The newest torque verdict is older than `torque_stale`.
    TorqueStale,
    /// The newest vision verdict is older than `vision_stale`.
    VisionStale,
    /// A torque sample was NaN, infinite or beyond the sensor's range.
    TorqueInvalid,
    /// Torque samples arrived with a gap or with time going backwards.
    TorqueTimeline,
    /// The torque model failed or returned malformed probabilities.
    ModelError,
    /// A verdict's time was in the future or went backwards.
    VerdictTimeline,
    /// The camera or vision stage reported an error.
    VisionError,
    /// The hand answered a command with an error.
    HandError,
    /// The hand did not confirm a release in time.
    HandTimeout,
    /// A runtime thread stopped sending heartbeats.
    ThreadStalled,
    /// The torque values stopped changing: a driver repeating its last
    /// sample (real sensors' noise never repeats all seven joints).
    TorqueFrozen,
    /// The camera keeps sending the same image.
    CameraFrozen,
    /// The still arm's torques do not fit the arm model: a wrong sign, a
    /// joint order, an offset or a load it cannot explain. Latches until
    /// the next object is presented (a new baseline, a new check).
    TorqueCalibration,
    /// The depth image holds (almost) no readings.
    DepthInvalid,
    /// A camera frame's stamp and its arrival (by the controller's clock,
    /// which also stamps torques) differ by more than `sync_tolerance`: the
    /// clocks have drifted apart, so no pairing can be trusted.
    ClockSkew,
    /// The arm itself reports a fault (a Kortex feedback's arm state or
    /// actuator fault banks).
    ArmFault,
}

impl FaultReason {
    pub fn name(self) -> &'static str {
        match self {
            FaultReason::NoData => "no-data",
            FaultReason::TorqueStale => "torque-stale",
            FaultReason::VisionStale => "vision-stale",
            FaultReason::TorqueInvalid => "torque-invalid",
            FaultReason::TorqueTimeline => "torque-timeline",
            FaultReason::ModelError => "model-error",
            FaultReason::VerdictTimeline => "verdict-timeline",
            FaultReason::VisionError => "vision-error",
            FaultReason::HandError => "hand-error",
            FaultReason::HandTimeout => "hand-timeout",
            FaultReason::ThreadStalled => "thread-stalled",
            FaultReason::TorqueFrozen => "torque-frozen",
            FaultReason::CameraFrozen => "camera-frozen",
            FaultReason::TorqueCalibration => "torque-calibration",
            FaultReason::DepthInvalid => "depth-invalid",
            FaultReason::ClockSkew => "clock-skew",
            FaultReason::ArmFault => "arm-fault",
        }
    }

    /// Hand faults latch: the object's state is unknown until the next
    /// trial is set up, so fresh sensor data alone does not clear them.
    pub fn latches(self) -> bool {
        matches!(self, FaultReason::HandError | FaultReason::HandTimeout | FaultReason::TorqueCalibration)
    }
}

impl std::fmt::Display for FaultReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// What the FSM is told.
// Events are copied through channels at 40 Hz; boxing the large vision
// verdict would allocate on every frame.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Event {
    Torque(TorqueVerdict),
    Vision(VisionVerdict),
    /// Nothing arrived; time passed (checks staleness and timeouts).
    Tick,
    /// An upstream stage found bad input or failed.
    Fault(FaultReason),
    /// The hand finished the release (`true`) or failed it (`false`).
    ReleaseDone {
        ok: bool,
    },
    /// A hold command failed at the hand.
    HoldFailed,
    /// A new object is presented for a new trial.
    Rearm,
    /// The trial presented at the last rearm ends at this time: evidence
    /// taken after it never counts (the receiver has gone; the object is
    /// being changed). Lasts until the next rearm.
    TrialEnds(Timestamp),
    /// The torque features' baseline: verdicts on windows starting at or
    /// after its time may count, with forces that stand out of its noise
    /// (`Some`), or none may (`None`: settling, the arm moving, no pose).
    TorqueEvidence(Option<TorqueBaseline>),
}

/// The FSM's states.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum State {
    /// Holding; not every input has delivered fresh data yet.
    Waiting,
    /// Holding the object out, no contact seen.
    Presenting,
    /// Holding; the receiver touches the object (confirmations may run).
    Contact,
    /// The release command is out; waiting for the hand.
    Releasing,
    /// The hand has opened. Stays until the next trial.
    Released,
    /// Holding because of a fault.
    Fault,
}

impl State {
    pub fn name(self) -> &'static str {
        match self {
            State::Waiting => "waiting",
            State::Presenting => "presenting",
            State::Contact => "contact",
            State::Releasing => "releasing",
            State::Released => "released",
            State::Fault => "fault",
        }
    }
}

impl std::fmt::Display for State {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Why a transition happened.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Cause {
    InputsFresh,
    ContactSeen,
    ContactLost,
    ReleaseConfirmed,
    HandOpened,
    Fault(FaultReason),
    Recovered,
    Rearmed,
    /// A still baseline is set: torque verdicts count again.
    TorqueBaselineSet,
    /// No torque evidence until a new still baseline.
    TorqueBaselineLost,
}

impl std::fmt::Display for Cause {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Cause::InputsFresh => f.write_str("inputs-fresh"),
            Cause::ContactSeen => f.write_str("contact-seen"),
            Cause::ContactLost => f.write_str("contact-lost"),
            Cause::ReleaseConfirmed => f.write_str("release-confirmed"),
            Cause::HandOpened => f.write_str("hand-opened"),
            Cause::Fault(r) => write!(f, "fault:{r}"),
            Cause::Recovered => f.write_str("recovered"),
            Cause::Rearmed => f.write_str("rearmed"),
            Cause::TorqueBaselineSet => f.write_str("torque-baseline-set"),
            Cause::TorqueBaselineLost => f.write_str("torque-baseline-lost"),
        }
    }
}

/// One state change, for the decision log.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Transition {
    pub at: Timestamp,
    pub from: State,
    pub to: State,
    pub cause: Cause,
}

/// The fusion FSM. See the module docs for the rule.
#[derive(Clone, Debug)]
pub struct Fsm {
    cfg: FsmConfig,
    state: State,
    entered: Timestamp,
    last_now: Timestamp,
    torque: Option<TorqueVerdict>,
    vision: Option<VisionVerdict>,
    confirmations: u32,
    /// The current run's summed log-odds (nats).
    evidence: f32,
    /// The receiver's recent peak force (N, decaying) and the verdict time
    /// it was last updated at.
    peak_force: Option<(f32, Timestamp)>,
    fault: Option<FaultReason>,
    fault_at: Timestamp,
    latched: bool,
    healthy_since: Option<Timestamp>,
    /// Evidence older than this (the last rearm) never counts toward a
    /// release: it shows the previous trial, or the object being placed.
    armed_at: Timestamp,
    /// With `torque_baseline`: verdicts on windows starting before this
    /// never count; `None`: none counts.
    torque_baseline: Option<TorqueBaseline>,
    /// Evidence after this (the trial's end) never counts.
    armed_until: Option<Timestamp>,
    transition: Option<Transition>,
}

impl Fsm {
    /// A new FSM holding the object, waiting for data, at time `now`.
    pub fn new(cfg: FsmConfig, now: Timestamp) -> Self {
        Fsm {
            cfg,
            state: State::Waiting,
            entered: now,
            last_now: now,
            torque: None,
            vision: None,
            confirmations: 0,
            evidence: 0.0,
            peak_force: None,
            fault: None,
            fault_at: now,
            latched: false,
            healthy_since: None,
            armed_at: now,
            torque_baseline: if cfg.torque_baseline {
                None
            } else {
                Some(TorqueBaseline { since: Timestamp::ZERO, force_sd_n: [0.0; 2], object_weight_n: 0.0 })
            },
            armed_until: None,
            transition: None,
        }
    }

    pub fn state(&self) -> State {
        self.state
    }

    pub fn config(&self) -> &FsmConfig {
        &self.cfg
    }

    /// The active fault, if in [`State::Fault`].
    pub fn fault(&self) -> Option<FaultReason> {
        self.fault
    }

    /// Consecutive confirming verdicts so far.
    pub fn confirmations(&self) -> u32 {
        self.confirmations
    }

    /// The log-odds (nats) the current run of confirming verdicts adds up to.
    pub fn evidence(&self) -> f32 {
        self.evidence
    }

    /// The state change made by the last `step`, if any.
    pub fn transition(&self) -> Option<Transition> {
        self.transition
    }

    pub fn last_torque(&self) -> Option<&TorqueVerdict> {
        self.torque.as_ref()
    }

    pub fn last_vision(&self) -> Option<&VisionVerdict> {
        self.vision.as_ref()
    }

    /// Feeds one event at time `now` (which must not go backwards; an
    /// earlier `now` is treated as equal to the last one seen).
    pub fn step(&mut self, event: Event, now: Timestamp) -> Option<HandCommand> {
        self.transition = None;
        let now = now.max(self.last_now);
        self.last_now = now;
        match event {
            Event::Torque(v) => self.on_torque(v, now),
            Event::Vision(v) => self.on_vision(v, now),
            Event::Tick => self.on_tick(now),
            Event::Fault(reason) => self.on_fault(reason, now),
            Event::ReleaseDone { ok } => self.on_release_done(ok, now),
            Event::HoldFailed => self.on_fault(FaultReason::HandError, now),
            Event::Rearm => self.on_rearm(now),
            Event::TorqueEvidence(from) => self.on_torque_evidence(from, now),
            Event::TrialEnds(end) => {
                self.armed_until = Some(end);
                None
            }
        }
    }

    fn on_torque_evidence(&mut self, from: Option<TorqueBaseline>, now: Timestamp) -> Option<HandCommand> {
        if !self.cfg.torque_baseline || from == self.torque_baseline {
            return None;
        }
        let was = self.torque_baseline.is_some();
        self.torque_baseline = from;
        // Forces before the new baseline were measured against another.
        self.peak_force = None;
        if from.is_none() {
            self.reset_run();
        }
        if was != from.is_some() {
            // Not a state change: the decision log still says why torque
            // evidence stopped or started counting.
            let cause = if from.is_some() { Cause::TorqueBaselineSet } else { Cause::TorqueBaselineLost };
            self.transition = Some(Transition { at: now, from: self.state, to: self.state, cause });
        }
        None
    }

    fn on_torque(&mut self, v: TorqueVerdict, now: Timestamp) -> Option<HandCommand> {
        let goes_back = self.torque.is_some_and(|p| v.window_end <= p.window_end);
        if v.window_end > now || goes_back {
            return self.on_fault(FaultReason::VerdictTimeline, now);
        }
        if !v.is_well_formed() {
            return self.on_fault(FaultReason::ModelError, now);
        }
        // A verdict missing in between (dropped, or a skipped window) means
        // the run of confirmations is no longer consecutive.
        let contiguous = self.torque.is_some_and(|p| {
            v.window_end.saturating_since(p.window_end) <= ns(self.cfg.torque_hop_ns * 3 / 2)
        });
        self.torque = Some(v);
        if !contiguous {
            self.reset_run();
        }
        // The peak is the one before this verdict: a falling edge is judged
        // against what came before it.
        let peak = self.decayed_peak(v.window_end);
        let force = v.receiver_force_n.map(|[away, up]| away.hypot(up)).filter(|f| f.is_finite());
        if let Some(f) = force {
            self.peak_force = Some((peak.max(f), v.window_end));
        }
        if self.cfg.mode.uses_torque() && self.holds_for_release() {
            // A raw-torque model's verdicts carry no force: judged by class
            // alone, as `force_agrees` judges them.
            let sustained = self.cfg.sustain_share <= 0.0
                || v.receiver_force_n.is_none()
                || force.is_some_and(|f| f >= self.cfg.sustain_share * peak);
            match self.torque_evidence(&v, now).filter(|_| sustained) {
                Some(nats) => {
                    self.confirmations += 1;
                    self.evidence += nats;
                }
                None => self.reset_run(),
            }
            if self.confirmations >= self.cfg.confirm_windows && self.evidence >= self.cfg.release_evidence {
                return self.release(now);
            }
        }
        self.on_tick(now)
    }

    fn on_vision(&mut self, v: VisionVerdict, now: Timestamp) -> Option<HandCommand> {
        let goes_back = self.vision.is_some_and(|p| v.frame_time <= p.frame_time);
        if v.frame_time > now || goes_back {
            return self.on_fault(FaultReason::VerdictTimeline, now);
        }
        // A faulty camera's frame is no evidence: it is not kept as the
        // newest verdict, so recovery waits for good frames after it.
        if self.cfg.mode.uses_vision() {
            match v.camera_fault {
                Some(CameraFault::Frozen) => return self.on_fault(FaultReason::CameraFrozen, now),
                Some(CameraFault::DepthInvalid) => return self.on_fault(FaultReason::DepthInvalid, now),
                None => {}
            }
            if v.received.abs_diff(v.frame_time) > ns(self.cfg.sync_tolerance_ns) {
                return self.on_fault(FaultReason::ClockSkew, now);
            }
        }
        self.vision = Some(v);
        if self.cfg.mode == FusionMode::VisionOnly && self.holds_for_release() {
            let in_trial = self.armed_until.is_none_or(|end| v.frame_time <= end);
            if v.grasped && v.frame_time > self.armed_at && in_trial && self.fresh_vision(now).is_some() {
                self.confirmations += 1;
            } else {
                self.reset_run();
            }
            if self.confirmations >= self.cfg.confirm_frames {
                return self.release(now);
            }
        }
        self.on_tick(now)
    }

    /// Ends the current run of confirming torque verdicts (or frames).
    fn reset_run(&mut self) {
        self.confirmations = 0;
        self.evidence = 0.0;
    }

    /// The receiver's recent peak force as of `at` (0 when none is known).
    fn decayed_peak(&self, at: Timestamp) -> f32 {
        self.peak_force.map_or(0.0, |(peak, since)| {
            let dt = at.saturating_since(since).as_nanos() as f64 / PEAK_DECAY_NS as f64;
            peak * (-dt).exp() as f32
        })
    }

    /// States in which release evidence accumulates.
    fn holds_for_release(&self) -> bool {
        matches!(self.state, State::Presenting | State::Contact)
    }

    /// What a (fresh, well-formed) torque verdict adds to the release
    /// evidence (nats), if it counts at all: by its class (a receiving one,
    /// the force agreeing), or by the load the receiver carries.
    fn torque_evidence(&self, v: &TorqueVerdict, now: Timestamp) -> Option<f32> {
        let by_class = (v.class.is_receiving()
            && v.probability(v.class) >= self.cfg.release_threshold
            && self.force_agrees(v.class, v))
        .then(|| verdict_nats(v.probability(v.class)));
        // The CNN names no action that is not a hold (a push, bump or
        // pull it would have named), and the force is a hold's.
        let by_load = (self.cfg.carried_load_nats > 0.0
            && matches!(v.class, ActionClass::Hold | ActionClass::NoAction)
            && self.torque_baseline.is_some_and(|b| b.known_weight_n().is_some())
            && self.force_agrees(ActionClass::Hold, v))
        .then_some(self.cfg.carried_load_nats);
        let nats = match (by_class, by_load) {
            (Some(a), Some(b)) => a.max(b),
            (a, b) => a.or(b)?,
        };
        let fresh = now.saturating_since(v.window_end) <= ns(self.cfg.torque_stale_ns);
        // The whole window must come after the last rearm (or the FSM's
        // start), and after the first sample of the features' baseline.
        let window_start =
            Timestamp::from_nanos(v.window_end.as_nanos().saturating_sub(self.cfg.torque_window_ns));
        let after_rearm = v.window_end >= self.armed_at.saturating_add(ns(self.cfg.torque_window_ns));
        let on_baseline = self.torque_baseline.is_some_and(|b| window_start >= b.since);
        let in_trial = self.armed_until.is_none_or(|end| v.window_end <= end);
        if !fresh || !after_rearm || !on_baseline || !in_trial {
            return None;
        }
        let counts = match self.cfg.mode {
            FusionMode::TorqueOnly => true,
            FusionMode::Fusion => match self.fresh_vision(now) {
                Some(vis) => {
                    vis.grasped
                        && vis.frame_time > self.armed_at
                        && self.armed_until.is_none_or(|end| vis.frame_time <= end)
                        && v.window_end.abs_diff(vis.frame_time) <= ns(self.cfg.sync_tolerance_ns)
                }
                None => false,
            },
            FusionMode::VisionOnly => false,
        };
        counts.then_some(nats)
    }

    /// The physical check of a receiving class: the verdict's receiver
    /// force points the way `class` says, stands out of the still arm's
    /// noise, and is no push. A verdict on the torque features always
    /// carries the force: one without it is missing data and never agrees.
    /// (Only a raw-torque model's verdicts, `torque_baseline` off, are
    /// judged by class alone.)
    fn force_agrees(&self, class: ActionClass, v: &TorqueVerdict) -> bool {
        let Some([away, up]) = v.receiver_force_n else { return !self.cfg.torque_baseline };
        if !(away.is_finite() && up.is_finite()) || away < -self.cfg.push_veto_n {
            return false;
        }
        let Some(baseline) = self.torque_baseline else { return false };
        // At least the configured force, and out of the still arm's noise
        // along that axis (a heavy object far out scatters more). A noise
        // that is not finite is unknown and nothing stands out of it, whatever
        // the factor: 0 x inf is NaN, which `max` would drop.
        let floor = self.cfg.min_receiver_force_n;
        let stands_out = |force: f32, sd: f32, floor: f32| {
            sd.is_finite() && force >= floor && force >= self.cfg.force_noise_factor * sd
        };
        // A hold carries load: its bar is a share of the object's weight
        // where that is known, so that a light object carried is released
        // and a heavy one's noise is no hold; the absolute floor otherwise.
        let hold_floor = match baseline.known_weight_n() {
            Some(weight) if self.cfg.min_hold_share > 0.0 => self.cfg.min_hold_share * weight,
            _ => floor,
        };
        let [sd_away, sd_up] = baseline.force_sd_n;
        match class {
            ActionClass::Pull => stands_out(away, sd_away, floor),
            ActionClass::Hold => stands_out(up, sd_up, hold_floor),
            ActionClass::PullUp => stands_out(away, sd_away, floor) || stands_out(up, sd_up, floor),
            _ => false,
        }
    }

    fn fresh_torque(&self, now: Timestamp) -> Option<&TorqueVerdict> {
        self.torque.as_ref().filter(|v| now.saturating_since(v.window_end) <= ns(self.cfg.torque_stale_ns))
    }

    fn fresh_vision(&self, now: Timestamp) -> Option<&VisionVerdict> {
        self.vision.as_ref().filter(|v| now.saturating_since(v.frame_time) <= ns(self.cfg.vision_stale_ns))
    }

    /// The first required input that is not fresh, as a fault reason.
    fn staleness(&self, now: Timestamp) -> Option<FaultReason> {
        if self.cfg.mode.uses_torque() && self.fresh_torque(now).is_none() {
            return Some(FaultReason::TorqueStale);
        }
        if self.cfg.mode.uses_vision() && self.fresh_vision(now).is_none() {
            return Some(FaultReason::VisionStale);
        }
        None
    }

    /// Every input in use has delivered data taken after the fault began.
    fn inputs_newer_than_fault(&self) -> bool {
        let torque =
            !self.cfg.mode.uses_torque() || self.torque.is_some_and(|v| v.window_end > self.fault_at);
        let vision =
            !self.cfg.mode.uses_vision() || self.vision.is_some_and(|v| v.frame_time > self.fault_at);
        torque && vision
    }

    /// Whether the receiver touches the object, by the inputs in use.
    fn contact(&self, now: Timestamp) -> bool {
        let torque = self.cfg.mode.uses_torque()
            && self.fresh_torque(now).is_some_and(|v| v.class != ActionClass::NoAction);
        let vision = self.cfg.mode.uses_vision() && self.fresh_vision(now).is_some_and(|v| v.grasped);
        torque || vision
    }

    fn on_tick(&mut self, now: Timestamp) -> Option<HandCommand> {
        match self.state {
            State::Waiting => {
                if self.staleness(now).is_none() {
                    self.go(State::Presenting, Cause::InputsFresh, now);
                } else if now.saturating_since(self.entered) > ns(self.cfg.startup_timeout_ns) {
                    return self.on_fault(FaultReason::NoData, now);
                }
                None
            }
            State::Presenting | State::Contact => {
                if let Some(reason) = self.staleness(now) {
                    return self.on_fault(reason, now);
                }
                let contact = self.contact(now);
                if self.state == State::Presenting && contact {
                    self.go(State::Contact, Cause::ContactSeen, now);
                } else if self.state == State::Contact && !contact && self.confirmations == 0 {
                    self.go(State::Presenting, Cause::ContactLost, now);
                }
                None
            }
            State::Releasing => {
                if now.saturating_since(self.entered) > ns(self.cfg.release_ack_timeout_ns) {
                    return self.on_fault(FaultReason::HandTimeout, now);
                }
                None
            }
            State::Released => None,
            State::Fault => {
                if self.latched || self.staleness(now).is_some() || !self.inputs_newer_than_fault() {
                    self.healthy_since = None;
                    return None;
                }
                let since = *self.healthy_since.get_or_insert(now);
                if now.saturating_since(since) >= ns(self.cfg.fault_recovery_ns) {
                    self.fault = None;
                    self.healthy_since = None;
                    self.reset_run();
                    self.go(State::Presenting, Cause::Recovered, now);
                }
                None
            }
        }
    }

    fn on_fault(&mut self, reason: FaultReason, now: Timestamp) -> Option<HandCommand> {
        match self.state {
            // The hand is open: there is nothing left to protect.
            State::Released => None,
            // A release in progress is completed; only the hand can fail it.
            State::Releasing if !reason.latches() => None,
            State::Releasing => {
                self.enter_fault(reason, now);
                Some(HandCommand::Hold)
            }
            _ => {
                self.enter_fault(reason, now);
                None
            }
        }
    }

    fn enter_fault(&mut self, reason: FaultReason, now: Timestamp) {
        self.reset_run();
        self.healthy_since = None;
        self.latched |= reason.latches();
        self.fault = Some(reason);
        self.fault_at = now;
        if self.state != State::Fault {
            self.go(State::Fault, Cause::Fault(reason), now);
        } else {
            // Already in fault: a new reason restarts recovery but is not a
            // state change; the runtime logs it from `fault()`.
            self.transition = Some(Transition {
                at: now,
                from: State::Fault,
                to: State::Fault,
                cause: Cause::Fault(reason),
            });
        }
    }

    fn on_release_done(&mut self, ok: bool, now: Timestamp) -> Option<HandCommand> {
        if self.state != State::Releasing {
            // A late or spurious acknowledgement changes nothing; a failure
            // report is still a hand fault.
            return if ok { None } else { self.on_fault(FaultReason::HandError, now) };
        }
        if ok {
            self.go(State::Released, Cause::HandOpened, now);
            None
        } else {
            self.on_fault(FaultReason::HandError, now)
        }
    }

    fn on_rearm(&mut self, now: Timestamp) -> Option<HandCommand> {
        if self.state != State::Releasing {
            self.armed_until = None;
            self.peak_force = None;
        }
        if self.cfg.torque_baseline && self.state != State::Releasing {
            // The new object's baseline is not taken yet.
            self.torque_baseline = None;
        }
        match self.state {
            // A committed release is completed first.
            State::Releasing => None,
            // Still waiting for data: only the evidence boundary moves.
            State::Waiting => {
                self.armed_at = now;
                self.reset_run();
                None
            }
            State::Fault => {
                // Unlatch; recovery still needs fresh data for the full time.
                self.latched = false;
                self.healthy_since = None;
                self.armed_at = now;
                None
            }
            _ => {
                self.reset_run();
                self.armed_at = now;
                let to = if self.staleness(now).is_none() { State::Presenting } else { State::Waiting };
                self.go(to, Cause::Rearmed, now);
                None
            }
        }
    }

    fn release(&mut self, now: Timestamp) -> Option<HandCommand> {
        self.reset_run();
        self.go(State::Releasing, Cause::ReleaseConfirmed, now);
        Some(HandCommand::Release)
    }

    fn go(&mut self, to: State, cause: Cause, now: Timestamp) {
        self.transition = Some(Transition { at: now, from: self.state, to, cause });
        self.state = to;
        self.entered = now;
    }
}

/// One verdict's evidence for its class: the log-odds of `p`, from 0 (an
/// even chance) to [`MAX_VERDICT_NATS`].
fn verdict_nats(p: f32) -> f32 {
    let p = p.clamp(0.5, 1.0);
    ((p / (1.0 - p)).ln()).min(MAX_VERDICT_NATS)
}

fn ns(v: u64) -> Duration {
    Duration::from_nanos(v)
}

#[cfg(test)]
mod tests;
