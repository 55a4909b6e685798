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
        // Most tests start at 0 ms and release within 300 ms: no window
        // length to wait for. The rearm and property tests use 975 ms.
        torque_window_ns: 0,
        torque_hop_ns: 25 * MS,
        torque_baseline: false,
        min_receiver_force_n: 0.7,
        push_veto_n: 1.0,
        force_noise_factor: 3.0,
    }
}

/// The default configuration's 40-sample window: 975 ms from first to last.
fn cfg_with_window(mode: FusionMode) -> FsmConfig {
    FsmConfig { torque_window_ns: 975 * MS, ..cfg(mode) }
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
            if ms.is_multiple_of(25) {
                self.at(ms, torque(class, p, ms));
            }
            if ms.is_multiple_of(33) {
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
    let mut r = Run { fsm: Fsm::new(cfg_with_window(FusionMode::Fusion), t(0)), commands: vec![] };
    // A fresh FSM, like a rearm, counts only windows wholly after it: the
    // first 975 ms cannot release.
    r.stream(0, 1200, ActionClass::Pull, 0.95, true);
    assert_eq!(r.commands, vec![(1025, HandCommand::Release)]);
    r.at(1200, Event::ReleaseDone { ok: true });
    r.stream(1200, 2000, ActionClass::Pull, 0.9, true);
    assert_eq!(r.state(), State::Released, "evidence does not matter once released");
    r.at(2000, Event::Rearm);
    assert_eq!(r.state(), State::Presenting);
    assert_eq!(r.fsm.transition().unwrap().cause, Cause::Rearmed);
    // Torque windows reaching back before the rearm, and frames taken
    // before it (the last at 1980 ms), show the previous trial: they never count.
    r.stream(2001, 2975, ActionClass::Pull, 0.9, true);
    assert_eq!(r.commands.len(), 1, "no release on windows that start before the rearm");
    // From 2975 ms the windows lie wholly after it: three of them release.
    r.stream(2975, 3100, ActionClass::Pull, 0.9, true);
    assert_eq!(r.commands, vec![(1025, HandCommand::Release), (3025, HandCommand::Release)]);
}

#[test]
fn a_missing_verdict_breaks_the_run_of_confirmations() {
    let mut r = presenting(FusionMode::Fusion);
    r.at(200, vision(true, 200));
    r.at(200, torque(ActionClass::Pull, 0.9, 200));
    r.at(225, torque(ActionClass::Pull, 0.9, 225));
    // The 250 ms verdict was dropped: 275 does not continue the run.
    r.at(260, vision(true, 260));
    assert_eq!(r.at(275, torque(ActionClass::Pull, 0.9, 275)), None);
    assert_eq!(r.fsm.confirmations(), 1);
    r.at(300, torque(ActionClass::Pull, 0.9, 300));
    assert_eq!(r.at(325, torque(ActionClass::Pull, 0.9, 325)), Some(HandCommand::Release));
}

#[test]
fn recovery_needs_data_taken_after_the_fault() {
    let mut c = cfg(FusionMode::Fusion);
    c.fault_recovery_ns = 0;
    let mut fsm = Fsm::new(c, t(0));
    fsm.step(torque(ActionClass::NoAction, 0.9, 10), t(10));
    fsm.step(vision(false, 10), t(10));
    assert_eq!(fsm.state(), State::Presenting);
    fsm.step(Event::Fault(FaultReason::ThreadStalled), t(20));
    // Inputs from before the fault are still fresh, yet prove nothing.
    fsm.step(Event::Tick, t(30));
    assert_eq!(fsm.state(), State::Fault);
    fsm.step(torque(ActionClass::NoAction, 0.9, 35), t(35));
    assert_eq!(fsm.state(), State::Fault, "vision not yet renewed");
    fsm.step(vision(false, 40), t(40));
    assert_eq!(fsm.state(), State::Presenting);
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

// ---- property tests ----------------------------------------------------

/// One generated step: time advances by `dt_ms`, then something happens.
#[derive(Clone, Debug)]
enum Gen {
    /// A torque verdict; `age_ms` is how old its window is on arrival.
    Torque {
        dt_ms: u64,
        receiving: bool,
        class: usize,
        p: f32,
        age_ms: u64,
        nan: bool,
    },
    Vision {
        dt_ms: u64,
        grasped: bool,
        age_ms: u64,
    },
    Tick {
        dt_ms: u64,
    },
    Fault {
        dt_ms: u64,
        reason: usize,
    },
    Done {
        dt_ms: u64,
        ok: bool,
    },
    Rearm {
        dt_ms: u64,
    },
}

/// Mostly well-behaved streams (ordered times, small ages) biased toward
/// grasp + pull, so that releases happen and the rule is exercised; with
/// the odd stale, NaN, out-of-order or faulty input mixed in.
fn gen_event(bias: f64) -> impl Strategy<Value = Gen> {
    // Ages below the smallest step keep times in order, mostly.
    let age = prop_oneof![2000 => 0u64..3, 1 => 0u64..300];
    // Torque verdicts come about every 25 ms (the hop) and everything else
    // in between, so runs of consecutive verdicts are common.
    let torque = (
        5u64..22,
        proptest::bool::weighted(bias),
        0usize..6,
        0.5f32..1.0,
        age.clone(),
        proptest::bool::weighted(0.001),
    )
        .prop_map(|(dt_ms, receiving, class, p, age_ms, nan)| Gen::Torque {
            dt_ms,
            receiving,
            class,
            p,
            age_ms,
            nan,
        });
    let vision = (3u64..9, proptest::bool::weighted(bias), age)
        .prop_map(|(dt_ms, grasped, age_ms)| Gen::Vision { dt_ms, grasped, age_ms });
    prop_oneof![
        160 => torque,
        120 => vision,
        20 => (0u64..40).prop_map(|dt_ms| Gen::Tick { dt_ms }),
        1 => (0u64..6, 0usize..11).prop_map(|(dt_ms, reason)| Gen::Fault { dt_ms, reason }),
        8 => (0u64..6, proptest::bool::weighted(0.98)).prop_map(|(dt_ms, ok)| Gen::Done { dt_ms, ok }),
        4 => (0u64..6).prop_map(|dt_ms| Gen::Rearm { dt_ms }),
    ]
}

fn gen_case() -> impl Strategy<Value = Vec<Gen>> {
    (0.5f64..1.0).prop_flat_map(|bias| proptest::collection::vec(gen_event(bias), 100..800))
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

fn to_event(g: &Gen, now_ms: u64) -> (u64, Event) {
    match *g {
        Gen::Torque { dt_ms, receiving, class, p, age_ms, nan } => {
            let at = (now_ms + dt_ms).saturating_sub(age_ms);
            let class = if receiving { [0, 1, 4][class % 3] } else { [2, 3, 5][class % 3] };
            let mut probs = [(1.0 - p) / 5.0; ActionClass::COUNT];
            probs[class] = if nan { f32::NAN } else { p };
            (dt_ms, Event::Torque(TorqueVerdict::from_probabilities(probs, t(at))))
        }
        Gen::Vision { dt_ms, grasped, age_ms } => {
            let at = (now_ms + dt_ms).saturating_sub(age_ms);
            (dt_ms, Event::Vision(VisionVerdict::new(t(at), grasped, true)))
        }
        Gen::Tick { dt_ms } => (dt_ms, Event::Tick),
        Gen::Fault { dt_ms, reason } => (dt_ms, Event::Fault(REASONS[reason])),
        Gen::Done { dt_ms, ok } => (dt_ms, Event::ReleaseDone { ok }),
        Gen::Rearm { dt_ms } => (dt_ms, Event::Rearm),
    }
}

/// What the checker saw of one torque verdict, judged when it arrived.
struct Seen {
    end_ms: u64,
    /// Receiving with p >= threshold, fresh, its window after the last
    /// rearm, and paired with the newest vision event: fresh, grasped, taken
    /// after the last rearm, within the sync tolerance.
    confirms: bool,
}

/// Runs one case in fusion mode, checking the release rule from the outside.
/// Returns whether the case released at least once.
fn check_fusion_case(events: &[Gen]) -> Result<bool, TestCaseError> {
    let c = cfg_with_window(FusionMode::Fusion);
    let ms = |ns: u64| ns / MS;
    let mut fsm = Fsm::new(c, t(0));
    let mut now = 0u64;
    let mut last_vision: Option<VisionVerdict> = None;
    let mut torque: Vec<Seen> = vec![];
    let mut rearmed_at = 0u64;
    let mut released_since_rearm = false;
    let mut last_fault_ms: Option<u64> = None;
    let mut released_any = false;
    for g in events {
        let (dt, event) = to_event(g, now);
        now += dt;
        match event {
            Event::Vision(v) => last_vision = Some(v),
            Event::Torque(v) => {
                let end = v.window_end.as_nanos() / MS;
                let receiving = v.is_well_formed()
                    && v.class.is_receiving()
                    && v.probability(v.class) >= c.release_threshold;
                let fresh = now - end <= ms(c.torque_stale_ns);
                let after_rearm = end >= rearmed_at + ms(c.torque_window_ns);
                let paired = last_vision.is_some_and(|vis| {
                    let f = vis.frame_time.as_nanos() / MS;
                    vis.grasped
                        && now - f <= ms(c.vision_stale_ns)
                        && f > rearmed_at
                        && end.abs_diff(f) <= ms(c.sync_tolerance_ns)
                });
                torque.push(Seen { end_ms: end, confirms: receiving && fresh && after_rearm && paired });
            }
            // A rearm during a committed release is deferred by the FSM.
            Event::Rearm if fsm.state() != State::Releasing => {
                rearmed_at = now;
                released_since_rearm = false;
            }
            _ => {}
        }
        let cmd = fsm.step(event, t(now));
        if let Some(tr) = fsm.transition() {
            if matches!(tr.cause, Cause::Fault(_)) {
                last_fault_ms = Some(now);
            }
        }
        if cmd != Some(HandCommand::Release) {
            continue;
        }
        released_any = true;
        prop_assert!(matches!(event, Event::Torque(_)), "release on {:?}", event);
        prop_assert!(!released_since_rearm, "second release without a rearm at {} ms", now);
        released_since_rearm = true;
        let n = c.confirm_windows as usize;
        prop_assert!(torque.len() >= n);
        let run = &torque[torque.len() - n..];
        for (k, seen) in run.iter().enumerate() {
            prop_assert!(seen.confirms, "verdict {k} of the run ending at {} ms does not confirm", now);
            if k > 0 {
                prop_assert!(
                    seen.end_ms - run[k - 1].end_ms <= ms(c.torque_hop_ns * 3 / 2),
                    "run not consecutive"
                );
            }
        }
        if let Some(f) = last_fault_ms {
            prop_assert!(now - f >= ms(c.fault_recovery_ns), "released {} ms after a fault", now - f);
        }
    }
    Ok(released_any)
}

/// Fusion mode: no input sequence releases without `confirm_windows`
/// consecutive fresh receiving torque verdicts, each paired with a fresh
/// grasped vision verdict within the sync tolerance, all after the last
/// rearm; never twice without a rearm; never sooner than the recovery time
/// after a fault. Checked over 1500 generated cases, of which a good share
/// must actually release (or the test would prove nothing).
#[test]
fn fusion_never_releases_without_both_fresh_verdicts() {
    use proptest::test_runner::{Config as RunnerConfig, TestRunner};
    use std::sync::atomic::{AtomicU32, Ordering};
    let cases = 1500;
    let released = AtomicU32::new(0);
    let mut runner = TestRunner::new(RunnerConfig { cases, ..RunnerConfig::default() });
    let result = runner.run(&gen_case(), |events| {
        if check_fusion_case(&events)? {
            released.fetch_add(1, Ordering::Relaxed);
        }
        Ok(())
    });
    if let Err(e) = result {
        panic!("{e}");
    }
    let share = f64::from(released.load(Ordering::Relaxed)) / f64::from(cases);
    eprintln!("{:.0}% of {cases} cases released", share * 100.0);
    // About 22% release; 10% leaves room for the random seed.
    assert!(
        share >= 0.1,
        "only {:.0}% of cases released: the generator no longer exercises the rule",
        share * 100.0
    );
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 500, ..ProptestConfig::default() })]

    /// Whatever happens, in any mode, the FSM never panics, leaves fault
    /// only by recovery, and is in fault exactly when it names a reason.
    #[test]
    fn every_mode_survives_any_sequence(mode in 0usize..3, events in gen_case()) {
        let mode = [FusionMode::Fusion, FusionMode::TorqueOnly, FusionMode::VisionOnly][mode];
        let mut fsm = Fsm::new(cfg_with_window(mode), t(0));
        let mut now = 0;
        for g in &events {
            let (dt, e) = to_event(g, now);
            now += dt;
            let before = fsm.state();
            fsm.step(e, t(now));
            if before == State::Fault && fsm.state() != State::Fault {
                prop_assert_eq!(fsm.transition().map(|t| t.cause), Some(Cause::Recovered));
            }
            prop_assert_eq!(fsm.state() == State::Fault, fsm.fault().is_some());
        }
    }
}

