//! A single-writer, many-reader ring of the latest torque samples.
//!
//! The intake thread pushes every sample; the classifier thread copies the
//! newest `N` into a [`TorqueWindow`] whenever it likes. Neither blocks the
//! other: each slot is a small seqlock made of atomics, so a reader that
//! races the writer sees a changed sequence number and retries instead of
//! reading a torn sample. Pushing allocates nothing and takes no lock.
//!
//! A gap in time longer than `max_gap` (1.5 sample periods by default) or a
//! timestamp that does not move forward breaks the run: the window reports
//! [`WindowError::Filling`] until `N` fresh, evenly spaced samples arrived.

use std::sync::atomic::{fence, AtomicU64, Ordering};
use std::sync::Arc;

use crate::domain::{TorqueSample, JOINTS};
use crate::time::Timestamp;

struct Slot {
    /// 2i+1 while sample i is being written, 2i+2 once it is complete.
    seq: AtomicU64,
    time_ns: AtomicU64,
    torques: [AtomicU64; JOINTS],
}

impl Slot {
    fn new() -> Self {
        Slot {
            seq: AtomicU64::new(0),
            time_ns: AtomicU64::new(0),
            torques: std::array::from_fn(|_| AtomicU64::new(0)),
        }
    }
}

struct Shared {
    slots: Box<[Slot]>,
    window: usize,
    /// Samples pushed so far: the index of the next one.
    head: AtomicU64,
    /// Index of the first sample of the current unbroken run.
    run_start: AtomicU64,
}

/// Constructor for the writer/reader pair.
pub struct TorqueRing;

impl TorqueRing {
    /// A ring for windows of `window` samples. `max_gap_ns` is the longest
    /// spacing between two samples that still counts as one run.
    pub fn pair(window: usize, max_gap_ns: u64) -> (RingWriter, RingReader) {
        let window = window.max(1);
        // Twice the window: a reader copying the newest N has a full window
        // of slack before the writer can lap it.
        let slots = (0..2 * window).map(|_| Slot::new()).collect();
        let shared =
            Arc::new(Shared { slots, window, head: AtomicU64::new(0), run_start: AtomicU64::new(0) });
        (RingWriter { shared: shared.clone(), last_time: None, max_gap_ns }, RingReader { shared })
    }
}

/// What happened to a pushed sample.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PushOutcome {
    /// Stored and continues the current run.
    Stored,
    /// Stored, but it came after a gap: a new run starts with it.
    StoredAfterGap { gap_ns: u64 },
    /// Not stored: its time is not after the previous sample's. The run is
    /// broken too, as the time line can no longer be trusted.
    RejectedNotMonotonic { previous: Timestamp },
}

/// The only handle that writes. Not `Clone`: one producer by construction.
pub struct RingWriter {
    shared: Arc<Shared>,
    last_time: Option<Timestamp>,
    max_gap_ns: u64,
}

impl RingWriter {
    /// Stores a sample's torques. Never allocates, never blocks.
    pub fn push(&mut self, sample: &TorqueSample) -> PushOutcome {
        self.push_row(sample.time, &sample.torques_nm)
    }

    /// Stores one row of the model's input taken at `time` (the raw torques
    /// or their features, `torque::features`). Never allocates, never blocks.
    pub fn push_row(&mut self, time: Timestamp, row: &[f64; JOINTS]) -> PushOutcome {
        let s = &*self.shared;
        let index = s.head.load(Ordering::Relaxed);
        let mut outcome = PushOutcome::Stored;
        if let Some(prev) = self.last_time {
            if time <= prev {
                s.run_start.store(index, Ordering::Release);
                return PushOutcome::RejectedNotMonotonic { previous: prev };
            }
            let gap_ns = time.as_nanos() - prev.as_nanos();
            if gap_ns > self.max_gap_ns {
                s.run_start.store(index, Ordering::Release);
                outcome = PushOutcome::StoredAfterGap { gap_ns };
            }
        }
        let slot = &s.slots[(index % s.slots.len() as u64) as usize];
        slot.seq.store(2 * index + 1, Ordering::Relaxed);
        fence(Ordering::Release);
        slot.time_ns.store(time.as_nanos(), Ordering::Relaxed);
        for (cell, &t) in slot.torques.iter().zip(row) {
            cell.store(t.to_bits(), Ordering::Relaxed);
        }
        slot.seq.store(2 * index + 2, Ordering::Release);
        s.head.store(index + 1, Ordering::Release);
        self.last_time = Some(time);
        outcome
    }

    /// Breaks the current run (e.g. after an invalid sample was dropped
    /// upstream), so the next window is built from fresh samples only.
    pub fn break_run(&mut self) {
        let s = &*self.shared;
        s.run_start.store(s.head.load(Ordering::Relaxed), Ordering::Release);
        self.last_time = None;
    }
}

