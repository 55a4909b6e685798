//! The per-sample work of the torque branch and of the FSM, shared by the
//! threaded runtime and the lock-step replay, so both decide with the same
//! code.

use std::sync::atomic::Ordering;

use crate::config::TorqueConfig;
use crate::domain::{
    CameraFault, HandCommand, SceneCondition, TorqueBaseline, TorqueSample, VisionVerdict, JOINTS,
};
use crate::fusion::{Cause, Event, FaultReason, Fsm};
use crate::hand::Hand;
use crate::runtime::counters::Counters;
use crate::runtime::decisions::{self, Decision};
use crate::time::Timestamp;
use crate::torque::features::{Evidence, FeatureStage};
use crate::torque::{PushOutcome, RingReader, RingWriter, TorqueClassifier, TorqueWindow};

/// Torque intake: range checks, the frozen-stream check, the features (where
/// the model wants them), then the ring. Logs a line when the stream turns
/// bad and when it turns good again (not for every bad sample), and each
/// change of the features' evidence.
pub struct Intake {
    ring: RingWriter,
    features: Option<FeatureStage>,
    range: [f64; JOINTS],
    /// Identical samples in a row that are a frozen stream (0 = no check).
    frozen_samples: u32,
    last_torques: Option<[f64; JOINTS]>,
    identical: u32,
    healthy: bool,
}

/// What became of one sample.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Accepted {
    /// In the ring: the classifier may have a new window.
    pub stored: bool,
    /// A fault the FSM must hear about.
    pub fault: Option<FaultReason>,
    /// The features' evidence changed (`Event::TorqueEvidence`).
    pub evidence: Option<Event>,
}

impl Intake {
    /// `features`: the model reads `torque::features` rows instead of raw
    /// torques (its card says so).
    pub fn new(ring: RingWriter, config: &TorqueConfig, features: bool) -> Self {
        Intake {
            ring,
            features: features.then(|| FeatureStage::new(config.features())),
            range: config.range_nm,
            frozen_samples: config.frozen_samples,
            last_torques: None,
            identical: 0,
            healthy: true,
        }
    }

    /// Whether `sample` completes a run of `frozen_samples` identical ones
    /// (bit for bit: a repeated reading, not two close ones).
    fn frozen(&mut self, sample: &TorqueSample) -> bool {
        let same = self
            .last_torques
            .is_some_and(|last| last.iter().zip(&sample.torques_nm).all(|(a, b)| a.to_bits() == b.to_bits()));
        self.identical = if same { self.identical.saturating_add(1) } else { 1 };
        self.last_torques = Some(sample.torques_nm);
        self.frozen_samples >= 2 && self.identical >= self.frozen_samples
    }

    pub fn accept(&mut self, sample: &TorqueSample, counters: &Counters) -> Accepted {
        counters.torque_samples.fetch_add(1, Ordering::Relaxed);
        if let Err(e) = sample.validate(&self.range) {
            counters.torque_rejected.fetch_add(1, Ordering::Relaxed);
            self.ring.break_run();
            if self.healthy {
                tracing::error!("torque sample at {} rejected: {e}; holding", sample.time);
            }
            self.healthy = false;
            return Accepted { stored: false, fault: Some(FaultReason::TorqueInvalid), evidence: None };
        }
        if self.frozen(sample) {
            counters.torque_rejected.fetch_add(1, Ordering::Relaxed);
            self.ring.break_run();
            if self.healthy {
                tracing::error!(
                    "torque stream frozen: {} samples in a row up to {} repeat the same seven values; holding",
                    self.identical,
                    sample.time
                );
            }
            self.healthy = false;
            return Accepted { stored: false, fault: Some(FaultReason::TorqueFrozen), evidence: None };
        }
        let (row, evidence, calibration) = match &mut self.features {
            None => (sample.torques_nm, None, None),
            Some(stage) => {
                let step = stage.push(sample);
                let (event, fault) = step.changed.map_or((None, None), |e| evidence_change(e, sample.time));
                (step.features, event, fault)
            }
        };
        let fault = match self.ring.push_row(sample.time, &row) {
            PushOutcome::Stored => None,
            PushOutcome::StoredAfterGap { gap_ns } => {
                tracing::warn!(
                    "torque gap of {:.1} ms before {}; window refills",
                    gap_ns as f64 / 1e6,
                    sample.time
                );
                Some(FaultReason::TorqueTimeline)
            }
            PushOutcome::RejectedNotMonotonic { previous } => {
                counters.torque_rejected.fetch_add(1, Ordering::Relaxed);
                if self.healthy {
                    tracing::error!(
                        "torque time went from {previous} to {}; samples dropped until it passes {previous}, \
                         holding",
                        sample.time
                    );
                }
                self.healthy = false;
                return Accepted { stored: false, fault: Some(FaultReason::TorqueTimeline), evidence };
            }
        };
        if !self.healthy {
            tracing::info!("torque samples valid again from {}", sample.time);
            self.healthy = true;
        }
        Accepted { stored: true, fault: calibration.or(fault), evidence }
    }