#[test]
fn a_faulty_camera_frame_is_a_fault_and_no_evidence() {
    for (fault, reason) in [
        (CameraFault::Frozen, FaultReason::CameraFrozen),
        (CameraFault::DepthInvalid, FaultReason::DepthInvalid),
    ] {
        let mut r = presenting(FusionMode::Fusion);
        r.at(200, torque(ActionClass::Pull, 0.99, 200));
        r.at(231, Event::Vision(VisionVerdict::faulty(t(231), fault)));
        assert_eq!(r.fsm.fault(), Some(reason));
        // The faulty frame is not kept: the newest vision is still the last good one.
        assert_eq!(r.fsm.last_vision().unwrap().frame_time, t(198));
        // Pulls with faulty frames in between never release, nor recover.
        let mut ms = 225;
        while ms < 1600 {
            r.at(ms, torque(ActionClass::Pull, 0.99, ms));
            if ms % 50 == 0 {
                r.at(ms + 1, Event::Vision(VisionVerdict::faulty(t(ms + 1), fault)));
            }
            ms += 25;
        }
        assert_eq!(r.state(), State::Fault);
        assert!(r.commands.is_empty());
        // In torque-only mode the camera is not used: its faults do not count.
        let mut only = presenting(FusionMode::TorqueOnly);
        only.at(231, Event::Vision(VisionVerdict::faulty(t(231), fault)));
        assert_eq!(only.state(), State::Presenting);
    }
}

