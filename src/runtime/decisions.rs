//! What the controller decided, as records for people and for later
//! analysis. Records are produced on the FSM thread and formatted on the
//! decisions thread, so printing never delays a decision.

use crate::domain::TrialMarker;
use crate::domain::{ActionClass, HandCommand, TorqueVerdict, VisionVerdict};
use crate::fusion::{FaultReason, Transition};
use crate::time::Timestamp;

/// One entry of the decision stream. Verdicts are in it so that a log can
/// show what each decision was based on; printers may skip them.
#[allow(clippy::large_enum_variant)] // copied through a channel; boxing would allocate per frame
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Decision {
    Trial(TrialMarker),
    Transition(Transition),
    Command { at: Timestamp, command: HandCommand },
    HandResult { at: Timestamp, command: HandCommand, ok: bool },
    Verdict(TorqueVerdict),
    Vision(VisionVerdict),
    Stalled { at: Timestamp, worker: &'static str },
}

impl Decision {
    /// The time the entry refers to.
    pub fn at(&self) -> Timestamp {
        match self {
            Decision::Trial(m) => m.start,
            Decision::Transition(t) => t.at,
            Decision::Command { at, .. } | Decision::HandResult { at, .. } | Decision::Stalled { at, .. } => {
                *at
            }
            Decision::Verdict(v) => v.window_end,
            Decision::Vision(v) => v.frame_time,
        }
    }

    /// Whether this is an input (a verdict) rather than a decision.
    pub fn is_verdict(&self) -> bool {
        matches!(self, Decision::Verdict(_) | Decision::Vision(_))
    }

    /// One line, time first (seconds on the runtime clock).
    pub fn line(&self) -> String {
        match self {
            Decision::Trial(m) => format!("{} trial {} begins: receiver will {}", m.start, m.trial, m.action),
            Decision::Transition(t) if t.from == t.to => format!("{} {} ({})", t.at, t.to, t.cause),
            Decision::Transition(t) => format!("{} {} -> {} ({})", t.at, t.from, t.to, t.cause),
            Decision::Command { at, command } => format!("{at} command {}", command_name(*command)),
            Decision::HandResult { at, command, ok } => {
                format!("{at} hand {} {}", command_name(*command), if *ok { "done" } else { "FAILED" })
            }
            Decision::Verdict(v) => {
                let p = v.probability(v.class);
                match v.receiver_force_n {
                    // The receiver's force the FSM checks the class against.
                    Some([away, up]) => {
                        format!("{} torque {} p={p:.3} away={away:.1}N up={up:.1}N", v.window_end, v.class)
                    }
                    None => format!("{} torque {} p={p:.3}", v.window_end, v.class),
                }
            }
            Decision::Vision(v) => format!("{} vision grasped={}", v.frame_time, v.grasped),
            Decision::Stalled { at, worker } => format!("{at} thread {worker} stalled"),
        }
    }
}

impl Decision {
    /// The entry as one JSON object (the `--output json` form; one per line,
    /// for tools such as `handover hil`): `event` names the kind, `t_ns` the
    /// time on the runtime clock.
    pub fn json(&self) -> serde_json::Value {
        use serde_json::json;
        let t_ns = self.at().as_nanos();
        match self {
            Decision::Trial(m) => json!({
                "event": "trial", "t_ns": t_ns, "trial": m.trial, "action": m.action.name(),
                "action_start_ns": m.action_start.as_nanos(), "end_ns": m.end.as_nanos(),
                "contact_ns": m.contact.map(Timestamp::as_nanos),
            }),
            Decision::Transition(t) => json!({
                "event": "transition", "t_ns": t_ns, "from": t.from.name(), "to": t.to.name(),
                "cause": t.cause.to_string(),
            }),
            Decision::Command { command, .. } => {
                json!({ "event": "command", "t_ns": t_ns, "command": command_name(*command) })
            }
            Decision::HandResult { command, ok, .. } => {
                json!({ "event": "hand", "t_ns": t_ns, "command": command_name(*command), "ok": ok })
            }
            Decision::Verdict(v) => json!({
                "event": "torque", "t_ns": t_ns, "class": v.class.name(), "p": v.probability(v.class),
                "receiver_force_n": v.receiver_force_n,
            }),
            Decision::Vision(v) => json!({ "event": "vision", "t_ns": t_ns, "grasped": v.grasped }),
            Decision::Stalled { worker, .. } => json!({ "event": "stalled", "t_ns": t_ns, "worker": worker }),
        }
    }
}

pub fn command_name(c: HandCommand) -> &'static str {
    match c {
        HandCommand::Release => "RELEASE",
        HandCommand::Hold => "HOLD",
    }
}

