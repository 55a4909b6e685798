//! The Kortex link's decisions without its sockets (sans-I/O, as smoltcp
//! is): when to open a session and how long to back off after one failed,
//! when to poll, what polls without a feedback mean, which feedback frame
//! ids are new, which feedbacks become samples (by arrival, at the model's
//! rate) and what the link's state is. Every call is handed `now` on the
//! source's clock; nothing here reads a clock, sleeps or touches a socket.
//! [`super::KortexTorque`] does the I/O and what this says; the tests here
//! drive it through time by hand.

use std::time::Duration;

use crate::sources::stamps::{StampDecimator, StampDecision};
use crate::time::Timestamp;

/// After this many polls in a row without a new feedback the session is
/// checked on TCP and the source reports `Idle`, so that silence shows as
/// staleness downstream.
pub const MISSED_BEFORE_IDLE: u32 = 5;
/// The first retry's wait after a failed or short session; it doubles...
pub const BACKOFF_MIN: Duration = Duration::from_millis(100);
/// ...up to this.
pub const BACKOFF_MAX: Duration = Duration::from_secs(2);
/// A session that lasted this long is reopened at once when it ends.
pub const SESSION_LASTED: Duration = Duration::from_secs(1);
/// This many refused feedbacks in a row whose frame ids advance among
/// themselves are an arm that started its count again (a restart): the new
/// count is followed from the last of them. A frame served again never
/// advances, so it never passes for a restart.
pub const RESTART_AFTER: u32 = 5;

/// The link's state, logged on change.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum LinkState {
    /// No session, with why.
    Down(String),
    Up,
    /// Feedbacks stopped coming, are malformed or the arm is in fault, with why.
    Bad(String),
}

/// What the link has seen, for the loss figures.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Counts {
    /// RefreshFeedback requests sent.
    pub polls: u64,
    /// Feedbacks received (new or not).
    pub received: u64,
    /// Frame ids skipped between two new feedbacks of a session (the arm's
    /// count of what was not received).
    pub frames_skipped: u64,
    /// Feedbacks refused because their frame id did not advance (a repeat,
    /// or an old one late): never a sample.
    pub repeats: u64,
    /// New feedbacks that cannot be read as the 7-joint arm's (no base
    /// feedback, wrong actuator count), at a model slot or not.
    pub malformed: u64,
}

/// What the source does next.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Next {
    /// No session, and the retry is this far off: wait (a short while at
    /// most, so the thread beats) and report `Idle`.
    Backoff(Duration),
    /// No session: open one now.
    Open,
    /// Wait this long for the poll's slot, then poll ([`Link::on_poll`]).
    Poll(Duration),
}

/// A poll that brought no new feedback.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Miss {
    /// Poll again.
    PollAgain,
    /// The [`MISSED_BEFORE_IDLE`]th in a row: ask on TCP whether the
    /// session is still open (an expired one stops answering on UDP first);
    /// if it is, [`Link::on_session_answers`], then report `Idle`.
    CheckSession,
    /// Still silent: report `Idle`.
    Idle,
}

/// What becomes of a feedback.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Deliver {
    /// New, but between the model's slots: dropped.
    Skip,
    /// Its frame id does not advance: not new, never a sample; as a poll
    /// without feedback.
    Repeat(Miss),
    /// The sample, at this time.
    Sample(Timestamp),
    /// The arm is in fault: `TorqueItem::ArmFault` at this time.
    ArmFault(Timestamp),
    /// Unreadable at a slot: a bad sample (the intake refuses it) at this time.
    Malformed(Timestamp),
}

/// The link's state machine; see the module's documentation.
#[derive(Clone, Debug)]
pub struct Link {
    period: Duration,
    model_period: Duration,
    state: LinkState,
    /// The state's latest change, not yet taken for the log.
    change: Option<LinkState>,
    /// When the current session opened (`None`: no session).
    session_since: Option<Timestamp>,
    retry_at: Timestamp,
    backoff: Duration,
    next_poll: Timestamp,
    missed: u32,
    last_frame_id: Option<u32>,
    /// The last refused frame id and how many refused ids in a row
    /// advanced up to it (see [`RESTART_AFTER`]).
    behind: Option<(u32, u32)>,
    decimator: StampDecimator,
    last_sent: Option<Timestamp>,
    /// When the last `ArmFault` was delivered.
    last_fault: Option<Timestamp>,
    counts: Counts,
}

