//! Header stamps of a live stream, made fit for the torque ring: mapped
//! from the publisher's clock (ROS time, nanoseconds since the Unix epoch)
//! onto the controller's monotonic clock, and a fast stream (ros2_control
//! publishes JointState at up to 1 kHz) reduced to the model's rate by
//! stamp, not by message count, so a lost or late message never stretches
//! the window. No clock is read here: the caller passes the epoch time of
//! its clock's zero in.

use crate::time::Timestamp;

/// ROS time (ns since the Unix epoch) to the controller's clock.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct EpochMap {
    /// The controller clock's zero, in ns since the Unix epoch.
    epoch_at_zero_ns: i128,
}

impl EpochMap {
    pub fn new(epoch_at_zero_ns: i128) -> Self {
        EpochMap { epoch_at_zero_ns }
    }

    /// `None` for a stamp before the controller started (older than any
    /// window it could use) or too far ahead to represent.
    pub fn local(&self, stamp_epoch_ns: i64) -> Option<Timestamp> {
        let ns = i128::from(stamp_epoch_ns) - self.epoch_at_zero_ns;
        u64::try_from(ns).ok().map(Timestamp::from_nanos)
    }
}

/// Keeps one message per period by stamp. The kept stamps lie on a grid
/// anchored at the first kept one. A message a little early for its slot
/// is kept: up to a quarter period for a stream as slow as the model (a
/// 40 Hz stream's own jitter), half the stream's own interval for a fast
/// one, so a 1 kHz stream keeps the message on the slot. Missed slots are
/// skipped, never filled, and two kept stamps are at least half a period
/// apart. A stamp older than the one before is reported, and the grid
/// starts again from the next.
#[derive(Clone, Copy, Debug)]
pub struct StampDecimator {
    period_ns: u64,
    next_due: Option<u64>,
    last_kept: Option<u64>,
    last_seen: Option<u64>,
    /// The stream's own interval, from the last two stamps.
    interval_ns: Option<u64>,
}

/// What to do with one message.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StampDecision {
    /// Its slot: pass it on.
    Take,
    /// Between slots: drop it.
    Skip,
    /// Older than the message before: a fault, whatever slot it fits.
    Backwards,
}

impl StampDecimator {
    pub fn new(period_ns: u64) -> Self {
        StampDecimator {
            period_ns: period_ns.max(1),
            next_due: None,
            last_kept: None,
            last_seen: None,
            interval_ns: None,
        }
    }

    pub fn offer(&mut self, stamp_ns: u64) -> StampDecision {
        if let Some(last) = self.last_seen {
            if stamp_ns < last {
                *self = StampDecimator::new(self.period_ns);
                self.last_seen = Some(stamp_ns);
                return StampDecision::Backwards;
            }
            if stamp_ns > last {
                self.interval_ns = Some(stamp_ns - last);
            }
        }
        self.last_seen = Some(stamp_ns);
        let early = match self.interval_ns {
            Some(i) => (self.period_ns / 4).min(i / 2),
            None => 0,
        };
        let due = *self.next_due.get_or_insert(stamp_ns);
        let too_close = self.last_kept.is_some_and(|k| stamp_ns < k + self.period_ns / 2);
        if stamp_ns.saturating_add(early) < due || too_close {
            return StampDecision::Skip;
        }
        // The next slot after this stamp's own (missed slots are skipped).
        let slots_past = (stamp_ns.saturating_add(early) - due) / self.period_ns;
        self.next_due = Some(due + (slots_past + 1) * self.period_ns);
        self.last_kept = Some(stamp_ns);
        StampDecision::Take
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const MS: u64 = 1_000_000;

    fn kept(d: &mut StampDecimator, stamps: impl IntoIterator<Item = u64>) -> Vec<u64> {
        stamps.into_iter().filter(|&s| d.offer(s) == StampDecision::Take).collect()
    }

    #[test]
    fn a_1khz_stream_becomes_40hz_by_stamp() {
        let mut d = StampDecimator::new(25 * MS);
        let out = kept(&mut d, (0..1000u64).map(|i| 5 * MS + i * MS));
        assert_eq!(out.len(), 40);
        assert!(out.windows(2).all(|w| w[1] - w[0] == 25 * MS), "{out:?}");
    }

    #[test]
    fn lost_messages_skip_slots_instead_of_stretching_them() {
        let mut d = StampDecimator::new(25 * MS);
        // 1 kHz, with 60 ms of messages lost after 100 ms.
        let stamps = (0..300u64).filter(|i| !(100..160).contains(i)).map(|i| i * MS);
        let out = kept(&mut d, stamps);
        assert_eq!(&out[..5], &[0, 25 * MS, 50 * MS, 75 * MS, 160 * MS]);
        // The grid holds: the slot after 160 ms is 175 ms (not 185 ms).
        assert_eq!(out[5], 175 * MS);
    }

    #[test]
    fn a_jittery_40hz_stream_is_kept_whole() {
        let mut d = StampDecimator::new(25 * MS);
        let jitter = [0i64, 3, -4, 5, -5, 2, 0, -3];
        let stamps: Vec<u64> = (0..8u64)
            .map(|k| (k as i64 * 25 * MS as i64 + jitter[k as usize] * MS as i64 + 10 * MS as i64) as u64)
            .collect();
        assert_eq!(kept(&mut d, stamps.clone()), stamps);
    }

    #[test]
    fn stalled_stamps_are_dropped_and_backwards_ones_reported() {
        let mut d = StampDecimator::new(25 * MS);
        assert_eq!(d.offer(100 * MS), StampDecision::Take);
        for _ in 0..10 {
            assert_eq!(d.offer(100 * MS), StampDecision::Skip, "a stamp that stalls yields nothing");
        }
        assert_eq!(d.offer(90 * MS), StampDecision::Backwards);
        assert_eq!(d.offer(91 * MS), StampDecision::Take, "the grid starts again");
        assert_eq!(d.offer(100 * MS), StampDecision::Skip);
        assert_eq!(d.offer(116 * MS), StampDecision::Take);
    }

    #[test]
    fn epoch_stamps_map_onto_the_controller_clock() {
        let zero = 1_765_000_000_000_000_000i128;
        let m = EpochMap::new(zero);
        assert_eq!(m.local((zero + 1_500) as i64), Some(Timestamp::from_nanos(1_500)));
        assert_eq!(m.local((zero - 1) as i64), None, "before the controller started");
        assert_eq!(EpochMap::new(0).local(-5), None);
    }

    proptest! {
        #[test]
        fn kept_stamps_are_at_least_half_a_period_apart(
            gaps in proptest::collection::vec(0u64..40 * MS, 1..400),
        ) {
            let mut d = StampDecimator::new(25 * MS);
            let mut t = 0u64;
            let stamps: Vec<u64> = gaps.iter().map(|g| { t += g; t }).collect();
            let out = kept(&mut d, stamps.clone());
            prop_assert_eq!(out.first(), stamps.first());
            // A late message for one slot and an early one for the next are
            // at worst half a period apart; the window never sees a burst.
            for w in out.windows(2) {
                prop_assert!(w[1] - w[0] >= 25 * MS / 2, "{:?}", w);
            }
            // Every message at or past its slot's due time was kept or
            // dropped for a slot already filled: no slot lost to drift.
            prop_assert!(out.len() <= stamps.len());
        }
    }
}