#[test]
fn a_frame_stamped_far_from_its_arrival_is_clock_skew() {
    let skewed = |frame_ms: u64, received_ms: u64| {
        Event::Vision(VisionVerdict::new(t(frame_ms), true, true).received_at(t(received_ms)))
    };
    let mut r = presenting(FusionMode::Fusion);
    for ms in (200..=300).step_by(25) {
        r.at(ms, torque(ActionClass::NoAction, 0.95, ms));
    }
    // Stamped 100 ms before it arrived: still within the tolerance.
    r.at(306, skewed(205, 305));
    assert_eq!(r.state(), State::Contact, "{:?}", r.fsm.fault());
    // However slowly a frame is processed, only stamp vs arrival counts.
    r.at(307, skewed(206, 206));
    assert_eq!(r.state(), State::Contact, "{:?}", r.fsm.fault());
    // 101 ms: the camera's clock lags; nothing it says can be paired.
    r.at(309, skewed(207, 308));
    assert_eq!(r.fsm.fault(), Some(FaultReason::ClockSkew));
    assert_eq!(r.fsm.last_vision().unwrap().frame_time, t(206), "the skewed verdict is not kept");
    // A camera clock running ahead by as much is skew too.
    let mut ahead = presenting(FusionMode::Fusion);
    ahead.at(250, skewed(240, 139));
    assert_eq!(ahead.fsm.fault(), Some(FaultReason::ClockSkew));
    let mut only = presenting(FusionMode::TorqueOnly);
    only.at(210, skewed(207, 308));
    assert_eq!(only.state(), State::Presenting, "{:?}", only.fsm.fault());
}

