//! The hot path allocates nothing: pushing torque samples, reading the
//! window, stepping the FSM and a confirmed SDH release, over thousands of
//! cycles, counted by a global allocator that tallies this thread's
//! allocations.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::time::Duration;

use handover::config::{parse, FusionMode, DEFAULT_CONFIG_TOML};
use handover::domain::{ActionClass, TorqueSample, TorqueVerdict, VisionVerdict, JOINTS};
use handover::fusion::{Event, Fsm, FsmConfig};
use handover::hand::firmware;
use handover::hand::transport::TransportStream;
use handover::hand::{CanIds, CanTransport, Hand, HandOptions, InMemoryCanBus, SdhHand, SimulatedSdh};
use handover::time::Timestamp;
use handover::torque::{TorqueRing, TorqueWindow};

struct Counting;

thread_local! {
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.with(|a| a.set(a.get() + 1));
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.with(|a| a.set(a.get() + 1));
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations() -> u64 {
    ALLOCATIONS.with(|a| a.get())
}

const PERIOD_NS: u64 = 25_000_000;

#[test]
fn allocator_counts_allocations() {
    // The counter itself must work, or the tests below prove nothing.
    let before = allocations();
    let v = std::hint::black_box(vec![1u8; 64]);
    assert!(allocations() > before);
    drop(v);
}

#[test]
fn ring_push_and_window_read_do_not_allocate() {
    let (mut writer, reader) = TorqueRing::pair(40, PERIOD_NS * 3 / 2);
    let mut window = TorqueWindow::new(40);
    let before = allocations();
    let mut read = 0;
    for i in 0..10_000u64 {
        let mut torques = [0.0; JOINTS];
        torques[i as usize % JOINTS] = i as f64 * 1e-3;
        // Every 1000th sample comes late, exercising the gap path too.
        let late = if i % 1000 == 999 { PERIOD_NS } else { 0 };
        writer.push(&TorqueSample {
            time: Timestamp::from_nanos(i * PERIOD_NS + late),
            torques_nm: torques,
            positions_rad: None,
            tool_wrench: None,
        });
        if reader.read_into(&mut window).is_ok() {
            read += 1;
        }
    }
    assert_eq!(allocations() - before, 0, "allocations in 10 000 push/read cycles");
    assert!(read > 9000, "windows read: {read}");
}

#[test]
fn fsm_step_does_not_allocate() {
    let config = parse(DEFAULT_CONFIG_TOML, "default").unwrap();
    let mut fsm = Fsm::new(FsmConfig::new(FusionMode::Fusion, &config), Timestamp::ZERO);
    let mut releases = 0;
    let before = allocations();
    for i in 1..20_000u64 {
        let now = Timestamp::from_millis(i * 5);
        let class = ActionClass::ALL[(i / 400) as usize % ActionClass::COUNT];
        let mut probs = [0.02f32; ActionClass::COUNT];
        probs[class.index()] = 0.9;
        let event = match i % 7 {
            0 | 2 | 4 => Event::Torque(TorqueVerdict::from_probabilities(probs, now)),
            1 | 5 => Event::Vision(VisionVerdict::new(now, i % 800 > 200, true)),
            3 => Event::Tick,
            _ if i % 400 == 6 => Event::Rearm,
            _ => Event::ReleaseDone { ok: true },
        };
        if fsm.step(event, now).is_some() {
            releases += 1;
        }
    }
    assert_eq!(allocations() - before, 0, "allocations in 20 000 FSM steps");
    assert!(releases > 0, "the sequence must exercise the release path");
}

/// A confirmed release and a hold allocate nothing on the calling thread
/// (the simulated firmware on its own thread may).
#[test]
fn release_and_hold_do_not_allocate() {
    let open = [30.0, -20.0, 5.0, -20.0, 5.0, -20.0, 5.0];
    let (pc, hand_side) = InMemoryCanBus::pair();
    let mut sim = SimulatedSdh::new();
    sim.set_open_reference(open);
    let t = CanTransport::new(hand_side, CanIds::SDH.swapped()).unwrap();
    let sim = firmware::spawn(sim, TransportStream::new(t, Duration::from_millis(10)));

    let mut o = HandOptions::new(open);
    o.reply_timeout = Duration::from_millis(200);
    o.connect_quiet = Duration::from_millis(10);
    let mut hand = SdhHand::new(CanTransport::new(pc, CanIds::SDH).unwrap(), o).unwrap();
    hand.connect().unwrap();
    // Warm-up: channel wait contexts are set up on first use.
    hand.release().unwrap();
    hand.hold().unwrap();

    let before = allocations();
    for _ in 0..20 {
        hand.release().unwrap();
        hand.hold().unwrap();
    }
    assert_eq!(allocations() - before, 0);
    assert!(sim.lock().released());
}

/// A whole torque cycle through the stages both runtimes share (range
/// checks and ring, window and the trained CNN, FSM step): everything
/// outside the model call allocates nothing; the model call's own count
/// (tract's tensors) is printed.
#[test]
fn a_torque_cycle_allocates_only_inside_the_model_call() {
    use handover::runtime::stages::{step_fsm, Classify, Intake};
    use handover::runtime::Counters;
    use handover::torque::TorqueClassifier;

    let config = parse(DEFAULT_CONFIG_TOML, "default").unwrap();
    let model = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(&config.torque.model);
    let load = || TorqueClassifier::load(&model, 40, 40.0).expect("the trained torque CNN loads");
    // The model call alone, warmed up: its allocations per call.
    let mut alone = load();
    let (mut w, r) = TorqueRing::pair(40, PERIOD_NS * 3 / 2);
    for i in 0..40 {
        w.push(&TorqueSample {
            time: Timestamp::from_nanos(i * PERIOD_NS),
            torques_nm: [0.5; JOINTS],
            positions_rad: None,
            tool_wrench: None,
        });
    }
    let mut window = TorqueWindow::new(40);
    r.read_into(&mut window).unwrap();
    for _ in 0..10 {
        alone.classify(&window).unwrap();
    }
    let before = allocations();
    alone.classify(&window).unwrap();
    let per_call = allocations() - before;

    // The features (arm model, wrench estimate) run too, when the model reads them.
    let features = alone.wants_features();
    let (writer, reader) = TorqueRing::pair(40, PERIOD_NS * 3 / 2);
    let mut intake = Intake::new(writer, &config.torque, features);
    let mut classify = Classify::new(load(), reader, 1);
    let mut fsm = Fsm::new(FsmConfig::for_model(FusionMode::Fusion, &config, features), Timestamp::ZERO);
    let counters = Counters::default();
    let mut sink = |_d: handover::runtime::decisions::Decision| {};
    let home = [0.0f64, 15.0, 180.0, 230.0, 0.0, 55.0, 90.0].map(f64::to_radians);
    let arm = handover::arm::Gen3::urdf();
    let object = handover::arm::Payload { mass_kg: 0.35, com_ee: nalgebra::Vector3::new(0.0, 0.0, 0.16) };
    let still = arm.gravity_torques(&home, &[handover::arm::Payload::SDH, object]).unwrap();
    let mut cycle = |i: u64| {
        let now = Timestamp::from_nanos(i * PERIOD_NS);
        // A still arm (as Kinova reports it: -holding) with a slow pull on
        // joint 2 and a little noise on the others.
        let mut torques_nm: [f64; JOINTS] =
            std::array::from_fn(|j| -still[j] + 0.01 * ((i * 7 + j as u64) % 5) as f64);
        torques_nm[1] += (i % 160) as f64 * 0.005;
        let sample = TorqueSample { time: now, torques_nm, positions_rad: Some(home), tool_wrench: None };
        let accepted = intake.accept(&sample, &counters);
        assert!(accepted.stored && accepted.fault.is_none(), "{accepted:?}");
        if let Some(e) = accepted.evidence {
            step_fsm(&mut fsm, e, now, &counters, &mut sink);
        }
        let mut verdicts = 0;
        if let Some(e) = classify.poll(&counters) {
            verdicts += 1;
            step_fsm(&mut fsm, e, now, &counters, &mut sink);
        }
        step_fsm(&mut fsm, Event::Vision(VisionVerdict::new(now, true, true)), now, &counters, &mut sink);
        verdicts
    };
    for i in 0..200 {
        cycle(i);
    }
    let (before, mut verdicts) = (allocations(), 0);
    for i in 200..5_200 {
        verdicts += cycle(i);
    }
    let total = allocations() - before;
    println!("model call: {per_call} allocations (tract); {verdicts} calls in 5000 cycles, {total} allocations in all");
    assert!(verdicts >= 4_900, "one verdict per cycle at stride 1: {verdicts}");
    assert_eq!(total, verdicts * per_call, "allocations outside the model call");
}
