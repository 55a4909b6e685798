//! What one run counts: live atomics any stage's thread may bump, and the
//! report read off them at the end. A module of its own, below the stages
//! and the thread glue that both use it (tests/layers.rs: no circles).

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

/// Counters of one run.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct RunReport {
    pub torque_samples: u64,
    pub torque_rejected: u64,
    pub torque_verdicts: u64,
    pub vision_verdicts: u64,
    /// Vision verdicts replaced by a newer one before the FSM read them.
    pub vision_replaced: u64,
    pub releases: u64,
    pub faults: u64,
    pub dropped_events: u64,
    pub dropped_decisions: u64,
    pub stalls: u64,
}

/// Live counters, shared by the stages (atomics: any thread may count).
#[derive(Default)]
pub struct Counters {
    pub torque_samples: AtomicU64,
    pub torque_rejected: AtomicU64,
    pub torque_verdicts: AtomicU64,
    pub vision_verdicts: AtomicU64,
    pub vision_replaced: Arc<AtomicU64>,
    pub releases: AtomicU64,
    pub faults: AtomicU64,
    pub dropped_events: AtomicU64,
    pub dropped_decisions: AtomicU64,
    pub stalls: AtomicU64,
}

impl Counters {
    pub fn report(&self) -> RunReport {
        let g = |a: &AtomicU64| a.load(Ordering::Relaxed);
        RunReport {
            torque_samples: g(&self.torque_samples),
            torque_rejected: g(&self.torque_rejected),
            torque_verdicts: g(&self.torque_verdicts),
            vision_verdicts: g(&self.vision_verdicts),
            vision_replaced: g(&self.vision_replaced),
            releases: g(&self.releases),
            faults: g(&self.faults),
            dropped_events: g(&self.dropped_events),
            dropped_decisions: g(&self.dropped_decisions),
            stalls: g(&self.stalls),
        }
    }
}
