use super::*;
use crate::domain::ActionClass;
use proptest::prelude::*;

const MS: u64 = 1_000_000;

fn cfg(mode: FusionMode) -> FsmConfig {
    FsmConfig {
        mode,
        release_threshold: 0.8,
        confirm_windows: 3,
        confirm_frames: 3,
        sync_tolerance_ns: 100 * MS,
        torque_stale_ns: 100 * MS,
        vision_stale_ns: 200 * MS,
        startup_timeout_ns: 5000 * MS,
        fault_recovery_ns: 1000 * MS,
        release_ack_timeout_ns: 3000 * MS,
    }
}

fn t(ms: u64) -> Timestamp {
    Timestamp::from_millis(ms)
}

fn torque(class: ActionClass, p: f32, at_ms: u64) -> Event {
    let mut probs = [(1.0 - p) / 5.0; ActionClass::COUNT];
    probs[class.index()] = p;
    Event::Torque(TorqueVerdict::from_probabilities(probs, t(at_ms)))
}

fn vision(grasped: bool, at_ms: u64) -> Event {
    Event::Vision(VisionVerdict::new(t(at_ms), grasped, true))
}

/// A harness that feeds events at the time they carry and records commands.
struct Run {
    fsm: Fsm,
    commands: Vec<(u64, HandCommand)>,
}

impl Run {
    fn new(mode: FusionMode) -> Self {
        Run { fsm: Fsm::new(cfg(mode), t(0)), commands: vec![] }
    }
    fn at(&mut self, now_ms: u64, e: Event) -> Option<HandCommand> {
        let c = self.fsm.step(e, t(now_ms));
        if let Some(c) = c {
            self.commands.push((now_ms, c));
        }
        c
    }
    /// 40 Hz torque verdicts and 30 Hz-ish vision verdicts from `from` to `to` ms.
    fn stream(&mut self, from: u64, to: u64, class: ActionClass, p: f32, grasped: bool) {
        let mut ms = from;
        while ms < to {
            if ms % 25 == 0 {
                self.at(ms, torque(class, p, ms));
            }
            if ms % 33 == 0 {
                self.at(ms, vision(grasped, ms));
            }
            ms += 1;
        }
    }
    fn state(&self) -> State {
        self.fsm.state()
    }
}

/// Brings a fusion FSM to Presenting with fresh no-action data.
fn presenting(mode: FusionMode) -> Run {
    let mut r = Run::new(mode);
    r.stream(0, 200, ActionClass::NoAction, 0.95, false);
    assert_eq!(r.state(), State::Presenting);
    r
}

#[test]
fn waiting_until_every_input_is_fresh() {
    let mut r = Run::new(FusionMode::Fusion);
    assert_eq!(r.at(10, torque(ActionClass::NoAction, 0.9, 10)), None);
    assert_eq!(r.state(), State::Waiting, "vision not yet seen");
    r.at(20, vision(false, 20));
    assert_eq!(r.state(), State::Presenting);
    assert_eq!(r.fsm.transition().unwrap().cause, Cause::InputsFresh);
}

#[test]
fn torque_only_mode_does_not_wait_for_vision() {
    let mut r = Run::new(FusionMode::TorqueOnly);
    r.at(10, torque(ActionClass::NoAction, 0.9, 10));
    assert_eq!(r.state(), State::Presenting);
}

#[test]
fn no_data_within_startup_timeout_is_a_fault() {
    let mut r = Run::new(FusionMode::Fusion);
    r.at(4000, Event::Tick);
    assert_eq!(r.state(), State::Waiting);
    r.at(5001, Event::Tick);
    assert_eq!(r.state(), State::Fault);
    assert_eq!(r.fsm.fault(), Some(FaultReason::NoData));
}

#[test]
fn fusion_releases_after_confirm_windows_of_pull_and_grasp() {
    let mut r = presenting(FusionMode::Fusion);
    r.at(200, vision(true, 200));
    assert_eq!(r.state(), State::Contact);
    assert_eq!(r.at(225, torque(ActionClass::Pull, 0.9, 225)), None);
    assert_eq!(r.at(250, torque(ActionClass::Hold, 0.9, 250)), None);
    assert_eq!(r.fsm.confirmations(), 2);
    assert_eq!(r.at(275, torque(ActionClass::PullUp, 0.9, 275)), Some(HandCommand::Release));
    assert_eq!(r.state(), State::Releasing);
    assert_eq!(r.fsm.transition().unwrap().cause, Cause::ReleaseConfirmed);
    assert_eq!(r.at(400, Event::ReleaseDone { ok: true }), None);
    assert_eq!(r.state(), State::Released);
    // Further evidence does not release twice.
    r.stream(400, 800, ActionClass::Pull, 0.99, true);
    assert_eq!(r.commands, vec![(275, HandCommand::Release)]);
}

