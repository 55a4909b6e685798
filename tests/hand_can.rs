//! `SdhHand` over `CanTransport`: against the simulated firmware bridged to
//! the other end of an in-memory bus, and (where the kernel has AF_CAN and
//! a `vcan0`) over SocketCAN.

use std::time::Duration;

use handover::hand::firmware::{self, SimHandle, SimulatedSdh};
use handover::hand::transport::{BusFrame, TransportStream};
use handover::hand::{
    BusError, CanBus, CanIds, CanTransport, Hand, HandError, HandOptions, InMemoryCanBus, SdhHand,
    SocketCanBus,
};

const OPEN: [f64; 7] = [45.0, -60.0, 0.0, -60.0, 0.0, -60.0, 0.0];

fn options() -> HandOptions {
    let mut o = HandOptions::new(OPEN);
    o.reply_timeout = Duration::from_millis(200);
    o.move_timeout = Duration::from_secs(1);
    o.connect_quiet = Duration::from_millis(20);
    o.poll_interval = Duration::from_millis(5);
    o
}

/// Runs the simulator on the hand side of `bus` (ids swapped).
fn spawn_sim<B: CanBus + 'static>(bus: B, setup: impl FnOnce(&mut SimulatedSdh)) -> SimHandle {
    let mut sim = SimulatedSdh::new();
    sim.set_open_reference(OPEN);
    setup(&mut sim);
    let t = CanTransport::new(bus, CanIds::SDH.swapped()).unwrap();
    firmware::spawn(sim, TransportStream::new(t, Duration::from_millis(10)))
}

fn rig(setup: impl FnOnce(&mut SimulatedSdh)) -> (SdhHand<CanTransport<InMemoryCanBus>>, SimHandle) {
    let (pc, hand_side) = InMemoryCanBus::pair();
    let sim = spawn_sim(hand_side, setup);
    let hand = SdhHand::new(CanTransport::new(pc, CanIds::SDH).unwrap(), options()).unwrap();
    (hand, sim)
}

#[test]
fn release_over_in_memory_can() {
    let (mut hand, sim) = rig(|_| {});
    hand.connect().unwrap();
    let report = hand.release().unwrap();
    // Axis 1 moves 70 deg at 100 deg/s.
    assert!((report.move_time_s - 0.7).abs() < 1e-3, "{report:?}");
    assert!(sim.lock().released());
    hand.hold().unwrap();
    assert_eq!(sim.lock().stops(), 1);
}

/// A bus shared with other nodes: before every frame for us, a frame with a
/// foreign id shows up.
struct BusyBus {
    inner: InMemoryCanBus,
    foreign_next: bool,
}

impl CanBus for BusyBus {
    fn send(&mut self, id: u16, data: &[u8]) -> Result<(), BusError> {
        self.inner.send(id, data)
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<BusFrame>, BusError> {
        self.foreign_next = !self.foreign_next;
        if self.foreign_next {
            return Ok(Some(BusFrame::new(0x02c, b"E17\r\nSTO").unwrap()));
        }
        self.inner.recv(timeout)
    }
}

#[test]
fn foreign_frames_on_the_bus_are_ignored() {
    let (pc, hand_side) = InMemoryCanBus::pair();
    let sim = spawn_sim(hand_side, |_| {});
    let bus = BusyBus { inner: pc, foreign_next: false };
    let mut hand = SdhHand::new(CanTransport::new(bus, CanIds::SDH).unwrap(), options()).unwrap();
    hand.connect().unwrap();
    hand.release().unwrap();
    assert!(sim.lock().released());
}

#[test]
fn device_errors_timeouts_and_refusals_over_can() {
    let (mut hand, sim) = rig(|s| s.fail_command("p", 24));
    hand.connect().unwrap();
    assert!(matches!(hand.release(), Err(HandError::Device { command: "p", code: 24, .. })));

    sim.lock().clear_faults();
    sim.lock().silence_command("pos");
    assert!(matches!(hand.release(), Err(HandError::Timeout { command: "pos", .. })));

    // Old firmware and a hand in velocity control are refused at connect.
    let (mut hand, sim) = rig(|s| s.set_version("0.0.2.9"));
    match hand.connect() {
        Err(HandError::UnsupportedFirmware { version }) => assert_eq!(version, "0.0.2.9"),
        other => panic!("{other:?}"),
    }
    sim.lock().set_version(SimulatedSdh::VERSION);
    sim.lock().set_controller(1);
    assert!(matches!(hand.connect(), Err(HandError::WrongController { .. })));
    assert!(matches!(hand.release(), Err(HandError::NotConnected)));
    assert_eq!(sim.lock().moves(), 0);
}

#[test]
fn dropped_bus_end_is_closed() {
    let (mut hand, sim) = rig(|_| {});
    hand.connect().unwrap();
    sim.stop().unwrap(); // drops the simulator's bus end
    assert!(matches!(hand.hold(), Err(HandError::Closed)));
}

#[test]
fn socketcan_vcan0() {
    let iface = "vcan0";
    let pc = match SocketCanBus::open(iface) {
        Ok(bus) => bus,
        Err(BusError::AfCanUnsupported) => {
            eprintln!("skipped: AF_CAN not available in this kernel (EAFNOSUPPORT)");
            return;
        }
        Err(e) => panic!(
            "cannot open {iface}: {e} (create it: ip link add dev {iface} type vcan && ip link set up {iface})"
        ),
    };
    let mut hand_side = SocketCanBus::open(iface).unwrap();
    hand_side.set_rx_filter(CanIds::SDH.tx).unwrap();
    let mut pc = pc;
    pc.set_rx_filter(CanIds::SDH.rx).unwrap();
    let sim = spawn_sim(hand_side, |_| {});
    let mut hand = SdhHand::new(CanTransport::new(pc, CanIds::SDH).unwrap(), options()).unwrap();
    hand.connect().unwrap();
    hand.release().unwrap();
    assert!(sim.lock().released());
}
