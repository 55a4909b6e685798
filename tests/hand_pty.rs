//! `SdhHand` over `SerialTransport` on a real pseudo-terminal, with the
//! simulated firmware on the master end.
//!
//! `TTYPort::pair()` puts the slave in raw mode (cfmakeraw) and Linux
//! creates pty masters raw; `SerialTransport::open` makes the slave raw
//! again. `pty_is_raw_both_ways` checks that CR and LF pass untouched.

use std::io::{Read, Write};
use std::time::{Duration, Instant};

use handover::hand::firmware::{self, SimHandle, SimulatedSdh};
use handover::hand::{
    Hand, HandError, HandOptions, SdhHand, SerialTransport, Transport, TransportError, SDH_BAUD,
};
use serialport::{SerialPort, TTYPort};

const OPEN: [f64; 7] = [60.0, -45.0, 10.5, -45.0, 10.5, -45.0, 10.5];
const REPLY_TIMEOUT: Duration = Duration::from_millis(200);

fn options() -> HandOptions {
    let mut o = HandOptions::new(OPEN);
    o.reply_timeout = REPLY_TIMEOUT;
    o.move_timeout = Duration::from_secs(1);
    o.connect_quiet = Duration::from_millis(20);
    o.poll_interval = Duration::from_millis(5);
    o
}

struct Rig {
    hand: SdhHand<SerialTransport>,
    sim: SimHandle,
    // Kept open so the slave side never fully closes under the test.
    _slave: TTYPort,
}

fn pty() -> (TTYPort, TTYPort, String) {
    let (mut master, slave) = TTYPort::pair().expect("pseudo-terminal pair");
    // Short reads so the simulator sees its stop flag quickly.
    master.set_timeout(Duration::from_millis(10)).unwrap();
    let path = slave.name().expect("slave pty path");
    (master, slave, path)
}

fn rig_with(options: HandOptions, setup: impl FnOnce(&mut SimulatedSdh)) -> Rig {
    let (master, slave, path) = pty();
    let transport = SerialTransport::open(&path, SDH_BAUD).expect("open pty slave as serial port");
    let mut sim = SimulatedSdh::new();
    sim.set_open_reference(OPEN);
    setup(&mut sim);
    let sim = firmware::spawn(sim, master);
    let hand = SdhHand::new(transport, options).unwrap();
    Rig { hand, sim, _slave: slave }
}

fn rig(setup: impl FnOnce(&mut SimulatedSdh)) -> Rig {
    rig_with(options(), setup)
}

#[test]
fn pty_is_raw_both_ways() {
    let (mut master, _slave, path) = pty();
    let mut t = SerialTransport::open(&path, SDH_BAUD).unwrap();
    let payload = b"a\r\nb\rc\n\x03\x7f\r\r\n";
    master.write_all(payload).unwrap();
    let mut got = Vec::new();
    let mut buf = [0u8; 64];
    while got.len() < payload.len() {
        let n = t.read(&mut buf, Duration::from_millis(200)).expect("bytes from the master");
        got.extend_from_slice(&buf[..n]);
    }
    assert_eq!(got, payload, "master -> slave translated bytes");

    t.write_all(payload).unwrap();
    let mut got = Vec::new();
    master.set_timeout(Duration::from_millis(200)).unwrap();
    while got.len() < payload.len() {
        let n = master.read(&mut buf).expect("bytes from the slave");
        got.extend_from_slice(&buf[..n]);
    }
    assert_eq!(got, payload, "slave -> master translated bytes");
    assert!(matches!(t.read(&mut buf, Duration::from_millis(20)), Err(TransportError::Timeout)));
}

#[test]
fn connect_and_release_open_the_fingers() {
    let mut r = rig(|_| {});
    assert!(!r.sim.lock().released());
    assert!(matches!(r.hand.release(), Err(HandError::NotConnected)));
    r.hand.connect().unwrap();
    assert_eq!(r.hand.firmware_version().unwrap().to_string(), "0.0.3.1");
    let report = r.hand.release().unwrap();
    // Axis 1 moves the farthest: 55 deg at the default 100 deg/s.
    assert!((report.move_time_s - 0.55).abs() < 1e-3, "{report:?}");
    assert_eq!(report.final_angles_deg, OPEN);
    let sim = r.sim.lock();
    assert!(sim.released());
    assert_eq!(sim.moves(), 1);
    assert_eq!(sim.received(), ["ver", "con", "p=60,-45,10.5,-45,10.5,-45,10.5", "m", "pos"]);
}

#[test]
fn velocities_are_set_at_connect() {
    let mut o = options();
    o.velocity_deg_s = Some([50.0, 40.0, 40.0, 40.0, 40.0, 40.0, 40.0]);
    o.move_timeout = Duration::from_secs(2);
    let mut r = rig_with(o, |_| {});
    r.hand.connect().unwrap();
    assert_eq!(r.sim.lock().velocities(), o.velocity_deg_s.unwrap());
    let report = r.hand.release().unwrap();
    // Axis 1: 55 deg at 40 deg/s.
    assert!((report.move_time_s - 1.375).abs() < 1e-3, "{report:?}");
}

#[test]
fn error_reply_to_move_is_a_device_error() {
    let mut r = rig(|sim| sim.fail_command("m", 17));
    r.hand.connect().unwrap();
    match r.hand.release() {
        Err(HandError::Device { command, code, meaning }) => {
            assert_eq!((command, code, meaning), ("m", 17, "command failed"));
        }
        other => panic!("expected E17, got {other:?}"),
    }
    let sim = r.sim.lock();
    assert!(!sim.released());
    assert_eq!(sim.moves(), 0);
    assert_eq!(sim.actual_angles(), SimulatedSdh::GRASP_DEG);
}

