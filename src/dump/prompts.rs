//! The receiver's prompts while a lab records its own data set, as the
//! paper's data-collection interface gave them: which action to perform
//! next, when to perform it, when the trial is over. A pure state machine:
//! the time (log-time nanoseconds) and the operator's keys are passed in;
//! the prompts to show and the trial annotations to write come out.
//!
//! An annotation is written when its trial starts, with its times planned
//! then (the go prompt after `approach`, the end after `action`): a replay
//! meets it before the trial's samples, as it meets a simulator's, and a
//! recorder killed mid-trial has already written it.

use std::time::Duration;

use crate::domain::ActionClass;
use crate::msgs::trial::{Expected, TrialAnnotation};
use crate::rng::SplitMix64;

/// How a recording session runs.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Protocol {
    /// Each action once per repeat.
    pub actions: Vec<ActionClass>,
    pub repeats: u32,
    /// Shuffles each repeat's block of actions (the same seed, the same
    /// order); `None` keeps the given order.
    pub shuffle_seed: Option<u64>,
    pub subject: String,
    /// From the object being presented to the go prompt.
    pub approach: Duration,
    /// How long the receiver acts.
    pub action: Duration,
    /// Trials start by themselves this long after the previous one ends;
    /// `None`: when the operator presses Enter.
    pub auto_gap: Option<Duration>,
}

impl Protocol {
    /// The trial order: `repeats` blocks, each holding every action once, so
    /// that a session stopped early is still balanced up to its last block.
    pub fn order(&self) -> Vec<ActionClass> {
        let mut out = Vec::with_capacity(self.actions.len() * self.repeats as usize);
        for block in 0..self.repeats {
            let mut actions = self.actions.clone();
            if let Some(seed) = self.shuffle_seed {
                // Fisher-Yates with one seeded generator per block.
                let mut rng = SplitMix64::at(seed, 0x7072_6f6d_7074, u64::from(block));
                for i in (1..actions.len()).rev() {
                    let j = (rng.next_u64() % (i as u64 + 1)) as usize;
                    actions.swap(i, j);
                }
            }
            out.extend(actions);
        }
        out
    }
}

/// What the operator typed (one line).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Key {
    /// Enter: the object is presented, start the trial.
    Start,
    /// `s`: leave the next trial out.
    Skip,
    /// `q`: stop (after the trial under way, if any).
    Quit,
}

impl Key {
    pub fn parse(line: &str) -> Option<Key> {
        match line.trim() {
            "" => Some(Key::Start),
            "s" | "skip" => Some(Key::Skip),
            "q" | "quit" => Some(Key::Quit),
            _ => None,
        }
    }
}

/// Something to show, or to write.
#[derive(Clone, Debug, PartialEq)]
pub enum Event {
    /// The next trial, waiting for the operator (or starting by itself).
    Next {
        trial: u32,
        number: usize,
        of: usize,
        action: ActionClass,
        auto_in: Option<Duration>,
    },
    /// The object is presented; the receiver gets ready.
    Presented {
        trial: u32,
        action: ActionClass,
        go_in: Duration,
    },
    /// The receiver performs the action now.
    Go {
        trial: u32,
        action: ActionClass,
        lasting: Duration,
    },
    /// The trial's time is up.
    Done {
        trial: u32,
    },
    Skipped {
        trial: u32,
        action: ActionClass,
    },
    /// A key that does nothing now, and why.
    Ignored(&'static str),
    /// `q` during a trial: the session ends when it does.
    QuitAfterTrial {
        trial: u32,
    },
    /// Write this annotation now (its trial has just started).
    Annotation(TrialAnnotation),
    /// The session is over: every trial done, skipped, or quit.
    Finished {
        recorded: usize,
        skipped: usize,
        left: usize,
    },
}

impl std::fmt::Display for Event {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let up = |a: &ActionClass| a.name().to_uppercase();
        match self {
            Event::Next { trial, number, of, action, auto_in: None } => write!(
                f,
                "trial {trial} ({number}/{of}): next action {}. Press Enter when the object is presented \
                 (s: skip, q: quit)",
                up(action)
            ),
            Event::Next { trial, number, of, action, auto_in: Some(d) } => write!(
                f,
                "trial {trial} ({number}/{of}): next action {}, starting in {:.1} s (q: quit)",
                up(action),
                d.as_secs_f64()
            ),
            Event::Presented { trial, action, go_in } => {
                write!(
                    f,
                    "trial {trial}: object presented; get ready to {} in {:.1} s",
                    up(action),
                    go_in.as_secs_f64()
                )
            }
            Event::Go { trial, action, lasting } => {
                write!(f, "trial {trial}: {} NOW ({:.1} s)", up(action), lasting.as_secs_f64())
            }
            Event::Done { trial } => write!(f, "trial {trial}: done"),
            Event::Skipped { trial, action } => write!(f, "trial {trial} ({action}): skipped"),
            Event::Ignored(why) => write!(f, "key ignored: {why}"),
            Event::QuitAfterTrial { trial } => write!(f, "stopping after trial {trial}"),
            Event::Annotation(a) => write!(f, "trial {} annotated: {} ({:?})", a.trial, a.action, a.expected),
            Event::Finished { recorded, skipped, left } => {
                write!(f, "session over: {recorded} trials recorded, {skipped} skipped, {left} not reached")
            }
        }
    }
}