    /// A new object is presented: the features take a new baseline.
    pub fn rearm(&mut self) {
        if let Some(stage) = &mut self.features {
            stage.rearm();
        }
    }
}

/// The FSM's view of an evidence change (and a fault where it is one), with
/// its log line.
fn evidence_change(e: Evidence, at: Timestamp) -> (Option<Event>, Option<FaultReason>) {
    match e {
        Evidence::Trusted { since, fit, noise } => {
            tracing::info!(
                "torque baseline set at {at} from {since}: payload {:.2} kg at {:.3} m, residual {:.2} N·m \
                 (reversed sign: {:.2} N·m), force noise {:.2} N away, {:.2} N up",
                fit.payload_kg,
                fit.payload_com_m,
                fit.residual_nm,
                fit.reversed_residual_nm,
                noise.sample_sd_n[0],
                noise.sample_sd_n[1]
            );
            // A verdict's force is the mean of FORCE_SAMPLES samples.
            let sd = noise.sample_sd_n.map(|s| {
                let s = (s / (FORCE_SAMPLES as f64).sqrt()) as f32;
                if s.is_finite() {
                    s
                } else {
                    f32::INFINITY
                }
            });
            // g as the arm model uses it (src/arm.rs); a negative fit (within
            // the calibration's tolerance of nothing) is no object.
            let weight = (fit.payload_kg.max(0.0) * crate::arm::GRAVITY_MPS2) as f32;
            let object_weight_n = if weight.is_finite() { weight } else { 0.0 };
            (
                Some(Event::TorqueEvidence(Some(TorqueBaseline { since, force_sd_n: sd, object_weight_n }))),
                None,
            )
        }
        Evidence::Settling => {
            tracing::debug!("torque baseline: settling on a still arm from {at}");
            (Some(Event::TorqueEvidence(None)), None)
        }
        Evidence::Moving => {
            tracing::info!(
                "torque baseline lost at {at}: the arm moves; no torque evidence until it is still"
            );
            (Some(Event::TorqueEvidence(None)), None)
        }
        Evidence::Miscalibrated(why) => {
            tracing::error!("torque calibration at {at}: {why}; holding until the next object is presented");
            (Some(Event::TorqueEvidence(None)), Some(FaultReason::TorqueCalibration))
        }
        Evidence::Unmodelled(why) => {
            tracing::error!(
                "torque baseline withdrawn at {at}: {why}; no torque evidence until a new still baseline"
            );
            (Some(Event::TorqueEvidence(None)), None)
        }
        Evidence::NoPose => {
            tracing::error!(
                "torque calibration at {at}: the joint states carry no positions and torque.fixed_pose_deg is \
                 empty: the arm model needs the pose; holding"
            );
            (Some(Event::TorqueEvidence(None)), Some(FaultReason::TorqueCalibration))
        }
    }
}

/// Watches the vision verdicts' scene: logs a line when the camera stops
/// seeing the object (or depth on it), and when it sees it again, not for
/// every frame. Such frames say "not grasped", so the FSM holds.
#[derive(Debug)]
pub struct SceneWatch {
    last: SceneCondition,
    frames: u64,
}

impl Default for SceneWatch {
    fn default() -> Self {
        SceneWatch { last: SceneCondition::Clear, frames: 0 }
    }
}

impl SceneWatch {
    /// The condition after this verdict, and whether it changed.
    pub fn observe(&mut self, v: &VisionVerdict) -> (SceneCondition, bool) {
        let now = v.condition();
        let changed = now != self.last;
        if changed {
            match now {
                SceneCondition::NoObject => tracing::warn!(
                    "vision: no object detected in the frame of {}; no grasp can be seen, the hand holds",
                    v.frame_time
                ),
                SceneCondition::NoObjectDepth => tracing::warn!(
                    "vision: no valid depth on the object in the frame of {} (all readings 0, NaN or out of \
                     range); no grasp can be seen, the hand holds",
                    v.frame_time
                ),
                SceneCondition::Camera(CameraFault::Frozen) => tracing::error!(
                    "camera frozen: the frame of {} repeats the one before pixel for pixel; holding",
                    v.frame_time
                ),
                SceneCondition::Camera(CameraFault::DepthInvalid) => tracing::error!(
                    "camera: the depth image of {} has readings in under {:.0}% of its pixels; holding",
                    v.frame_time,
                    crate::vision::health::MIN_VALID_DEPTH_FRACTION * 100.0
                ),
                SceneCondition::Clear => {
                    tracing::info!(
                        "vision: camera healthy, object and its depth seen again from the frame of {} (after {} frames without)",
                        v.frame_time,
                        self.frames
                    );
                    self.frames = 0;
                }
            }
        }
        if now != SceneCondition::Clear {
            self.frames += 1;
        }
        self.last = now;
        (now, changed)
    }
}

