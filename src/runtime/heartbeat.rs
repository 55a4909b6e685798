//! Per-thread heartbeats the supervisor watches.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use crate::time::Timestamp;

/// The runtime's worker threads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Worker {
    TorqueIntake,
    Classifier,
    Camera,
    Fsm,
    HandWriter,
    Decisions,
}

impl Worker {
    pub const ALL: [Worker; 6] = [
        Worker::TorqueIntake,
        Worker::Classifier,
        Worker::Camera,
        Worker::Fsm,
        Worker::HandWriter,
        Worker::Decisions,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Worker::TorqueIntake => "torque-intake",
            Worker::Classifier => "classifier",
            Worker::Camera => "camera",
            Worker::Fsm => "fsm",
            Worker::HandWriter => "hand-writer",
            Worker::Decisions => "decisions",
        }
    }
}

/// The newest beat of every worker (ns on the runtime clock). Beating is one
/// relaxed store: cheap enough for every loop iteration.
#[derive(Clone, Default)]
pub struct Heartbeats {
    beats: Arc<[AtomicU64; 6]>,
}

impl Heartbeats {
    pub fn new(now: Timestamp) -> Self {
        let h = Heartbeats::default();
        for w in Worker::ALL {
            h.beat(w, now);
        }
        h
    }

    pub fn beat(&self, w: Worker, now: Timestamp) {
        self.beats[w as usize].store(now.as_nanos(), Ordering::Relaxed);
    }

    pub fn last(&self, w: Worker) -> Timestamp {
        Timestamp::from_nanos(self.beats[w as usize].load(Ordering::Relaxed))
    }

    /// Whether `w`'s last beat is older than `timeout_ns` at `now`.
    pub fn is_late(&self, w: Worker, now: Timestamp, timeout_ns: u64) -> bool {
        now.saturating_since(self.last(w)).as_nanos() > u128::from(timeout_ns)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stalled_workers_are_reported() {
        let h = Heartbeats::new(Timestamp::from_millis(0));
        for w in Worker::ALL {
            if w != Worker::Camera {
                h.beat(w, Timestamp::from_millis(900));
            }
        }
        let now = Timestamp::from_millis(1000);
        let stalled: Vec<_> = Worker::ALL.into_iter().filter(|&w| h.is_late(w, now, 500_000_000)).collect();
        assert_eq!(stalled, vec![Worker::Camera]);
    }
}
