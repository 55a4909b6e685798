//! The runtime in lock step, for replay: the same stages as the threaded
//! runtime (intake, classifier, FSM, hand), driven one message at a time in
//! log-time order on one thread, with time taken from the log. Nothing here
//! depends on thread scheduling, so replaying a dump twice gives the same
//! decisions in the same order, byte for byte.

use crate::config::Config;
use crate::domain::TrialMarker;
use crate::domain::{TorqueSample, VisionVerdict};
use crate::fusion::{Event, Fsm, FsmConfig};
use crate::hand::Hand;
use crate::runtime::decisions::Decision;
use crate::runtime::stages::{command_hand, step_fsm, Classify, Intake, SceneWatch};
use crate::runtime::{Counters, RunReport};
use crate::time::Timestamp;
use crate::torque::{TorqueClassifier, TorqueRing};

/// The whole controller, stepped by the caller.
pub struct Lockstep {
    intake: Intake,
    classify: Classify,
    scene: SceneWatch,
    fsm: Fsm,
    hand: Box<dyn Hand>,
    counters: Counters,
    tick_ns: u64,
    next_tick: Timestamp,
    now: Timestamp,
    sink: Box<dyn FnMut(&Decision)>,
}

impl Lockstep {
    /// A controller whose clock starts at `start` (the dump's first log time).
    pub fn new(
        config: &Config,
        classifier: TorqueClassifier,
        hand: Box<dyn Hand>,
        start: Timestamp,
        sink: Box<dyn FnMut(&Decision)>,
    ) -> Self {
        let t = &config.torque;
        let max_gap_ns = (t.max_gap_periods * t.period_ns() as f64) as u64;
        let (writer, reader) = TorqueRing::pair(t.window_len(), max_gap_ns);
        let tick_ns = config.runtime.tick_ms * 1_000_000;
        Lockstep {
            intake: Intake::new(writer, t, classifier.wants_features()),
            fsm: Fsm::new(
                FsmConfig::for_model(config.runtime.mode, config, classifier.wants_features()),
                start,
            ),
            classify: Classify::new(classifier, reader, u64::from(t.stride)),
            scene: SceneWatch::default(),
            hand,
            counters: Counters::default(),
            tick_ns,
            next_tick: Timestamp::from_nanos(start.as_nanos() + tick_ns),
            now: start,
            sink,
        }
    }

    /// The current (log) time.
    pub fn now(&self) -> Timestamp {
        self.now
    }

    pub fn fsm(&self) -> &Fsm {
        &self.fsm
    }

    /// Moves time to `t`, stepping the FSM's ticks on the way (as the live
    /// FSM thread would when nothing arrives). Time never goes back.
    pub fn advance_to(&mut self, t: Timestamp) {
        while self.next_tick <= t {
            let at = self.next_tick;
            self.next_tick = Timestamp::from_nanos(at.as_nanos() + self.tick_ns);
            self.now = self.now.max(at);
            self.step(Event::Tick);
        }
        self.now = self.now.max(t);
    }

    /// One torque sample at log time `at`.
    pub fn torque(&mut self, sample: &TorqueSample, at: Timestamp) {
        self.advance_to(at);
        let accepted = self.intake.accept(sample, &self.counters);
        if let Some(e) = accepted.evidence {
            self.step(e);
        }
        if let Some(reason) = accepted.fault {
            self.step(Event::Fault(reason));
        }
        if accepted.stored {
            if let Some(event) = self.classify.poll(&self.counters) {
                self.step(event);
            }
        }
    }

    /// A torque sample that could not even be decoded into torques (a
    /// missing joint, a malformed message): a fault, as live.
    pub fn torque_fault(&mut self, reason: crate::fusion::FaultReason, at: Timestamp) {
        self.advance_to(at);
        self.step(Event::Fault(reason));
    }

    /// One vision verdict, received at log time `at`.
    pub fn vision(&mut self, verdict: VisionVerdict, at: Timestamp) {
        self.advance_to(at);
        self.counters.vision_verdicts.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        self.scene.observe(&verdict);
        self.step(Event::Vision(verdict));
    }

    /// A trial boundary at log time `at`.
    pub fn trial(&mut self, marker: TrialMarker, at: Timestamp) {
        self.advance_to(at);
        (self.sink)(&Decision::Trial(marker));
        self.step(Event::Rearm);
        self.step(Event::TrialEnds(marker.end));
        self.intake.rearm();
    }

    /// Ends the replay at `end` and returns the counters.
    pub fn finish(mut self, end: Timestamp) -> RunReport {
        self.advance_to(end);
        self.counters.report()
    }

    /// Steps the FSM; a command goes to the hand at once and its outcome is
    /// fed back at the same instant (the hand is the dry-run or a simulated
    /// one in replay).
    fn step(&mut self, event: Event) {
        let now = self.now;
        let sink = &mut self.sink;
        let mut record = |d: Decision| sink(&d);
        let Some(command) = step_fsm(&mut self.fsm, event, now, &self.counters, &mut record) else {
            return;
        };
        let (ok, ack) = command_hand(self.hand.as_mut(), command);
        (self.sink)(&Decision::HandResult { at: now, command, ok });
        if let Some(ack) = ack {
            self.step(ack);
        }
    }
}