/// Why no window is available.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum WindowError {
    #[error("torque window filling: {have} of {need} samples since the last gap")]
    Filling { have: usize, need: usize },
    #[error("torque window kept changing under the reader")]
    Contended,
}

/// The classifier's input: `N` samples per joint, joint-major (the model's
/// `[1, 7, N]` layout), in N·m.
#[derive(Clone, Debug)]
pub struct TorqueWindow {
    data: Vec<f32>,
    len: usize,
    start: Timestamp,
    end: Timestamp,
}

impl TorqueWindow {
    /// Allocates the buffer once; [`RingReader::read_into`] reuses it.
    pub fn new(len: usize) -> Self {
        TorqueWindow { data: vec![0.0; JOINTS * len], len, start: Timestamp::ZERO, end: Timestamp::ZERO }
    }

    /// Samples per joint.
    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// All values, joint-major: `data[j * len + k]` is joint j at sample k.
    pub fn as_slice(&self) -> &[f32] {
        &self.data
    }

    pub fn joint(&self, j: usize) -> &[f32] {
        &self.data[j * self.len..(j + 1) * self.len]
    }

    /// Time of the oldest sample.
    pub fn start(&self) -> Timestamp {
        self.start
    }

    /// Time of the newest sample (the verdict's time).
    pub fn end(&self) -> Timestamp {
        self.end
    }
}

/// A reading handle; cheap to clone.
#[derive(Clone)]
pub struct RingReader {
    shared: Arc<Shared>,
}

impl RingReader {
    /// Samples per window.
    pub fn window_len(&self) -> usize {
        self.shared.window
    }

    /// Index of the next sample to be pushed (a progress counter).
    pub fn pushed(&self) -> u64 {
        self.shared.head.load(Ordering::Acquire)
    }

    /// Copies the newest window into `out` (whose length must be the ring's
    /// window). Allocation-free; retries a few times if the writer laps it.
    pub fn read_into(&self, out: &mut TorqueWindow) -> Result<(), WindowError> {
        let s = &*self.shared;
        let n = s.window;
        assert_eq!(out.len, n, "TorqueWindow length must match the ring's window");
        for _attempt in 0..4 {
            let head = s.head.load(Ordering::Acquire);
            let run_start = s.run_start.load(Ordering::Acquire);
            let have = head.saturating_sub(run_start) as usize;
            if have < n {
                return Err(WindowError::Filling { have, need: n });
            }
            if self.copy_window(head - n as u64, out) {
                return Ok(());
            }
        }
        Err(WindowError::Contended)
    }