#[test]
fn fusion_never_releases_on_pull_without_grasp() {
    let mut r = presenting(FusionMode::Fusion);
    r.stream(200, 3000, ActionClass::Pull, 0.99, false);
    assert!(r.commands.is_empty());
    assert_eq!(r.state(), State::Contact);
}

#[test]
fn fusion_never_releases_on_grasp_with_push_or_bump_or_no_action() {
    for class in [ActionClass::Push, ActionClass::Bump, ActionClass::NoAction] {
        let mut r = presenting(FusionMode::Fusion);
        r.stream(200, 3000, class, 0.99, true);
        assert!(r.commands.is_empty(), "{class}");
    }
}

#[test]
fn low_confidence_does_not_confirm() {
    let mut r = presenting(FusionMode::Fusion);
    r.stream(200, 3000, ActionClass::Pull, 0.79, true);
    assert!(r.commands.is_empty());
}

#[test]
fn one_disagreeing_verdict_restarts_the_count() {
    let mut r = presenting(FusionMode::Fusion);
    r.at(200, vision(true, 200));
    r.at(225, torque(ActionClass::Pull, 0.9, 225));
    r.at(250, torque(ActionClass::Pull, 0.9, 250));
    r.at(275, torque(ActionClass::Push, 0.9, 275));
    assert_eq!(r.fsm.confirmations(), 0);
    r.at(300, vision(true, 300));
    r.at(300, torque(ActionClass::Pull, 0.9, 300));
    r.at(325, torque(ActionClass::Pull, 0.9, 325));
    assert!(r.commands.is_empty());
    assert_eq!(r.at(350, torque(ActionClass::Pull, 0.9, 350)), Some(HandCommand::Release));
}

#[test]
fn verdicts_out_of_sync_do_not_pair() {
    let mut r = presenting(FusionMode::Fusion);
    // A grasped frame 150 ms older than the torque windows: fresh (< 200 ms)
    // but beyond the 100 ms sync tolerance.
    r.at(200, vision(true, 200));
    for ms in [350, 375, 390] {
        r.at(ms, torque(ActionClass::Pull, 0.95, ms));
    }
    assert!(r.commands.is_empty());
    assert_eq!(r.fsm.confirmations(), 0);
}

#[test]
fn torque_only_releases_on_torque_alone() {
    let mut r = presenting(FusionMode::TorqueOnly);
    r.stream(200, 300, ActionClass::Hold, 0.9, false);
    assert_eq!(r.commands.len(), 1);
    assert_eq!(r.state(), State::Releasing);
}

#[test]
fn vision_only_releases_on_grasp_even_when_pushed() {
    let mut r = presenting(FusionMode::VisionOnly);
    r.stream(200, 400, ActionClass::Push, 0.99, true);
    assert_eq!(r.commands.len(), 1, "vision cannot tell push from pull");
}

#[test]
fn stale_torque_is_a_fault_and_recovery_needs_fresh_data_for_the_recovery_time() {
    let mut r = presenting(FusionMode::Fusion);
    // Vision keeps coming; torque stops at 175 ms.
    let mut ms = 200;
    while ms < 400 {
        r.at(ms, vision(true, ms));
        ms += 33;
    }
    assert_eq!(r.state(), State::Fault);
    assert_eq!(r.fsm.fault(), Some(FaultReason::TorqueStale));
    // Fresh data again from 400 ms: still fault until 1000 ms of health.
    r.stream(400, 1390, ActionClass::Pull, 0.99, true);
    assert_eq!(r.state(), State::Fault);
    assert!(r.commands.is_empty(), "never release in fault");
    r.stream(1390, 1450, ActionClass::NoAction, 0.9, false);
    assert_eq!(r.state(), State::Presenting);
    // Evidence must accumulate afresh after recovery.
    assert_eq!(r.fsm.confirmations(), 0);
}

#[test]
fn stale_vision_is_a_fault_in_fusion_but_not_in_torque_only() {
    let mut r = presenting(FusionMode::Fusion);
    let mut torque_only = presenting(FusionMode::TorqueOnly);
    for ms in (200..500).step_by(25) {
        r.at(ms, torque(ActionClass::Pull, 0.9, ms));
        torque_only.at(ms, torque(ActionClass::NoAction, 0.9, ms));
    }
    assert_eq!(r.fsm.fault(), Some(FaultReason::VisionStale));
    assert!(r.commands.is_empty());
    assert_eq!(torque_only.state(), State::Presenting);
}

