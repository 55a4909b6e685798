//! The real runtime threads on the scripted source, with faults injected:
//! the hand must hold on bad data and release only when the evidence is good.
mod common;

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use handover::config::{parse, Config};
use handover::domain::HandCommand;
use handover::fusion::{Cause, FaultReason, State};
use handover::hand::{Hand, HandError, ReleaseReport, AXES};
use handover::runtime::decisions::Decision;
use handover::runtime::{run, Assembly, RunReport};
use handover::sources::pacer::Pacer;
use handover::sources::scripted::{ScriptedTorque, ScriptedVision};
use handover::sources::{TorqueItem, TorqueSource, VisionItem, VisionSource};
use handover::time::{Clock, SystemClock, Timestamp};
use handover::torque::TorqueClassifier;

/// A hand that records what it was told and can be made to fail.
struct RecordingHand {
    log: Arc<Mutex<Vec<(Timestamp, HandCommand)>>>,
    clock: Arc<SystemClock>,
    fail_release: bool,
}

impl Hand for RecordingHand {
    fn connect(&mut self) -> Result<(), HandError> {
        Ok(())
    }
    fn release(&mut self) -> Result<ReleaseReport, HandError> {
        self.log.lock().unwrap().push((self.clock.now(), HandCommand::Release));
        if self.fail_release {
            return Err(HandError::Device { command: "m", code: 17, meaning: "command failed" });
        }
        Ok(ReleaseReport {
            move_time_s: 0.1,
            settled_after: Duration::from_millis(100),
            final_angles_deg: [0.0; AXES],
            polls: 1,
        })
    }
    fn hold(&mut self) -> Result<(), HandError> {
        self.log.lock().unwrap().push((self.clock.now(), HandCommand::Hold));
        Ok(())
    }
    fn name(&self) -> &'static str {
        "recording"
    }
}

/// Rewrites samples of a scripted stream (by seconds since its origin).
struct Mutating {
    inner: ScriptedTorque,
    origin: Timestamp,
    mutate: fn(f64, &mut [f64; 7]),
}

impl TorqueSource for Mutating {
    fn next(&mut self, stop: &AtomicBool) -> Option<TorqueItem> {
        let mut item = self.inner.next(stop)?;
        if let TorqueItem::Sample(s) = &mut item {
            (self.mutate)(s.time.saturating_since(self.origin).as_secs_f64(), &mut s.torques_nm);
        }
        Some(item)
    }
}

/// A camera that goes silent (but keeps its thread alive) after `until_s`.
struct StallingCamera {
    inner: ScriptedVision,
    clock: Arc<SystemClock>,
    origin: Timestamp,
    until_s: f64,
}