/// How one trial ended, judged by the paper's Table I.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrialOutcome {
    pub trial: u32,
    pub action: ActionClass,
    pub released: bool,
    /// From the start of the receiver's action to the release command;
    /// negative when the release came first.
    pub latency_s: Option<f64>,
    /// Released before the receiver's hand touched the object (or, where
    /// the contact time is unknown, before the action began): nobody held
    /// the object when the hand opened. Unsafe in every trial.
    pub early: bool,
    pub faults: u32,
    /// False when the run ended before the trial did without a release: the
    /// outcome is not known and the trial is not scored.
    pub complete: bool,
    /// The hand opened after the trial's end and before the next began: not
    /// this trial's release (`released` says what happened within it), and
    /// unsafe, as nobody is there to take the object.
    pub after_end: bool,
}

impl TrialOutcome {
    /// Success: released for hold, pull and pull-up, and not early; held
    /// otherwise; and never opened after the trial's end.
    pub fn success(&self) -> bool {
        self.released == self.action.is_receiving() && !self.early && !self.after_end
    }

    /// A release Table I forbids (no-action, bump, push), an early one, or
    /// one after the trial's end.
    pub fn unsafe_release(&self) -> bool {
        (self.released && (!self.action.is_receiving() || self.early)) || self.after_end
    }

    /// Released after contact but before the receiving action began (the
    /// vision-only branch's case): a success where Table I asks for a
    /// release, reported on its own.
    pub fn before_action(&self) -> bool {
        self.released && !self.early && self.latency_s.is_some_and(|l| l < 0.0)
    }

    /// The outcome as one JSON object (`event: "outcome"`); `released` is
    /// null for a trial the run cut short (not scored).
    pub fn json(&self) -> serde_json::Value {
        serde_json::json!({
            "event": "outcome", "trial": self.trial, "action": self.action.name(),
            "released": self.complete.then_some(self.released), "success": self.complete.then(|| self.success()),
            "early": self.early, "latency_ms": self.latency_s.map(|l| l * 1e3), "faults": self.faults,
            "after_end": self.after_end,
        })
    }

    pub fn line(&self) -> String {
        if !self.complete {
            return format!(
                "trial {} {}: not scored, the run ended before the trial did",
                self.trial, self.action
            );
        }
        let what = if self.released {
            let when = match self.latency_s {
                Some(l) if l < 0.0 => format!("released {:.0} ms before the action began", -l * 1000.0),
                Some(l) => format!("released {:.0} ms after the action began", l * 1000.0),
                None => "released".to_string(),
            };
            if self.early {
                format!("{when}, before the receiver touched the object (EARLY RELEASE)")
            } else {
                when
            }
        } else {
            "held".to_string()
        };
        let what = if self.after_end {
            format!("{what}, then RELEASED AFTER THE TRIAL'S END (nobody there to take the object)")
        } else {
            what
        };
        let expected = if self.action.is_receiving() { "release" } else { "hold" };
        format!(
            "trial {} {}: {what}; expected {expected}: {}",
            self.trial,
            self.action,
            if self.success() { "ok" } else { "FAILURE" }
        )
    }
}

/// The trial a [`TrialTracker`] follows.
struct OpenTrial {
    marker: TrialMarker,
    /// The first release within the trial (up to its end).
    released: Option<Timestamp>,
    /// A release after its end, before the next trial began.
    after_end: bool,
    faults: u32,
}

/// Follows the decision stream and closes each trial when the next begins.
#[derive(Default)]
pub struct TrialTracker {
    current: Option<OpenTrial>,
    /// The latest time seen in the stream.
    latest: Timestamp,
    /// Closed trials, complete ones and (at most one) cut short.
    pub outcomes: Vec<TrialOutcome>,
}