#[test]
fn silent_hand_is_a_timeout_not_a_hang() {
    let mut r = rig(|sim| sim.silence_command("m"));
    r.hand.connect().unwrap();
    let started = Instant::now();
    let e = r.hand.release().unwrap_err();
    let took = started.elapsed();
    match e {
        HandError::Timeout { command: "m", waited } => {
            assert!(waited >= REPLY_TIMEOUT && waited < REPLY_TIMEOUT + Duration::from_millis(100));
        }
        other => panic!("expected a timeout on m, got {other:?}"),
    }
    assert!(took < REPLY_TIMEOUT + Duration::from_millis(150), "{took:?}");
    assert!(!r.sim.lock().released());
}

#[test]
fn silent_hand_fails_connect() {
    let mut r = rig(|sim| sim.silence_command("ver"));
    assert!(matches!(r.hand.connect(), Err(HandError::Timeout { command: "ver", .. })));
    assert!(!r.hand.is_connected());
    assert!(matches!(r.hand.release(), Err(HandError::NotConnected)));
}

#[test]
fn debug_lines_are_skipped() {
    let mut r = rig(|sim| {
        sim.set_debug_lines(["@Enabling all axis", "@max distance=55.00, T=0.55s, num_points: 55"]);
    });
    r.hand.connect().unwrap();
    r.hand.release().unwrap();
    r.hand.hold().unwrap();
    assert!(r.sim.lock().released());
}

#[test]
fn hold_sends_stop() {
    let mut r = rig(|_| {});
    r.hand.connect().unwrap();
    r.hand.hold().unwrap();
    let sim = r.sim.lock();
    assert_eq!(sim.received().last().map(String::as_str), Some("stop"));
    assert_eq!(sim.stops(), 1);
    assert!(!sim.released());
}

#[test]
fn garbage_and_wrong_echoes_are_refused() {
    let mut r = rig(|sim| sim.reply_instead("m", "M=soon"));
    r.hand.connect().unwrap();
    match r.hand.release() {
        Err(HandError::UnexpectedReply { command: "m", reply }) => assert_eq!(reply, "M=soon"),
        other => panic!("{other:?}"),
    }
    // An echo of other angles than sent: refused before anything moves.
    r.sim.lock().reply_instead("p", "P=60.000,-45.000,10.500,-45.000,10.500,-45.000,0.000");
    match r.hand.release() {
        Err(HandError::EchoMismatch { command: "p", axis: 6, .. }) => {}
        other => panic!("{other:?}"),
    }
    // A reply to a different command.
    r.sim.lock().reply_instead("p", "STOP");
    assert!(matches!(r.hand.release(), Err(HandError::UnexpectedReply { command: "p", .. })));
    assert_eq!(r.sim.lock().moves(), 0);
}

#[test]
fn a_late_reply_is_not_taken_for_the_next_one() {
    let mut r = rig(|_| {});
    r.hand.connect().unwrap();
    r.sim.lock().set_reply_delay(REPLY_TIMEOUT + Duration::from_millis(100));
    assert!(matches!(r.hand.release(), Err(HandError::Timeout { command: "p", .. })));
    // Let the late `P=` arrive, then answer promptly again.
    std::thread::sleep(Duration::from_millis(200));
    r.sim.lock().set_reply_delay(Duration::ZERO);
    r.hand.hold().unwrap();
    r.hand.release().unwrap();
    assert!(r.sim.lock().released());
}

#[test]
fn slow_and_blocked_fingers() {
    // A move in progress is polled until it arrives (55 deg at 100 deg/s,
    // emulated 5x faster: about 110 ms).
    let mut r = rig(|sim| sim.set_motion_time_scale(0.2));
    r.hand.connect().unwrap();
    let report = r.hand.release().unwrap();
    assert!(report.polls > 1, "{report:?}");
    assert!(report.settled_after >= Duration::from_millis(80), "{report:?}");
    // Confirmed once every axis is within the tolerance, maybe still moving.
    assert!(r.sim.lock().is_at(&OPEN, HandOptions::DEFAULT_TOLERANCE_DEG));

    // A blocked thumb never gets there (a short move, so that the wait for
    // it, move_timeout, stays short too).
    let mut o = options();
    o.move_timeout = Duration::from_millis(300);
    let mut r = rig_with(o, |sim| {
        let mut start = OPEN;
        start[3] = -35.0;
        sim.set_angles(start);
        sim.set_stuck_axis(Some(3));
    });
    r.hand.connect().unwrap();
    let started = Instant::now();
    match r.hand.release() {
        Err(HandError::NotSettled { axis: 3, actual_deg, target_deg, waited, .. }) => {
            assert_eq!((actual_deg, target_deg), (-35.0, -45.0));
            assert!(waited >= o.move_timeout, "{waited:?}");
        }
        other => panic!("{other:?}"),
    }
    assert!(started.elapsed() < Duration::from_millis(500));

    // A hand announcing a move longer than allowed is refused.
    let mut o = options();
    o.velocity_deg_s = Some([1.0; 7]);
    let mut r = rig_with(o, |_| {});
    r.hand.connect().unwrap();
    assert!(matches!(r.hand.release(), Err(HandError::MoveTooSlow { .. })));
}