/// A torque model on features: no verdict counts until the baseline is
/// set, a window that began before the baseline's first sample never
/// counts, and a rearm or motion withdraws the evidence.
#[test]
fn torque_evidence_counts_only_on_a_baseline() {
    let mut run = Run {
        fsm: Fsm::new(FsmConfig { torque_baseline: true, ..cfg_with_window(FusionMode::TorqueOnly) }, t(0)),
        commands: vec![],
    };
    // A pull from the start: no baseline yet, no release.
    run.stream(0, 1500, ActionClass::Pull, 0.99, true);
    assert!(run.commands.is_empty(), "no baseline, no release");
    // The baseline's first sample was at 1000 ms: windows (975 ms) ending
    // before 1975 ms began earlier and do not count.
    run.at(1500, Event::TorqueEvidence(Some(quiet(1000))));
    assert_eq!(run.fsm.transition().map(|x| x.cause), Some(Cause::TorqueBaselineSet), "in the decision log");
    run.stream(1500, 1975, ActionClass::Pull, 0.99, true);
    assert!(run.commands.is_empty(), "{:?}", run.commands);
    run.stream(1975, 2100, ActionClass::Pull, 0.99, true);
    assert_eq!(run.commands.first().map(|c| c.1), Some(HandCommand::Release));
    let released_at = run.commands[0].0;
    assert!((2025..2100).contains(&released_at), "three windows on the baseline: {released_at}");

    // Motion withdraws it: the next object's pull does not release until a new baseline.
    let mut run = Run {
        fsm: Fsm::new(FsmConfig { torque_baseline: true, ..cfg_with_window(FusionMode::TorqueOnly) }, t(0)),
        commands: vec![],
    };
    run.at(0, Event::TorqueEvidence(Some(quiet(0))));
    run.stream(0, 1000, ActionClass::NoAction, 0.99, false);
    run.at(1000, Event::TorqueEvidence(None));
    assert_eq!(run.fsm.transition().map(|x| x.cause), Some(Cause::TorqueBaselineLost));
    run.stream(1000, 3000, ActionClass::Pull, 0.99, true);
    assert!(run.commands.is_empty(), "no evidence while the baseline is lost");
    // A rearm withdraws it too, even if it was set.
    run.at(3000, Event::TorqueEvidence(Some(quiet(3000))));
    run.at(3001, Event::Rearm);
    run.stream(3001, 6000, ActionClass::Pull, 0.99, true);
    assert!(run.commands.is_empty(), "a new object needs its own baseline");
}

