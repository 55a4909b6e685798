//! Paces a source's items on a clock (the simulated and scripted sources,
//! the latency harness, scripted dumps).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use crate::time::{Clock, Timestamp};

/// Sleeps until each item's scheduled time on a clock. Falling more than a
/// period behind skips ahead (the skipped samples become a gap downstream)
/// rather than bursting stale data.
pub struct Pacer {
    clock: Option<Arc<dyn Clock>>,
    start: Timestamp,
    period_ns: u64,
    index: u64,
    pub overruns: u64,
}

impl Pacer {
    /// Paced on `clock`, the first item at `start`.
    pub fn realtime(clock: Arc<dyn Clock>, start: Timestamp, period_ns: u64) -> Self {
        Pacer { clock: Some(clock), start, period_ns, index: 0, overruns: 0 }
    }

    /// Not paced: items come as fast as they are asked for (tests, benches).
    pub fn unpaced(start: Timestamp, period_ns: u64) -> Self {
        Pacer { clock: None, start, period_ns, index: 0, overruns: 0 }
    }

    /// Waits for the next slot; returns its index and time, or `None` on stop.
    pub fn wait_next(&mut self, stop: &AtomicBool) -> Option<(u64, Timestamp)> {
        let mut due = Timestamp::from_nanos(self.start.as_nanos() + self.index * self.period_ns);
        if let Some(clock) = &self.clock {
            let now = clock.now();
            if now.saturating_since(due).as_nanos() as u64 > self.period_ns {
                let behind = (now.as_nanos() - self.start.as_nanos()) / self.period_ns;
                self.overruns += behind - self.index;
                self.index = behind;
                due = Timestamp::from_nanos(self.start.as_nanos() + self.index * self.period_ns);
            }
            loop {
                if stop.load(Ordering::Relaxed) {
                    return None;
                }
                let now = clock.now();
                if now >= due {
                    break;
                }
                // Short naps so a stop request is seen within 20 ms.
                let left = due.saturating_since(now).min(std::time::Duration::from_millis(20));
                clock.sleep(left);
            }
        } else if stop.load(Ordering::Relaxed) {
            return None;
        }
        let i = self.index;
        self.index += 1;
        Some((i, due))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::time::VirtualClock;

    #[test]
    fn items_come_at_their_slots_and_a_late_one_skips_ahead() {
        let clock = VirtualClock::new(Timestamp::from_nanos(1_000));
        let stop = AtomicBool::new(false);
        let mut p = Pacer::realtime(Arc::new(clock.clone()), Timestamp::from_nanos(1_000), 100);
        assert_eq!(p.wait_next(&stop), Some((0, Timestamp::from_nanos(1_000))));
        // The pacer waits (on the virtual clock: moves it) to the next slot.
        assert_eq!(p.wait_next(&stop), Some((1, Timestamp::from_nanos(1_100))));
        assert_eq!(clock.now(), Timestamp::from_nanos(1_100));
        // Five periods late: the missed slots are skipped and counted.
        clock.advance_to(Timestamp::from_nanos(1_650));
        assert_eq!(p.wait_next(&stop), Some((6, Timestamp::from_nanos(1_600))));
        assert_eq!(p.overruns, 4);
        stop.store(true, Ordering::Relaxed);
        assert_eq!(p.wait_next(&stop), None);
    }
}