#[derive(Clone, Debug)]
enum State {
    Waiting { since_ns: u64 },
    Presented(TrialAnnotation),
    Acting(TrialAnnotation),
    Finished,
}

/// One recording session's prompts.
#[derive(Clone, Debug)]
pub struct PromptSession {
    protocol: Protocol,
    order: Vec<ActionClass>,
    next: usize,
    state: State,
    quitting: bool,
    recorded: usize,
    skipped: usize,
}

impl PromptSession {
    /// A session whose first trial is announced at `now_ns`.
    pub fn new(protocol: Protocol, now_ns: u64) -> (Self, Vec<Event>) {
        let order = protocol.order();
        let mut s = PromptSession {
            protocol,
            order,
            next: 0,
            state: State::Waiting { since_ns: now_ns },
            quitting: false,
            recorded: 0,
            skipped: 0,
        };
        let mut events = Vec::new();
        s.announce_or_finish(now_ns, &mut events);
        (s, events)
    }

    pub fn is_finished(&self) -> bool {
        matches!(self.state, State::Finished)
    }

    /// The trials planned, in order.
    pub fn order(&self) -> &[ActionClass] {
        &self.order
    }

    pub fn key(&mut self, key: Key, now_ns: u64) -> Vec<Event> {
        let mut events = Vec::new();
        match (&self.state, key) {
            (State::Finished, _) => {}
            (State::Waiting { .. }, Key::Start) if self.protocol.auto_gap.is_none() => {
                self.start(now_ns, &mut events)
            }
            (State::Waiting { .. }, Key::Start) => events.push(Event::Ignored("trials start by themselves")),
            (State::Waiting { .. }, Key::Skip) => {
                events.push(Event::Skipped { trial: self.next as u32, action: self.order[self.next] });
                self.skipped += 1;
                self.next += 1;
                self.state = State::Waiting { since_ns: now_ns };
                self.announce_or_finish(now_ns, &mut events);
            }
            (State::Waiting { .. }, Key::Quit) => self.finish(&mut events),
            (State::Presented(a) | State::Acting(a), Key::Quit) => {
                if !self.quitting {
                    events.push(Event::QuitAfterTrial { trial: a.trial });
                }
                self.quitting = true;
            }
            (State::Presented(_) | State::Acting(_), _) => {
                events.push(Event::Ignored("a trial is under way (q stops after it)"))
            }
        }
        events.extend(self.tick(now_ns));
        events
    }