/// The calibration fault latches until the next object is presented.
#[test]
fn a_calibration_fault_holds_until_the_next_trial() {
    let mut run = Run {
        fsm: Fsm::new(FsmConfig { torque_baseline: true, ..cfg(FusionMode::TorqueOnly) }, t(0)),
        commands: vec![],
    };
    run.at(0, Event::TorqueEvidence(Some(quiet(0))));
    run.stream(0, 200, ActionClass::NoAction, 0.99, false);
    run.at(200, Event::Fault(FaultReason::TorqueCalibration));
    assert_eq!(run.state(), State::Fault);
    run.stream(200, 4000, ActionClass::Pull, 0.99, true);
    assert_eq!(run.state(), State::Fault, "fresh data does not clear it");
    assert!(run.commands.is_empty());
}

/// A baseline from `ms` on, its force noise small.
fn quiet(ms: u64) -> TorqueBaseline {
    TorqueBaseline { since: t(ms), force_sd_n: [0.1, 0.1] }
}

fn with_force(class: ActionClass, p: f32, at_ms: u64, away: f32, up: f32) -> Event {
    let Event::Torque(mut v) = torque(class, p, at_ms) else { unreachable!() };
    v.receiver_force_n = Some([away, up]);
    Event::Torque(v)
}

/// With the receiver's force on the verdicts, a receiving class counts only
/// where the force agrees with it, and never while the receiver pushes.
#[test]
fn the_receivers_force_must_agree_with_a_receiving_class() {
    let release_on = |class: ActionClass, away: f32, up: f32| {
        let mut run = Run::new(FusionMode::TorqueOnly);
        for ms in (0..400).step_by(25) {
            run.at(ms, with_force(class, 0.99, ms, away, up));
        }
        !run.commands.is_empty()
    };
    assert!(release_on(ActionClass::Pull, 5.0, 0.0));
    assert!(!release_on(ActionClass::Pull, 0.2, 0.0), "a pull without force");
    assert!(!release_on(ActionClass::Pull, -3.0, 4.0), "a push is vetoed");
    assert!(release_on(ActionClass::Hold, 0.0, 2.0));
    assert!(!release_on(ActionClass::Hold, 2.0, -1.0), "a hold without lift");
    assert!(!release_on(ActionClass::Hold, -1.5, 2.0), "pushing while lifting is vetoed");
    assert!(release_on(ActionClass::PullUp, 0.3, 3.0));
    assert!(!release_on(ActionClass::Pull, f32::NAN, 0.0), "a NaN force never agrees");
    // Verdicts without a force (a raw-torque model) are judged by class alone.
    let mut run = Run::new(FusionMode::TorqueOnly);
    for ms in (0..400).step_by(25) {
        run.at(ms, torque(ActionClass::Pull, 0.99, ms));
    }
    assert!(!run.commands.is_empty());
}