/// The classifier stage: the newest window into a verdict, every
/// `stride`-th sample, never the same window twice.
pub struct Classify {
    classifier: TorqueClassifier,
    ring: RingReader,
    window: TorqueWindow,
    stride: u64,
    last_classified: u64,
    last_end: Option<Timestamp>,
    model_ok: bool,
}

impl Classify {
    pub fn new(classifier: TorqueClassifier, ring: RingReader, stride: u64) -> Self {
        let window = TorqueWindow::new(ring.window_len());
        Classify { classifier, ring, window, stride, last_classified: 0, last_end: None, model_ok: true }
    }

    /// A verdict (or a model fault) if a new window is due; `None` while the
    /// window fills or when this window was already classified.
    pub fn poll(&mut self, counters: &Counters) -> Option<Event> {
        let pushed = self.ring.pushed();
        if pushed < self.last_classified + self.stride {
            return None;
        }
        // Filling after a gap: no verdict; the FSM sees staleness.
        self.ring.read_into(&mut self.window).ok()?;
        self.last_classified = pushed;
        // The writer may push between `pushed()` and the read.
        if self.last_end.is_some_and(|e| self.window.end() <= e) {
            return None;
        }
        self.last_end = Some(self.window.end());
        match self.classifier.classify(&self.window) {
            Ok(mut v) => {
                if self.classifier.wants_features() {
                    v.receiver_force_n = Some(receiver_force(&self.window));
                }
                if !self.model_ok {
                    tracing::info!("torque model answers again");
                    self.model_ok = true;
                }
                counters.torque_verdicts.fetch_add(1, Ordering::Relaxed);
                Some(Event::Torque(v))
            }
            Err(e) => {
                if self.model_ok {
                    tracing::error!("{e}; holding");
                    self.model_ok = false;
                }
                Some(Event::Fault(FaultReason::ModelError))
            }
        }
    }
}

/// Samples at a window's end whose mean is the verdict's receiver force
/// (100 ms at 40 Hz: the force now, with the noise averaged down).
pub const FORCE_SAMPLES: usize = 4;

/// The mean force along `away` and `up` (feature channels 0 and 1) over the
/// window's last [`FORCE_SAMPLES`].
fn receiver_force(window: &TorqueWindow) -> [f32; 2] {
    [0, 1].map(|c| {
        let ch = window.joint(c);
        let tail = &ch[ch.len().saturating_sub(FORCE_SAMPLES)..];
        tail.iter().sum::<f32>() / tail.len().max(1) as f32
    })
}

/// Carries out a command on the hand (logging a failure) and returns
/// whether it worked and the acknowledgement the FSM must hear: always for
/// a release, only on failure for a hold.
pub fn command_hand(hand: &mut dyn Hand, command: HandCommand) -> (bool, Option<Event>) {
    let result = match command {
        HandCommand::Release => hand.release().map(|_| ()),
        HandCommand::Hold => hand.hold(),
    };
    if let Err(e) = &result {
        tracing::error!("hand {}: {e}", decisions::command_name(command));
    }
    let ok = result.is_ok();
    let ack = match command {
        HandCommand::Release => Some(Event::ReleaseDone { ok }),
        HandCommand::Hold if ok => None,
        HandCommand::Hold => Some(Event::HoldFailed),
    };
    (ok, ack)
}

/// Steps the FSM and records what happened: the verdict it was given, the
/// transition and the command. The only caller-visible effect besides the
/// records is the returned command.
pub fn step_fsm(
    fsm: &mut Fsm,
    event: Event,
    now: Timestamp,
    counters: &Counters,
    record: &mut dyn FnMut(Decision),
) -> Option<HandCommand> {
    match event {
        Event::Torque(v) => record(Decision::Verdict(v)),
        Event::Vision(v) => record(Decision::Vision(v)),
        _ => {}
    }
    let command = fsm.step(event, now);
    if let Some(tr) = fsm.transition() {
        if let Cause::Fault(reason) = tr.cause {
            // One line per fault entered; a fault renewed while already in
            // fault (bad data streaming in) is only a debug line.
            if tr.from == crate::fusion::State::Fault {
                tracing::debug!("{}", decisions::fault_line(now, reason, "still holding"));
            } else {
                counters.faults.fetch_add(1, Ordering::Relaxed);
                tracing::warn!("{}", decisions::fault_line(now, reason, "holding the object"));
            }
        }
        record(Decision::Transition(tr));
    }
    if let Some(c) = command {
        if c == HandCommand::Release {
            counters.releases.fetch_add(1, Ordering::Relaxed);
        }
        record(Decision::Command { at: now, command: c });
    }
    command
}