    /// Copies samples `first..first+N`; false if any slot was overwritten or
    /// torn while copying.
    fn copy_window(&self, first: u64, out: &mut TorqueWindow) -> bool {
        let s = &*self.shared;
        let n = s.window;
        for k in 0..n {
            let index = first + k as u64;
            let slot = &s.slots[(index % s.slots.len() as u64) as usize];
            let expected = 2 * index + 2;
            if slot.seq.load(Ordering::Acquire) != expected {
                return false;
            }
            let t = slot.time_ns.load(Ordering::Relaxed);
            for (j, cell) in slot.torques.iter().enumerate() {
                out.data[j * n + k] = f64::from_bits(cell.load(Ordering::Relaxed)) as f32;
            }
            fence(Ordering::Acquire);
            if slot.seq.load(Ordering::Relaxed) != expected {
                return false;
            }
            if k == 0 {
                out.start = Timestamp::from_nanos(t);
            }
            if k == n - 1 {
                out.end = Timestamp::from_nanos(t);
            }
        }
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const PERIOD: u64 = 25_000_000; // 40 Hz

    fn sample(i: u64, value: f64) -> TorqueSample {
        TorqueSample {
            time: Timestamp::from_nanos(i * PERIOD),
            torques_nm: [value; JOINTS],
            positions_rad: None,
            tool_wrench: None,
        }
    }

    fn ring(n: usize) -> (RingWriter, RingReader, TorqueWindow) {
        let (w, r) = TorqueRing::pair(n, PERIOD * 3 / 2);
        (w, r, TorqueWindow::new(n))
    }

    #[test]
    fn window_fills_then_slides() {
        let (mut w, r, mut win) = ring(4);
        for i in 0..3 {
            assert_eq!(w.push(&sample(i, i as f64)), PushOutcome::Stored);
            assert_eq!(r.read_into(&mut win), Err(WindowError::Filling { have: i as usize + 1, need: 4 }));
        }
        w.push(&sample(3, 3.0));
        r.read_into(&mut win).unwrap();
        assert_eq!(win.joint(0), &[0.0, 1.0, 2.0, 3.0]);
        assert_eq!(win.start(), Timestamp::ZERO);
        assert_eq!(win.end(), Timestamp::from_nanos(3 * PERIOD));
        for i in 4..20 {
            w.push(&sample(i, i as f64));
        }
        r.read_into(&mut win).unwrap();
        assert_eq!(win.joint(6), &[16.0, 17.0, 18.0, 19.0]);
        assert_eq!(win.end(), Timestamp::from_nanos(19 * PERIOD));
    }

    #[test]
    fn joint_major_layout() {
        let (mut w, r, mut win) = ring(2);
        for i in 0..2 {
            let mut s = sample(i, 0.0);
            for j in 0..JOINTS {
                s.torques_nm[j] = (10 * j as u64 + i) as f64;
            }
            w.push(&s);
        }
        r.read_into(&mut win).unwrap();
        assert_eq!(&win.as_slice()[..6], &[0.0, 1.0, 10.0, 11.0, 20.0, 21.0]);
    }

    #[test]
    fn gap_over_one_and_a_half_periods_invalidates_until_refilled() {
        let (mut w, r, mut win) = ring(3);
        for i in 0..3 {
            w.push(&sample(i, 1.0));
        }
        assert!(r.read_into(&mut win).is_ok());
        // 1.4 periods later: still one run.
        let t = Timestamp::from_nanos(2 * PERIOD + PERIOD * 14 / 10);
        assert_eq!(
            w.push(&TorqueSample {
                time: t,
                torques_nm: [1.0; JOINTS],
                positions_rad: None,
                tool_wrench: None
            }),
            PushOutcome::Stored
        );
        assert!(r.read_into(&mut win).is_ok());
        // Then a 1.6-period gap.
        let t2 = Timestamp::from_nanos(t.as_nanos() + PERIOD * 16 / 10);
        assert!(matches!(
            w.push(&TorqueSample {
                time: t2,
                torques_nm: [2.0; JOINTS],
                positions_rad: None,
                tool_wrench: None
            }),
            PushOutcome::StoredAfterGap { .. }
        ));
        assert_eq!(r.read_into(&mut win), Err(WindowError::Filling { have: 1, need: 3 }));
        for k in 1..3 {
            let tk = Timestamp::from_nanos(t2.as_nanos() + k * PERIOD);
            w.push(&TorqueSample {
                time: tk,
                torques_nm: [2.0; JOINTS],
                positions_rad: None,
                tool_wrench: None,
            });
        }
        r.read_into(&mut win).unwrap();
        assert_eq!(win.joint(3), &[2.0, 2.0, 2.0], "only samples after the gap");
    }

    #[test]
    fn time_going_back_is_rejected_and_breaks_the_run() {
        let (mut w, r, mut win) = ring(2);
        w.push(&sample(5, 1.0));
        w.push(&sample(6, 1.0));
        assert!(r.read_into(&mut win).is_ok());
        assert_eq!(
            w.push(&sample(4, 9.0)),
            PushOutcome::RejectedNotMonotonic { previous: Timestamp::from_nanos(6 * PERIOD) }
        );
        assert_eq!(
            w.push(&sample(6, 9.0)),
            PushOutcome::RejectedNotMonotonic { previous: Timestamp::from_nanos(6 * PERIOD) }
        );
        assert!(matches!(r.read_into(&mut win), Err(WindowError::Filling { have: 0, .. })));
        w.push(&sample(7, 3.0));
        w.push(&sample(8, 3.0));
        r.read_into(&mut win).unwrap();
        assert_eq!(win.joint(0), &[3.0, 3.0]);
    }

    #[test]
    fn break_run_forces_a_refill() {
        let (mut w, r, mut win) = ring(2);
        w.push(&sample(0, 1.0));
        w.push(&sample(1, 1.0));
        w.break_run();
        assert!(r.read_into(&mut win).is_err());
        w.push(&sample(2, 1.0));
        w.push(&sample(3, 1.0));
        assert!(r.read_into(&mut win).is_ok());
    }

    #[test]
    fn concurrent_reader_never_sees_a_torn_or_mixed_window() {
        // Every sample carries its own index in all joints; a consistent
        // window is N consecutive indices with matching times.
        let n = 8;
        let (mut w, r) = TorqueRing::pair(n, PERIOD * 3 / 2);
        let writer = std::thread::spawn(move || {
            for i in 0..200_000u64 {
                w.push(&sample(i, i as f64));
            }
        });
        let mut win = TorqueWindow::new(n);
        let mut checked = 0;
        while !writer.is_finished() || checked == 0 {
            if r.read_into(&mut win).is_ok() {
                let first = win.joint(0)[0];
                for j in 0..JOINTS {
                    for (k, &v) in win.joint(j).iter().enumerate() {
                        assert_eq!(v, first + k as f32, "joint {j} sample {k}");
                    }
                }
                assert_eq!(win.start().as_nanos(), first as u64 * PERIOD);
                assert_eq!(win.end().as_nanos(), (first as u64 + n as u64 - 1) * PERIOD);
                checked += 1;
            }
        }
        writer.join().unwrap();
        assert!(checked > 0);
    }
}