/// A receiving force must stand out of the baseline's noise along its axis:
/// the same 2 N hold that releases on a quiet sensor does not on one whose
/// still arm scattered 1 N (a heavy object far out), and a pull's noise does
/// not raise the bar for a hold.
#[test]
fn a_receiving_force_must_stand_out_of_the_baselines_noise() {
    let release_on = |sd: [f32; 2], class: ActionClass, away: f32, up: f32| {
        let mut run = Run {
            fsm: Fsm::new(FsmConfig { torque_baseline: true, ..cfg(FusionMode::TorqueOnly) }, t(0)),
            commands: vec![],
        };
        run.at(0, Event::TorqueEvidence(Some(TorqueBaseline { since: t(0), force_sd_n: sd })));
        for ms in (1000..1400).step_by(25) {
            run.at(ms, with_force(class, 0.99, ms, away, up));
        }
        !run.commands.is_empty()
    };
    assert!(release_on([0.1, 0.1], ActionClass::Hold, 0.0, 2.0));
    assert!(!release_on([0.1, 1.0], ActionClass::Hold, 0.0, 2.0), "2 N is within 3 sd of 1 N");
    assert!(release_on([0.1, 1.0], ActionClass::Hold, 0.0, 3.5));
    assert!(release_on([1.0, 0.1], ActionClass::Hold, 0.0, 2.0), "the noise along away is not the hold's");
    assert!(!release_on([1.0, 0.1], ActionClass::Pull, 2.0, 0.0));
    assert!(release_on([1.0, 1.0], ActionClass::PullUp, 0.5, 3.5), "a pull-up on either axis");
    assert!(
        !release_on([f32::INFINITY; 2], ActionClass::Pull, 15.0, 15.0),
        "unknown noise: nothing stands out"
    );
    assert!(
        !release_on([f32::NAN; 2], ActionClass::Pull, 15.0, 15.0),
        "nor out of a noise that is not a number"
    );
}