#[test]
fn tick_detects_staleness_without_other_events() {
    let mut r = presenting(FusionMode::Fusion);
    r.at(250, Event::Tick);
    assert_eq!(r.state(), State::Presenting);
    r.at(290, Event::Tick);
    assert_eq!(r.state(), State::Fault, "last torque at 175 ms is older than 100 ms");
}

#[test]
fn malformed_probabilities_are_a_model_fault() {
    let mut r = presenting(FusionMode::Fusion);
    let mut probs = [0.0f32; ActionClass::COUNT];
    probs[0] = f32::NAN;
    r.at(200, Event::Torque(TorqueVerdict::from_probabilities(probs, t(200))));
    assert_eq!(r.fsm.fault(), Some(FaultReason::ModelError));
    let mut r = presenting(FusionMode::Fusion);
    r.at(200, Event::Torque(TorqueVerdict::from_probabilities([0.9, 0.9, 0.0, 0.0, 0.0, 0.0], t(200))));
    assert_eq!(r.fsm.fault(), Some(FaultReason::ModelError));
}

#[test]
fn verdicts_from_the_future_or_going_back_are_faults() {
    let mut r = presenting(FusionMode::Fusion);
    r.at(200, torque(ActionClass::Pull, 0.9, 250));
    assert_eq!(r.fsm.fault(), Some(FaultReason::VerdictTimeline));
    let mut r = presenting(FusionMode::Fusion);
    r.at(200, vision(true, 100));
    assert_eq!(r.fsm.fault(), Some(FaultReason::VerdictTimeline));
    let mut r = presenting(FusionMode::Fusion);
    r.at(200, torque(ActionClass::Pull, 0.9, 175));
    assert_eq!(r.fsm.fault(), Some(FaultReason::VerdictTimeline), "same window twice");
}

#[test]
fn upstream_fault_holds_and_a_new_fault_restarts_recovery() {
    let mut r = presenting(FusionMode::Fusion);
    r.at(200, Event::Fault(FaultReason::TorqueInvalid));
    assert_eq!(r.state(), State::Fault);
    assert_eq!(r.fsm.transition().unwrap().cause, Cause::Fault(FaultReason::TorqueInvalid));
    r.stream(200, 900, ActionClass::NoAction, 0.9, false);
    r.at(900, Event::Fault(FaultReason::TorqueTimeline));
    assert_eq!(r.fsm.fault(), Some(FaultReason::TorqueTimeline));
    r.stream(900, 1800, ActionClass::NoAction, 0.9, false);
    assert_eq!(r.state(), State::Fault, "recovery restarted at 900 ms");
    r.stream(1800, 1950, ActionClass::NoAction, 0.9, false);
    assert_eq!(r.state(), State::Presenting);
}

#[test]
fn hand_error_during_release_holds_and_latches_until_rearm() {
    let mut r = presenting(FusionMode::Fusion);
    r.stream(200, 350, ActionClass::Pull, 0.9, true);
    assert_eq!(r.state(), State::Releasing);
    assert_eq!(r.at(360, Event::ReleaseDone { ok: false }), Some(HandCommand::Hold));
    assert_eq!(r.fsm.fault(), Some(FaultReason::HandError));
    r.stream(360, 3000, ActionClass::NoAction, 0.9, false);
    assert_eq!(r.state(), State::Fault, "latched despite healthy inputs");
    r.at(3000, Event::Rearm);
    assert_eq!(r.state(), State::Fault);
    r.stream(3000, 4050, ActionClass::NoAction, 0.9, false);
    assert_eq!(r.state(), State::Presenting);
}

#[test]
fn hand_silence_past_the_ack_timeout_is_a_fault() {
    let mut r = presenting(FusionMode::Fusion);
    r.stream(200, 350, ActionClass::Pull, 0.9, true);
    assert_eq!(r.state(), State::Releasing);
    // Sensor faults during a committed release are not acted on...
    assert_eq!(r.at(400, Event::Fault(FaultReason::TorqueStale)), None);
    assert_eq!(r.state(), State::Releasing);
    r.at(3000, Event::Tick);
    assert_eq!(r.state(), State::Releasing);
    // ...but the hand not answering is.
    assert_eq!(r.at(3400, Event::Tick), Some(HandCommand::Hold));
    assert_eq!(r.fsm.fault(), Some(FaultReason::HandTimeout));
}