impl VisionSource for StallingCamera {
    fn next(&mut self, stop: &AtomicBool) -> Option<VisionItem> {
        loop {
            if stop.load(Ordering::Relaxed) {
                return None;
            }
            if self.clock.now().saturating_since(self.origin).as_secs_f64() < self.until_s {
                return self.inner.next(stop);
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

struct Outcome {
    hand: Vec<(f64, HandCommand)>,
    decisions: Vec<Decision>,
    report: RunReport,
}

fn config(actions: &[&str], approach_s: f64, action_s: f64, rest_s: f64) -> Config {
    let list: Vec<String> = actions.iter().map(|a| format!("\"{a}\"")).collect();
    let text = common::scripted_toml()
        .replace(
            "actions = [\"pull\", \"push\", \"hold\", \"bump\", \"pull-up\", \"no-action\"]",
            &format!("actions = [{}]", list.join(", ")),
        )
        .replace("approach_s = 0.5", &format!("approach_s = {approach_s}"))
        .replace("action_s = 1.5", &format!("action_s = {action_s}"))
        .replace("rest_s = 0.5", &format!("rest_s = {rest_s}"));
    parse(&text, "test").unwrap()
}

fn run_for(
    config: &Config,
    seconds: f64,
    mutate: fn(f64, &mut [f64; 7]),
    camera_until_s: f64,
    fail_release: bool,
) -> Outcome {
    let clock = Arc::new(SystemClock::new());
    let origin = clock.now().saturating_add(Duration::from_millis(20));
    let s = &config.sources.scripted;
    let torque = Mutating {
        inner: ScriptedTorque::new(
            s,
            Pacer::realtime(clock.clone(), origin, config.torque.period_ns()),
            origin,
        ),
        origin,
        mutate,
    };
    let camera = StallingCamera {
        inner: ScriptedVision::new(s, Pacer::realtime(clock.clone(), origin, 33_333_333), origin),
        clock: clock.clone(),
        origin,
        until_s: camera_until_s,
    };
    run_parts(config, seconds, clock, origin, Box::new(torque), Box::new(camera), fail_release)
}

/// Runs the real runtime on the given sources for `seconds`, with a
/// recording hand; times in the outcome are seconds since `origin`.
fn run_parts(
    config: &Config,
    seconds: f64,
    clock: Arc<SystemClock>,
    origin: Timestamp,
    torque: Box<dyn TorqueSource>,
    vision: Box<dyn VisionSource>,
    fail_release: bool,
) -> Outcome {
    let model = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(&config.torque.model);
    let classifier =
        TorqueClassifier::load(&model, config.torque.window_len(), config.torque.rate_hz).unwrap();
    let hand_log = Arc::new(Mutex::new(vec![]));
    let decisions = Arc::new(Mutex::new(vec![]));
    let sink = decisions.clone();
    let parts = Assembly {
        clock: clock.clone() as Arc<dyn Clock>,
        torque,
        vision,
        classifier,
        hand: Box::new(RecordingHand { log: hand_log.clone(), clock: clock.clone(), fail_release }),
        on_decision: Box::new(move |d: &Decision| sink.lock().unwrap().push(*d)),
        notify: None,
    };
    let stop = Arc::new(AtomicBool::new(false));
    let timer = {
        let stop = stop.clone();
        std::thread::spawn(move || {
            std::thread::sleep(Duration::from_secs_f64(seconds));
            stop.store(true, Ordering::Relaxed);
        })
    };
    let report = run(config, parts, stop).expect("run completes");
    timer.join().unwrap();
    let since = |t: Timestamp| t.saturating_since(origin).as_secs_f64();
    let hand = hand_log.lock().unwrap().iter().map(|&(t, c)| (since(t), c)).collect();
    let decisions = decisions.lock().unwrap().clone();
    Outcome { hand, decisions, report }
}

fn faults(o: &Outcome) -> Vec<FaultReason> {
    o.decisions
        .iter()
        .filter_map(|d| match d {
            Decision::Transition(t) => match t.cause {
                Cause::Fault(r) => Some(r),
                _ => None,
            },
            _ => None,
        })
        .collect()
}

fn untouched(_: f64, _: &mut [f64; 7]) {}

#[test]
fn nan_torques_during_a_pull_hold_the_object_until_data_is_good_again() {
    // Trial 0: pull from 1.2 s, with NaN torques from 1.3 to 1.5 s. Trial 1
    // (from 3.0 s, pull from 4.2 s) must release after recovery.
    fn nan_burst(t: f64, torques: &mut [f64; 7]) {
        if (1.3..1.5).contains(&t) {
            torques[3] = f64::NAN;
        }
    }
    let cfg = config(&["pull"], 1.2, 1.5, 0.3);
    let o = run_for(&cfg, 5.6, nan_burst, f64::INFINITY, false);
    assert!(faults(&o).contains(&FaultReason::TorqueInvalid), "{:?}", faults(&o));
    assert!(o.report.torque_rejected >= 7, "{:?}", o.report);
    let releases: Vec<f64> =
        o.hand.iter().filter(|(_, c)| *c == HandCommand::Release).map(|(t, _)| *t).collect();
    assert_eq!(releases.len(), 1, "{:?}", o.hand);
    assert!(releases[0] > 4.2, "released at {} s, before trial 1's pull", releases[0]);
    let recovered =
        o.decisions.iter().any(|d| matches!(d, Decision::Transition(t) if t.cause == Cause::Recovered));
    assert!(recovered, "fault cleared once data was good again");
}

#[test]
fn out_of_range_torques_are_a_fault_too() {
    fn spike(t: f64, torques: &mut [f64; 7]) {
        if (1.3..1.35).contains(&t) {
            torques[5] = 25.0; // joint 6's sensor range is 18 N·m
        }
    }
    let cfg = config(&["pull"], 1.2, 1.5, 0.3);
    let o = run_for(&cfg, 2.8, spike, f64::INFINITY, false);
    assert!(faults(&o).contains(&FaultReason::TorqueInvalid), "{:?}", faults(&o));
    assert!(o.hand.is_empty(), "no release in the faulted trial: {:?}", o.hand);
}

#[test]
fn a_camera_stall_holds_the_object() {
    let cfg = config(&["pull"], 1.2, 1.5, 0.3);
    let o = run_for(&cfg, 2.8, untouched, 1.0, false);
    assert!(faults(&o).contains(&FaultReason::VisionStale), "{:?}", faults(&o));
    assert!(o.hand.is_empty(), "{:?}", o.hand);
}

#[test]
fn a_failed_release_is_a_fault_and_the_hand_is_told_to_hold() {
    let cfg = config(&["pull"], 1.2, 1.5, 0.3);
    let o = run_for(&cfg, 2.8, untouched, f64::INFINITY, true);
    let commands: Vec<HandCommand> = o.hand.iter().map(|(_, c)| *c).collect();
    assert_eq!(commands, vec![HandCommand::Release, HandCommand::Hold]);
    assert!(faults(&o).contains(&FaultReason::HandError), "{:?}", faults(&o));
    let last_state = o.decisions.iter().rev().find_map(|d| match d {
        Decision::Transition(t) => Some(t.to),
        _ => None,
    });
    assert_eq!(last_state, Some(State::Fault), "latched until the next trial");
}

#[test]
fn scripted_trials_release_for_receiving_actions_only() {
    let cfg = config(&["push", "pull", "bump", "hold"], 1.2, 1.4, 0.2);
    // Trials of 2.8 s: push 0-2.8, pull 2.8-5.6, bump 5.6-8.4, hold 8.4-11.2.
    let o = run_for(&cfg, 11.0, untouched, f64::INFINITY, false);
    let releases: Vec<f64> =
        o.hand.iter().filter(|(_, c)| *c == HandCommand::Release).map(|(t, _)| *t).collect();
    let lines: Vec<String> = o.decisions.iter().map(|d| d.line()).collect();
    assert_eq!(releases.len(), 2, "{:?}\n{}", o.hand, lines.join("\n"));
    assert!((4.0..5.6).contains(&releases[0]), "pull released at {}", releases[0]);
    assert!((9.6..11.0).contains(&releases[1]), "hold released at {}", releases[1]);
    assert!(faults(&o).is_empty(), "{:?}", faults(&o));
}

/// The same trials with the classifier on a thread of its own
/// (`runtime.classify_on_intake = false`): the same decisions.
#[test]
fn a_classifier_thread_of_its_own_decides_the_same() {
    let mut cfg = config(&["push", "pull"], 1.2, 1.4, 0.2);
    cfg.runtime.classify_on_intake = false;
    let o = run_for(&cfg, 6.0, untouched, f64::INFINITY, false);
    let releases: Vec<f64> =
        o.hand.iter().filter(|(_, c)| *c == HandCommand::Release).map(|(t, _)| *t).collect();
    assert_eq!(releases.len(), 1, "{:?}", o.hand);
    assert!((4.0..5.6).contains(&releases[0]), "pull released at {}", releases[0]);
    assert!(faults(&o).is_empty(), "{:?}", faults(&o));
    assert!(o.report.torque_verdicts > 100, "the classifier thread classified: {:?}", o.report);
}

/// A torque source whose reads block (a hung driver) after `until_s`.
struct HangingTorque {
    inner: ScriptedTorque,
    clock: Arc<SystemClock>,
    origin: Timestamp,
    until_s: f64,
}

impl TorqueSource for HangingTorque {
    fn next(&mut self, stop: &AtomicBool) -> Option<TorqueItem> {
        if self.clock.now().saturating_since(self.origin).as_secs_f64() < self.until_s {
            return self.inner.next(stop);
        }
        // Hung: ignores the heartbeat, only the stop flag ends it.
        while !stop.load(Ordering::Relaxed) {
            std::thread::sleep(Duration::from_millis(5));
        }
        None
    }
}

#[test]
fn a_hung_torque_driver_is_reported_stalled_and_holds() {
    let cfg = config(&["pull"], 1.0, 2.0, 0.3);
    let clock = Arc::new(SystemClock::new());
    let origin = clock.now();
    let s = &cfg.sources.scripted;
    let torque = HangingTorque {
        inner: ScriptedTorque::new(s, Pacer::realtime(clock.clone(), origin, cfg.torque.period_ns()), origin),
        clock: clock.clone(),
        origin,
        until_s: 1.1,
    };
    let vision = ScriptedVision::new(s, Pacer::realtime(clock.clone(), origin, 33_333_333), origin);
    let o = run_parts(&cfg, 2.2, clock, origin, Box::new(torque), Box::new(vision), false);
    assert!(
        o.decisions.iter().any(|d| matches!(d, Decision::Stalled { worker: "torque-intake", .. })),
        "{:?}",
        o.decisions
    );
    assert!(o.report.stalls >= 1);
    let f = faults(&o);
    assert!(f.contains(&FaultReason::ThreadStalled) || f.contains(&FaultReason::TorqueStale), "{f:?}");
    assert!(o.hand.is_empty(), "pull never confirmed before the hang: {:?}", o.hand);
}