impl Link {
    /// A link polled at `rate_hz` (clamped to 40..=1000), reduced to samples
    /// `model_period_ns` apart, with no session yet: the first may open at `now`.
    pub fn new(rate_hz: f64, model_period_ns: u64, now: Timestamp) -> Link {
        Link {
            period: Duration::from_secs_f64(1.0 / rate_hz.clamp(40.0, 1000.0)),
            model_period: Duration::from_nanos(model_period_ns),
            state: LinkState::Down("not connected yet".into()),
            change: None,
            session_since: None,
            retry_at: now,
            backoff: Duration::ZERO,
            next_poll: now,
            missed: 0,
            last_frame_id: None,
            behind: None,
            decimator: StampDecimator::new(model_period_ns),
            last_sent: None,
            last_fault: None,
            counts: Counts::default(),
        }
    }

    pub fn state(&self) -> &LinkState {
        &self.state
    }

    /// The state's change since the last call, to log once.
    pub fn take_change(&mut self) -> Option<LinkState> {
        self.change.take()
    }

    pub fn counts(&self) -> Counts {
        self.counts
    }

    fn set_state(&mut self, state: LinkState) {
        if state != self.state {
            self.state = state.clone();
            self.change = Some(state);
        }
    }

    pub fn next(&self, now: Timestamp) -> Next {
        match self.session_since {
            None if now < self.retry_at => Next::Backoff(self.retry_at.saturating_since(now)),
            None => Next::Open,
            Some(_) => Next::Poll(self.next_poll.saturating_since(now)),
        }
    }

    /// A session opened at `now`: polls start at once. Frame ids go on
    /// being compared with the last session's: its last feedback served
    /// again is no news (an arm that restarted is followed after
    /// [`RESTART_AFTER`] feedbacks).
    pub fn on_open_ok(&mut self, now: Timestamp) {
        self.session_since = Some(now);
        self.next_poll = now;
        self.missed = 0;
        self.set_state(LinkState::Up);
    }

    /// Opening failed: as a session lost.
    pub fn on_open_err(&mut self, now: Timestamp, why: String) {
        self.on_session_lost(now, why);
    }

    /// The session ended (an error, a refusal, the arm closed it). One that
    /// lasted [`SESSION_LASTED`] or more is reopened at once (one that
    /// expired is back within a poll or two); after that, and after a
    /// session that did not last, retries wait [`BACKOFF_MIN`] doubling to
    /// [`BACKOFF_MAX`], so a flapping link is never retried (or logged) at
    /// the poll rate.
    pub fn on_session_lost(&mut self, now: Timestamp, why: String) {
        if self.session_since.is_some_and(|t| now.saturating_since(t) >= SESSION_LASTED) {
            self.backoff = Duration::ZERO;
        }
        self.session_since = None;
        self.set_state(LinkState::Down(why));
        self.retry_at = now.saturating_add(self.backoff);
        self.backoff = (self.backoff * 2).clamp(BACKOFF_MIN, BACKOFF_MAX);
    }

    /// A poll is sent at `now`: the next slot is a period on, or a period
    /// after `now` when the poll came so late that it missed a slot (missed
    /// slots are skipped, never made up in a burst).
    pub fn on_poll(&mut self, now: Timestamp) {
        self.counts.polls += 1;
        self.next_poll = self.next_poll.saturating_add(self.period);
        if self.next_poll.saturating_add(self.period) < now {
            self.next_poll = now.saturating_add(self.period);
        }
    }

    /// The poll got no feedback (timed out, or its reply was spoilt).
    pub fn on_no_feedback(&mut self) -> Miss {
        self.missed = self.missed.saturating_add(1);
        match self.missed {
            n if n < MISSED_BEFORE_IDLE => Miss::PollAgain,
            MISSED_BEFORE_IDLE => Miss::CheckSession,
            _ => Miss::Idle,
        }
    }

    /// After [`Miss::CheckSession`]: the session answers on TCP, yet no
    /// feedback comes.
    pub fn on_session_answers(&mut self) {
        self.set_state(LinkState::Bad(format!("no new feedback for {MISSED_BEFORE_IDLE} polls")));
    }

