use super::*;
use crate::domain::ActionClass;
use proptest::prelude::*;

const MS: u64 = 1_000_000;

fn cfg(mode: FusionMode) -> FsmConfig {
    FsmConfig {
        mode,
        release_threshold: 0.8,
        confirm_windows: 3,
        release_evidence: 0.0,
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
        min_hold_share: 0.0,
        sustain_share: 0.0,
        carried_load_nats: 0.0,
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
    /// The receiver's force `stream` puts on its torque verdicts (a
    /// features model's verdicts always carry one).
    force: Option<[f32; 2]>,
}

impl Run {
    fn new(mode: FusionMode) -> Self {
        Run { fsm: Fsm::new(cfg(mode), t(0)), commands: vec![], force: None }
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
                let e = match self.force {
                    Some([away, up]) => with_force(class, p, ms, away, up),
                    None => torque(class, p, ms),
                };
                self.at(ms, e);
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
    let mut r =
        Run { fsm: Fsm::new(cfg_with_window(FusionMode::Fusion), t(0)), commands: vec![], force: None };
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
//
// The generator below makes every input the FSM takes (each `Event`
// variant, every `FaultReason`, camera faults and clock skew on vision
// verdicts, receiver forces present, absent, pushing and NaN, baselines
// with known, unknown and NaN noise) under every configuration flag that
// changes the release rule (mode, `torque_baseline`, the force rule's
// factor and floor, the confirmation counts). `gen_kind` and `REASONS`
// are exhaustive matches: a new event or fault reason does not compile
// until the generator makes it.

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
        force: ForceGen,
    },
    /// A vision verdict; `camera` 0 is a good frame, 1 frozen, 2 no depth,
    /// 3 stamped far from its arrival (clock skew).
    Vision {
        dt_ms: u64,
        grasped: bool,
        age_ms: u64,
        camera: u8,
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
    HoldFailed {
        dt_ms: u64,
    },
    Rearm {
        dt_ms: u64,
    },
    /// The trial ends `offset_ms` from now (before or after).
    TrialEnds {
        dt_ms: u64,
        offset_ms: i64,
    },
    /// A baseline from `back_ms` ago with noise kind `noise`, or none.
    Evidence {
        dt_ms: u64,
        baseline: Option<(u64, u8)>,
    },
}

/// The receiver's force on a torque verdict.
#[derive(Clone, Copy, Debug)]
enum ForceGen {
    /// No force (a raw-torque model's verdict, or a features verdict missing it).
    Absent,
    Some {
        away: f32,
        up: f32,
    },
    NotANumber,
}

/// The kinds of input, for the coverage check (exhaustive over `Gen`).
const KINDS: usize = 9;
fn gen_kind(g: &Gen) -> usize {
    match g {
        Gen::Torque { .. } => 0,
        Gen::Vision { .. } => 1,
        Gen::Tick { .. } => 2,
        Gen::Fault { .. } => 3,
        Gen::Done { .. } => 4,
        Gen::HoldFailed { .. } => 5,
        Gen::Rearm { .. } => 6,
        Gen::TrialEnds { .. } => 7,
        Gen::Evidence { .. } => 8,
    }
}

/// Every fault reason, in order; `reason_index` is exhaustive, so a new
/// reason must be added here to compile.
const REASONS: [FaultReason; 17] = [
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
    FaultReason::TorqueFrozen,
    FaultReason::CameraFrozen,
    FaultReason::TorqueCalibration,
    FaultReason::DepthInvalid,
    FaultReason::ClockSkew,
    FaultReason::ArmFault,
];
fn reason_index(r: FaultReason) -> usize {
    match r {
        FaultReason::NoData => 0,
        FaultReason::TorqueStale => 1,
        FaultReason::VisionStale => 2,
        FaultReason::TorqueInvalid => 3,
        FaultReason::TorqueTimeline => 4,
        FaultReason::ModelError => 5,
        FaultReason::VerdictTimeline => 6,
        FaultReason::VisionError => 7,
        FaultReason::HandError => 8,
        FaultReason::HandTimeout => 9,
        FaultReason::ThreadStalled => 10,
        FaultReason::TorqueFrozen => 11,
        FaultReason::CameraFrozen => 12,
        FaultReason::TorqueCalibration => 13,
        FaultReason::DepthInvalid => 14,
        FaultReason::ClockSkew => 15,
        FaultReason::ArmFault => 16,
    }
}

#[test]
fn the_generator_lists_every_fault_reason_once() {
    for (i, r) in REASONS.iter().enumerate() {
        assert_eq!(reason_index(*r), i, "{r}");
    }
}

/// A baseline's force noise by kind: quiet, noisy, unknown on one axis or
/// the other, not a number.
fn noise_of(kind: u8) -> [f32; 2] {
    match kind {
        0 => [0.1, 0.1],
        1 => [1.0, 1.0],
        2 => [f32::INFINITY, 0.1],
        3 => [0.1, f32::INFINITY],
        _ => [f32::NAN, f32::NAN],
    }
}

/// Mostly well-behaved streams (ordered times, small ages) biased toward
/// grasp + a receiving class with an agreeing force, so that releases
/// happen and the rule is exercised; with every kind of bad input mixed in.
fn gen_event(bias: f64) -> impl Strategy<Value = Gen> {
    // Ages below the smallest step keep times in order, mostly.
    let age = prop_oneof![2000 => 0u64..3, 1 => 0u64..300];
    let force = prop_oneof![
        80 => (0.0f32..8.0, 0.0f32..8.0).prop_map(|(away, up)| ForceGen::Some { away, up }),
        8 => (-6.0f32..0.0, -3.0f32..6.0).prop_map(|(away, up)| ForceGen::Some { away, up }),
        8 => Just(ForceGen::Absent),
        2 => Just(ForceGen::NotANumber),
    ];
    // Torque verdicts come about every 25 ms (the hop) and everything else
    // in between, so runs of consecutive verdicts are common.
    let torque = (
        5u64..22,
        proptest::bool::weighted(bias),
        0usize..6,
        0.5f32..1.0,
        age.clone(),
        proptest::bool::weighted(0.001),
        force,
    )
        .prop_map(|(dt_ms, receiving, class, p, age_ms, nan, force)| Gen::Torque {
            dt_ms,
            receiving,
            class,
            p,
            age_ms,
            nan,
            force,
        });
    let camera = prop_oneof![400 => Just(0u8), 1 => Just(1u8), 1 => Just(2u8), 1 => Just(3u8)];
    let vision = (3u64..9, proptest::bool::weighted(bias), age, camera)
        .prop_map(|(dt_ms, grasped, age_ms, camera)| Gen::Vision { dt_ms, grasped, age_ms, camera });
    let baseline = prop_oneof![
        6 => (0u64..2000, prop_oneof![14 => Just(0u8), 3 => Just(1u8), 1 => 2u8..5]).prop_map(Some),
        1 => Just(None),
    ];
    prop_oneof![
        160 => torque,
        120 => vision,
        20 => (0u64..40).prop_map(|dt_ms| Gen::Tick { dt_ms }),
        1 => (0u64..6, 0usize..REASONS.len()).prop_map(|(dt_ms, reason)| Gen::Fault { dt_ms, reason }),
        8 => (0u64..6, proptest::bool::weighted(0.98)).prop_map(|(dt_ms, ok)| Gen::Done { dt_ms, ok }),
        1 => (0u64..6).prop_map(|dt_ms| Gen::HoldFailed { dt_ms }),
        4 => (0u64..6).prop_map(|dt_ms| Gen::Rearm { dt_ms }),
        2 => (0u64..6, -500i64..3000).prop_map(|(dt_ms, offset_ms)| Gen::TrialEnds { dt_ms, offset_ms }),
        6 => (0u64..6, baseline).prop_map(|(dt_ms, baseline)| Gen::Evidence { dt_ms, baseline }),
    ]
}

/// The configuration flags that change the release rule.
fn gen_config() -> impl Strategy<Value = FsmConfig> {
    (
        0usize..3,
        proptest::bool::ANY,
        prop_oneof![Just(0.0f32), Just(3.0f32)],
        prop_oneof![Just(0.0f32), Just(0.7f32)],
        1u32..5,
        1u32..5,
        (
            prop_oneof![Just(0.0f32), Just(4.0f32)],
            prop_oneof![Just(0.0f32), Just(0.3f32)],
            prop_oneof![Just(0.0f32), Just(0.5f32)],
            prop_oneof![Just(0.0f32), Just(0.5f32)],
        ),
    )
        .prop_map(
            |(
                mode,
                torque_baseline,
                force_noise_factor,
                min_receiver_force_n,
                confirm_windows,
                confirm_frames,
                (release_evidence, min_hold_share, sustain_share, carried_load_nats),
            )| {
                FsmConfig {
                    torque_baseline,
                    force_noise_factor,
                    min_receiver_force_n,
                    confirm_windows,
                    release_evidence,
                    min_hold_share,
                    sustain_share,
                    carried_load_nats,
                    confirm_frames,
                    ..cfg_with_window(
                        [FusionMode::Fusion, FusionMode::TorqueOnly, FusionMode::VisionOnly][mode],
                    )
                }
            },
        )
}

fn gen_case() -> impl Strategy<Value = (FsmConfig, Vec<Gen>)> {
    (gen_config(), (0.5f64..1.0).prop_flat_map(|bias| proptest::collection::vec(gen_event(bias), 100..800)))
}

fn to_event(g: &Gen, now_ms: u64) -> (u64, Event) {
    match *g {
        Gen::Torque { dt_ms, receiving, class, p, age_ms, nan, force } => {
            let at = (now_ms + dt_ms).saturating_sub(age_ms);
            let class = if receiving { [0, 1, 4][class % 3] } else { [2, 3, 5][class % 3] };
            let mut probs = [(1.0 - p) / 5.0; ActionClass::COUNT];
            probs[class] = if nan { f32::NAN } else { p };
            let mut v = TorqueVerdict::from_probabilities(probs, t(at));
            v.receiver_force_n = match force {
                ForceGen::Absent => None,
                ForceGen::Some { away, up } => Some([away, up]),
                ForceGen::NotANumber => Some([f32::NAN, 1.0]),
            };
            (dt_ms, Event::Torque(v))
        }
        Gen::Vision { dt_ms, grasped, age_ms, camera } => {
            let at = (now_ms + dt_ms).saturating_sub(age_ms);
            let v = match camera {
                0 => VisionVerdict::new(t(at), grasped, true),
                1 => VisionVerdict::faulty(t(at), CameraFault::Frozen),
                2 => VisionVerdict::faulty(t(at), CameraFault::DepthInvalid),
                _ => VisionVerdict::new(t(at), grasped, true).received_at(t(at + 500)),
            };
            (dt_ms, Event::Vision(v))
        }
        Gen::Tick { dt_ms } => (dt_ms, Event::Tick),
        Gen::Fault { dt_ms, reason } => (dt_ms, Event::Fault(REASONS[reason])),
        Gen::Done { dt_ms, ok } => (dt_ms, Event::ReleaseDone { ok }),
        Gen::HoldFailed { dt_ms } => (dt_ms, Event::HoldFailed),
        Gen::Rearm { dt_ms } => (dt_ms, Event::Rearm),
        Gen::TrialEnds { dt_ms, offset_ms } => {
            let end = (now_ms + dt_ms).saturating_add_signed(offset_ms);
            (dt_ms, Event::TrialEnds(t(end)))
        }
        Gen::Evidence { dt_ms, baseline } => {
            let b = baseline.map(|(back_ms, kind)| TorqueBaseline {
                since: t((now_ms + dt_ms).saturating_sub(back_ms)),
                force_sd_n: noise_of(kind),
                // Unknown, a light object (a hold share below the floor), a heavy one.
                object_weight_n: [0.0, 1.5, 15.0][(back_ms % 3) as usize],
            });
            (dt_ms, Event::TorqueEvidence(b))
        }
    }
}

/// The release rule stated from the outside, as the checker's own model of
/// what each input allows; judged on each verdict when it arrives.
struct Checker {
    c: FsmConfig,
    now: u64,
    rearmed_at: u64,
    trial_end: Option<u64>,
    /// The trusted baseline (with `torque_baseline`).
    baseline: Option<TorqueBaseline>,
    /// The receiver's decaying peak force and when it was last updated (ns),
    /// and the newest torque verdict the FSM took (ns).
    peak: Option<(f32, u64)>,
    last_torque_ns: Option<u64>,
    /// The newest vision verdict the FSM may use (a good frame, in order).
    vision: Option<VisionVerdict>,
    /// Torque verdicts (with their log-odds) and (usable) vision verdicts,
    /// each with whether it may count toward a release when it arrived.
    torque: Vec<(u64, bool, f32)>,
    frames: Vec<bool>,
    latched: bool,
    released_since_rearm: bool,
    last_fault: Option<u64>,
}

impl Checker {
    fn new(c: FsmConfig) -> Self {
        Checker {
            c,
            now: 0,
            rearmed_at: 0,
            trial_end: None,
            baseline: (!c.torque_baseline).then_some(TorqueBaseline {
                since: t(0),
                force_sd_n: [0.0; 2],
                object_weight_n: 0.0,
            }),
            peak: None,
            last_torque_ns: None,
            vision: None,
            torque: vec![],
            frames: vec![],
            latched: false,
            released_since_rearm: false,
            last_fault: None,
        }
    }

    fn ms(ns: u64) -> u64 {
        ns / MS
    }

    /// A receiving class's force, by the rule's words: present (on a
    /// features model), finite, no push, and along the class's axis at
    /// least the floor (a hold: its share of a known weight in place of
    /// the floor) and `force_noise_factor` known standard deviations.
    fn force_ok(&self, class: ActionClass, v: &TorqueVerdict, b: &TorqueBaseline) -> bool {
        let noise = b.force_sd_n;
        let Some([away, up]) = v.receiver_force_n else { return !self.c.torque_baseline };
        if away.is_nan()
            || up.is_nan()
            || away.is_infinite()
            || up.is_infinite()
            || away < -self.c.push_veto_n
        {
            return false;
        }
        let floor = self.c.min_receiver_force_n;
        let out =
            |f: f32, sd: f32, floor: f32| sd.is_finite() && f >= floor && f >= self.c.force_noise_factor * sd;
        let w = b.object_weight_n;
        let hold_floor =
            if self.c.min_hold_share > 0.0 && w > 0.0 { self.c.min_hold_share * w } else { floor };
        match class {
            ActionClass::Pull => out(away, noise[0], floor),
            ActionClass::Hold => out(up, noise[1], hold_floor),
            ActionClass::PullUp => out(away, noise[0], floor) || out(up, noise[1], floor),
            _ => false,
        }
    }

    /// A fresh grasped vision verdict from this trial, within sync of `end`
    /// (or any time, `end` None).
    fn grasped_vision(&self, end: Option<u64>) -> bool {
        self.vision.is_some_and(|vis| {
            let f = Self::ms(vis.frame_time.as_nanos());
            vis.grasped
                && self.now - f <= Self::ms(self.c.vision_stale_ns)
                && f > self.rearmed_at
                && self.trial_end.is_none_or(|e| f <= e)
                && end.is_none_or(|end| end.abs_diff(f) <= Self::ms(self.c.sync_tolerance_ns))
        })
    }

    /// Takes one event at the checker's `now` (before the FSM sees it).
    fn see(&mut self, event: &Event, state: State) {
        let c = self.c;
        match *event {
            Event::Torque(v) => {
                let end = Self::ms(v.window_end.as_nanos());
                let window = Self::ms(c.torque_window_ns);
                let receiving = v.is_well_formed()
                    && v.class.is_receiving()
                    && v.probability(v.class) >= c.release_threshold;
                let fresh = end <= self.now && self.now - end <= Self::ms(c.torque_stale_ns);
                let after_rearm = end >= self.rearmed_at + window;
                let in_trial = self.trial_end.is_none_or(|e| end <= e);
                let on_baseline =
                    self.baseline.filter(|b| end.saturating_sub(window) >= Self::ms(b.since.as_nanos()));
                let force = on_baseline.is_some_and(|b| self.force_ok(v.class, &v, &b));
                // A carried load: the CNN says no action (or a weak hold),
                // the object's weight is known and the force is a hold's.
                let load = c.carried_load_nats > 0.0
                    && v.is_well_formed()
                    && matches!(v.class, ActionClass::Hold | ActionClass::NoAction)
                    && on_baseline.is_some_and(|b| {
                        b.object_weight_n.is_finite()
                            && b.object_weight_n > 0.0
                            && self.force_ok(ActionClass::Hold, &v, &b)
                    });
                let paired = c.mode != FusionMode::Fusion || self.grasped_vision(Some(end));
                // Sustained: at least `sustain_share` of the peak before it,
                // which every verdict the FSM takes (in time, well formed)
                // updates and which decays by e every PEAK_DECAY_NS.
                let end_ns = v.window_end.as_nanos();
                let peak = self.peak.map_or(0.0, |(p, at)| {
                    p * (-(end_ns.saturating_sub(at) as f64 / PEAK_DECAY_NS as f64)).exp() as f32
                });
                let magnitude = v.receiver_force_n.map(|[a, u]| a.hypot(u)).filter(|f| f.is_finite());
                let sustained = c.sustain_share <= 0.0
                    || v.receiver_force_n.is_none()
                    || magnitude.is_some_and(|f| f >= c.sustain_share * peak);
                let taken = end <= self.now
                    && self.last_torque_ns.is_none_or(|last| end_ns > last)
                    && v.is_well_formed();
                if taken {
                    self.last_torque_ns = Some(end_ns);
                    if let Some(f) = magnitude {
                        self.peak = Some((peak.max(f), end_ns));
                    }
                }
                let by_class = receiving && force;
                let counts = (by_class || load)
                    && fresh
                    && after_rearm
                    && in_trial
                    && on_baseline.is_some()
                    && paired
                    && sustained;
                let class_nats = if by_class {
                    let p = v.probability(v.class);
                    (p / (1.0 - p)).ln().min(MAX_VERDICT_NATS)
                } else {
                    0.0
                };
                let nats = if load { class_nats.max(c.carried_load_nats) } else { class_nats };
                self.torque.push((end, counts, nats));
            }
            Event::Vision(v) => {
                let f = Self::ms(v.frame_time.as_nanos());
                let good = v.camera_fault.is_none()
                    && v.received.abs_diff(v.frame_time) <= ns(c.sync_tolerance_ns)
                    && f <= self.now
                    && self.vision.is_none_or(|p| v.frame_time > p.frame_time);
                if good {
                    self.vision = Some(v);
                    self.frames.push(self.grasped_vision(None));
                } else {
                    self.frames.push(false);
                }
            }
            Event::Rearm if state != State::Releasing => {
                self.rearmed_at = self.now;
                self.trial_end = None;
                if c.torque_baseline {
                    self.baseline = None;
                }
                self.peak = None;
                self.latched = false;
                self.released_since_rearm = false;
            }
            Event::TrialEnds(end) => self.trial_end = Some(Self::ms(end.as_nanos())),
            Event::TorqueEvidence(b) if c.torque_baseline => {
                if b != self.baseline {
                    self.peak = None;
                }
                self.baseline = b;
            }
            _ => {}
        }
    }

    /// The FSM answered `cmd` to `event`: was it allowed?
    fn check(&mut self, event: &Event, cmd: Option<HandCommand>, fsm: &Fsm) -> Result<bool, TestCaseError> {
        if let Some(Transition { cause: Cause::Fault(r), .. }) = fsm.transition() {
            self.last_fault = Some(self.now);
            self.latched |= r.latches();
        }
        if cmd != Some(HandCommand::Release) {
            return Ok(false);
        }
        let c = self.c;
        prop_assert!(!self.released_since_rearm, "second release without a rearm at {} ms", self.now);
        prop_assert!(!self.latched, "release at {} ms with a latched fault since the last rearm", self.now);
        self.released_since_rearm = true;
        if let Some(f) = self.last_fault {
            prop_assert!(
                self.now - f >= Self::ms(c.fault_recovery_ns),
                "released {} ms after a fault",
                self.now - f
            );
        }
        if c.mode == FusionMode::VisionOnly {
            // Vision-only: `confirm_frames` fresh grasped frames of this trial in a row.
            prop_assert!(matches!(event, Event::Vision(_)), "vision-only release on {event:?}");
            let n = c.confirm_frames as usize;
            prop_assert!(self.frames.len() >= n);
            let run = &self.frames[self.frames.len() - n..];
            prop_assert!(run.iter().all(|&ok| ok), "vision-only release at {} ms on {run:?}", self.now);
            return Ok(true);
        }
        // Fusion and torque-only: at least `confirm_windows` consecutive
        // receiving verdicts on a trusted baseline whose force agrees and is
        // sustained (and, in fusion, each paired with a fresh grasped frame),
        // whose log-odds add up to `release_evidence`.
        prop_assert!(matches!(event, Event::Torque(_)), "release on {event:?}");
        let n = c.confirm_windows as usize;
        prop_assert!(self.torque.len() >= n);
        let run = &self.torque[self.torque.len() - n..];
        for (k, &(end, counts, _)) in run.iter().enumerate() {
            prop_assert!(counts, "verdict {k} of the run ending at {} ms may not count", self.now);
            if k > 0 {
                prop_assert!(end - run[k - 1].0 <= Self::ms(c.torque_hop_ns * 3 / 2), "run not consecutive");
            }
        }
        // The FSM's run is at most the whole trailing run of counting,
        // consecutive verdicts: its evidence is at most theirs.
        let mut nats = 0.0f32;
        let mut next_end: Option<u64> = None;
        for &(end, counts, ell) in self.torque.iter().rev() {
            let consecutive = next_end.is_none_or(|next| next - end <= Self::ms(c.torque_hop_ns * 3 / 2));
            if !counts || !consecutive {
                break;
            }
            nats += ell;
            next_end = Some(end);
        }
        prop_assert!(
            nats >= c.release_evidence - 1e-4,
            "released at {} ms on {nats} nats of {}",
            self.now,
            c.release_evidence
        );
        Ok(true)
    }
}

/// Runs one case, checking the release rule from the outside. Returns
/// whether the case released at least once.
fn check_case(c: FsmConfig, events: &[Gen]) -> Result<bool, TestCaseError> {
    let mut fsm = Fsm::new(c, t(0));
    let mut checker = Checker::new(c);
    let mut released = false;
    for g in events {
        let (dt, event) = to_event(g, checker.now);
        checker.now += dt;
        checker.see(&event, fsm.state());
        let before = fsm.state();
        let cmd = fsm.step(event, t(checker.now));
        if before == State::Fault && fsm.state() != State::Fault {
            prop_assert_eq!(fsm.transition().map(|t| t.cause), Some(Cause::Recovered));
        }
        prop_assert_eq!(fsm.state() == State::Fault, fsm.fault().is_some());
        released |= checker.check(&event, cmd, &fsm)?;
    }
    Ok(released)
}

/// In every mode and under every flag: no release without fresh grasped
/// vision (fusion, vision-only), a trusted baseline and `confirm_windows`
/// consecutive receiving verdicts whose force agrees (fusion, torque-only),
/// all from the current trial; never twice without a rearm, never with a
/// latched fault, never sooner than the recovery time after a fault. The
/// FSM never panics, leaves fault only by recovery, and is in fault exactly
/// when it names a reason. 2 000 generated cases; each input kind, fault
/// reason and flag must occur, and a share of cases in each mode (and with
/// a baseline) must release, or the test proves nothing.
#[test]
fn no_input_sequence_releases_against_the_rule() {
    use proptest::test_runner::{Config as RunnerConfig, TestRunner};
    use std::sync::Mutex;
    let cases = 2000;
    // (mode, torque_baseline) -> (cases, released); kinds and reasons seen.
    let tally =
        Mutex::new((std::collections::BTreeMap::<(u8, bool), (u32, u32)>::new(), [0u32; KINDS], [0u32; 17]));
    let mut runner = TestRunner::new(RunnerConfig { cases, ..RunnerConfig::default() });
    let result = runner.run(&gen_case(), |(c, events)| {
        let released = check_case(c, &events)?;
        let mut tally = tally.lock().unwrap();
        let mode = c.mode as u8;
        let entry = tally.0.entry((mode, c.torque_baseline)).or_default();
        entry.0 += 1;
        entry.1 += u32::from(released);
        for g in &events {
            tally.1[gen_kind(g)] += 1;
            if let Gen::Fault { reason, .. } = g {
                tally.2[*reason] += 1;
            }
        }
        Ok(())
    });
    if let Err(e) = result {
        panic!("{e}");
    }
    let (by_flag, kinds, reasons) = tally.into_inner().unwrap();
    eprintln!("(mode, torque_baseline) -> (cases, released): {by_flag:?}");
    assert!(kinds.iter().all(|&n| n > 0), "an input kind never generated: {kinds:?}");
    assert!(reasons.iter().all(|&n| n > 0), "a fault reason never generated: {reasons:?}");
    assert_eq!(by_flag.len(), 6, "every mode with and without a baseline: {by_flag:?}");
    for (flags, (n, released)) in &by_flag {
        let share = f64::from(*released) / f64::from(*n);
        assert!(share >= 0.05, "{flags:?}: only {released} of {n} cases released: the rule is not exercised");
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
        force: Some([5.0, 5.0]),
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
        force: Some([5.0, 5.0]),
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
        force: Some([5.0, 5.0]),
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
    TorqueBaseline { since: t(ms), force_sd_n: [0.1, 0.1], object_weight_n: 0.0 }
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
            force: None,
        };
        run.at(
            0,
            Event::TorqueEvidence(Some(TorqueBaseline { since: t(0), force_sd_n: sd, object_weight_n: 0.0 })),
        );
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

/// A features model's verdict always carries the receiver's force: one
/// without it is missing data and never confirms (a raw-torque model's,
/// `torque_baseline` off, is judged by class alone: the test above).
#[test]
fn a_features_verdict_without_its_force_never_confirms() {
    let release_on = |force: Option<[f32; 2]>| {
        let mut run = Run {
            fsm: Fsm::new(FsmConfig { torque_baseline: true, ..cfg(FusionMode::TorqueOnly) }, t(0)),
            commands: vec![],
            force,
        };
        run.at(0, Event::TorqueEvidence(Some(quiet(0))));
        run.stream(0, 1000, ActionClass::Pull, 0.99, true);
        !run.commands.is_empty()
    };
    assert!(release_on(Some([5.0, 0.0])));
    assert!(!release_on(None), "a pull with no force on a features model");
}

/// With the noise rule's factor at 0, an unknown noise (infinite: a
/// singular pose) still lets nothing stand out: 0 x inf is NaN, which must
/// not switch the rule off.
#[test]
fn unknown_noise_stands_nothing_out_whatever_the_factor() {
    let release_on = |factor: f32, sd: [f32; 2]| {
        let c =
            FsmConfig { torque_baseline: true, force_noise_factor: factor, ..cfg(FusionMode::TorqueOnly) };
        let mut run = Run { fsm: Fsm::new(c, t(0)), commands: vec![], force: Some([15.0, 15.0]) };
        run.at(
            0,
            Event::TorqueEvidence(Some(TorqueBaseline { since: t(0), force_sd_n: sd, object_weight_n: 0.0 })),
        );
        run.stream(0, 1000, ActionClass::PullUp, 0.99, true);
        !run.commands.is_empty()
    };
    assert!(release_on(0.0, [0.1, 0.1]), "a factor of 0: the floor alone");
    assert!(!release_on(0.0, [f32::INFINITY; 2]), "unknown noise, factor 0");
    assert!(!release_on(0.0, [f32::NAN; 2]), "noise not a number, factor 0");
    assert!(release_on(0.0, [f32::INFINITY, 0.1]), "a pull-up on the axis whose noise is known");
}

/// A frame taken after the trial's end pairs with no torque verdict, even
/// one from within the trial and within the sync tolerance.
#[test]
fn a_frame_after_the_trials_end_is_no_evidence() {
    let released = |trial_end: Option<u64>| {
        let mut r = presenting(FusionMode::Fusion);
        if let Some(end) = trial_end {
            r.at(200, Event::TrialEnds(t(end)));
        }
        // Verdicts at 225, 250, 275 ms, each after a grasped frame 40 ms
        // later (265, 290, 315 ms): the last frame is past a 290 ms end.
        for ms in [225, 250, 275] {
            r.at(ms + 40, vision(true, ms + 40));
            r.at(ms + 41, torque(ActionClass::Pull, 0.99, ms));
        }
        !r.commands.is_empty()
    };
    assert!(released(None), "the run releases in an open trial");
    assert!(released(Some(400)));
    assert!(!released(Some(290)), "its last frame was taken after the end");
}

/// The first release time (ms) of torque-only verdicts of `class` at `p`,
/// every 25 ms from 0 with the force `[away, up]`, on `c`, with a quiet
/// baseline of the object weight `weight_n` when `c` rests on one. (The
/// first verdict, at 0 ms, finds the FSM still waiting: counting starts at
/// 25 ms.)
fn first_release(c: FsmConfig, class: ActionClass, p: f32, force: [f32; 2], weight_n: f32) -> Option<u64> {
    let mut run = Run { fsm: Fsm::new(c, t(0)), commands: vec![], force: None };
    if c.torque_baseline {
        run.at(0, Event::TorqueEvidence(Some(TorqueBaseline { object_weight_n: weight_n, ..quiet(0) })));
    }
    for ms in (0..1000).step_by(25) {
        run.at(ms, with_force(class, p, ms, force[0], force[1]));
    }
    run.commands.first().map(|&(ms, _)| ms)
}

/// The sequential test: with `release_evidence` the count is a floor, and
/// the verdicts' log-odds decide how many more it takes. A confident pull
/// (0.99: 4.6 nats a verdict) releases at the count; a doubtful one (0.85:
/// 1.73 nats) waits until its evidence adds up; 0 nats is the count alone.
#[test]
fn confident_verdicts_release_at_the_count_and_doubtful_ones_wait() {
    let c = FsmConfig { confirm_windows: 2, release_evidence: 6.0, ..cfg(FusionMode::TorqueOnly) };
    let pull = [5.0, 0.0];
    assert_eq!(first_release(c, ActionClass::Pull, 0.99, pull, 0.0), Some(50), "2 x 4.6 nats");
    // 1.73 nats a verdict: 4 verdicts (6.9) are the first to reach 6.
    assert_eq!(first_release(c, ActionClass::Pull, 0.85, pull, 0.0), Some(100));
    // Overconfidence is capped: 0.999999 counts as 0.99, and one verdict
    // never releases where the count asks for two.
    let one = FsmConfig { release_evidence: 4.0, ..c };
    assert_eq!(first_release(one, ActionClass::Pull, 0.999_999, pull, 0.0), Some(50));
    let capped = FsmConfig { confirm_windows: 1, release_evidence: 5.0, ..c };
    assert_eq!(
        first_release(capped, ActionClass::Pull, 0.999_999, pull, 0.0),
        Some(50),
        "two verdicts of 4.6"
    );
    // The count alone.
    let count = FsmConfig { confirm_windows: 3, release_evidence: 0.0, ..c };
    assert_eq!(first_release(count, ActionClass::Pull, 0.85, pull, 0.0), Some(75));
    // A verdict that does not count starts the run again, evidence and all.
    let mut run = Run { fsm: Fsm::new(c, t(0)), commands: vec![], force: None };
    for (ms, p) in [(0, 0.85), (25, 0.85), (50, 0.85), (75, 0.6), (100, 0.85), (125, 0.85), (150, 0.85)] {
        run.at(ms, with_force(ActionClass::Pull, p, ms, 5.0, 0.0));
    }
    assert!(run.commands.is_empty(), "2 x 1.73 nats, a break, 3 x 1.73: {:?}", run.fsm.evidence());
    run.at(175, with_force(ActionClass::Pull, 0.85, 175, 5.0, 0.0));
    assert_eq!(run.commands.first().map(|c| c.0), Some(175));
}

/// A hold is the receiver carrying the load: 0.5 N under a 0.15 kg object
/// (1.47 N) is a third of its weight, below the 0.7 N floor. With
/// `min_hold_share` 0.3 it releases; without, or below the share, or
/// inside the noise, it holds. Under a heavy object the share is the higher
/// bar: 0.8 N under 15 N is no hold. Pulls keep the floor.
#[test]
fn a_light_object_carried_is_a_hold() {
    let c = FsmConfig { torque_baseline: true, min_hold_share: 0.3, ..cfg(FusionMode::TorqueOnly) };
    let light = 0.15 * 9.80665;
    assert!(first_release(c, ActionClass::Hold, 0.99, [0.0, 0.5], light).is_some());
    assert!(first_release(c, ActionClass::Hold, 0.99, [0.0, 0.4], light).is_none(), "0.4 N < 0.3 x 1.47 N");
    let off = FsmConfig { min_hold_share: 0.0, ..c };
    assert!(first_release(off, ActionClass::Hold, 0.99, [0.0, 0.5], light).is_none(), "the floor alone");
    assert!(first_release(c, ActionClass::Hold, 0.99, [0.0, 0.5], 0.0).is_none(), "an unknown weight");
    assert!(first_release(c, ActionClass::Hold, 0.99, [0.0, 0.8], 0.0).is_some(), "... has the floor");
    assert!(first_release(c, ActionClass::Hold, 0.99, [0.0, 0.8], 15.0).is_none(), "0.8 N of 15 N");
    assert!(first_release(c, ActionClass::Hold, 0.99, [0.0, 4.6], 15.0).is_some(), "4.6 N of 15 N");
    assert!(first_release(c, ActionClass::Pull, 0.99, [0.5, 0.0], light).is_none(), "a pull keeps the floor");
    // The noise check still holds: 0.5 N inside 3 x 0.2 N is no force.
    let mut run = Run { fsm: Fsm::new(c, t(0)), commands: vec![], force: Some([0.0, 0.5]) };
    let noisy = TorqueBaseline { since: t(0), force_sd_n: [0.2, 0.2], object_weight_n: light };
    run.at(0, Event::TorqueEvidence(Some(noisy)));
    run.stream(0, 1000, ActionClass::Hold, 0.99, true);
    assert!(run.commands.is_empty());
}

/// A carried load is evidence of a hold: the CNN reads a receiver carrying
/// a third of a 0.15 kg object as no action, but the force passes a hold's
/// check, so each verdict adds `carried_load_nats` and twelve of them (0.35
/// each, 300 ms) release where 4.0 nats are asked. Off, under another
/// action the CNN names, with a push, below the share, inside the noise or
/// with an unknown weight, it holds.
#[test]
fn a_carried_load_the_cnn_calls_no_action_is_a_hold() {
    let c = FsmConfig {
        torque_baseline: true,
        min_hold_share: 0.3,
        carried_load_nats: 0.35,
        release_evidence: 4.0,
        ..cfg(FusionMode::TorqueOnly)
    };
    let light = 0.15 * 9.80665;
    let carried = [0.0, 0.5];
    // Counting starts at 25 ms: the 12th verdict is at 300 ms.
    assert_eq!(first_release(c, ActionClass::NoAction, 0.9, carried, light), Some(300));
    let off = FsmConfig { carried_load_nats: 0.0, ..c };
    assert_eq!(first_release(off, ActionClass::NoAction, 0.9, carried, light), None, "off");
    // A hold below the threshold counts by its load alone; above it, by the
    // larger of its own nats and the load's.
    assert_eq!(first_release(c, ActionClass::Hold, 0.52, carried, light), Some(300));
    assert_eq!(first_release(c, ActionClass::Hold, 0.99, carried, light), Some(75), "at the count");
    for class in [ActionClass::Bump, ActionClass::Push, ActionClass::Pull] {
        assert_eq!(first_release(c, class, 0.9, carried, light), None, "the CNN names {class}");
    }
    assert_eq!(first_release(c, ActionClass::NoAction, 0.9, [-2.0, 0.5], light), None, "a push");
    assert_eq!(first_release(c, ActionClass::NoAction, 0.9, [0.0, 0.4], light), None, "0.4 N < 0.3 x 1.47 N");
    assert_eq!(first_release(c, ActionClass::NoAction, 0.9, [0.0, 0.8], 0.0), None, "an unknown weight");
    let mut run = Run { fsm: Fsm::new(c, t(0)), commands: vec![], force: Some(carried) };
    let noisy = TorqueBaseline { since: t(0), force_sd_n: [0.2, 0.2], object_weight_n: light };
    run.at(0, Event::TorqueEvidence(Some(noisy)));
    run.stream(0, 1000, ActionClass::NoAction, 0.9, true);
    assert!(run.commands.is_empty(), "0.5 N inside 3 x 0.2 N");
    // One verdict without the load starts the run again.
    let mut run = Run { fsm: Fsm::new(c, t(0)), commands: vec![], force: None };
    run.at(0, Event::TorqueEvidence(Some(TorqueBaseline { object_weight_n: light, ..quiet(0) })));
    for ms in (0..1000).step_by(25) {
        let up = if ms == 200 { 0.1 } else { 0.5 };
        run.at(ms, with_force(ActionClass::NoAction, 0.9, ms, 0.0, up));
    }
    assert_eq!(run.commands.first().map(|c| c.0), Some(200 + 12 * 25));
}

/// A bump is a transient: its force rises and falls within a fraction of a
/// second. With `sustain_share` 0.5 a receiving verdict whose force has
/// fallen below half the recent peak does not count, so a classifier that
/// reads the falling edge as a pull does not release; a pull that holds
/// its force does, and a pull a while after a bump is judged on its own.
#[test]
fn a_bumps_falling_edge_is_no_pull() {
    let c = FsmConfig { sustain_share: 0.5, ..cfg(FusionMode::TorqueOnly) };
    let bump = [2.0, 8.0, 20.0, 9.0, 6.0, 4.0, 3.0, 2.5, 2.0];
    let run_with = |c: FsmConfig, forces: &[f32]| {
        let mut run = Run { fsm: Fsm::new(c, t(0)), commands: vec![], force: None };
        for (k, &f) in forces.iter().enumerate() {
            let ms = 25 * k as u64;
            // The rising edge is called a bump; the falling edge a pull.
            let class = if k <= 2 { ActionClass::Bump } else { ActionClass::Pull };
            run.at(ms, with_force(class, 0.99, ms, f, 0.0));
        }
        run.commands.first().map(|&(ms, _)| ms)
    };
    assert_eq!(run_with(c, &bump), None, "the falling edge never counts");
    assert!(
        run_with(FsmConfig { sustain_share: 0.0, ..c }, &bump).is_some(),
        "off: the edge reads as a pull"
    );
    // A steady pull releases at the count, as without the rule.
    assert_eq!(first_release(c, ActionClass::Pull, 0.99, [5.0, 0.0], 0.0), Some(75));
    // 1.5 s after a 20 N bump the peak has decayed to 1 N: a 3 N pull counts.
    let mut later = bump.to_vec();
    later.extend(std::iter::repeat_n(0.0, 51));
    later.extend([3.0; 4]);
    let released = run_with(c, &later);
    assert_eq!(released, Some(25 * (bump.len() as u64 + 51 + 2)), "{later:?}");
}