#[cfg(test)]
mod tests {
    use std::sync::{Arc, Mutex};

    use super::*;

    /// The log lines written while `f` runs.
    fn logged(f: impl FnOnce()) -> String {
        let buf = Arc::new(Mutex::new(Vec::new()));
        let sink = buf.clone();
        let subscriber = tracing_subscriber::fmt()
            .with_ansi(false)
            .without_time()
            .with_writer(move || {
                struct W(Arc<Mutex<Vec<u8>>>);
                impl std::io::Write for W {
                    fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
                        self.0.lock().unwrap().extend_from_slice(b);
                        Ok(b.len())
                    }
                    fn flush(&mut self) -> std::io::Result<()> {
                        Ok(())
                    }
                }
                W(sink.clone())
            })
            .finish();
        tracing::subscriber::with_default(subscriber, f);
        let out = buf.lock().unwrap().clone();
        String::from_utf8(out).unwrap()
    }

    #[test]
    fn a_torque_stream_repeating_its_values_is_frozen() {
        let config = crate::config::parse(crate::config::DEFAULT_CONFIG_TOML, "default").unwrap();
        assert_eq!(config.torque.frozen_samples, 4);
        let (writer, _reader) = crate::torque::TorqueRing::pair(40, 37_500_000);
        let mut intake = Intake::new(writer, &config.torque, false);
        let counters = Counters::default();
        let sample = |k: u64, v: f64| TorqueSample {
            time: Timestamp::from_millis(25 * k),
            torques_nm: [v; JOINTS],
            positions_rad: None,
            tool_wrench: None,
        };
        let mut faults = Vec::new();
        let log = logged(|| {
            for (k, v) in [1.0, 1.0, 1.0, 1.0, 1.0, 2.0, 2.0, 3.0].into_iter().enumerate() {
                faults.push(intake.accept(&sample(k as u64, v), &counters).fault);
            }
        });
        let frozen = Some(FaultReason::TorqueFrozen);
        assert_eq!(faults, [None, None, None, frozen, frozen, None, None, None]);
        assert_eq!(counters.torque_rejected.load(Ordering::Relaxed), 2);
        assert_eq!(log.matches("torque stream frozen").count(), 1, "{log}");
        assert!(log.contains("4 samples in a row up to 0.075"), "{log}");
        assert!(log.contains("valid again from 0.125"), "{log}");
        // A single joint changing is a live stream.
        let mut intake =
            Intake::new(crate::torque::TorqueRing::pair(40, 37_500_000).0, &config.torque, false);
        for k in 0..10u64 {
            let mut s = sample(k, 1.0);
            s.torques_nm[6] = if k % 2 == 0 { 0.5 } else { 0.51 };
            assert_eq!(intake.accept(&s, &counters).fault, None);
        }
        // 0 turns the check off.
        let mut off = config.torque.clone();
        off.frozen_samples = 0;
        let mut intake = Intake::new(crate::torque::TorqueRing::pair(40, 37_500_000).0, &off, false);
        assert!((0..10u64).all(|k| intake.accept(&sample(k, 1.0), &counters).fault.is_none()));
    }

    #[test]
    fn the_scene_watch_logs_each_change_once() {
        let at = |ms: u64, seen: bool, depth: bool| {
            let mut v = VisionVerdict::new(Timestamp::from_nanos(ms * 1_000_000), false, seen);
            v.object_depth = depth;
            v
        };
        let mut w = SceneWatch::default();
        let mut changes = Vec::new();
        let log = logged(|| {
            for (ms, seen, depth) in [
                (0, true, true),
                (33, false, false),
                (66, false, false),
                (99, true, false),
                (133, true, true),
            ] {
                let (c, changed) = w.observe(&at(ms, seen, depth));
                if changed {
                    changes.push(c);
                }
            }
        });
        assert_eq!(changes, [SceneCondition::NoObject, SceneCondition::NoObjectDepth, SceneCondition::Clear]);
        assert_eq!(log.lines().count(), 3, "{log}");
        assert!(log.contains("WARN") && log.contains("no object detected in the frame of 0.033"), "{log}");
        assert!(log.contains("no valid depth on the object in the frame of 0.099"), "{log}");
        assert!(log.contains("seen again from the frame of 0.133000000 (after 3 frames without)"), "{log}");
    }
}