    /// Moves the session on to `now_ns`.
    pub fn tick(&mut self, now_ns: u64) -> Vec<Event> {
        let mut events = Vec::new();
        // A late tick can cross several boundaries at once.
        loop {
            match &self.state {
                State::Waiting { since_ns } => match self.protocol.auto_gap {
                    Some(gap) if now_ns >= since_ns.saturating_add(nanos(gap)) => {
                        self.start(now_ns, &mut events)
                    }
                    _ => break,
                },
                State::Presented(a) if now_ns >= a.action_start_ns => {
                    events.push(Event::Go {
                        trial: a.trial,
                        action: a.action,
                        lasting: self.protocol.action,
                    });
                    self.state = State::Acting(a.clone());
                }
                State::Acting(a) if now_ns >= a.end_ns => {
                    events.push(Event::Done { trial: a.trial });
                    self.recorded += 1;
                    self.next += 1;
                    self.state = State::Waiting { since_ns: a.end_ns };
                    if self.quitting {
                        self.finish(&mut events);
                    } else {
                        self.announce_or_finish(now_ns, &mut events);
                    }
                }
                State::Presented(_) | State::Acting(_) | State::Finished => break,
            }
        }
        events
    }

    fn start(&mut self, now_ns: u64, events: &mut Vec<Event>) {
        let action = self.order[self.next];
        let action_start_ns = now_ns.saturating_add(nanos(self.protocol.approach));
        let a = TrialAnnotation {
            trial: self.next as u32,
            subject: self.protocol.subject.clone(),
            action,
            start_ns: now_ns,
            action_start_ns,
            end_ns: action_start_ns.saturating_add(nanos(self.protocol.action)),
            // Nobody watches for the touch during a prompted recording.
            contact_ns: None,
            force_onset_ns: None,
            peak_force_n: None,
            object_mass_kg: None,
            expected: if action.is_receiving() { Expected::Release } else { Expected::Hold },
        };
        events.push(Event::Annotation(a.clone()));
        events.push(Event::Presented { trial: a.trial, action, go_in: self.protocol.approach });
        self.state = State::Presented(a);
    }

    fn announce_or_finish(&mut self, now_ns: u64, events: &mut Vec<Event>) {
        let Some(&action) = self.order.get(self.next) else {
            self.finish(events);
            return;
        };
        let auto_in = self.protocol.auto_gap.map(|gap| {
            let State::Waiting { since_ns } = self.state else { return gap };
            Duration::from_nanos(since_ns.saturating_add(nanos(gap)).saturating_sub(now_ns))
        });
        events.push(Event::Next {
            trial: self.next as u32,
            number: self.next + 1,
            of: self.order.len(),
            action,
            auto_in,
        });
    }

    fn finish(&mut self, events: &mut Vec<Event>) {
        self.state = State::Finished;
        events.push(Event::Finished {
            recorded: self.recorded,
            skipped: self.skipped,
            left: self.order.len() - self.next.min(self.order.len()),
        });
    }
}

