//! How colour and depth images become one capture: the one policy of the
//! live ROS 2 camera (`sources/ros2.rs`) and of replay (`runtime/replay.rs`).
//! A camera may stamp its two streams apart and a dump may hold them in
//! either order, so each stream's newest image is held; when the two stamps
//! lie within the tolerance they are one capture, used once; when they do
//! not, the older half can never be matched any more (its partner would be
//! older still) and is dropped. The policy sees stamps only: the callers
//! keep the images (borrowed raw samples live, reused buffers in replay).

/// One of a capture's two images.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Half {
    Color,
    Depth,
}

/// What the caller does with the halves it holds after an offer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pairing {
    /// One half is still missing: wait.
    Incomplete,
    /// This half is older than the other by more than the tolerance: drop it.
    Stale(Half),
    /// Both halves are one capture: use them (the policy forgets both).
    Matched,
}

/// The stamps of the held halves.
#[derive(Clone, Copy, Debug)]
pub struct FramePairing {
    tolerance_ns: u64,
    color: Option<i64>,
    depth: Option<i64>,
}

impl FramePairing {
    pub fn new(tolerance_ns: u64) -> Self {
        FramePairing { tolerance_ns, color: None, depth: None }
    }

    /// Holds `half` stamped `stamp_ns` (replacing that stream's older
    /// image) and says what to do now.
    pub fn offer(&mut self, half: Half, stamp_ns: i64) -> Pairing {
        self.hold(half, stamp_ns);
        self.resolve()
    }

    /// Holds `half` without deciding yet (a live source takes every image
    /// waiting, then decides once on the newest of each stream).
    pub fn hold(&mut self, half: Half, stamp_ns: i64) {
        match half {
            Half::Color => self.color = Some(stamp_ns),
            Half::Depth => self.depth = Some(stamp_ns),
        }
    }

    /// What to do with the halves held.
    pub fn resolve(&mut self) -> Pairing {
        let (Some(c), Some(d)) = (self.color, self.depth) else { return Pairing::Incomplete };
        if c.abs_diff(d) <= self.tolerance_ns {
            (self.color, self.depth) = (None, None);
            return Pairing::Matched;
        }
        let older = if c < d { Half::Color } else { Half::Depth };
        match older {
            Half::Color => self.color = None,
            Half::Depth => self.depth = None,
        }
        Pairing::Stale(older)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn halves_within_the_tolerance_pair_once_in_either_order() {
        let mut p = FramePairing::new(5);
        assert_eq!(p.offer(Half::Color, 100), Pairing::Incomplete);
        assert_eq!(p.offer(Half::Depth, 104), Pairing::Matched);
        assert_eq!(p.resolve(), Pairing::Incomplete, "each capture is used once");
        assert_eq!(p.offer(Half::Depth, 200), Pairing::Incomplete);
        assert_eq!(p.offer(Half::Color, 197), Pairing::Matched);
    }

    #[test]
    fn the_older_half_of_a_mismatch_is_dropped_and_the_newer_waits() {
        let mut p = FramePairing::new(5);
        p.offer(Half::Color, 100);
        // Depth of a later capture: the colour can never be matched now.
        assert_eq!(p.offer(Half::Depth, 150), Pairing::Stale(Half::Color));
        assert_eq!(p.offer(Half::Color, 151), Pairing::Matched);
        // A newer image of one stream replaces the held one.
        p.offer(Half::Color, 300);
        assert_eq!(p.offer(Half::Color, 340), Pairing::Incomplete);
        assert_eq!(p.offer(Half::Depth, 338), Pairing::Matched);
    }
}