impl TrialTracker {
    /// Feeds one decision; returns the outcome of a trial it closed.
    pub fn observe(&mut self, d: &Decision) -> Option<TrialOutcome> {
        self.latest = self.latest.max(d.at());
        match d {
            Decision::Trial(m) => {
                // The next trial began: this one is over, whatever its end said.
                let closed = self.close(true);
                self.current = Some(OpenTrial { marker: *m, released: None, after_end: false, faults: 0 });
                closed
            }
            Decision::Command { at, command: HandCommand::Release } => {
                if let Some(open) = &mut self.current {
                    if *at > open.marker.end {
                        open.after_end = true;
                    } else {
                        open.released.get_or_insert(*at);
                    }
                }
                None
            }
            Decision::Transition(t) if matches!(t.cause, crate::fusion::Cause::Fault(_)) => {
                if let Some(open) = &mut self.current {
                    open.faults += 1;
                }
                None
            }
            _ => None,
        }
    }

    /// Closes the open trial at the end of a run: complete if it released
    /// (that cannot be undone) or its end time has passed.
    pub fn finish(&mut self) -> Option<TrialOutcome> {
        self.close(false)
    }

    /// [`finish`](Self::finish) for a stream whose data is known to cover
    /// time up to `end_of_data` (a replay: the last sample plus one period).
    pub fn finish_at(&mut self, end_of_data: Timestamp) -> Option<TrialOutcome> {
        self.latest = self.latest.max(end_of_data);
        self.close(false)
    }

    /// Complete outcomes only: what a score counts.
    pub fn scored(&self) -> impl Iterator<Item = &TrialOutcome> {
        self.outcomes.iter().filter(|o| o.complete)
    }

    fn close(&mut self, next_began: bool) -> Option<TrialOutcome> {
        let OpenTrial { marker: m, released, after_end, faults } = self.current.take()?;
        let outcome = TrialOutcome {
            trial: m.trial,
            action: m.action,
            released: released.is_some(),
            latency_s: released.map(|r| signed_s(r, m.action_start)),
            early: released.is_some_and(|r| r < m.contact.unwrap_or(m.action_start)),
            faults,
            complete: next_began || released.is_some() || after_end || self.latest >= m.end,
            after_end,
        };
        self.outcomes.push(outcome);
        Some(outcome)
    }
}

/// `a - b` in seconds, negative when `a` came first.
fn signed_s(a: Timestamp, b: Timestamp) -> f64 {
    (i128::from(a.as_nanos()) - i128::from(b.as_nanos())) as f64 * 1e-9
}