fn nanos(d: Duration) -> u64 {
    u64::try_from(d.as_nanos()).unwrap_or(u64::MAX)
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: u64 = 1_000_000_000;

    fn protocol(auto_gap: Option<Duration>) -> Protocol {
        Protocol {
            actions: vec![ActionClass::Pull, ActionClass::Push, ActionClass::Hold],
            repeats: 1,
            shuffle_seed: None,
            subject: "s01".into(),
            approach: Duration::from_secs(1),
            action: Duration::from_secs(2),
            auto_gap,
        }
    }

    fn annotations(events: &[Event]) -> Vec<TrialAnnotation> {
        events
            .iter()
            .filter_map(|e| match e {
                Event::Annotation(a) => Some(a.clone()),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn enter_starts_a_trial_whose_annotation_is_written_at_once_with_its_planned_times() {
        let (mut p, first) = PromptSession::new(protocol(None), 10 * S);
        assert!(matches!(
            first[..],
            [Event::Next { trial: 0, number: 1, of: 3, action: ActionClass::Pull, .. }]
        ));
        // Nothing happens without the operator.
        assert!(p.tick(100 * S).is_empty());
        let e = p.key(Key::Start, 100 * S);
        let a = &annotations(&e)[0];
        assert_eq!((a.trial, a.action, a.subject.as_str()), (0, ActionClass::Pull, "s01"));
        assert_eq!((a.start_ns, a.action_start_ns, a.end_ns), (100 * S, 101 * S, 103 * S));
        assert_eq!(a.expected, Expected::Release);
        assert!(a.to_marker().is_ok(), "the replay must accept it");
        assert!(p.tick(101 * S - 1).is_empty());
        assert!(matches!(p.tick(101 * S)[..], [Event::Go { trial: 0, action: ActionClass::Pull, .. }]));
        let e = p.tick(103 * S);
        assert!(matches!(
            e[..],
            [Event::Done { trial: 0 }, Event::Next { trial: 1, action: ActionClass::Push, .. }]
        ));
        // The push trial expects a hold.
        let e = p.key(Key::Start, 110 * S);
        assert_eq!(annotations(&e)[0].expected, Expected::Hold);
    }

    #[test]
    fn skip_and_quit_end_the_session_with_its_counts() {
        let (mut p, _) = PromptSession::new(protocol(None), 0);
        let e = p.key(Key::Skip, S);
        assert!(matches!(e[..], [Event::Skipped { trial: 0, .. }, Event::Next { trial: 1, .. }]));
        p.key(Key::Start, 2 * S);
        // Keys during a trial: Enter and skip do nothing, quit waits for its end.
        assert!(matches!(p.key(Key::Start, 2 * S)[..], [Event::Ignored(_)]));
        assert!(matches!(
            p.key(Key::Quit, 3 * S)[..],
            [Event::QuitAfterTrial { trial: 1 }, Event::Go { .. }]
        ));
        assert!(!p.is_finished());
        let e = p.tick(5 * S);
        assert!(matches!(
            e[..],
            [Event::Done { trial: 1 }, Event::Finished { recorded: 1, skipped: 1, left: 1 }]
        ));
        assert!(p.is_finished());
        assert!(p.key(Key::Start, 6 * S).is_empty(), "a finished session takes no more keys");
    }

    #[test]
    fn auto_mode_runs_every_trial_back_to_back_even_from_a_late_tick() {
        let (mut p, first) = PromptSession::new(protocol(Some(Duration::from_millis(500))), 0);
        assert!(matches!(first[..], [Event::Next { auto_in: Some(_), .. }]));
        assert!(matches!(p.key(Key::Start, 0)[..], [Event::Ignored(_)]));
        // One tick long after: every boundary crossed in order.
        let e = p.tick(3 * S / 2);
        let a = annotations(&e);
        assert_eq!(a.len(), 1);
        assert_eq!(a[0].start_ns, 3 * S / 2, "a trial starts when it is noticed, never in the past");
        let mut all = a;
        let mut t = 3 * S / 2;
        while !p.is_finished() {
            t += S / 10;
            all.extend(annotations(&p.tick(t)));
        }
        assert_eq!(all.iter().map(|a| a.action).collect::<Vec<_>>(), protocol(None).actions);
        for w in all.windows(2) {
            assert!(w[1].start_ns >= w[0].end_ns + S / 2, "the gap between trials holds: {w:?}");
        }
    }

    #[test]
    fn shuffled_blocks_hold_every_action_once_and_follow_the_seed() {
        let mut proto = protocol(None);
        proto.actions = ActionClass::ALL.to_vec();
        proto.repeats = 4;
        proto.shuffle_seed = Some(7);
        let order = proto.order();
        assert_eq!(order.len(), 24);
        for block in order.chunks(6) {
            let mut b = block.to_vec();
            b.sort_by_key(|a| a.index());
            assert_eq!(b, ActionClass::ALL.to_vec());
        }
        assert_eq!(order, proto.order(), "same seed, same order");
        assert_ne!(order[..6], order[6..12], "blocks are shuffled apart");
        proto.shuffle_seed = Some(8);
        assert_ne!(order, proto.order());
    }

    #[test]
    fn keys_parse_from_lines() {
        assert_eq!(Key::parse("\n"), Some(Key::Start));
        assert_eq!(Key::parse(" s "), Some(Key::Skip));
        assert_eq!(Key::parse("quit"), Some(Key::Quit));
        assert_eq!(Key::parse("x"), None);
    }
}
