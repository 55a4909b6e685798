//! A confirmed release and a hold allocate nothing on the calling thread
//! (the simulated firmware on its own thread may): commands are encoded
//! into fixed buffers and replies parsed in place. Counted by a global
//! allocator that tallies this thread's allocations.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::time::Duration;

use handover::hand::firmware::{self, SimulatedSdh};
use handover::hand::transport::TransportStream;
use handover::hand::{CanIds, CanTransport, Hand, HandOptions, InMemoryCanBus, SdhHand};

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