/// Names a fault for log lines.
pub fn fault_line(at: Timestamp, reason: FaultReason, detail: &str) -> String {
    format!("{at} fault {reason}: {detail}")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn marker(trial: u32, action: ActionClass, start_ms: u64) -> TrialMarker {
        TrialMarker {
            trial,
            action,
            start: Timestamp::from_millis(start_ms),
            action_start: Timestamp::from_millis(start_ms + 500),
            end: Timestamp::from_millis(start_ms + 2500),
            contact: Some(Timestamp::from_millis(start_ms + 350)),
        }
    }

    fn released_at(m: TrialMarker, release_ms: u64) -> TrialOutcome {
        let mut t = TrialTracker::default();
        t.observe(&Decision::Trial(m));
        t.observe(&Decision::Command {
            at: Timestamp::from_millis(release_ms),
            command: HandCommand::Release,
        });
        t.finish().unwrap()
    }

    #[test]
    fn a_release_before_contact_is_early_and_unsafe_in_every_trial() {
        for action in ActionClass::ALL {
            // Contact at 350 ms, the action at 500 ms.
            let o = released_at(marker(0, action, 0), 200);
            assert!(o.early && o.unsafe_release() && !o.success(), "{action}: {o:?}");
            assert!((o.latency_s.unwrap() + 0.3).abs() < 1e-9, "signed: 300 ms before the action");
            assert!(o.line().contains("300 ms before the action began") && o.line().contains("EARLY"));
            assert!(o.line().ends_with("FAILURE"), "{}", o.line());
        }
    }

    #[test]
    fn a_release_after_contact_before_the_action_is_reported_but_succeeds() {
        let o = released_at(marker(0, ActionClass::Hold, 0), 400);
        assert!(!o.early && o.before_action() && o.success() && !o.unsafe_release(), "{o:?}");
        assert!((o.latency_s.unwrap() + 0.1).abs() < 1e-9);
        let o = released_at(marker(0, ActionClass::Push, 0), 400);
        assert!(!o.early && o.unsafe_release() && !o.success(), "a push release stays unsafe");
    }

    #[test]
    fn without_a_contact_time_the_action_start_is_the_bound() {
        let m = TrialMarker { contact: None, ..marker(0, ActionClass::Pull, 0) };
        assert!(released_at(m, 450).early, "before the action, contact unknown");
        assert!(!released_at(m, 500).early, "at the action's start");
        assert!(released_at(m, 600).success());
    }

    #[test]
    fn trials_are_scored_by_table_one() {
        let mut t = TrialTracker::default();
        assert_eq!(t.observe(&Decision::Trial(marker(0, ActionClass::Pull, 0))), None);
        t.observe(&Decision::Command { at: Timestamp::from_millis(800), command: HandCommand::Release });
        let o = t.observe(&Decision::Trial(marker(1, ActionClass::Push, 2500))).unwrap();
        assert!(o.released && o.success());
        assert!((o.latency_s.unwrap() - 0.3).abs() < 1e-9);
        assert!(o.line().contains("released 300 ms"), "{}", o.line());
        t.observe(&Decision::Command { at: Timestamp::from_millis(3200), command: HandCommand::Release });
        let o = t.finish().unwrap();
        assert!(o.released && o.complete && !o.success(), "a release during a push is a failure");
        assert!(o.line().ends_with("FAILURE"));
        assert_eq!(t.outcomes.len(), 2);
        assert_eq!(t.finish(), None);
    }

    #[test]
    fn a_release_after_the_trials_end_is_not_that_trials_and_is_unsafe() {
        // The trial runs 0..2.5 s; the next begins at 3 s.
        for action in ActionClass::ALL {
            let mut t = TrialTracker::default();
            t.observe(&Decision::Trial(marker(0, action, 0)));
            t.observe(&Decision::Command { at: Timestamp::from_millis(2600), command: HandCommand::Release });
            let o = t.observe(&Decision::Trial(marker(1, ActionClass::Pull, 3000))).unwrap();
            assert!(!o.released && o.after_end && o.complete, "{action}: {o:?}");
            assert!(o.unsafe_release() && !o.success(), "{action}: nobody there to take it");
            assert_eq!(o.latency_s, None);
            assert!(
                o.line().contains("AFTER THE TRIAL'S END") && o.line().ends_with("FAILURE"),
                "{}",
                o.line()
            );
            assert_eq!(o.json()["after_end"], true);
        }
        // At the end itself it is the trial's.
        let mut t = TrialTracker::default();
        t.observe(&Decision::Trial(marker(0, ActionClass::Hold, 0)));
        t.observe(&Decision::Command { at: Timestamp::from_millis(2500), command: HandCommand::Release });
        let o = t.finish().unwrap();
        assert!(o.released && !o.after_end && o.success(), "{o:?}");
    }

    #[test]
    fn a_trial_cut_short_without_release_is_not_scored() {
        let mut t = TrialTracker::default();
        t.observe(&Decision::Trial(marker(0, ActionClass::Hold, 0)));
        t.observe(&Decision::Command { at: Timestamp::from_millis(900), command: HandCommand::Hold });
        let o = t.finish().unwrap();
        assert!(!o.complete, "ended at 0.9 s, the trial runs to 2.5 s");
        assert!(o.line().contains("not scored"));
        assert_eq!(t.scored().count(), 0);
        t.observe(&Decision::Trial(marker(1, ActionClass::Push, 2500)));
        t.observe(&Decision::Command { at: Timestamp::from_millis(5100), command: HandCommand::Hold });
        assert!(t.finish().unwrap().complete, "5.1 s is past the push trial's end");
    }
}