    /// A feedback with `frame_id` arrived at `now`; `health` is what its
    /// content says (`super::feedback_sample`). A frame id that does not
    /// advance (the same again, or less than half the id space behind) is
    /// refused, across sessions too, but for an arm's new count
    /// ([`RESTART_AFTER`]). A new one resets the missed polls and is offered to the
    /// model's slots by arrival: a readable one at a slot is the sample, an
    /// unreadable one at a slot a bad sample. An arm in fault is reported at
    /// its first feedback, slot or not, and then at every slot while it
    /// lasts (at most one report between slots), so the fault is known
    /// within a poll and renewed at the model's rate, never at the poll's.
    pub fn on_feedback(&mut self, now: Timestamp, frame_id: u32, health: Result<(), &Refused>) -> Deliver {
        self.counts.received += 1;
        let advances = |from: u32| (1..u32::MAX / 2).contains(&frame_id.wrapping_sub(from));
        match self.last_frame_id {
            Some(last) if advances(last) => {
                self.counts.frames_skipped += u64::from(frame_id.wrapping_sub(last) - 1);
            }
            Some(_) => {
                let run = match self.behind {
                    Some((prev, run)) if advances(prev) => run + 1,
                    _ => 1,
                };
                self.behind = Some((frame_id, run));
                if run < RESTART_AFTER {
                    self.counts.repeats += 1;
                    return Deliver::Repeat(self.on_no_feedback());
                }
            }
            None => {}
        }
        self.behind = None;
        self.last_frame_id = Some(frame_id);
        self.missed = 0;
        if let Err(Refused::Malformed(_)) = health {
            self.counts.malformed += 1;
        }
        let slot = match self.decimator.offer(now.as_nanos()) {
            StampDecision::Skip => None,
            StampDecision::Take => Some(now),
            StampDecision::Backwards => Some(self.last_sent.map_or(now, |l| l.min(now))),
        };
        if let Some(time) = slot {
            self.last_sent = Some(time);
        }
        match (health, slot) {
            (Err(Refused::ArmFault(why)), slot) => {
                let recent = self.last_fault.is_some_and(|t| now.saturating_since(t) < self.model_period);
                if slot.is_none() && recent {
                    return Deliver::Skip;
                }
                self.last_fault = Some(now);
                self.set_state(LinkState::Bad(why.clone()));
                Deliver::ArmFault(slot.unwrap_or(now))
            }
            (_, None) => Deliver::Skip,
            (Err(Refused::Malformed(why)), Some(time)) => {
                self.set_state(LinkState::Bad(why.clone()));
                Deliver::Malformed(time)
            }
            (Ok(()), Some(time)) => {
                self.set_state(LinkState::Up);
                Deliver::Sample(time)
            }
        }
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

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn ms(n: u64) -> Timestamp {
        Timestamp::from_nanos(n * MS)
    }

    fn fault() -> Refused {
        Refused::ArmFault("the arm is in fault (active_state 4)".into())
    }

    /// A 1 kHz link reduced to 25 ms samples, its session open at 0.
    fn open() -> Link {
        let mut l = Link::new(1000.0, 25 * MS, ms(0));
        l.on_open_ok(ms(0));
        assert_eq!(l.take_change(), Some(LinkState::Up));
        l
    }

    #[test]
    fn failed_opens_back_off_from_100_ms_doubling_to_2_s() {
        let mut l = Link::new(1000.0, 25 * MS, ms(0));
        assert_eq!(l.next(ms(0)), Next::Open, "the first open is at once");
        let mut now = 0;
        let mut waits = Vec::new();
        for _ in 0..8 {
            l.on_open_err(ms(now), "connection refused".into());
            let wait = match l.next(ms(now)) {
                Next::Backoff(w) => w.as_millis() as u64,
                Next::Open => 0,
                Next::Poll(_) => panic!("no session to poll"),
            };
            let due = now + wait;
            if wait > 0 {
                // Due then, not a nanosecond before.
                assert!(matches!(l.next(Timestamp::from_nanos(due * MS - 1)), Next::Backoff(_)));
            }
            assert_eq!(l.next(ms(due)), Next::Open);
            waits.push(wait);
            now = due;
        }
        // The first failure ends no session that lasted: retried at once
        // (as a start-up's first try), then 100 ms doubling to 2 s.
        assert_eq!(waits, [0, 100, 200, 400, 800, 1600, 2000, 2000]);
        // One log line for the run of failures, not one per retry.
        assert_eq!(l.take_change(), Some(LinkState::Down("connection refused".into())));
        assert_eq!(l.take_change(), None);
    }

    #[test]
    fn a_session_that_lasted_a_second_is_reopened_at_once_and_a_short_one_backs_off() {
        let mut l = Link::new(1000.0, 25 * MS, ms(0));
        for now in [0, 100] {
            l.on_open_err(ms(now), "refused".into());
        }
        // Backoff is now 200 ms; a session that lasted 1 s resets it.
        l.on_open_ok(ms(300));
        l.on_session_lost(ms(1300), "the arm closed the session".into());
        assert_eq!(l.next(ms(1300)), Next::Open, "reopened at once");
        l.on_open_err(ms(1300), "refused".into());
        assert_eq!(l.next(ms(1300)), Next::Backoff(Duration::from_millis(100)));
        // A session of 999 ms does not: the wait goes on doubling.
        l.on_open_ok(ms(1400));
        l.on_session_lost(ms(2399), "expired".into());
        assert_eq!(l.next(ms(2399)), Next::Backoff(Duration::from_millis(200)));
        assert_eq!(l.state(), &LinkState::Down("expired".into()));
    }

    #[test]
    fn polls_keep_their_slots_and_a_late_poll_skips_the_slots_it_missed() {
        let mut l = open();
        assert_eq!(l.next(ms(0)), Next::Poll(Duration::ZERO));
        l.on_poll(ms(0));
        assert_eq!(l.next(Timestamp::from_nanos(300_000)), Next::Poll(Duration::from_micros(700)));
        l.on_poll(ms(1));
        // Late by 5 slots: the next poll is a period after this one, no burst.
        l.on_poll(ms(7));
        assert_eq!(l.next(ms(7)), Next::Poll(Duration::from_millis(1)));
        assert_eq!(l.counts().polls, 3);
        // Slightly late (under a period): the grid is kept.
        l.on_poll(Timestamp::from_nanos(8 * MS + 400_000));
        assert_eq!(l.next(Timestamp::from_nanos(8 * MS + 400_000)), Next::Poll(Duration::from_micros(600)));
    }

    #[test]
    fn missed_polls_check_the_session_once_then_report_idle_until_a_feedback() {
        let mut l = open();
        let misses: Vec<Miss> = (0..7).map(|_| l.on_no_feedback()).collect();
        use Miss::*;
        assert_eq!(misses, [PollAgain, PollAgain, PollAgain, PollAgain, CheckSession, Idle, Idle]);
        l.on_session_answers();
        assert_eq!(l.take_change(), Some(LinkState::Bad("no new feedback for 5 polls".into())));
        assert!(matches!(l.on_feedback(ms(10), 1, Ok(())), Deliver::Sample(_)));
        assert_eq!(l.take_change(), Some(LinkState::Up));
        assert_eq!(l.on_no_feedback(), PollAgain, "a feedback starts the count again");
        // So does a new session, whatever the last one missed.
        for _ in 0..6 {
            l.on_no_feedback();
        }
        l.on_session_lost(ms(20), "expired".into());
        l.on_open_ok(ms(20));
        assert_eq!((0..5).map(|_| l.on_no_feedback()).last(), Some(CheckSession));
    }

    #[test]
    fn frame_ids_that_do_not_advance_are_refused_and_gaps_are_counted() {
        let mut l = Link::new(1000.0, 1, ms(0));
        l.on_open_ok(ms(0));
        let mut got = Vec::new();
        for (i, id) in [10u32, 11, 11, 14, 12, 15, 15, 15, 15, 15, 16].into_iter().enumerate() {
            got.push(l.on_feedback(ms(i as u64 + 1), id, Ok(())));
        }
        let kept = got.iter().filter(|d| matches!(d, Deliver::Sample(_))).count();
        assert_eq!(kept, 5, "10, 11, 14, 15, 16: {got:?}");
        assert_eq!(got[2], Deliver::Repeat(Miss::PollAgain), "the same id again");
        assert_eq!(got[4], Deliver::Repeat(Miss::PollAgain), "an older id late");
        // Four repeats of 15 in a row and one more poll without news.
        assert_eq!(got[9], Deliver::Repeat(Miss::PollAgain));
        assert_eq!(l.on_feedback(ms(20), 16, Ok(())), Deliver::Repeat(Miss::PollAgain));
        let c = l.counts();
        assert_eq!((c.received, c.repeats, c.frames_skipped), (12, 7, 2), "{c:?}");
        // Repeats in a row are polls without news.
        for _ in 0..3 {
            l.on_feedback(ms(21), 16, Ok(()));
        }
        assert_eq!(l.on_feedback(ms(22), 16, Ok(())), Deliver::Repeat(Miss::CheckSession));
        // Ids wrap; an id half the space away is behind, not ahead.
        let mut w = Link::new(1000.0, 1, ms(0));
        w.on_open_ok(ms(0));
        assert!(matches!(w.on_feedback(ms(1), u32::MAX, Ok(())), Deliver::Sample(_)));
        assert!(matches!(w.on_feedback(ms(2), 1, Ok(())), Deliver::Sample(_)));
        assert!(matches!(w.on_feedback(ms(3), 1u32.wrapping_add(u32::MAX / 2), Ok(())), Deliver::Repeat(_)));
        assert_eq!(w.counts().frames_skipped, 1);
        // A new session goes on with the count: the last session's last
        // frame served again is no news.
        w.on_session_lost(ms(4), "gone".into());
        w.on_open_ok(ms(5));
        assert!(matches!(w.on_feedback(ms(6), 1, Ok(())), Deliver::Repeat(_)));
        assert!(matches!(w.on_feedback(ms(7), 2, Ok(())), Deliver::Sample(_)));
        // An arm that started its count again is followed after
        // RESTART_AFTER feedbacks counting up from its new start...
        let restarted: Vec<bool> = (0..7u32)
            .map(|i| matches!(w.on_feedback(ms(10 + u64::from(i)), 100 + i, Ok(())), Deliver::Sample(_)))
            .collect();
        assert!(restarted.iter().all(|&s| s), "ahead: taken at once");
        let again: Vec<bool> = (1..=7u32)
            .map(|i| matches!(w.on_feedback(ms(20 + u64::from(i)), i, Ok(())), Deliver::Sample(_)))
            .collect();
        assert_eq!(again, [false, false, false, false, true, true, true]);
        // ...but one frame served again and again never passes for one.
        let mut r = Link::new(1000.0, 1, ms(0));
        r.on_open_ok(ms(0));
        r.on_feedback(ms(1), 50, Ok(()));
        r.on_feedback(ms(2), 60, Ok(()));
        assert!((3..40).all(|i| matches!(r.on_feedback(ms(i), 50, Ok(())), Deliver::Repeat(_))));
    }

    #[test]
    fn feedbacks_become_samples_at_the_models_rate_by_arrival() {
        let mut l = open();
        let samples: Vec<Timestamp> = (1..=100u32)
            .filter_map(|i| match l.on_feedback(ms(u64::from(i)), i, Ok(())) {
                Deliver::Sample(t) => Some(t),
                Deliver::Skip => None,
                other => panic!("{other:?}"),
            })
            .collect();
        assert_eq!(samples, [ms(1), ms(26), ms(51), ms(76)]);
    }

    #[test]
    fn an_arm_fault_is_reported_at_its_first_feedback_then_at_the_models_rate() {
        let mut l = open();
        let mut out = Vec::new();
        for i in 1..=120u32 {
            let health = if (40..100).contains(&i) { Err(fault()) } else { Ok(()) };
            out.push((i, l.on_feedback(ms(u64::from(i)), i, health.as_ref().map(|_| ()))));
        }
        let faults: Vec<u32> =
            out.iter().filter(|(_, d)| matches!(d, Deliver::ArmFault(_))).map(|&(i, _)| i).collect();
        // At 40 (between slots: at once), then at the slots 51 and 76
        // only, not at the feedbacks between them.
        assert_eq!(faults, [40, 51, 76]);
        assert_eq!(out[39].1, Deliver::ArmFault(ms(40)));
        let samples: Vec<u32> =
            out.iter().filter(|(_, d)| matches!(d, Deliver::Sample(_))).map(|&(i, _)| i).collect();
        assert_eq!(samples, [1, 26, 101]);
        // Logged once each way.
        assert_eq!(l.state(), &LinkState::Up);
    }

    #[test]
    fn malformed_feedback_is_counted_and_a_bad_sample_at_a_slot() {
        let mut l = open();
        let bad = Refused::Malformed("feedback 3 has no base feedback (the arm's state is unknown)".into());
        let mut out = Vec::new();
        for i in 1..=30u32 {
            out.push(l.on_feedback(ms(u64::from(i)), i, Err(&bad)));
        }
        assert_eq!(l.counts().malformed, 30);
        assert_eq!(out[0], Deliver::Malformed(ms(1)));
        assert_eq!(out[25], Deliver::Malformed(ms(26)));
        assert_eq!(out.iter().filter(|d| **d == Deliver::Skip).count(), 28);
        assert_eq!(l.take_change(), Some(LinkState::Bad(bad.to_string())));
        assert_eq!(l.take_change(), None, "one line for the run");
    }
}