#[test]
fn late_ack_after_timeout_does_not_release() {
    let mut r = presenting(FusionMode::Fusion);
    r.stream(200, 350, ActionClass::Pull, 0.9, true);
    r.at(3400, Event::Tick);
    assert_eq!(r.state(), State::Fault);
    assert_eq!(r.at(3500, Event::ReleaseDone { ok: true }), None);
    assert_eq!(r.state(), State::Fault);
}

#[test]
fn rearm_after_release_presents_again() {
    let mut r = presenting(FusionMode::Fusion);
    r.stream(200, 350, ActionClass::Pull, 0.9, true);
    r.at(350, Event::ReleaseDone { ok: true });
    r.stream(350, 1000, ActionClass::NoAction, 0.9, false);
    assert_eq!(r.state(), State::Released, "faults and data do not matter once released");
    r.at(1000, Event::Rearm);
    assert_eq!(r.state(), State::Presenting);
    assert_eq!(r.fsm.transition().unwrap().cause, Cause::Rearmed);
    r.stream(1000, 1150, ActionClass::Pull, 0.9, true);
    assert_eq!(r.commands.len(), 2);
}

#[test]
fn contact_is_seen_and_lost() {
    let mut r = presenting(FusionMode::Fusion);
    r.stream(200, 300, ActionClass::Bump, 0.9, false);
    assert_eq!(r.state(), State::Contact);
    let mut lost = None;
    for ms in (300..400).step_by(25) {
        r.at(ms, torque(ActionClass::NoAction, 0.9, ms));
        if let Some(tr) = r.fsm.transition() {
            lost = Some(tr);
        }
    }
    assert_eq!(r.state(), State::Presenting);
    let lost = lost.expect("a transition");
    assert_eq!((lost.from, lost.to, lost.cause), (State::Contact, State::Presenting, Cause::ContactLost));
}

#[test]
fn hold_failure_is_a_latched_hand_fault() {
    let mut r = presenting(FusionMode::Fusion);
    r.at(200, Event::HoldFailed);
    assert_eq!(r.fsm.fault(), Some(FaultReason::HandError));
}

// ---- property test -----------------------------------------------------

#[derive(Clone, Debug)]
enum Gen {
    Torque { dt_ms: u64, class: usize, p: f32, age_ms: u64, nan: bool },
    Vision { dt_ms: u64, grasped: bool, age_ms: u64 },
    Tick { dt_ms: u64 },
    Fault { dt_ms: u64, reason: usize },
    Done { dt_ms: u64, ok: bool },
    Rearm { dt_ms: u64 },
}

fn gen_event() -> impl Strategy<Value = Gen> {
    prop_oneof![
        6 => (0u64..40, 0usize..6, 0.0f32..1.0, 0u64..250, proptest::bool::weighted(0.02))
            .prop_map(|(dt_ms, class, p, age_ms, nan)| Gen::Torque { dt_ms, class, p, age_ms, nan }),
        4 => (0u64..50, any::<bool>(), 0u64..300).prop_map(|(dt_ms, grasped, age_ms)| Gen::Vision { dt_ms, grasped, age_ms }),
        2 => (0u64..200).prop_map(|dt_ms| Gen::Tick { dt_ms }),
        1 => (0u64..50, 0usize..11).prop_map(|(dt_ms, reason)| Gen::Fault { dt_ms, reason }),
        1 => (0u64..50, any::<bool>()).prop_map(|(dt_ms, ok)| Gen::Done { dt_ms, ok }),
        1 => (0u64..50).prop_map(|dt_ms| Gen::Rearm { dt_ms }),
    ]
}

const REASONS: [FaultReason; 11] = [
    FaultReason::NoData,
    FaultReason::TorqueStale,
    FaultReason::VisionStale,
    FaultReason::TorqueInvalid,
    FaultReason::TorqueTimeline,
    FaultReason::ModelError,
    FaultReason::VerdictTimeline,
    FaultReason::VisionError,
    FaultReason::HandError,
    FaultReason::HandTimeout,
    FaultReason::ThreadStalled,
];

proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]

    /// Fusion mode: no input sequence releases without a fresh grasped vision
    /// verdict AND `confirm_windows` fresh receiving torque verdicts in a row,
    /// each within the sync tolerance of that vision verdict; never twice
    /// without a rearm; never sooner than the recovery time after a fault.
    #[test]
    fn fusion_never_releases_without_both_fresh_verdicts(events in proptest::collection::vec(gen_event(), 1..400)) {
        let c = cfg(FusionMode::Fusion);
        let mut fsm = Fsm::new(c, t(0));
        let mut now = 0u64;
        let mut last_vision: Option<VisionVerdict> = None;
        let mut recent_torque: Vec<TorqueVerdict> = vec![];
        let mut released_since_rearm = false;
        let mut last_fault_ms: Option<u64> = None;
        for g in events {
            let (dt, event) = match g {
                Gen::Torque { dt_ms, class, p, age_ms, nan } => {
                    let mut probs = [(1.0 - p) / 5.0; ActionClass::COUNT];
                    probs[class] = if nan { f32::NAN } else { p };
                    let end = t((now + dt_ms).saturating_sub(age_ms));
                    (dt_ms, Event::Torque(TorqueVerdict::from_probabilities(probs, end)))
                }
                Gen::Vision { dt_ms, grasped, age_ms } => {
                    let at = t((now + dt_ms).saturating_sub(age_ms));
                    (dt_ms, Event::Vision(VisionVerdict::new(at, grasped, true)))
                }
                Gen::Tick { dt_ms } => (dt_ms, Event::Tick),
                Gen::Fault { dt_ms, reason } => (dt_ms, Event::Fault(REASONS[reason])),
                Gen::Done { dt_ms, ok } => (dt_ms, Event::ReleaseDone { ok }),
                Gen::Rearm { dt_ms } => (dt_ms, Event::Rearm),
            };
            now += dt;
            match event {
                Event::Vision(v) => last_vision = Some(v),
                Event::Torque(v) => recent_torque.push(v),
                Event::Fault(_) => last_fault_ms = Some(now),
                Event::Rearm => released_since_rearm = false,
                _ => {}
            }
            let cmd = fsm.step(event, t(now));
            if cmd == Some(HandCommand::Release) {
                prop_assert!(matches!(event, Event::Torque(_)), "release on {event:?}");
                prop_assert!(!released_since_rearm, "second release without rearm");
                released_since_rearm = true;
                let vis = last_vision.expect("a vision verdict");
                prop_assert!(vis.grasped);
                prop_assert!(vis.frame_time <= t(now));
                prop_assert!(t(now).saturating_since(vis.frame_time) <= ns(c.vision_stale_ns));
                let n = c.confirm_windows as usize;
                prop_assert!(recent_torque.len() >= n);
                for v in &recent_torque[recent_torque.len() - n..] {
                    prop_assert!(v.is_well_formed());
                    prop_assert!(v.class.is_receiving());
                    prop_assert!(v.probability(v.class) >= c.release_threshold);
                    prop_assert!(v.window_end <= t(now));
                }
                let newest = recent_torque.last().unwrap();
                prop_assert!(t(now).saturating_since(newest.window_end) <= ns(c.torque_stale_ns));
                prop_assert!(newest.window_end.abs_diff(vis.frame_time) <= ns(c.sync_tolerance_ns));
                if let Some(f) = last_fault_ms {
                    prop_assert!(now - f >= c.fault_recovery_ns / MS, "released {} ms after a fault", now - f);
                }
            }
        }
    }

    /// Whatever happens, the FSM never panics and a fault state is never
    /// left by anything but recovery or rearm paths.
    #[test]
    fn every_mode_survives_any_sequence(mode in 0usize..3, events in proptest::collection::vec(gen_event(), 1..200)) {
        let mode = [FusionMode::Fusion, FusionMode::TorqueOnly, FusionMode::VisionOnly][mode];
        let mut fsm = Fsm::new(cfg(mode), t(0));
        let mut now = 0;
        for g in events {
            let (dt, e) = match g {
                Gen::Torque { dt_ms, class, p, .. } => {
                    let mut probs = [(1.0 - p) / 5.0; ActionClass::COUNT];
                    probs[class] = p;
                    (dt_ms, Event::Torque(TorqueVerdict::from_probabilities(probs, t(now + dt_ms))))
                }
                Gen::Vision { dt_ms, grasped, .. } => (dt_ms, Event::Vision(VisionVerdict::new(t(now + dt_ms), grasped, true))),
                Gen::Tick { dt_ms } => (dt_ms, Event::Tick),
                Gen::Fault { dt_ms, reason } => (dt_ms, Event::Fault(REASONS[reason])),
                Gen::Done { dt_ms, ok } => (dt_ms, Event::ReleaseDone { ok }),
                Gen::Rearm { dt_ms } => (dt_ms, Event::Rearm),
            };
            now += dt;
            let before = fsm.state();
            fsm.step(e, t(now));
            if before == State::Fault && fsm.state() != State::Fault {
                let cause = fsm.transition().map(|t| t.cause);
                prop_assert_eq!(cause, Some(Cause::Recovered));
            }
            if fsm.state() == State::Fault {
                prop_assert!(fsm.fault().is_some());
            }
        }
    }
}
